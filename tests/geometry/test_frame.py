"""The up-axis rotation and the normalised <-> file map (pipeline/geometry/frame.py)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.frame import UP_AXES, Frame, up_rotation

AXES = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}


def _axis(up: str) -> np.ndarray:
    return np.asarray(AXES[up[-1]], float) * (-1.0 if up.startswith("-") else 1.0)


@pytest.mark.parametrize("up", UP_AXES)
def test_rotation_maps_the_up_axis_to_plus_y_and_is_proper(up):
    r = up_rotation(up)
    m = np.eye(3) if r is None else r
    assert (r is None) == (up == "y"), "only y is the identity, and it is never applied"
    assert np.array_equal(m @ _axis(up), [0.0, 1.0, 0.0])
    assert np.allclose(m @ m.T, np.eye(3), atol=0) and np.linalg.det(m) == pytest.approx(1.0, abs=1e-15)


def test_z_up_is_the_usual_conversion():
    assert np.array_equal(up_rotation("z") @ [1.0, 2.0, 3.0], [1.0, 3.0, -2.0])   # (x, y, z) -> (x, z, -y)


@pytest.mark.parametrize("up", UP_AXES)
def test_normalised_original_round_trip(up):
    rng = np.random.default_rng(3)
    f = Frame.for_up([0.3, -2.0, 5.0], 2.5, up)
    pts = rng.normal(size=(50, 3)) * 4
    assert np.allclose(f.to_normalized(f.to_original(pts)), pts, atol=1e-12)
    assert np.allclose(f.to_original(f.to_normalized(pts)), pts, atol=1e-12)
    # the definition: normalised = (R original - center) / scale
    assert np.allclose(f.to_normalized(pts), (pts @ f.matrix.T - f.center) / f.scale, atol=1e-12)
    # the block written to curves.json / mesh_meta.json gives the same map back
    g = Frame.from_dict(f.as_dict())
    assert np.array_equal(g.to_original(pts), f.to_original(pts))
    assert ("rotation" in f.as_dict()) == (up != "y")


def test_identity_is_the_old_formula_bit_for_bit():
    rng = np.random.default_rng(0)
    c, s = np.array([0.1, 0.7, -3.3]), 1.7
    p = rng.normal(size=(20, 3))
    f = Frame(c, s)
    assert np.array_equal(f.to_original(p), p * s + c)
    assert np.array_equal(f.to_normalized(p), (p - c) / s)


@pytest.mark.parametrize("bad", ["w", "Z", "+z", "", "xy"])
def test_unknown_up_axis(bad):
    with pytest.raises(ValueError, match="up axis must be one of"):
        up_rotation(bad)


def test_a_rotation_that_is_not_proper_is_refused():
    with pytest.raises(ValueError, match="proper"):
        Frame([0, 0, 0], 1.0, np.diag([1.0, 1.0, -1.0]))   # a mirror
    with pytest.raises(ValueError, match="proper"):
        Frame.from_dict({"center": [0, 0, 0], "scale": 1.0, "rotation": [[1, 0], [0, 1]]})
