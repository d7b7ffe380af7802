"""Preset loading: TOML files in ``configs/`` whose tables mirror :class:`~pipeline.config.schema.Config`.

``inherit = "name"`` at the top of a preset starts from another preset; ``paper`` is the base (the
paper's own settings), ``cpu`` the default here. The resolved config is saved with every result
(``config.toml``), so a result is reproducible from its folder.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .schema import Config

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
