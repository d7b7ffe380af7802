"""Summary rows, mean / median, the CSV and Markdown files, and the metric table they read."""

from __future__ import annotations

import csv
import json

import pytest
from fake_result import METRICS, make_result

from pipeline.errors import InputError
from pipeline.report.metrics import BY_KEY, METRICS as TABLE, metric_keys, number, winner
from pipeline.report.summary import aggregate, read_summary, result_row, write_summary


def test_metric_table_directions_follow_metrics_md():
    assert BY_KEY["coverage"].better == "lower" and BY_KEY["line_chamfer"].better == "lower"
    assert BY_KEY["line_f_2px_visible"].better == "higher" and BY_KEY["clip_img"].better == "higher"
    assert BY_KEY["crossings"].better == ""  # "reported only"
    assert len({m.key for m in TABLE}) == len(TABLE) and all(m.definition for m in TABLE)


def test_metric_keys_known_first_then_new_numbers():
    keys = metric_keys([{"turning": 1.0, "coverage": 0.1, "zeta_new": 2, "seed": 3, "encoder": "lines",
                         "flag": True, "lpips": None}])
    assert keys == ["coverage", "turning", "lpips", "zeta_new"]
    assert number(True) is None and number(float("nan")) is None and number(3) == 3.0


@pytest.mark.parametrize("key,a,b,expect", [("coverage", 0.1, 0.2, "A"), ("coverage", 0.3, 0.2, "B"),
                                            ("line_f", 0.5, 0.4, "A"), ("line_f", 0.5, 0.5, "tie"),
                                            ("crossings", 0.1, 0.2, ""), ("line_f", None, 0.2, "")])
def test_winner(key, a, b, expect):
    assert winner(key, a, b) == expect


def _rows(tmp_path):
    a, _ = make_result(tmp_path, "a")
    b, _ = make_result(tmp_path, "b", {**METRICS, "coverage": 0.04, "seconds": {"clean": 2.0, "evidence": 1.0}})
    return [result_row("a", "/d/a.obj", a, "ok", peak_rss_mb=900.0), result_row("b", "/d/b.ply", b, "ok"),
            result_row("bad", "/d/bad.obj", tmp_path / "bad", "rejected", "mesh has no   faces: /d/bad.obj"),
            result_row("c", "/d/c.off", tmp_path / "c", "failed", "stage1: RuntimeError: boom")]


def test_rows_and_aggregate(tmp_path):
    rows = _rows(tmp_path)
    assert rows[0]["metrics"]["coverage"] == 0.02 and rows[0]["seconds_total"] == pytest.approx(11.5)
    assert rows[2]["reason"] == "mesh has no faces: /d/bad.obj" and rows[2]["metrics"] == {}
    agg = aggregate(rows)
    assert agg["n_ok"] == 2 and agg["counts"] == {"ok": 2, "rejected": 1, "failed": 1, "pending": 0}
    assert agg["mean"]["coverage"] == pytest.approx(0.03) and agg["median"]["coverage"] == pytest.approx(0.03)
    assert agg["mean"]["peak_rss_mb"] == 900.0  # a missing value is left out, not counted as 0
    assert agg["mean"]["seconds_evidence"] == 1.0 and "seconds_stage1" in agg["mean"]
    with pytest.raises(ValueError):
        result_row("x", "", None, "exploded")


def test_summary_files(tmp_path):
    rows = _rows(tmp_path)
    write_summary(tmp_path, rows, {"dataset": "d", "preset": "smoke", "command": "luigi --module tasks Batch"})
    table = list(csv.reader((tmp_path / "summary.csv").open()))
    head = table[0]
    assert head[:6] == ["mesh", "file", "status", "reason", "encoder", "n_warnings"]
    assert {"coverage", "line_f", "turning", "seconds_clean", "seconds_stage2", "seconds_total",
            "peak_rss_mb"} <= set(head)
    assert head.index("seconds_clean") < head.index("seconds_evidence") < head.index("seconds_stage1")  # pipeline order
    assert [r[0] for r in table[1:]] == ["a", "b", "bad", "c", "mean", "median"]
    assert table[3][2] == "rejected" and "no faces" in table[3][3]
    assert float(table[5][head.index("coverage")]) == pytest.approx(0.03)
    md = (tmp_path / "summary.md").read_text()
    assert "4 meshes: 2 ok, 1 rejected, 1 failed, 0 pending" in md
    assert "stage1: RuntimeError: boom" in md and "| coverage ↓ |" in md and "## Mean and median over the 2 ok" in md
    meta, back = read_summary(tmp_path)
    assert meta["preset"] == "smoke" and [r["mesh"] for r in back] == ["a", "b", "bad", "c"]
    assert json.loads((tmp_path / "summary.json").read_text())["aggregate"]["n_ok"] == 2


def test_read_summary_of_a_plain_folder_is_a_user_error(tmp_path):
    with pytest.raises(InputError, match="not a batch output folder"):
        read_summary(tmp_path)
