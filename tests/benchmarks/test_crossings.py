"""benchmarks/crossings.py: the greedy order's prefixes and the table."""

from __future__ import annotations

import json

from benchmarks.crossings import SHOWN, prefix_sets, write


def test_prefixes_are_the_first_curves_of_the_greedy_order_at_each_budget_it_reaches():
    order = [7, 3, 9, 1, 4]
    assert prefix_sets(order, [4, 2, 10, 2]) == [(2, [7, 3]), (4, [7, 3, 9, 1])]
    assert prefix_sets([], [10]) == []


def test_the_table_holds_every_row_and_its_sources(tmp_path):
    rows = [{"result": "/r/car", "set": "run", "n": 35, **{k: 0.5 for k in SHOWN}},
            {"result": "/r/car", "set": "oracle pool", "n": 10, "sources": {"outline": 4, "mesh": 6, "evidence": 0},
             **{k: 0.25 for k in SHOWN}}]
    write(tmp_path / "t", rows, ["/r/car"])
    md = (tmp_path / "t.md").read_text().splitlines()
    assert md[-2].startswith("| car | run | 35 | 0.500")
    assert md[-1].endswith("| outline 4, mesh 6 |") and "| oracle pool | 10 | 0.250" in md[-1]
    assert json.loads((tmp_path / "t.json").read_text())["rows"] == rows
