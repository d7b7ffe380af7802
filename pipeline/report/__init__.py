"""Reports a person reads: ``report.html`` per result folder, and per batch ``summary.csv`` / ``summary.md``
/ ``summary.json``, ``index.html`` and, for two batches, ``compare.md``. Pure functions over folders
(no luigi); ``python -m pipeline.report`` is the command line (``make report``, ``make compare``)."""

from __future__ import annotations

from .compare import compare_batches, write_compare
from .index_page import write_index
from .metrics import METRICS
from .result_page import write_report
from .summary import read_summary, result_row, write_summary

__all__ = ["METRICS", "write_report", "write_index", "write_summary", "read_summary", "result_row",
           "compare_batches", "write_compare", "report_folder"]


def report_folder(folder, keypoints=None) -> list:
    """``report.html`` for a result folder, or for every finished mesh of a batch folder plus its
    ``index.html``. Returns the pages written.

    Raises:
        InputError: ``folder`` is neither a result folder (metrics.json) nor a batch folder (summary.json).
    """
    from pathlib import Path

    from ..errors import InputError

    folder = Path(folder)
    if (folder / "metrics.json").is_file():
        return [write_report(folder, keypoints=keypoints)]
    if (folder / "summary.json").is_file():
        _, rows = read_summary(folder)
        done = [write_report(folder / r["result"], title=r["mesh"]) for r in rows
                if r["status"] == "ok" and r.get("result") and (folder / r["result"] / "metrics.json").is_file()]
        return done + [write_index(folder)]
    raise InputError(f"{folder} is neither a result folder (no metrics.json) nor a batch folder (no summary.json)")
