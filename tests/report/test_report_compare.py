"""compare.md: both values, the winner per mesh and metric, win counts, mean ratios, the overall verdict."""

from __future__ import annotations

import math

import pytest

from pipeline.errors import InputError
from pipeline.report.compare import compare_batches, write_compare
from pipeline.report.summary import result_row, write_summary


def _batch(root, preset: str, values: dict[str, dict], statuses: dict[str, str] | None = None):
    import json

    root.mkdir(parents=True)
    rows = []
    for mesh, m in values.items():
        d = root / mesh
        d.mkdir()
        (d / "metrics.json").write_text(json.dumps({**m, "seconds": {"clean": 10.0 if preset == "a" else 5.0}}))
        status = (statuses or {}).get(mesh, "ok")
        rows.append(result_row(mesh, f"/d/{mesh}.obj", d, status, "" if status == "ok" else "bad file",
                               peak_rss_mb=1000.0))
    write_summary(root, rows, {"dataset": "d", "preset": preset})
    return root


@pytest.fixture
def two(tmp_path):
    a = _batch(tmp_path / "A", "a", {"spot": {"coverage": 0.01, "line_f": 0.5, "turning": 3.0, "crossings": 1.0},
                                     "cow": {"coverage": 0.02, "line_f": 0.6, "turning": 3.0},
                                     "teapot": {"coverage": 0.05, "line_f": 0.1, "turning": 1.0}})
    b = _batch(tmp_path / "B", "b", {"spot": {"coverage": 0.02, "line_f": 0.4, "turning": 2.0, "crossings": 0.0},
                                     "cow": {"coverage": 0.02, "line_f": 0.3, "turning": 1.5},
                                     "teapot": {"coverage": 0.01, "line_f": 0.9, "turning": 1.0}},
               statuses={"teapot": "rejected"})
    return a, b


def test_compare_counts_and_ratios(two):
    c = compare_batches(*two)
    assert c["meshes"] == ["cow", "spot"] and c["others"] == {"teapot": ("ok", "rejected")}
    assert c["keys"] == ["coverage", "line_f", "turning"]  # crossings has no direction: no winner
    pm = c["per_metric"]
    assert (pm["coverage"]["A"], pm["coverage"]["B"], pm["coverage"]["tie"]) == (1, 0, 1)  # lower wins
    assert (pm["line_f"]["A"], pm["line_f"]["B"]) == (2, 0)                                 # higher wins
    assert (pm["turning"]["A"], pm["turning"]["B"]) == (0, 2)
    assert pm["coverage"]["mean_ratio"] == pytest.approx((0.5 + 1.0) / 2)
    assert c["total"] == {"A": 3, "B": 2, "tie": 1}
    adv = [0.02 / 0.01, 1.0, 0.5 / 0.4, 0.6 / 0.3, 2.0 / 3.0, 1.5 / 3.0]  # B/A for lower-better, A/B for higher
    assert c["advantage"] == pytest.approx(math.exp(sum(map(math.log, adv)) / len(adv)))
    assert c["costs"]["seconds_total"]["mean_ratio"] == pytest.approx(2.0)


def test_compare_markdown(two, tmp_path):
    path = write_compare(*two, tmp_path / "out" / "cmp.md")
    assert path == tmp_path / "out" / "cmp.md"
    md = path.read_text()
    assert "# Compare: A = a vs B = b" in md and "**A (a) wins 3**, **B (b) wins 2**, ties 1" in md
    assert "Left out (not ok in both): teapot (A ok, B rejected)" in md
    assert "### spot" in md and "| coverage | lower | 0.01 | 0.02 | a |" in md
    assert write_compare(*two, tmp_path / "dir") == tmp_path / "dir" / "compare.md"


def test_compare_of_a_plain_folder_is_a_user_error(two, tmp_path):
    with pytest.raises(InputError):
        compare_batches(two[0], tmp_path)
