"""Preset loading: TOML files in ``configs/`` whose tables mirror :class:`~pipeline.config.schema.Config`.

``inherit = "name"`` at the top of a preset starts from another preset; ``paper`` is the base (the
paper's own settings), ``cpu`` the default here. A ``[stages]`` table sets keys of both optimisation stages at
once (``[stages] iterations = 2000`` is ``stage1.iterations`` and ``stage2.iterations``; the file's own
``[stage1]`` / ``[stage2]`` values win), and so does a ``stages.<key>`` override. The resolved config is saved with every result
(``config.toml``), so a result is reproducible from its folder.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .schema import Config
from .toml import dump_toml

__all__ = ["CONFIG_DIR", "preset_path", "available_presets", "load_config", "dump_toml", "parse_overrides"]

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def preset_path(name: str) -> Path:
    return CONFIG_DIR / f"{name}.toml"


def available_presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _read_preset(name: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    if name in seen:
        raise ConfigError(f"preset inheritance loop: {' -> '.join(seen + (name,))}")
    path = preset_path(name)
    if not path.is_file():
        raise ConfigError(f"unknown preset '{name}' (available: {', '.join(available_presets())})")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"preset {path} is not valid TOML: {e}") from None
    data = _spread_stages(data)
    parent = data.get("inherit")
    if parent:
        base = _read_preset(str(parent), seen + (name,))
        data = _deep_update(base, data)
    return data


#: the sections a ``[stages]`` table (or a ``stages.<key>`` override) sets together
SHARED_STAGES = ("stage1", "stage2")


def _spread_stages(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with its ``[stages]`` table copied into [stage1] and [stage2] under their own keys."""
    shared = data.pop("stages", None)
    if shared is None:
        return data
    if not isinstance(shared, dict):
        raise ConfigError("'stages' must be a table of keys that both optimisation stages take")
    for name in SHARED_STAGES:
        data[name] = {**shared, **data.get(name, {})}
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
    over: dict[str, Any] = {}
    for dotted, value in (overrides or {}).items():  # stages.<key>: both stages
        head, _, rest = dotted.partition(".")
        over.update({f"{s}.{rest}": value for s in SHARED_STAGES} if head == "stages" and rest else {dotted: value})
    for dotted, value in over.items():
        cur = data
        parts = dotted.split(".")
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = value
    return Config.from_dict(data)


def _items(text: str) -> list[str]:
    """Split at spaces and commas outside brackets: ``"a=1, b=[1,2]"`` -> ``["a=1", "b=[1,2]"]``."""
    items, cur, depth = [], "", 0
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch in " ,\t\n" and depth <= 0:
            items, cur = items + [cur] if cur else items, ""
        else:
            cur += ch
    return items + [cur] if cur else items


def parse_overrides(text: str) -> dict[str, Any]:
    """Parse ``"stage1.iterations=400 run.encoder=lines stage2.select_lams=[0,10]"`` (TOML values; bare words
    are strings; items are separated by spaces or commas outside brackets)."""
    out: dict[str, Any] = {}
    for item in _items(text):
        if "=" not in item:
            raise ConfigError(f"bad override '{item}': expected KEY=VALUE, e.g. stage1.iterations=400")
        key, raw = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out
