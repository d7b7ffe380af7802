import numpy as np
import pytest
import torch

from pipeline.config import StageConfig
from pipeline.optimize.guard import near_maps, next_weight, top_weight


def test_next_weight_halves_below_the_floor_and_doubles_above_it_until_the_target():
    cfg = StageConfig(w_coverage=20.0, w_coverage_max=160.0, coverage_floor=0.7, coverage_target=0.004)
    assert next_weight(0.0, 0.75, 0.01, cfg) == 20.0          # on the lines, undercovered: start
    assert next_weight(20.0, 0.75, 0.01, cfg) == 40.0         # ... and double
    assert next_weight(160.0, 0.75, 0.01, cfg) == 160.0       # ... up to the maximum
    assert next_weight(80.0, 0.75, 0.003, cfg) == 80.0        # target reached: hold
    assert next_weight(80.0, 0.65, 0.01, cfg) == 40.0         # below the floor: halve ...
    assert next_weight(20.0, 0.65, 0.01, cfg) == 0.0          # ... to 0 under the base weight
    assert next_weight(0.0, 0.65, 0.01, cfg) == 0.0
    assert top_weight(cfg) == 160.0 and top_weight(StageConfig(w_coverage=20.0)) == 20.0


def test_near_maps_match_a_brute_force_distance():
    rng = np.random.default_rng(0)
    lines = rng.random((2, 24, 24)) > 0.97
    near = near_maps(lines, 24, 2.5).numpy()
    yy, xx = np.mgrid[:24, :24]
    for v in range(2):
        ys, xs = np.nonzero(lines[v])
        d = np.sqrt((yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2).min(-1)
        assert np.array_equal(near[v], d <= 2.5)
    with pytest.raises(ValueError, match="guard_lines"):
        near_maps(torch.zeros(2, 24, 20, dtype=torch.bool), 24, 2.0)
