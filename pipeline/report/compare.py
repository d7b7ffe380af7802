"""Two batch outputs side by side: ``compare.md``.

For every mesh that succeeded in both batches and every metric with a direction (``metrics.METRICS``):
both values and which wins. Per metric: the win counts and the mean of the ratio A / B. Overall: the win
counts over every (mesh, metric) pair and the geometric mean of the advantage ratio (B / A for a metric
where lower is better, A / B where higher is better: above 1 means A is better on average). Wall time and
peak memory are compared apart from the quality metrics.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write_text
from .metrics import BY_KEY, METRICS, winner
from .summary import md_table, fmt, read_summary

__all__ = ["compare_batches", "compare_markdown", "write_compare"]

_COSTS = ("seconds_total", "peak_rss_mb")


def _label(meta: dict, folder: Path, other: dict) -> str:
    p = meta.get("preset") or folder.name
    return p if p != (other.get("preset") or "") else folder.name


def compare_batches(a: Path, b: Path) -> dict[str, Any]:
    """The comparison as data (what :func:`compare_markdown` prints)."""
    meta_a, rows_a = read_summary(a)
    meta_b, rows_b = read_summary(b)
    ra = {r["mesh"]: r for r in rows_a}
    rb = {r["mesh"]: r for r in rows_b}
    both = [m for m in sorted(set(ra) & set(rb)) if ra[m]["status"] == rb[m]["status"] == "ok"]
    others = {m: (ra.get(m, {}).get("status", "absent"), rb.get(m, {}).get("status", "absent"))
              for m in sorted(set(ra) | set(rb)) if m not in both}
    keys = [m.key for m in METRICS if m.better and any(ra[n]["metrics"].get(m.key) is not None for n in both)]
    per_mesh: dict[str, list[dict]] = {}
    per_metric: dict[str, dict] = {k: {"A": 0, "B": 0, "tie": 0, "ratios": [], "a": [], "b": []} for k in keys}
    advantages: list[float] = []
    for mesh in both:
        items = []
        for k in keys:
            va, vb = ra[mesh]["metrics"].get(k), rb[mesh]["metrics"].get(k)
            w = winner(k, va, vb)
            items.append({"metric": k, "a": va, "b": vb, "winner": w})
            s = per_metric[k]
            if w:
                s[w] += 1
            if va is not None and vb is not None:
                s["a"].append(va)
                s["b"].append(vb)
                if vb != 0:
                    s["ratios"].append(va / vb)
                if va > 0 and vb > 0:
                    adv = vb / va if BY_KEY[k].better == "lower" else va / vb
                    advantages.append(math.log(adv))
        per_mesh[mesh] = items
    for s in per_metric.values():
        s["mean_ratio"] = statistics.fmean(s["ratios"]) if s["ratios"] else None
        s["mean_a"] = statistics.fmean(s["a"]) if s["a"] else None
        s["mean_b"] = statistics.fmean(s["b"]) if s["b"] else None
    costs = {}
    for c in _COSTS:
        pairs = [(ra[m].get(c), rb[m].get(c)) for m in both]
        pairs = [(x, y) for x, y in pairs if x is not None and y is not None]
        costs[c] = {"mean_a": statistics.fmean(x for x, _ in pairs) if pairs else None,
                    "mean_b": statistics.fmean(y for _, y in pairs) if pairs else None,
                    "mean_ratio": statistics.fmean(x / y for x, y in pairs if y) if any(y for _, y in pairs) else None}
    total = {w: sum(s[w] for s in per_metric.values()) for w in ("A", "B", "tie")}
    return {"a": str(a), "b": str(b), "label_a": _label(meta_a, Path(a), meta_b), "label_b": _label(meta_b, Path(b), meta_a),
            "meta_a": meta_a, "meta_b": meta_b, "meshes": both, "others": others, "keys": keys,
            "per_mesh": per_mesh, "per_metric": per_metric, "total": total, "costs": costs,
            "advantage": math.exp(statistics.fmean(advantages)) if advantages else None,
            "rows_a": ra, "rows_b": rb}


def compare_markdown(c: dict[str, Any]) -> str:
    A, B = c["label_a"], c["label_b"]
    t = c["total"]
    lines = [f"# Compare: A = {A} vs B = {B}", "",
             f"- A: `{c['a']}` (preset {c['meta_a'].get('preset', '?')}, dataset {c['meta_a'].get('dataset', '?')})",
             f"- B: `{c['b']}` (preset {c['meta_b'].get('preset', '?')}, dataset {c['meta_b'].get('dataset', '?')})",
             f"- meshes ok in both: {len(c['meshes'])}" + (f" ({', '.join(c['meshes'])})" if c["meshes"] else ""), ""]
    if c["others"]:
        lines += ["Left out (not ok in both): " + ", ".join(f"{m} (A {sa}, B {sb})" for m, (sa, sb) in c["others"].items()), ""]
    adv = c["advantage"]
    lines += ["## Overall", "",
              f"Over {len(c['meshes'])} meshes × {len(c['keys'])} metrics: **A ({A}) wins {t['A']}**, "
              f"**B ({B}) wins {t['B']}**, ties {t['tie']}. Geometric mean of the advantage ratio of A over B "
              f"(B/A where lower is better, A/B where higher is better; > 1: A better): "
              f"**{fmt(adv)}**." if adv is not None else f"A wins {t['A']}, B wins {t['B']}, ties {t['tie']}.", ""]
    lines += ["## Per metric", "",
              "Definitions: `shared/notes/metrics.md`. Mean ratio = mean over meshes of A / B.", ""]
    body = []
    for k in c["keys"]:
        s = c["per_metric"][k]
        lead = "A" if s["A"] > s["B"] else "B" if s["B"] > s["A"] else "even"
        body.append([k, BY_KEY[k].better, fmt(s["mean_a"]), fmt(s["mean_b"]), str(s["A"]), str(s["B"]), str(s["tie"]),
                     fmt(s["mean_ratio"]), lead])
    lines += md_table(["metric", "better", f"mean A ({A})", f"mean B ({B})", "A wins", "B wins", "ties",
                        "mean A/B", "leader"], body) + [""]
    lines += ["## Cost", ""]
    lines += md_table(["number", f"mean A ({A})", f"mean B ({B})", "mean A/B"],
                       [[k, fmt(v["mean_a"], k), fmt(v["mean_b"], k), fmt(v["mean_ratio"])]
                        for k, v in c["costs"].items()]) + [""]
    lines += ["## Per mesh", ""]
    for mesh in c["meshes"]:
        ra, rb = c["rows_a"][mesh], c["rows_b"][mesh]
        wins = sum(i["winner"] == "A" for i in c["per_mesh"][mesh]), sum(i["winner"] == "B" for i in c["per_mesh"][mesh])
        lines += [f"### {mesh}", "", f"A wins {wins[0]}, B wins {wins[1]}; seconds A {fmt(ra.get('seconds_total'), 's')}"
                  f" / B {fmt(rb.get('seconds_total'), 's')}; peak MB A {fmt(ra.get('peak_rss_mb'), 'peak_rss_mb')}"
                  f" / B {fmt(rb.get('peak_rss_mb'), 'peak_rss_mb')}.", ""]
        lines += md_table(["metric", "better", f"A ({A})", f"B ({B})", "wins"],
                           [[i["metric"], BY_KEY[i["metric"]].better, fmt(i["a"]), fmt(i["b"]),
                             {"A": A, "B": B}.get(i["winner"], i["winner"] or "-")] for i in c["per_mesh"][mesh]]) + [""]
    return "\n".join(lines)


def write_compare(a: Path, b: Path, out: Path | None = None) -> Path:
    """Write ``compare.md`` (``out``: a ``.md`` file, or a folder to hold ``compare.md``; default
    ``results/compare-<A>-<B>/compare.md``). Returns the file written.

    Raises:
        InputError: ``a`` or ``b`` is not a batch output folder.
    """
    c = compare_batches(Path(a), Path(b))
    if out is None:
        out = Path("results") / f"compare-{Path(a).name}-{Path(b).name}"
    out = Path(out)
    path = out if out.suffix == ".md" else out / "compare.md"
    atomic_write_text(path, compare_markdown(c))
    return path
