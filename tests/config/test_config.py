import dataclasses
import tomllib

import pytest

from pipeline.config import CONFIG_DIR, Config, available_presets, load_config
from pipeline.config.budget import stage_curves
from pipeline.errors import UserError


def _keys(d, prefix=""):
    out = set()
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _keys(v, f"{prefix}{k}.")
        else:
            out.add(prefix + k)
    return out


def test_paper_preset_lists_every_knob_and_is_a_base():
    data = tomllib.loads((CONFIG_DIR / "paper.toml").read_text())
    assert "inherit" not in data, "paper is the base preset"
    listed = _keys(data)
    every = _keys(Config().to_dict()) - {"preset"}
    assert every - listed == set(), "paper.toml must show every knob"
    assert listed - every == set()


def test_paper_defaults_equal_the_schema_defaults():
    """The dataclass defaults are the paper's settings, so a key a preset omits means the paper's value."""
    paper = load_config("paper").to_dict()
    default = Config().to_dict()
    paper.pop("preset"), default.pop("preset")
    # one exception: the paper runs CLIP; a config that omits the encoder runs anywhere (auto)
    assert paper["run"].pop("encoder") == "clip" and default["run"].pop("encoder") == "auto"
    assert paper == default


def test_every_cpu_deviation_says_why():
    """Every key cpu.toml sets differs from the paper (else it is noise) and carries a comment (its reason),
    except a stage-II line repeating the stage-I deviation that was explained once."""
    text = (CONFIG_DIR / "cpu.toml").read_text()
    data = tomllib.loads(text)
    assert data.pop("inherit") == "paper"
    paper = load_config("paper")
    explained = set()
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith("#") and "#" in line:
            explained.add(line.split("=")[0].strip())
    for key in _keys(data):
        section, name = key.split(".", 1)
        for k in ([f"stage1.{name}", f"stage2.{name}"] if section == "stages" else [key]):  # [stages]: both
            assert load_config("cpu").get(k) != paper.get(k), f"cpu.toml sets {k} to the paper's value"
        assert name in explained, f"cpu.toml: {key} deviates from the paper without a comment saying why"


def test_cpu_sets_at_most_40_keys_and_stages_sets_both():
    data = tomllib.loads((CONFIG_DIR / "cpu.toml").read_text())
    data.pop("inherit")
    assert len(_keys(data)) <= 40
    cfg = load_config("cpu")
    for name, value in data["stages"].items():  # both stages, unless a stage's own section sets the key
        for stage in ("stage1", "stage2"):
            assert cfg.get(f"{stage}.{name}") == data.get(stage, {}).get(name, value)
    assert cfg.stage1.iterations == data["stages"]["iterations"] != cfg.stage2.iterations  # [stage2] wins
    assert load_config("cpu").stage1.w_chamfer == 0.0 != load_config("cpu").stage2.w_chamfer  # [stage1] wins
    over = load_config("cpu", {"stages.w_fold": 0.0})
    assert over.stage1.w_fold == over.stage2.w_fold == 0.0


def test_every_knob_is_documented_where_it_is_defined():
    from pipeline.config.schema import (Config, EvalConfig, MeshConfig, RenderConfig, RunConfig, StageConfig,
                                        ViewsConfig, field_docs)

    for cls in (Config, MeshConfig, ViewsConfig, RenderConfig, StageConfig, EvalConfig, RunConfig):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(getattr(cls(), f.name)):
                continue
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"


