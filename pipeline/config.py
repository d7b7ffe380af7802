"""Typed configuration of a run, loaded from the TOML presets in ``configs/``.

Every knob lives in one dataclass tree (:class:`Config`) with defaults that run. A preset is a TOML file
whose tables mirror the tree; ``inherit = "name"`` at its top starts from another preset. The resolved
configuration is saved with every result (``config.toml``) so a result is reproducible from its folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import UserError

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
ENCODER_MODES = ("auto", "clip", "lines", "clip-random")


@dataclass
class MeshConfig:
    decimate_above: int = 30000      # faces; larger meshes get a decimated copy for rendering
    decimate_target: int = 25000     # faces of that copy
    merge_tolerance: float = 1e-6    # relative to the bbox diagonal


@dataclass
class ViewsConfig:
    """Training views (the authors' grid is 3 x 50 at 400^2)."""
    radius: float = 2.2
    fov_deg: float = 60.0
    n_elev: int = 3
    elev_min: float = 0.0
    elev_max: float = 30.0
    n_azim: int = 16
    res: int = 224


@dataclass
class RenderConfig:
    hidden_lines: bool = True        # paper: Freestyle contours drawn through the surface
    line_width_at_512: float = 3.0   # stroke width in px at 512^2 (authors: diffvg half-width 1.5)
    crease_angle_deg: float = 134.43
    freestyle_samples: int = 16
    surface_samples: int = 16
    canny_sigma: float = 2.0         # stage-II line targets: Canny edges of the surface render
    canny_low: float = 0.08
    canny_high: float = 0.2


@dataclass
class StageConfig:
    enabled: bool = True
    n_curves: int = 20
    iterations: int = 2000
    lr: float = 1e-3
    views_per_iter: int = 1          # authors: one view per iteration (cpu preset: 4)
    samples_per_curve: int = 24      # points per curve for projection / rasterization
    init_sigma: float = 0.04         # authors' Gaussian random walk
    init_surface_points: int = 5000
    # weight-free line loss (encoder "lines")
    pyramid_levels: int = 5
    w_pyramid: float = 1.0
    w_chamfer: float = 1000.0
    chamfer_target_points: int = 1024
    # regularisers
    w_ndc: float = 1.0
    w_adherence: float = 0.1         # paper stage I: 0.1 * L_SDF; stage II: 1
    w_length: float = 0.0            # prior that keeps curves from collapsing (relu(min_length - len))
    min_length: float = 0.1
    w_smooth: float = 0.0            # bending prior: squared second differences of the control polygon
    # pruning / respawn of dead curves
    prune_length: float = 0.05
    prune_patience: int = 400
    respawn: bool = True
    # best-curve selection, checkpoints
    val_every: int = 100
    n_val_views: int = 8
    checkpoint_every: int = 100
    # CLIP (encoders clip / clip-random)
    clip_model: str = "RN101"
    layer_weights: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0, 1.0, 0.0])
    fc_weight: float = 0.1
    fc_distance: str = "cosine"
    num_augs: int = 4
    lpips_weight: float = 0.0
    use_keypoints: bool = True       # localized keypoint weighting (eq. 3-5) when keypoints are given
    keypoint_sigma: float = 0.1
    keypoint_base: float = 1.0
    clip_res: int = 0                # 0 = the model's own input size


@dataclass
class EvalConfig:
    n_surface: int = 100_000
    n_per_curve: int = 400
    res: int = 512
    novel_views: bool = True         # the 24 views of metrics.md
    turntable_views: int = 36
    turntable_res: int = 256
    turntable_elev: float = 15.0


@dataclass
class RunConfig:
    seed: int = 0
    threads: int = 0                 # torch threads; 0 = cores / luigi workers
    encoder: str = "auto"            # auto | clip | lines | clip-random
    weights_dir: str = ""            # "" = $WIR3D_WEIGHTS or the usual caches


@dataclass
class Config:
    preset: str = "cpu"
    mesh: MeshConfig = field(default_factory=MeshConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    stage1: StageConfig = field(default_factory=StageConfig)
    stage2: StageConfig = field(default_factory=lambda: StageConfig(clip_model="RN50x16", fc_weight=75.0,
                                                                   lpips_weight=0.1, w_adherence=1.0))
    eval: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=RunConfig)

    # -- serialisation -------------------------------------------------------------------------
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


def _merge(obj: Any, d: dict[str, Any], where: str) -> None:
    fields = {f.name: f for f in dataclasses.fields(obj)}
    for key, value in d.items():
        if key == "inherit":
            continue
        name = f"{where}{key}"
        if key not in fields:
            raise UserError(f"unknown config key '{name}' (known: {', '.join(sorted(fields))})")
        cur = getattr(obj, key)
        if dataclasses.is_dataclass(cur):
            if not isinstance(value, dict):
                raise UserError(f"config key '{name}' must be a table")
            _merge(cur, value, name + ".")
            continue
        setattr(obj, key, _coerce(cur, value, name))


