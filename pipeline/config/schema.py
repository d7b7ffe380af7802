"""The typed configuration of a run: one dataclass tree, every field documented where it is defined.

A preset (``configs/*.toml``, loaded by :mod:`pipeline.config.presets`) mirrors this tree. Lengths are in the
normalised frame (unit sphere), resolutions and widths in pixels. The dataclass defaults are the paper's settings
where the paper states one; the ``cpu`` preset lists its deviations with their reasons."""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass, field
from typing import Any, Iterator

from ..errors import ConfigError
from ..models.modes import MODES as ENCODER_MODES
from .sections import KeypointsConfig, MeshConfig, SdfConfig
from .toml import dump_toml
from .validation import validate

__all__ = ["MeshConfig", "ViewsConfig", "RenderConfig", "EvidenceConfig", "StageConfig", "EvalConfig", "RunConfig", "Config",
           "SdfConfig", "KeypointsConfig", "validate", "ENCODER_MODES", "field_docs", "all_keys"]


@dataclass
class ViewsConfig:
    """Training views: ``n_elev x n_azim`` cameras on a sphere around the unit-sphere mesh."""

    radius: float = 2.2
    """camera distance from the origin (authors: 2.2)"""
    fov_deg: float = 60.0
    """vertical field of view in degrees (authors: 60)"""
    n_elev: int = 3
    """number of elevations between elev_min and elev_max (authors: 3)"""
    elev_min: float = 0.0
    """lowest elevation in degrees"""
    elev_max: float = 30.0
    """highest elevation in degrees"""
    n_azim: int = 50
    """azimuths per elevation, evenly spaced (authors: 50)"""
    res: int = 400
    """training image side in pixels (authors: 400)"""


@dataclass
class RenderConfig:
    """Blender renders: Freestyle line targets, surface renders, depth; Canny edges of the surface renders."""

    hidden_lines: bool = True
    """Freestyle contours drawn through the surface (the paper's renders)"""
    hidden_layers_max: float = 3.0
    """stage I's targets are the visible lines where the hidden ones draw through more surface layers than this (mean
    over the training views; render/clutter.py: CAD car 3.9, engine 6.3; one solid about 2)"""
    line_width_at_512: float = 3.0
    """stroke width of target lines and curve renders, in pixels at 512^2 (authors: diffvg half-width 1.5)"""
    min_line_at_512: float = 9.0
    """training drawings leave out Freestyle chains shorter than this, px at 512^2 (a scan's specks; 0: none)"""
    crease_angle_deg: float = 134.43
    """Freestyle crease angle in degrees (Blender's default)"""
    freestyle_samples: int = 30
    """Cycles samples per pixel of a Freestyle render"""
    surface_samples: int = 30
    """Cycles samples per pixel of a surface render"""
    canny_sigma: float = 2.0
    """Gaussian sigma (pixels) of the Canny edges of the surface render (stage-II line targets)"""
    canny_low: float = 0.08
    """Canny low hysteresis threshold on the [0, 1] grey image gradient"""
    canny_high: float = 0.2
    """Canny high hysteresis threshold"""
    texture_sigma: float = 2.0
    """Gaussian sigma (pixels) of the training albedo renders' texture lines (the metrics: metrics.md's 2 px)"""
    texture_low: float = 0.04
    """texture lines: Canny low hysteresis threshold on the [0, 1] albedo (metrics: 0.04)"""
    texture_high: float = 0.1
    """texture lines: Canny high hysteresis threshold (metrics: 0.1)"""
    texture_inset_px: float = 2.0
    """texture lines are kept more than this many pixels inside the silhouette (metrics: 2 px)"""
    device: str = "auto"
    """auto | cuda: Cycles on the GPU (OptiX, else CUDA) where Blender finds one (else the CPU, a warning); cpu"""


@dataclass
class EvidenceConfig:
    """3D line evidence (not in the paper): visible line pixels of the training views lifted to 3D with the
    depth maps, each point scored by how many of the views that see it draw a line through it."""

    radius_px: float = 1.5
    """a point is on a line of a view when a line pixel lies within this many pixels"""
    texture: bool = True
    """lift texture edges too (kind 1): the Canny edges of the surface renders (render.canny_*)"""
    picture_views: int = 4
    """training views drawn in evidence.png"""