PRESET_MEANING = {
    "paper": lambda c: c.run.encoder == "clip" and c.stage1.iterations == 20000 and c.stage1.w_length == 0
    and c.stage1.ndc_reduction == "sum" and c.views.res == 400,
    "cpu": lambda c: c.run.encoder == "auto" and c.stage1.iterations == 2000 and c.stage2.iterations == 1500 and c.stage1.views_per_iter == 4
    and c.stage1.ndc_reduction == "mean" and c.stage1.w_coverage == 0
    and c.stage2.w_coverage > 0 and c.stage2.coverage_floor > 0,
    "smoke": lambda c: c.run.encoder == "lines" and c.stage1.iterations < 200 and c.views.res <= 128,
    "quick": lambda c: c.stage1.iterations == c.stage2.iterations < 2000 and c.views.n_azim < 16 and c.eval.res == 512,
    "smoke-clip": lambda c: c.run.encoder == "clip-random" and c.stage2.lpips_weight > 0,
    "cpu-clip": lambda c: c.run.encoder == "clip" and c.stage1.views_per_iter == 1 and c.stage1.iterations < 2000,
    "3doodle": lambda c: not c.stage1.enabled and stage_curves(c, 2) == 40 and not c.stage2.freestyle_targets
    and c.stage2.init == "furthest" and c.stage2.w_adherence == 0 and not c.stage2.use_keypoints
    and c.stage2.w_coverage == 0,
    "cover": lambda c: c.stage1.w_coverage > 0 and c.stage2.w_coverage > 0 and c.stage2.coverage_target > 0
    and c.stage1.init == "evidence" and c.stage1.coverage_floor == 0 and c.stage2.coverage_floor == 0,
    "freestyle_off": lambda c: not c.stage1.freestyle_targets and c.stage1.enabled,
    "naive_contours": lambda c: c.stage1.init == "contours" and c.stage1.iterations == 0 and not c.stage2.enabled,
    "no_stage1": lambda c: not c.stage1.enabled and stage_curves(c, 2) == 40,
    "no_sdf": lambda c: c.stage1.w_adherence == 0 and c.stage2.w_adherence == 0,
    "no_local": lambda c: not c.stage2.use_keypoints and c.stage2.lpips_weight == 0,
    "no_clip_layers": lambda c: all(w == 0 for w in c.stage1.layer_weights + c.stage2.layer_weights)
    and c.stage1.fc_weight > 0,
}


@pytest.mark.parametrize("name", available_presets())
def test_every_preset_means_what_it_says(name):
    cfg = load_config(name)
    assert name in PRESET_MEANING, f"preset {name} has no stated meaning in this test"
    assert PRESET_MEANING[name](cfg), f"preset {name} does not hold what it claims"
    if name not in ("paper", "cpu"):  # an ablation changes only what it is about, relative to its parent
        parent = tomllib.loads((CONFIG_DIR / f"{name}.toml").read_text())["inherit"]
        assert load_config(parent).to_dict() != {**cfg.to_dict(), "preset": parent}


def test_required_presets_exist():
    assert {"cpu", "smoke", "paper"} <= set(available_presets())


def test_paper_preset_has_paper_hyperparameters():
    c = load_config("paper")
    assert (c.stage1.iterations, c.stage2.iterations) == (20000, 20000)
    assert c.stage1.lr == c.stage2.lr == 1e-3
    assert c.stage1.clip_model == "RN101" and c.stage2.clip_model == "RN50x16"
    assert c.stage1.fc_weight == 0.1 and c.stage2.fc_weight == 75.0
    assert c.stage2.lpips_weight == 0.1 and c.stage2.keypoint_sigma == 0.1
    assert c.views.n_elev * c.views.n_azim == 150 and c.views.fov_deg == 60 and c.views.radius == 2.2


def test_overrides_and_roundtrip():
    c = load_config("smoke", {"run.seed": 7, "stage2.lr": 0.01})
    assert c.run.seed == 7 and c.stage2.lr == 0.01
    again = Config.from_json(c.to_json())
    assert again == c
    assert Config.from_dict(tomllib.loads(c.to_toml())) == c


@pytest.mark.parametrize("over,msg", [
    ({"run.encoder": "vgg"}, "run.encoder"),
    ({"stage1.lr": -1.0}, "stage1.lr"),
    ({"views.radius": 0.5}, "views.radius"),
    ({"render.min_line_at_512": -1.0}, "render.min_line_at_512"),
    ({"stage1.nonsense": 1}, "unknown config key"),
    ({"stage1.iterations": "many"}, "integer"),
])
def test_bad_values_are_user_errors(over, msg):
    with pytest.raises(UserError, match=msg):
        load_config("cpu", over)


def test_unknown_preset():
    with pytest.raises(UserError, match="unknown preset 'nope'"):
        load_config("nope")


def test_dataclass_defaults_are_independent():
    a, b = Config(), Config()
    a.stage1.layer_weights[0] = 5.0
    assert b.stage1.layer_weights[0] == 0.0
    assert dataclasses.asdict(b)["stage2"]["clip_model"] == "RN50x16"


def test_overrides_take_lists_and_commas():
    from pipeline.config.presets import parse_overrides

    got = parse_overrides("stage2.select_lams=[0, 2.5,10] stage2.lr=0.002, run.encoder=lines")
    assert got == {"stage2.select_lams": [0, 2.5, 10], "stage2.lr": 0.002, "run.encoder": "lines"}
    cfg = load_config("cpu", {"stage2.select_lams": got["stage2.select_lams"]})
    assert cfg.stage2.select_lams == [0, 2.5, 10] and load_config("cpu").stage2.select_lams == []
    with pytest.raises(UserError, match="select_lams"):
        load_config("cpu", {"stage2.select_lams": [1.0, -1.0]})
