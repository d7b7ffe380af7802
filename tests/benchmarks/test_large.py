"""benchmarks/large.py: the scan-sized mesh is built deterministically, and --faces picks the subdivide passes."""

from __future__ import annotations

import pytest

import benchmarks.large as large


def test_faces_pick_the_fewest_passes():
    assert large.subdivisions_for(1) == 0 and large.subdivisions_for(29_170) == 0
    assert large.subdivisions_for(100_000) == 1 and large.subdivisions_for(1_866_880) == 3
    assert large.subdivisions_for(1_866_881) == 4


def test_one_pass_is_armadillo_times_four_and_the_same_bytes_every_time(tmp_path, monkeypatch):
    if not (large.SHARED / "armadillo" / "armadillo.obj").is_file():
        pytest.skip("../shared/meshes/armadillo is not here")
    monkeypatch.setattr(large, "WORK", tmp_path / "a")
    a = large.build_mesh(1)
    monkeypatch.setattr(large, "WORK", tmp_path / "b")
    b = large.build_mesh(1)
    assert a.read_bytes() == b.read_bytes()
    assert sum(1 for ln in a.open() if ln.startswith("f ")) == 4 * large.BASE_FACES
