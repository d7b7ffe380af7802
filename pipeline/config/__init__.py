"""Configuration: the typed schema (``schema``) and preset loading (``presets``)."""

from .presets import CONFIG_DIR, available_presets, dump_toml, load_config, parse_overrides
from .schema import Config, EvalConfig, MeshConfig, RenderConfig, RunConfig, StageConfig, ViewsConfig

__all__ = ["CONFIG_DIR", "available_presets", "dump_toml", "load_config", "parse_overrides", "Config",
           "EvalConfig", "MeshConfig", "RenderConfig", "RunConfig", "StageConfig", "ViewsConfig"]