@dataclass
class StageConfig:
    """One optimisation stage (stage I or stage II)."""

    enabled: bool = True
    """run this stage (the ablation no_stage1 turns stage I off)"""
    share: float = 0.5
    """stage I: its share of run.n_curves where both stages run (paper: 20 of 40); stage II makes the rest"""
    iterations: int = 20000
    """optimisation steps (paper: 20000)"""
    lr: float = 1e-3
    """Adam learning rate on the control points"""
    views_per_iter: int = 1
    """training views rendered per step (authors: 1)"""
    samples_per_curve: int = 48
    """points per curve for projection and rasterization"""
    init_sigma: float = 0.04
    """step of the authors' Gaussian random walk that initialises a curve from its seed point"""
    init_surface_points: int = 5000
    """surface samples from which furthest-point seeds are picked"""
    pyramid_levels: int = 5
    """line loss: Gaussian pyramid levels of the soft-Dice term"""
    w_pyramid: float = 1.0
    """line loss: weight of the pyramid (soft-Dice) term"""
    w_chamfer: float = 1000.0
    """line loss: weight of the image-space chamfer terms (squared distances in image-side units)"""
    chamfer_target_points: int = 1024
    """line loss: target line pixels kept per view for the target -> curve chamfer"""
    freestyle_targets: bool = True
    """stage I's targets are the Freestyle line drawings (the paper); false: the surface renders (CLIP: the
    RGB render; line loss: its Canny edges), as 3Doodle and the supplement's "Freestyle off" ablation do"""
    canny_targets: bool = False
    """line loss: the targets also hold the Canny edges of the surface renders (texture, shading); the
    default for stage II, whose curves draw the texture"""
    chamfer_radius: float = 0.0
    """line loss: target pixels further than this (pixels) from every curve pull no more; 0 = no clamp"""
    w_ndc: float = 1.0
    """weight of the view regulariser of eq. 7 (keeps projections inside the image)"""
    ndc_reduction: str = "sum"
    """reduction of the eq. 7 penalty over curve samples: sum (eq. 7, authors' code) or mean"""
    w_adherence: float = 0.1
    """weight of the distance to the surface (paper stage I: 0.1 * L_SDF; stage II: 1)"""
    w_length: float = 0.0
    """weight of the length prior relu(min_length - length) (not in the paper)"""
    min_length: float = 0.1
    """length below which the length prior pushes"""
    w_smooth: float = 0.0
    """weight of the bending prior (squared second differences of the control polygon)"""
    w_fold: float = 0.0
    """weight of the fold prior against hooks and loops (control legs turning > 90 deg, long polygons)"""
    fold_max_ratio: float = 1.8
    """fold prior: control polygon length allowed per unit of chord length"""
    init: str = "furthest"
    """initial curves: "furthest" (furthest-point seeds + random walk, the paper), "evidence" (Béziers fitted to
    chains of stable 3D line evidence, furthest-point seeds where evidence is missing), "contours" (the naive
    baseline: all lifted contour points linked into segments, not optimised) or "keypoints" (stage II, the authors'
    code: curves_per_keypoint random-walk curves at each keypoint, the stage's share of run.n_curves not used)"""
    curves_per_keypoint: int = 3
    """with init "keypoints": curves started at each keypoint (authors' code: 3)"""
    w_evidence: float = 0.0
    """weight of the 3D attraction between curve samples and stable line evidence (both directions,
    weighted by stability; 0 = off)"""
    evidence_min_stability: float = 0.3
    """evidence points below this stability are ignored by the evidence start and the attraction"""
    evidence_fit_tol: float = 0.02
    """evidence chains are split until their cubic passes within this distance of every point (normalised units)"""
    evidence_max_turn: float = 60.0
    """evidence chains are cut where their 3D direction turns by more than this (degrees; 180 = never)"""
    evidence_smooth: int = 0
    """moving-average window (points) along each evidence chain before its fit (0 = none)"""
    init_min_length: float = 0.05
    """shortest curve fitted to an evidence or outline chain that may start a curve (arc length, normalised units)"""
    stroke_choice: bool = False
    """at most run.n_curves strokes chosen by their gain in training-view line F (pipeline/stages/strokes.py)"""
    stroke_min_gain: float = 0.0
    """that choice keeps a stroke only where leaving it out lowers the training views' F by more than this"""
    stroke_max_turning: float = 2.25
    """...and turns on average (radians per stroke and training view) at most this, or as the geometric curves"""
    texture_max_line_loss: float = 0.02
    """texture strokes take geometric strokes' places while these still draw the Freestyle lines within this F"""
    texture_min_contrast: float = 0.15
    """a colour edge is a pattern a texture stroke may draw where its contrast on the surface is at least this"""
    outline_share: float = 0.0
    """with init "evidence": the share of the stage's curves that start on outlines (the visible contours of a few
    key training views lifted to 3D), which stable evidence misses because a silhouette slides with the view"""
    outline_views: int = 4
    """key views (evenly spaced azimuths at the middle elevation) whose lifted contours seed outline curves"""
    outline_support: float = 0.0
    """outline candidates are weighted by their line support across all training views (share of their samples within
    2 px of each view's Freestyle lines, averaged) to this power: outlines many views draw first (0 = all the same)"""
    outline_fit_tol: float = 0.02
    """outline chains are split until their cubic passes within this distance of every point (normalised units)"""
    outline_max_turn: float = 60.0
    """outline chains are cut where their 3D direction turns by more than this (degrees; 180 = never)"""
    outline_smooth: int = 0
    """moving-average window (points) along each outline chain before its fit (0 = none)"""
    init_select: str = "score"
    """with init "evidence": which candidate curves start: "score" (longest / most stable first) or "coverage"
    (greedy: each next curve the one that most reduces the surface's squared distance to the curves placed)"""
    cover_cap: float = 0.25
    """coverage distance cap (normalised units): with init_select "coverage", surface points further than this
    from a candidate count as uncovered by it; the coverage term (w_coverage) stops pulling beyond it"""
    prune_length: float = 0.05
    """a curve shorter than this for prune_patience steps is dead (authors: 0.05)"""
    prune_patience: int = 400
    """steps a curve may stay short before it is dead (authors: 400)"""
    w_coverage: float = 0.0
    """weight of the 3D coverage term: mean squared distance (capped at cover_cap) from coverage_points
    surface samples to the nearest curve sample, frozen curves included (0 = off; not in the paper)"""
    coverage_target: float = 0.0
    """the coverage term pulls only while it exceeds this value (a hinge, squared normalised units): strokes
    spread until the surface is covered this well, then lines alone decide (0 = always pull)"""
    coverage_points: int = 2000
    """surface samples (a fixed subset of init_surface_points) the coverage term scores"""
    coverage_floor: float = 0.0
    """precision guard of the coverage term (0 = off; optimize/guard.py): at every validation, below this training-view
    line precision the coverage weight halves, above it, while coverage exceeds coverage_target, it doubles"""
    coverage_floor_px: float = 2.0
    """tolerance of that precision, in pixels of the training renders"""
    w_coverage_max: float = 0.0
    """with coverage_floor > 0: the largest weight the guard may raise the coverage term to (0 = w_coverage)"""
    coverage_spare_lines: bool = False
    """with coverage_floor > 0: each curve's coverage pull is scaled by 1 - its line support (share of its
    samples near the training views' lines): curves on lines stay, the others spread"""
    select_lams: list[float] = field(default_factory=list)
    """after the stage: one greedy choice of as many curves from the pool (final curves, outlines, evidence chains)
    per lam (training-view line F - lam * coverage), kept where better without losing precision or coverage; [] = off"""
    select_swaps: float = 0.0
    """after the stage (and the greedy choice, if any): at most this many swaps per kept curve, each of one kept
    curve for the pool candidate that most raises training-view line F - select_swap_lam * coverage without
    losing precision or coverage (pipeline/optimize/select.py: swap_refine); 0 = off"""
    select_swap_lam: float = 0.0
    """the weight of coverage (squared normalised units) against line F in those swaps"""
    select_swap_mu: float = 0.0
    """the weight of the set's mean turning (radians per curve and training view) against line F in those swaps"""
    select_chords: bool = False
    """the final choice's pool also holds surface chords through the worst-covered parts (optimize/select.py)"""
    select_mesh_contours: bool = False
    """the final choice's pool also holds pieces of the mesh's exact contour generators (evidence/contours.py)"""
    select_max_turning: float = 0.0
    """the final choice's sets turn on average (radians per curve and training view) at most this much or as
    much as the optimised curves, whichever is more (0 = no more than the optimised curves)"""
    select_max_loops: float = 0.1
    """pool candidates that cross themselves in more than this share of the training views are not chosen"""
    polish_steps: int = 0
    """after the final choice: steps of the polish, all kept curves moved together by gradient on the training
    views to soft line precision, recall and coverage, guarded by the choice's scores (optimize/polish.py); 0 = off"""
    polish_lr: float = 0.004
    """Adam learning rate of the polish (normalised units per step)"""
    polish_lam: float = 20.0
    """the polish's starting coverage weight (squared normalised units); it halves while the training-view
    precision is under min(its start, coverage_floor) and doubles while coverage misses coverage_target"""
    polish_lam_max: float = 0.0
    """the largest coverage weight of the polish (0 = polish_lam)"""
    polish_recall: float = 0.5
    """weight of the soft line recall in the polish (its precision weighs 1)"""
    polish_visible: float = 0.5
    """share of the polish's precision taken on the visible curve parts against the visible lines (0 = all
    against the hidden-line renders)"""
    polish_tol_px: float = 1.75
    """tolerance of the polish's soft precision and recall, in pixels of the training renders (1.75 px at
    224^2 is the metric's 4 px at 512^2)"""
    polish_adherence: float = 300.0
    """weight of the polish's squared distance of curve samples to the surface"""
    polish_every: int = 25
    """steps between the polish's hard scorings (the guard and the set kept)"""
    val_every: int = 500
    """steps between evaluations on the fixed validation views (best-curve selection)"""
    n_val_views: int = 16
    """validation views, spread evenly over the training views"""
    checkpoint_every: int = 500
    """steps between resumable checkpoints"""
    clip_model: str = "RN101"
    """CLIP model of the semantic loss (paper: RN101 in stage I, RN50x16 in stage II)"""
    layer_weights: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0, 1.0, 0.0])
    """weights of the encoder's five activations (paper: layers 3 and 4)"""
    fc_weight: float = 0.1
    """lambda_fc of the embedding term (paper: 0.1 in stage I, 75 in stage II)"""
    fc_distance: str = "cosine"
    """embedding distance: "cosine" (paper text) or "mse" (authors' code)"""
    num_augs: int = 4
    """paired augmentations per view for CLIP (paper: 4)"""
    lpips_weight: float = 0.0
    """weight of LPIPS-VGG (paper: 0.1 in stage II)"""
    use_keypoints: bool = True
    """localized keypoint weighting (eqs. 3-5) when keypoints are given"""
    keypoint_sigma: float = 0.1
    """sigma of the keypoint Gaussians in normalised image units (supplement: 0.1)"""
    keypoint_base: float = 1.0
    """base weight of the keypoint weight maps (eq. 3: 1)"""
    clip_res: int = 0
    """CLIP input side; 0 = the model's own input size"""