def _coerce(cur: Any, value: Any, name: str) -> Any:
    if isinstance(cur, bool):
        if not isinstance(value, bool):
            raise UserError(f"config key '{name}' must be true or false, got {value!r}")
        return value
    if isinstance(cur, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"config key '{name}' must be an integer, got {value!r}")
        return value
    if isinstance(cur, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"config key '{name}' must be a number, got {value!r}")
        return float(value)
    if isinstance(cur, str):
        if not isinstance(value, str):
            raise UserError(f"config key '{name}' must be a string, got {value!r}")
        return value
    if isinstance(cur, list):
        if not isinstance(value, list):
            raise UserError(f"config key '{name}' must be a list, got {value!r}")
        return [float(v) for v in value]
    return value


def validate(cfg: Config) -> None:
    """Raise :class:`UserError` for values no run can use."""
    def need(ok: bool, msg: str) -> None:
        if not ok:
            raise UserError(f"bad config: {msg}")

    need(cfg.run.encoder in ENCODER_MODES, f"run.encoder must be one of {', '.join(ENCODER_MODES)}, got '{cfg.run.encoder}'")
    need(cfg.run.threads >= 0, "run.threads must be >= 0")
    need(cfg.views.radius > 1.0, "views.radius must be > 1 (the mesh fills the unit sphere)")
    need(0 < cfg.views.fov_deg < 180, "views.fov_deg must be in (0, 180)")
    need(cfg.views.n_elev >= 1 and cfg.views.n_azim >= 1, "views.n_elev and views.n_azim must be >= 1")
    need(16 <= cfg.views.res <= 2048, "views.res must be in [16, 2048]")
    need(16 <= cfg.eval.res <= 2048, "eval.res must be in [16, 2048]")
    need(cfg.mesh.decimate_target >= 100, "mesh.decimate_target must be >= 100")
    for name in ("stage1", "stage2"):
        st: StageConfig = getattr(cfg, name)
        need(st.n_curves >= 1 or not st.enabled, f"{name}.n_curves must be >= 1")
        need(st.iterations >= 0, f"{name}.iterations must be >= 0")
        need(st.lr > 0 and math.isfinite(st.lr), f"{name}.lr must be > 0")
        need(st.samples_per_curve >= 2, f"{name}.samples_per_curve must be >= 2")
        need(st.views_per_iter >= 1, f"{name}.views_per_iter must be >= 1")
        need(st.val_every >= 1 and st.checkpoint_every >= 1, f"{name}.val_every and checkpoint_every must be >= 1")
        need(st.pyramid_levels >= 1, f"{name}.pyramid_levels must be >= 1")
        need(len(st.layer_weights) == 5, f"{name}.layer_weights must have 5 entries")
        need(st.fc_distance in ("cosine", "mse"), f"{name}.fc_distance must be cosine or mse")
    need(cfg.stage1.enabled or cfg.stage2.enabled, "at least one of stage1 / stage2 must be enabled")


def preset_path(name: str) -> Path:
    return CONFIG_DIR / f"{name}.toml"


def available_presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _read_preset(name: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    if name in seen:
        raise UserError(f"preset inheritance loop: {' -> '.join(seen + (name,))}")
    path = preset_path(name)
    if not path.is_file():
        raise UserError(f"unknown preset '{name}' (available: {', '.join(available_presets())})")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"preset {path} is not valid TOML: {e}") from None
    parent = data.get("inherit")
    if parent:
        base = _read_preset(str(parent), seen + (name,))
        data = _deep_update(base, data)
    return data


def _deep_update(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_update(out[k], v)
        else:
            out[k] = v
    return out


def load_config(preset: str = "cpu", overrides: dict[str, Any] | None = None) -> Config:
    """Resolve a preset plus dotted overrides (``{"run.seed": 3}``) into a validated :class:`Config`."""
    data = _read_preset(preset)
    data.pop("inherit", None)
    data["preset"] = preset
    for dotted, value in (overrides or {}).items():
        cur = data
        parts = dotted.split(".")
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = value
    return Config.from_dict(data)


def dump_toml(d: dict[str, Any]) -> str:
    """Minimal TOML writer for the config tree (scalars, lists of numbers, nested tables)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v)} to TOML")

    def table(prefix: str, t: dict[str, Any]) -> None:
        plain = {k: v for k, v in t.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"\n[{prefix}]")
        for k, v in plain.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", d)
    return "\n".join(lines).lstrip() + "\n"


def parse_overrides(text: str) -> dict[str, Any]:
    """Parse ``"stage1.iterations=400 run.encoder=lines"`` (TOML values; bare words are strings)."""
    out: dict[str, Any] = {}
    for item in text.replace(",", " ").split():
        if "=" not in item:
            raise UserError(f"bad override '{item}': expected KEY=VALUE, e.g. stage1.iterations=400")
        key, raw = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out
