"""The one stroke budget (pipeline/config/budget.py): every preset derives its stage counts, outline starts, pool
and swaps from run.n_curves, for N from 4 to 160."""

import pytest

from pipeline.config import available_presets, load_config
from pipeline.config.budget import outline_count, pool_size, stage_curves, swap_count
from pipeline.errors import ConfigError


@pytest.mark.parametrize("preset", available_presets())
@pytest.mark.parametrize("n", [4, 10, 40, 80, 160])
def test_every_preset_splits_every_budget_into_its_stages(preset, n):
    cfg = load_config(preset, {"run.n_curves": n})
    one, two = stage_curves(cfg, 1), stage_curves(cfg, 2)
    assert one + two == n
    assert (one > 0) == cfg.stage1.enabled and (two > 0) == cfg.stage2.enabled
    for stage in (1, 2):
        assert 0 <= outline_count(cfg, stage) <= stage_curves(cfg, stage)
    assert pool_size(cfg) >= 10 * n
    assert swap_count(cfg, n) == round(cfg.stage2.select_swaps * n)


def test_the_paper_splits_forty_into_twenty_and_twenty_and_cpu_starts_stage_two_on_outlines():
    paper, cpu = load_config("paper"), load_config("cpu")
    assert (stage_curves(paper, 1), stage_curves(paper, 2)) == (20, 20)
    assert outline_count(cpu, 2) == 20 and swap_count(cpu, 40) == 80
    assert (stage_curves(load_config("cpu", {"run.n_curves": 10}), 2), outline_count(
        load_config("cpu", {"run.n_curves": 10}), 2)) == (5, 5)
    smoke = load_config("smoke")
    assert (stage_curves(smoke, 1), stage_curves(smoke, 2)) == (8, 6)


def test_a_budget_no_stage_can_split_is_refused():
    with pytest.raises(ConfigError, match="run.n_curves"):
        load_config("cpu", {"run.n_curves": 1})
    assert stage_curves(load_config("no_stage1", {"run.n_curves": 1}), 2) == 1
    with pytest.raises(ConfigError, match="share"):
        load_config("cpu", {"stage1.share": 1.0})


def test_the_final_strokes_refuse_a_negative_gain_or_bound():
    for key in ("stage2.stroke_min_gain", "stage2.stroke_max_turning", "stage2.texture_min_contrast"):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            load_config("cpu", {key: -0.5})


def test_below_forty_strokes_the_coverage_settings_scale_with_the_budget():
    from pipeline.config.budget import stage_settings

    base = load_config("cpu")
    eighty = load_config("cpu", {"run.n_curves": 80})
    assert stage_settings(base, 2) is base.stage2 and stage_settings(eighty, 2) is eighty.stage2  # 40 and above
    ten = stage_settings(load_config("cpu", {"run.n_curves": 10}), 2)
    assert ten.coverage_target == pytest.approx(16 * base.stage2.coverage_target)
    assert ten.select_swap_lam == pytest.approx(base.stage2.select_swap_lam / 16)
    assert ten.polish_lam_max == pytest.approx(base.stage2.polish_lam_max / 16)
    assert ten.lr == base.stage2.lr and ten.w_coverage == base.stage2.w_coverage
