"""Batch without running the pipeline: which files a dataset holds, their names, rejected inputs, the status
of a mesh read from its folders and stage records, and the summary a batch of rejected files still writes."""

from __future__ import annotations

import json

import luigi
import pytest

from pipeline.errors import InputError
from pipeline.stages import keys_for
from tasks.batch import Batch, _record, _follow_cli_workers, dataset_meshes, mesh_names

GARBAGE = bytes(range(256)) * 4  # binary data with NUL bytes
TET = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))


def _dataset(root):
    (root / "sub").mkdir(parents=True)
    (root / ".hidden").mkdir()
    (root / "tet.obj").write_text(TET)
    (root / "sub" / "tet.OBJ").write_text(TET)          # same stem, other folder, upper-case extension
    (root / "sub" / "empty.ply").write_text("")
    (root / "garbage.obj").write_bytes(GARBAGE)
    (root / "points.off").write_text("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")
    (root / ".hidden" / "x.obj").write_text(TET)         # hidden: skipped
    (root / "notes.txt").write_text("not a mesh")        # not a mesh format: skipped
    (root / "tet.mtl").write_text("newmtl a\n")          # a side file: skipped
    return root


def test_dataset_files_and_names(tmp_path):
    root = _dataset(tmp_path / "ds")
    files = dataset_meshes(root)
    rel = [str(f.relative_to(root)) for f in files]
    assert rel == ["garbage.obj", "points.off", "sub/empty.ply", "sub/tet.OBJ", "tet.obj"]
    assert mesh_names(files, root) == ["garbage", "points", "empty", "sub_tet_obj", "tet_obj"]
    with pytest.raises(InputError, match="not a folder"):
        dataset_meshes(tmp_path / "nope")
    (tmp_path / "void").mkdir()
    with pytest.raises(InputError, match="holds no mesh file"):
        dataset_meshes(tmp_path / "void")


def test_rejected_inputs_are_rows_not_work(tmp_path):
    root = _dataset(tmp_path / "ds")
    b = Batch(dataset=str(root), preset="smoke", out=str(tmp_path / "out"))
    assert sorted(n for n, _, _ in b.accepted()) == ["sub_tet_obj", "tet_obj"]
    status = {n: b.status(n, t)[:2] for n, _, t in b.items}
    assert status["garbage"][0] == "rejected" and "not a text OBJ file" in status["garbage"][1]
    assert status["points"][0] == "rejected" and "no faces" in status["points"][1]
    assert status["empty"][0] == "rejected" and "empty" in status["empty"][1]
    assert status["tet_obj"] == ("pending", "not run yet, or stopped before it finished")
    verdicts = json.loads((tmp_path / "out" / ".batch" / "inputs.json").read_text())
    assert len(verdicts) == 5 and sum(1 for v in verdicts.values() if v) == 3  # remembered per content hash and path


def test_status_from_stage_records(tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "tet.obj").write_text(TET)
    b = Batch(dataset=str(root), preset="smoke", out=str(tmp_path / "out"))
    (name, _, task), = b.items
    cfg, p = task.resolved
    folder = {s: f"{s}-{k}" for s, k in keys_for(cfg, json.loads(p["externals"])).items()}
    _record(b, name, "clean", folder["clean"], status="ok", peak_rss_mb=300.0)
    _record(b, name, "stage1", folder["stage1"], status="running")  # by this (live) process
    st, why, peak = b.status(name, task)
    assert st == "pending" and why.startswith("stage1 started on") and peak == 300.0
    _record(b, name, "stage1", folder["stage1"], status="running", pid=2**22 + 12345)  # a process that is gone
    assert b.status(name, task)[:2] == ("pending", "stage1 was stopped before it finished (its process is gone)")
    _record(b, name, "stage1", folder["stage1"], status="failed", error="RuntimeError: boom")
    assert b.status(name, task)[:2] == ("failed", "stage1: RuntimeError: boom")
    _record(b, name, "stage1", "stage1-otherkey", status="failed", error="old run")  # another config: ignored
    _record(b, name, "clean", folder["clean"], status="rejected", error="no faces left after cleanup")
    assert b.status(name, task)[:2] == ("rejected", "clean: no faces left after cleanup")


def test_a_batch_of_rejected_files_completes_with_its_summary(tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "garbage.obj").write_bytes(GARBAGE)
    (root / "points.off").write_text("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")
    b = Batch(dataset=str(root), preset="smoke", out=str(tmp_path / "out"))
    assert b.requires() == [] and not b.complete()
    assert luigi.build([b], local_scheduler=True, log_level="WARNING")
    assert b.complete()
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "2 meshes: 0 ok, 2 rejected, 0 failed, 0 pending" in md and "not a text OBJ file" in md
    assert (tmp_path / "out" / "index.html").is_file() and (tmp_path / "out" / "summary.csv").is_file()
    (root / "more.obj").write_bytes(b"")  # the dataset changed: the batch is not complete any more
    assert not Batch(dataset=str(root), preset="smoke", out=str(tmp_path / "out"), set=" ").complete()


def test_default_out_and_cli_workers(tmp_path):
    b = Batch(dataset=str(tmp_path / "My Meshes"), preset="3doodle")
    assert str(b.out_dir()) == "results/batch-My_Meshes-3doodle"
    _follow_cli_workers()  # --workers from the command line reaches the cores / workers rule
    assert luigi.configuration.get_config().getint("core", "workers") == luigi.interface.core().workers


def test_dataset_follows_linked_folders_once(tmp_path):
    """A dataset of links to mesh folders (as one builds from a shared mesh store) is read; a link cycle and a
    folder linked twice are each walked once."""
    store = _dataset(tmp_path / "store")
    root = tmp_path / "linked"
    root.mkdir()
    (root / "a").symlink_to(store / "sub", target_is_directory=True)
    (root / "b").symlink_to(store / "sub", target_is_directory=True)   # the same folder again
    (store / "sub" / "loop").symlink_to(store / "sub", target_is_directory=True)  # a cycle
    (root / "own.obj").write_text(TET)
    rel = [str(f.relative_to(root)) for f in dataset_meshes(root)]
    assert rel == ["a/empty.ply", "a/tet.OBJ", "own.obj"]
