"""Summary table of a folder of result folders: ``python -m benchmarks.summarize FOLDER``.

A folder written by the ``Batch`` task already holds ``summary.md`` (with each mesh's status, rejected and
failed ones included); it is printed as it is. Any other folder whose sub-folders are results (``Abstract
--out FOLDER/<name>``) gets ``summary.csv``, ``summary.md`` and ``summary.json`` written by the same code
(:mod:`pipeline.report.summary`): a sub-folder with ``curves.json`` and ``metrics.json`` is ``ok``, any other
is ``failed``. The report pages follow with ``make report DIR=FOLDER``.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.report.summary import read_summary, result_row, write_summary


def summarize(folder: Path) -> list[dict]:
    """Rows of the result sub-folders of ``folder`` (written into its summary files)."""
    rows = []
    for d in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        ok = (d / "metrics.json").is_file() and (d / "curves.json").is_file()
        rows.append(result_row(d.name, "", d, "ok" if ok else "failed", "" if ok else "no complete result"))
    write_summary(folder, rows, {"dataset": folder.name, "preset": "", "command": f"python -m benchmarks.summarize {folder}"})
    return rows


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m benchmarks.summarize FOLDER", file=sys.stderr)
        return 2
    folder = Path(argv[0])
    if not folder.is_dir():
        print(f"no such folder: {folder}", file=sys.stderr)
        return 2
    try:
        meta, _ = read_summary(folder)
        batch = meta.get("command", "").startswith("luigi")
    except Exception:
        batch = False
    if not batch:
        summarize(folder)
    print((folder / "summary.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
