"""What each reported number means: the metric table every report, summary and comparison reads.

The definitions are those of ``shared/notes/metrics.md`` (binding), shortened to one line each; ``better``
says which direction wins (``""``: reported only, no winner).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

__all__ = ["Metric", "METRICS", "LINE_NOTE", "BY_KEY", "STAGE_ORDER", "metric_keys", "number", "winner"]


@dataclass(frozen=True)
class Metric:
    key: str
    better: str  # "lower" | "higher" | ""
    section: str  # the metrics.md section it comes from
    definition: str

    @property
    def anchor(self) -> str:
        return f"def-{self.key}"


#: what every line_* metric shares (shown once above the definitions)
LINE_NOTE = ("Line precision / recall / F: on the 24 novel views, precision@τ is the share of curve ink pixels "
             "within τ px of a target pixel, recall@τ the share of target pixels within τ px of the curves; "
             "mean P and mean R over the views, F = 2PR / (P + R) of those means.")


def _line_metrics() -> list[Metric]:
    out = []
    targets = {"": "Freestyle (hidden lines included)",
               "_visible": "visible-line Freestyle (curve samples hidden by the mesh not drawn)",
               "_detail": "Freestyle ∪ Canny-edge of the surface render"}
    for suffix, target in targets.items():
        for tag, tau in (("", 4), ("_2px", 2)):
            for what in ("precision", "recall", "f"):
                key = f"line_{what}{tag}{suffix}"
                name = {"precision": "precision", "recall": "recall", "f": "F"}[what]
                out.append(Metric(key, "higher", "Line precision, recall and F",
                                  f"line {name} at τ = {tau} px against the {target}"))
    return out


METRICS: tuple[Metric, ...] = (
    Metric("coverage", "lower", "Coverage",
           "mean over 100,000 surface samples (seed 0) of the squared distance to the nearest curve point "
           "(the paper's Coverage), unit-sphere frame"),
    Metric("coverage_rms", "lower", "Coverage", "sqrt(coverage): the typical surface-to-curve distance"),
    Metric("precision", "lower", "Precision",
           "mean unsigned distance from curve samples (200 per curve) to the surface"),
    Metric("line_chamfer", "lower", "Line Chamfer",
           "symmetric chamfer in pixels between curve ink and Freestyle ink, mean over the 24 novel views"),
    *_line_metrics(),
    Metric("line_precision_texture", "", "Texture",
           "share of the visible curve ink within 4 px of a texture line (Canny of the novel views' albedo "
           "renders inside the surface; reported, not judged alone; null without an appearance)"),
    Metric("line_recall_texture", "higher", "Texture",
           "share of the texture-line pixels of the novel views within 4 px of the visible curve ink"),
    *(Metric(f"line_{w}_all", "higher", "Texture",
             f"line {n} at τ = 4 px against the visible-line Freestyle ∪ the texture lines (= _visible without an "
             "appearance)") for w, n in (("precision", "precision"), ("recall", "recall"), ("f", "F"))),
    Metric("texture_recall", "higher", "Texture",
           "share of the surface's colour-edge points (texture-image Canny through the UVs, vertex / material "
           "colour borders; one per 0.005 voxel) within 0.02 of the curves (null without an appearance)"),
    Metric("loop_rate", "lower", "Tangle statistics",
           "share of (curve, novel view) pairs whose projected polyline crosses itself"),
    Metric("turning", "lower", "Tangle statistics",
           "mean total absolute turning angle of a projected curve, radians (straight 0, half circle π)"),
    Metric("crossings", "", "Tangle statistics",
           "mean crossings of a curve with the other curves, per curve and view (reported only)"),
    Metric("lpips", "lower", "Perceptual",
           "LPIPS-alex between curve render and surface render, 24 novel views at 224² (null without weights)"),
    Metric("clip_img", "higher", "Perceptual",
           "(1 + cos) / 2 of CLIP ViT-B/32 embeddings of curve and surface renders (null without weights)"),
    Metric("idle_strokes", "lower", "Stroke value",
           "share of strokes whose leaving out draws the lines (Freestyle ∪ texture, novel views) as well or better"),
    Metric("stroke_gain_min", "higher", "Stroke value", "smallest gain in that F of a stroke (F with it minus without)"),
    Metric("stroke_gain_median", "higher", "Stroke value", "median gain of a stroke"),
    Metric("n_curves", "", "Reporting", "strokes drawn (at most run.n_curves, the abstraction level)"),
    Metric("n_curves_stage1", "", "Reporting", "curves added by stage I"),
    Metric("n_curves_stage2", "", "Reporting", "curves added by stage II (its texture strokes included)"),
    Metric("n_texture_curves", "", "Reporting", "texture strokes among them (pipeline/stages/strokes.py)"),
)
BY_KEY: dict[str, Metric] = {m.key: m for m in METRICS}

#: metrics.json keys that are numbers but not metrics of the result
_NOT_METRICS = {"seed", "line_chamfer_views", "line_chamfer_res", "texture_edge_points"}

#: stage names in pipeline order (wall-time columns); unknown stages follow, sorted
STAGE_ORDER = ("clean", "render_train", "render_novel", "render_turntable", "evidence", "keypoints", "sdf", "stage1",
               "stage2", "pool", "select", "polish", "strokes", "eval")


def number(v: Any) -> float | None:
    """``v`` as a finite float, else None (bools and strings are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def metric_keys(metric_dicts: Iterable[dict]) -> list[str]:
    """The metric columns for these ``metrics.json`` documents: the known metrics in table order, then any
    other top-level number (a metric added later still shows up), sorted."""
    seen: set[str] = set()
    for m in metric_dicts:
        seen.update(k for k, v in m.items() if k in BY_KEY or (number(v) is not None and k not in _NOT_METRICS))
    return [m.key for m in METRICS if m.key in seen] + sorted(seen - set(BY_KEY))


def winner(key: str, a: float | None, b: float | None, rel_tol: float = 1e-9) -> str:
    """``"A"``, ``"B"``, ``"tie"``, or ``""`` (no direction or a missing value)."""
    m = BY_KEY.get(key)
    if m is None or not m.better or a is None or b is None:
        return ""
    if math.isclose(a, b, rel_tol=rel_tol, abs_tol=1e-15):
        return "tie"
    a_wins = a < b if m.better == "lower" else a > b
    return "A" if a_wins else "B"
