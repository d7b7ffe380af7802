"""Table of the metrics of a batch folder: ``python -m benchmarks.summarize results/batch-cpu``.

Prints one row per mesh and writes ``<folder>/summary.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLS = ("coverage", "coverage_rms", "precision", "line_chamfer", "n_curves", "encoder")


def summarize(folder: Path) -> list[dict]:
    rows = []
    for d in sorted(p for p in folder.iterdir() if p.is_dir()):
        f = d / "metrics.json"
        if not f.is_file():
            rows.append({"mesh": d.name, "status": "failed"})
            continue
        m = json.loads(f.read_text())
        secs = m.get("seconds", {})
        row = {"mesh": d.name, "status": "ok", **{k: m.get(k) for k in COLS}}
        row["seconds"] = sum(v for v in secs.values() if isinstance(v, (int, float)))
        rows.append(row)
    return rows


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m benchmarks.summarize FOLDER", file=sys.stderr)
        return 2
    folder = Path(argv[0])
    if not folder.is_dir():
        print(f"no such folder: {folder}", file=sys.stderr)
        return 2
    rows = summarize(folder)
    head = ("mesh", "status") + COLS + ("seconds",)
    print(" | ".join(f"{h:>12}" for h in head))
    for r in rows:
        cells = []
        for h in head:
            v = r.get(h)
            cells.append(f"{v:>12.5f}" if isinstance(v, float) else f"{str(v if v is not None else '-'):>12}")
        print(" | ".join(cells))
    (folder / "summary.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
