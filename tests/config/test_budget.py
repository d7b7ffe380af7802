"""The one stroke budget (pipeline/config/budget.py): every preset derives its stage counts, outline starts, pool
and swaps from run.n_curves, for N from 4 to 160."""

import pytest

from pipeline.config import available_presets, load_config
from pipeline.config.budget import optimised_curves, outline_count, pool_size, stage_curves, swap_count
from pipeline.errors import ConfigError


@pytest.mark.parametrize("preset", available_presets())
@pytest.mark.parametrize("n", [4, 10, 40, 80, 160])
def test_every_preset_splits_every_budget_into_its_stages(preset, n):
    cfg = load_config(preset, {"run.n_curves": n})
    m = optimised_curves(cfg)
    assert m >= n and (m == n or cfg.stage2.stroke_choice)  # more than N only where FinalStrokes keeps N of them
    one, two = stage_curves(cfg, 1), stage_curves(cfg, 2)
    assert one + two == m
    assert (one > 0) == cfg.stage1.enabled and (two > 0) == cfg.stage2.enabled
    for stage in (1, 2):
        assert 0 <= outline_count(cfg, stage) <= stage_curves(cfg, stage)
    assert pool_size(cfg) >= 10 * m
    assert swap_count(cfg, n) == round(cfg.stage2.select_swaps * n)


def test_the_paper_splits_forty_into_twenty_and_twenty_and_cpu_starts_stage_two_on_outlines():
    paper, cpu = load_config("paper"), load_config("cpu")
    assert (stage_curves(paper, 1), stage_curves(paper, 2)) == (20, 20)
    assert outline_count(cpu, 2) == 20 and swap_count(cpu, 40) == 80
    assert (stage_curves(load_config("paper", {"run.n_curves": 10}), 2), outline_count(
        load_config("cpu", {"run.n_curves": 80}), 2)) == (5, 40)
    smoke = load_config("smoke")
    assert (stage_curves(smoke, 1), stage_curves(smoke, 2)) == (8, 6)


def test_a_budget_no_stage_can_split_is_refused():
    with pytest.raises(ConfigError, match="run.n_curves"):
        load_config("cpu", {"run.n_curves": 1})
    assert stage_curves(load_config("no_stage1", {"run.n_curves": 1, "run.optimise_min": 0}), 2) == 1
    with pytest.raises(ConfigError, match="share"):
        load_config("cpu", {"stage1.share": 1.0})


def test_the_final_strokes_refuse_a_negative_gain_or_bound():
    for key in ("stage2.stroke_min_gain", "stage2.stroke_max_turning", "stage2.texture_min_contrast"):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            load_config("cpu", {key: -0.5})


def test_below_forty_strokes_cpu_keeps_the_best_of_forty_and_the_levels_share_one_optimisation():
    from pipeline.stages import STAGES
    from pipeline.stages.registry import stage_keys

    ten, forty, eighty = (load_config("cpu", {"run.n_curves": n}) for n in (10, 40, 80))
    assert [optimised_curves(c) for c in (ten, forty, eighty)] == [40, 40, 80]
    assert optimised_curves(load_config("cpu", {"run.n_curves": 10, "stage2.stroke_choice": False})) == 10
    assert optimised_curves(load_config("paper", {"run.n_curves": 10})) == 10
    keys = [stage_keys(STAGES, c, {"mesh": "m"}) for c in (ten, forty, eighty)]
    for name in ("pool", "stage1", "stage2", "select", "polish"):
        assert keys[0][name] == keys[1][name] != keys[2][name], name
    assert len({k["strokes"] for k in keys}) == 3  # the final choice is the budget's own
    with pytest.raises(ConfigError, match="optimise_min"):
        load_config("cpu", {"run.optimise_min": -1})
