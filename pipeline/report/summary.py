"""The summary of a batch: ``summary.csv``, ``summary.md`` and ``summary.json`` in the batch folder.

One row per mesh: its status (``ok``; ``rejected`` with the one-line reason of the input error; ``failed``
with the error of the stage that failed; ``pending`` while it has not finished: still running on another
worker, or the batch was stopped), every metric of its ``metrics.json``, the wall time of each stage and
the peak memory of the stages this batch ran for it. Then the mean and median of each number over the
meshes that succeeded. ``summary.json`` holds the same rows for :mod:`pipeline.report.compare` and the
batch index.
"""

from __future__ import annotations

import csv
import io
import json
import statistics
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..io.atomic import atomic_write_json, atomic_write_text
from .metrics import BY_KEY, STAGE_ORDER, metric_keys, number

__all__ = ["STATUSES", "result_row", "aggregate", "write_summary", "read_summary", "summary_markdown",
           "fmt", "md_table", "KEY_COLUMNS"]

STATUSES = ("ok", "rejected", "failed", "pending")

#: the metrics of the short table in summary.md and index.html (every metric is in summary.csv)
KEY_COLUMNS = ("coverage", "precision", "line_chamfer", "line_precision", "line_recall", "line_f",
               "line_f_visible", "line_f_all", "texture_recall", "loop_rate", "turning", "n_curves")


def _json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def result_row(name: str, file: str, result_dir: Path | None, status: str, reason: str = "",
               peak_rss_mb: float | None = None) -> dict[str, Any]:
    """One mesh's row. ``result_dir`` is read only when ``status`` is ``ok``."""
    if status not in STATUSES:
        raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
    m = _json(result_dir / "metrics.json") if status == "ok" and result_dir is not None else {}
    secs = {k: number(v) for k, v in (m.get("seconds") or {}).items()}
    return {"mesh": name, "file": str(file), "status": status, "reason": " ".join(str(reason).split()),
            "result": result_dir.name if result_dir is not None else "",
            "encoder": m.get("encoder", ""), "n_warnings": len(m.get("warnings") or []),
            "metrics": {k: number(m.get(k)) for k in metric_keys([m])} if m else {},
            "seconds": secs, "seconds_total": sum(v for v in secs.values() if v is not None) if secs else None,
            "peak_rss_mb": number(peak_rss_mb)}


def _stages(rows: list[dict]) -> list[str]:
    seen = {s for r in rows for s in r.get("seconds", {})}
    return [s for s in STAGE_ORDER if s in seen] + sorted(seen - set(STAGE_ORDER))


def _numbers(row: dict, keys: list[str], stages: list[str]) -> dict[str, float | None]:
    out = {k: row.get("metrics", {}).get(k) for k in keys}
    out.update({f"seconds_{s}": row.get("seconds", {}).get(s) for s in stages})
    out["seconds_total"] = row.get("seconds_total")
    out["peak_rss_mb"] = row.get("peak_rss_mb")
    return out


def aggregate(rows: list[dict]) -> dict[str, Any]:
    """Mean and median of every number over the ``ok`` rows (a number missing in a row is left out)."""
    ok = [r for r in rows if r["status"] == "ok"]
    keys = metric_keys([r.get("metrics", {}) for r in ok])
    stages = _stages(ok)
    cols: dict[str, list[float]] = {}
    for r in ok:
        for k, v in _numbers(r, keys, stages).items():
            if v is not None:
                cols.setdefault(k, []).append(v)
    return {"n_ok": len(ok), "counts": {s: sum(r["status"] == s for r in rows) for s in STATUSES},
            "mean": {k: statistics.fmean(v) for k, v in cols.items()},
            "median": {k: statistics.median(v) for k, v in cols.items()}}


def fmt(v: Any, key: str = "") -> str:
    """A cell: 4 significant digits, seconds with one decimal, ``-`` for a missing value."""
    if v is None or v == "":
        return "-"
    if isinstance(v, float):
        if key.startswith("seconds") or key == "peak_rss_mb":
            return f"{v:.1f}"
        return f"{v:.4g}"
    return str(v)


