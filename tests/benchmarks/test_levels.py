"""The levels benchmark's checks and its merged table (``benchmarks/levels.py``), on hand-made rows."""

from __future__ import annotations

import argparse
import json

from benchmarks import levels


def _row(mesh: str, n: int, p: float, f: float, loop: float = 0.0, turning: float = 2.0) -> dict:
    return {"mesh": mesh, "n": n, "ok": True, "wall_s": 10.0 * n, "line_precision": p, "line_f": f,
            "loop_rate": loop, "turning": turning}


def test_checks_judge_the_lowest_level_against_40() -> None:
    rows = [_row("a", 10, 0.90, 0.60), _row("a", 40, 0.91, 0.80),          # all three hold
            _row("b", 10, 0.85, 0.60), _row("b", 40, 0.90, 0.80),          # precision falls by 0.05
            _row("c", 10, 0.95, 0.85), _row("c", 40, 0.95, 0.80),          # F does not rise
            _row("d", 20, 0.95, 0.60, loop=0.03), _row("d", 40, 0.95, 0.80),  # a loop rate over 0.02
            _row("e", 40, 0.95, 0.80)]                                     # one level: no check
    lines = {line.split(" | ")[0].strip("| "): line for line in levels.checks(rows)}
    assert set(lines) == {"a", "b", "c", "d"}
    assert lines["a"].count("yes") == 3
    assert "0.850 / 0.900 NO" in lines["b"] and lines["b"].count("yes") == 2
    assert "0.850 -> 0.800 NO" in lines["c"]
    assert "0.0300 / 2.00 NO" in lines["d"]


def test_merge_keeps_the_last_row_of_a_mesh_and_level(tmp_path) -> None:
    first = {"rows": [_row("spot", 40, 0.5, 0.6), _row("spot", 10, 0.5, 0.4)],
             "commands": ["run --out r/spot-N40", "run --out r/spot-N10"]}
    second = {"rows": [_row("spot", 40, 0.7, 0.8), _row("cow", 40, 0.9, 0.9)],
              "commands": ["run --out r/spot-N40b", "run --out r/cow-N40"]}
    paths = []
    for i, d in enumerate((first, second)):
        paths.append(tmp_path / f"{i}.json")
        paths[-1].write_text(json.dumps(d))
    table = tmp_path / "levels"
    a = argparse.Namespace(merge=[str(p) for p in paths], meshes=["cow", "spot"], levels=[10, 40],
                           table=str(table), no_gallery=True)
    assert levels.merge(a) == 0
    out = json.loads(table.with_suffix(".json").read_text())
    assert [(r["mesh"], r["n"], r["line_f"]) for r in out["rows"]] == [("cow", 40, 0.9), ("spot", 10, 0.4),
                                                                        ("spot", 40, 0.8)]
    assert out["commands"][-1] == "run --out r/spot-N40b"
    md = table.with_suffix(".md").read_text()
    assert "| spot | 40 | 400.0 |" in md and "| spot | 0.500 / 0.700 NO | 0.400 -> 0.800 yes |" in md
