import dataclasses
import tomllib

import pytest

from pipeline.config import CONFIG_DIR, Config, available_presets, load_config
from pipeline.errors import UserError


def _keys(d, prefix=""):
    out = set()
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _keys(v, f"{prefix}{k}.")
        else:
            out.add(prefix + k)
    return out


def test_cpu_preset_lists_every_knob():
    listed = _keys(tomllib.loads((CONFIG_DIR / "cpu.toml").read_text()))
    every = _keys(Config().to_dict()) - {"preset"}
    assert every - listed == set(), "cpu.toml must show every knob"
    assert listed - every == set()


@pytest.mark.parametrize("name", available_presets())
def test_every_preset_resolves(name):
    cfg = load_config(name)
    assert cfg.preset == name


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