@dataclass
class EvalConfig:
    """Evaluation (``shared/notes/metrics.md``) and the turntable."""

    n_surface: int = 100_000
    """surface samples for coverage (metrics.md: 100,000)"""
    n_per_curve: int = 400
    """samples per curve for coverage (metrics.md: at least 200)"""
    res: int = 512
    """novel-view resolution (metrics.md: 512)"""
    novel_views: bool = True
    """render and score the 24 novel views of metrics.md"""
    turntable_views: int = 36
    """frames of the turntable GIF"""
    turntable_res: int = 256
    """turntable frame side in pixels"""
    turntable_elev: float = 15.0
    """turntable camera elevation in degrees"""
    turntable_samples: int = 0
    """Cycles samples of the turntable's surface renders (0 = render.surface_samples)"""
    turntable_hidden: float = 0.3
    """ink of the curve parts the surface hides, in the turntable (1 = as dark as the visible parts, 0 = left out)"""


@dataclass
class RunConfig:
    """How a run is carried out."""

    n_curves: int = 40
    """the abstraction level N (--curves): the most strokes a result holds, geometric and texture strokes together
    (paper: 20 + 20); the stages' counts, starts, pool and final choice derive from it (config/budget.py)"""
    optimise_min: int = 0
    """with stage2.stroke_choice the geometric stages optimise at least this many curves and FinalStrokes keeps the N
    that draw the lines best: nested levels, one optimisation (config/budget.py; paper: 0)"""
    seed: int = 0
    """seeds every random choice"""
    threads: int = 1
    """torch threads (1: fastest for these small tensors); 0 = cores / luigi workers (does not change results)"""
    encoder: str = "auto"
    """auto | clip | lines | clip-random (auto: CLIP if its weights are on disk, else the line loss)"""
    weights_dir: str = ""
    """folder of pretrained weights; "" = $WIR3D_WEIGHTS or the usual caches"""
    device: str = "auto"
    """auto | cpu | cuda: where curves, projection, rasterizer, losses, CLIP, LPIPS and the SDF run (auto:
    CUDA when available); recorded in metrics.json"""
    amp: bool = True
    """half precision for the CLIP encoders on CUDA (the authors keep CLIP fp16 on the GPU); none on the CPU"""


