"""benchmarks/stage_times.py (where a run's time goes) and benchmarks/ablation.py (what each component buys): their
tables from stage folders and runs made here."""

from __future__ import annotations

import json

import pytest

from benchmarks.ablation import COMPONENTS, summarize
from benchmarks.stage_times import overhead, read_profile, result_name, table
from pipeline.config import load_config
from pipeline.stages import STAGES
from pipeline.stages.registry import Timings


def test_timings_add_up_the_seconds_of_each_named_step():
    t = Timings()
    with t("a"):
        sum(range(1000))
    with t("a"):
        pass
    with t("b"):
        pass
    assert list(t) == ["a", "b"] and all(v >= 0 for v in t.values())
    with pytest.raises(ZeroDivisionError), t("c"):
        1 / 0
    assert "c" in t  # a failing step is timed too


def test_profile_reads_every_stage_folder_in_the_order_the_stages_started(tmp_path):
    folders = {}
    for name, start, sec, sub in (("clean", 100.0, 0.5, {}), ("stage1", 130.0, 40.0, {"optimize": 38.0}),
                                  ("render_train", 100.5, 22.0, {"freestyle": 9.0, "surface": 4.0})):
        f = tmp_path / name
        f.mkdir()
        (f / "stage_info.json").write_text(json.dumps({"seconds": sec, "started": start, "peak_rss_mb": 700.0,
                                                       "peak_child_rss_mb": 900.0 if name == "render_train" else 0.0,
                                                       "summary": {"timings": sub}}))
        folders[name] = f
    folders["missing"] = tmp_path / "missing"
    rows = read_profile(folders)
    assert [r["stage"] for r in rows] == ["clean", "render_train", "stage1", "missing"]
    assert rows[1]["started"] == 0.5 and rows[2]["timings"] == {"optimize": 38.0}
    text = table(rows, 70.0, 1234.0)
    assert "| stage1 | 30.0 | 40.0 | 700 | optimize 38.0 |" in text and "| **sum of stages** | | 62.5 | | |" in text
    assert "| render_train | 0.5 | 22.0 | 900 | freestyle 9.0, surface 4.0 |" in text  # Blender's peak
    assert "| **wall** | | 70.0 | 1234 |" in text
    outside = overhead(folders, 97.0, 175.0)     # launched 3 s before clean, ended 5 s after stage1's end (170)
    assert outside == {"startup_s": 3.0, "finish_s": 5.0}
    assert "| *startup* | | 3.0 |" in table(rows, 70.0, 1234.0, outside)


def test_every_ablation_removal_is_a_valid_override_that_changes_the_default():
    from pipeline.config import parse_overrides

    base = load_config("cpu")
    for name, (_, over) in COMPONENTS.items():
        assert load_config("cpu", parse_overrides(over)).to_json() != base.to_json(), name


def test_ablation_summary_keeps_only_what_costs_more_than_noise():
    rows = [{"mesh": m, "variant": "default", "ok": True, "line_f": 0.80, "line_precision_visible": 0.7,
             "coverage": 0.0060, "loop_rate": 0.01, "turning": 2.0, "seconds": 200.0} for m in ("a", "b")]
    rows += [{"mesh": "a", "variant": "polish", "ok": True, "line_f": 0.79, "line_precision_visible": 0.65,
              "coverage": 0.0062, "loop_rate": 0.01, "turning": 2.1, "seconds": 180.0},
             {"mesh": "b", "variant": "polish", "ok": True, "line_f": 0.78, "line_precision_visible": 0.66,
              "coverage": 0.0064, "loop_rate": 0.01, "turning": 2.1, "seconds": 182.0},
             {"mesh": "a", "variant": "chords", "ok": True, "line_f": 0.799, "line_precision_visible": 0.7,
              "coverage": 0.0061, "loop_rate": 0.01, "turning": 2.0, "seconds": 195.0},
             {"mesh": "b", "variant": "chords", "ok": False}]
    out = {s["component"]: s for s in summarize(rows, ["polish", "chords", "swaps"])}
    assert set(out) == {"polish", "chords"}  # no run without the swaps: no row
    assert out["polish"]["gain_line_f"] == pytest.approx(0.015) and out["polish"]["verdict"] == "keep"
    assert out["polish"]["gain_seconds"] == pytest.approx(19.0) and out["polish"]["meshes"] == 2
    # chords are off in cpu: their run adds them, so the gain is with minus without (the default)
    assert out["chords"]["meshes"] == 1 and out["chords"]["gain_line_f"] == pytest.approx(-0.001)
    assert out["chords"]["verdict"] == "within noise: stays off"


def test_the_scheduler_knows_every_stage():
    import tasks

    assert set(tasks.PRIORITY) == set(STAGES)
    # the chain to the curves runs before the renders only the evaluation needs
    assert tasks.PRIORITY["stage1"] > tasks.PRIORITY["render_novel"] > tasks.PRIORITY["eval"]
    assert set(tasks.ALL_CORES) <= set(STAGES)


def test_stage_times_names_one_current_file_per_mesh_and_preset():
    assert result_name("spot", "cpu") == "profile-spot.json"
    assert result_name("spot", "smoke") == "profile-spot-smoke.json"
    assert result_name("spot", "cpu", "texture-before-1") == "profile-spot-texture-before-1.json"


@pytest.mark.parametrize("how", ["script", "module"])
def test_benchmarks_run_as_a_script_and_as_a_module(how):
    """``python benchmarks/raster.py`` puts benchmarks/ first on sys.path: no module there may be named like one of
    the standard library (benchmarks/profile.py shadowed ``profile``, which cProfile imports)."""
    import subprocess
    import sys

    from conftest import REPO

    stdlib = set(sys.stdlib_module_names)
    assert not {p.stem for p in (REPO / "benchmarks").glob("*.py")} & stdlib
    for name in ("raster", "stage_times"):
        cmd = [sys.executable, f"benchmarks/{name}.py", "--help"] if how == "script" else \
            [sys.executable, "-m", f"benchmarks.{name}", "--help"]
        r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and "usage:" in r.stdout, r.stderr