def _csv(rows: list[dict], agg: dict) -> str:
    keys = metric_keys([r.get("metrics", {}) for r in rows])
    stages = _stages(rows)
    head = ["mesh", "file", "status", "reason", "encoder", "n_warnings", *keys,
            *(f"seconds_{s}" for s in stages), "seconds_total", "peak_rss_mb"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in rows:
        nums = _numbers(r, keys, stages)
        w.writerow([r["mesh"], r["file"], r["status"], r["reason"], r.get("encoder", ""), r.get("n_warnings", 0),
                    *("" if nums[h] is None else repr(nums[h]) for h in head[6:])])
    for stat in ("mean", "median"):
        vals = agg[stat]
        w.writerow([stat, "", "aggregate", f"over the {agg['n_ok']} ok meshes", "", "",
                    *("" if vals.get(h) is None else repr(vals[h]) for h in head[6:])])
    return buf.getvalue()


def md_table(head: list[str], body: list[list[str]]) -> list[str]:
    esc = [[c.replace("|", "\\|") for c in row] for row in [head, *body]]
    return ["| " + " | ".join(esc[0]) + " |", "|" + "|".join("---" for _ in head) + "|",
            *("| " + " | ".join(r) + " |" for r in esc[1:])]


def summary_markdown(meta: dict, rows: list[dict], agg: dict) -> str:
    """``summary.md``: status and key metrics per mesh, mean / median of every number, then all metrics and
    the wall times per mesh."""
    keys = metric_keys([r.get("metrics", {}) for r in rows])
    stages = _stages(rows)
    short = [k for k in KEY_COLUMNS if k in keys]
    c = agg["counts"]
    lines = [f"# Batch {meta.get('dataset', '')}" + (f" · preset {meta['preset']}" if meta.get("preset") else ""), ""]
    if meta.get("command"):
        lines += [f"Command: `{meta['command']}`", ""]
    lines += [f"{len(rows)} meshes: {c['ok']} ok, {c['rejected']} rejected, {c['failed']} failed, "
              f"{c['pending']} pending. Metric definitions: `shared/notes/metrics.md` (arrows: ↓ lower is "
              "better, ↑ higher is better). Peak memory: the largest resident set (process and its children) "
              "seen while this batch ran the mesh's stages; stages taken from the cache add nothing.", ""]

    def arrow(k: str) -> str:
        b = BY_KEY[k].better if k in BY_KEY else ""
        return {"lower": " ↓", "higher": " ↑"}.get(b, "")

    head = ["mesh", "status", *(k + arrow(k) for k in short), "seconds", "peak MB", "reason"]
    body = [[r["mesh"], r["status"], *(fmt(r.get("metrics", {}).get(k), k) for k in short),
             fmt(r.get("seconds_total"), "seconds"), fmt(r.get("peak_rss_mb"), "peak_rss_mb"), r["reason"]]
            for r in rows]
    lines += md_table(head, body) + [""]
    if agg["n_ok"]:
        lines += [f"## Mean and median over the {agg['n_ok']} ok meshes", ""]
        names = [*keys, *(f"seconds_{s}" for s in stages), "seconds_total", "peak_rss_mb"]
        lines += md_table(["number", "mean", "median"],
                           [[n + (arrow(n) if n in BY_KEY else ""), fmt(agg["mean"].get(n), n),
                             fmt(agg["median"].get(n), n)] for n in names if n in agg["mean"]]) + [""]
    ok = [r for r in rows if r["status"] == "ok"]
    if ok:
        lines += ["## Every metric", ""]
        lines += md_table(["metric", *(r["mesh"] for r in ok)],
                           [[k + arrow(k), *(fmt(r["metrics"].get(k), k) for r in ok)] for k in keys]) + [""]
        lines += ["## Wall seconds per stage", ""]
        lines += md_table(["stage", *(r["mesh"] for r in ok)],
                           [[s, *(fmt(r["seconds"].get(s), "seconds") for r in ok)] for s in stages]
                           + [["total", *(fmt(r.get("seconds_total"), "seconds") for r in ok)]]) + [""]
    return "\n".join(lines)


def write_summary(out: Path, rows: list[dict], meta: dict) -> dict:
    """Write ``summary.csv``, ``summary.md`` and ``summary.json`` into ``out``; returns the aggregate."""
    out = Path(out)
    agg = aggregate(rows)
    atomic_write_text(out / "summary.csv", _csv(rows, agg))
    atomic_write_text(out / "summary.md", summary_markdown(meta, rows, agg))
    atomic_write_json(out / "summary.json", {"format": "wir3d-batch-summary", "version": 1, **meta,
                                             "rows": rows, "aggregate": agg})
    return agg


def read_summary(folder: Path) -> tuple[dict, list[dict]]:
    """(meta, rows) of a batch folder's ``summary.json``.

    Raises:
        InputError: the folder has no readable summary.json (not a batch output).
    """
    p = Path(folder) / "summary.json"
    try:
        d = json.loads(p.read_text())
        if d.get("format") != "wir3d-batch-summary":
            raise ValueError("not a batch summary")
    except (OSError, ValueError) as e:
        raise InputError(f"{folder} is not a batch output folder (no readable summary.json: {e})") from None
    rows = d.pop("rows")
    d.pop("aggregate", None)
    return d, rows