def _stage2_defaults() -> StageConfig:
    return StageConfig(clip_model="RN50x16", fc_weight=75.0, lpips_weight=0.1, w_adherence=1.0,
                       canny_targets=True, stroke_min_gain=0.0005)


@dataclass
class Config:
    """A whole run. ``preset`` names the preset it came from (a label: it does not change results)."""

    preset: str = "paper"
    """the preset this config was resolved from (a label)"""
    mesh: MeshConfig = field(default_factory=MeshConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    stage1: StageConfig = field(default_factory=StageConfig)
    stage2: StageConfig = field(default_factory=_stage2_defaults)
    eval: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=RunConfig)
    sdf: SdfConfig = field(default_factory=SdfConfig)
    keypoints: KeypointsConfig = field(default_factory=KeypointsConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Config":
        cfg = Config()
        _merge(cfg, d, "")
        validate(cfg)
        return cfg

    @staticmethod
    def from_json(s: str) -> "Config":
        return Config.from_dict(json.loads(s))

    def to_toml(self) -> str:
        return dump_toml(self.to_dict())

    def get(self, dotted: str) -> Any:
        """The value of a dotted key such as ``"stage2.lr"``."""
        return functools.reduce(getattr, dotted.split("."), self)


def all_keys(obj: Any = None, prefix: str = "") -> Iterator[str]:
    """Every leaf key of the schema as a dotted name (``"mesh.decimate_above"``, ``"preset"``, ...)."""
    obj = Config() if obj is None else obj
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from all_keys(v, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}"


def field_docs(cls: type) -> dict[str, str]:
    """The docstrings written under the fields of a config dataclass (read from its source)."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                and isinstance(getattr(b, "value", None), ast.Constant) and isinstance(b.value.value, str):
            out[a.target.id] = b.value.value.strip()
    return out


def _merge(obj: Any, d: dict[str, Any], where: str) -> None:
    fields = {f.name: f for f in dataclasses.fields(obj)}
    for key, value in d.items():
        if key == "inherit":
            continue
        name = f"{where}{key}"
        if key not in fields:
            raise ConfigError(f"unknown config key '{name}' (known: {', '.join(sorted(fields))})")
        cur = getattr(obj, key)
        if dataclasses.is_dataclass(cur):
            if not isinstance(value, dict):
                raise ConfigError(f"config key '{name}' must be a table")
            _merge(cur, value, name + ".")
            continue
        setattr(obj, key, _coerce(cur, value, name))


def _coerce(cur: Any, value: Any, name: str) -> Any:
    if isinstance(cur, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{name}' must be true or false, got {value!r}")
        return value
    if isinstance(cur, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{name}' must be an integer, got {value!r}")
        return value
    if isinstance(cur, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{name}' must be a number, got {value!r}")
        return float(value)
    if isinstance(cur, str):
        if not isinstance(value, str):
            raise ConfigError(f"config key '{name}' must be a string, got {value!r}")
        return value
    if isinstance(cur, list):
        if not isinstance(value, list):
            raise ConfigError(f"config key '{name}' must be a list, got {value!r}")
        return [float(v) for v in value]
    return value
