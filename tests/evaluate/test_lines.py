"""Tests of pipeline.evaluate.lines (metrics.md: line precision / recall / F, tangle statistics,
hidden samples for the ``line_*_visible`` variant)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from pipeline.evaluate.lines import (hidden_samples, line_precision_recall, line_scores,
                                     render_visible_curves, tangle_stats)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------

def hlines(rows, H=64, W=64, c0=5, c1=59, thickness=1) -> np.ndarray:
    """(H, W) bool image of horizontal bands starting at the given rows, columns [c0, c1)."""
    m = np.zeros((H, W), dtype=bool)
    for r in rows:
        m[r:r + thickness, c0:c1] = True
    return m


def orient(p, q, r) -> float:
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])


def crosses(a, b, c, d) -> bool:
    """Brute-force proper segment intersection (strict orientation signs)."""
    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return o1 * o2 < 0 and o3 * o4 < 0


def brute_tangle(p: np.ndarray) -> tuple[float, float]:
    """(loop_rate, crossings) by explicit loops over all segment pairs."""
    V, N, S, _ = p.shape
    loops, n_cross = 0, 0
    for v in range(V):
        for n in range(N):
            segs = [(p[v, n, k], p[v, n, k + 1]) for k in range(S - 1)]
            loops += any(crosses(*segs[i], *segs[j]) for i in range(len(segs))
                         for j in range(i + 2, len(segs)))
        for n, m in itertools.combinations(range(N), 2):
            for k in range(S - 1):
                for l in range(S - 1):
                    n_cross += crosses(p[v, n, k], p[v, n, k + 1], p[v, m, l], p[v, m, l + 1])
    return loops / (V * N), 2.0 * n_cross / (V * N)


# ----------------------------------------------------------------------------------------------
# line precision / recall
# ----------------------------------------------------------------------------------------------

def test_perfect_copy_scores_one():
    rng = np.random.default_rng(0)
    ink = (rng.random((48, 48)) > 0.9).astype(np.float32)
    p, r = line_precision_recall(ink > 0.5, ink > 0.5, 2.0)
    assert (p, r) == (1.0, 1.0)
    s = line_scores([ink, ink], [ink.copy(), ink.copy()])
    for k in ("line_precision", "line_recall", "line_f", "line_precision_2px", "line_recall_2px",
              "line_f_2px"):
        assert s[k] == 1.0


def test_shift_by_3px_passes_tau4_fails_tau2():
    target = hlines([10, 30, 50])
    curve = hlines([13, 33, 53])  # every line 3 px lower
    assert line_precision_recall(curve, target, 4.0) == (1.0, 1.0)
    assert line_precision_recall(curve, target, 2.0) == (0.0, 0.0)
    s = line_scores([curve.astype(np.float32)], [target.astype(np.float32)])
    assert s["line_precision"] == 1.0 and s["line_recall"] == 1.0 and s["line_f"] == 1.0
    assert s["line_precision_2px"] == 0.0 and s["line_recall_2px"] == 0.0 and s["line_f_2px"] == 0.0


@pytest.mark.parametrize("thickness", [1, 3])
@pytest.mark.parametrize("k", range(0, 8))
@pytest.mark.parametrize("tau", [2.0, 4.0, 2.5])
def test_shift_analytic_on_horizontal_band(k, tau, thickness):
    # Band rows r0..r0+w-1 vs the same band k rows lower; same columns, so the nearest pixel of
    # the other set is straight above / below: row j of the shifted band lies max(0, k+j-w+1)
    # px from the target (and symmetrically for recall).
    w = thickness
    target = hlines([20], thickness=w)
    curve = hlines([20 + k], thickness=w)
    expected = sum(max(0, k + j - w + 1) <= tau for j in range(w)) / w
    p, r = line_precision_recall(curve, target, tau)
    assert p == pytest.approx(expected, abs=1e-12)
    assert r == pytest.approx(expected, abs=1e-12)


def test_diagonal_distance_is_euclidean():
    a = np.zeros((20, 20), dtype=bool)
    b = np.zeros((20, 20), dtype=bool)
    a[5, 5] = True
    b[8, 9] = True  # distance exactly 5
    assert line_precision_recall(a, b, 5.0) == (1.0, 1.0)
    assert line_precision_recall(a, b, 4.99) == (0.0, 0.0)


def test_empty_images():
    line = hlines([10])
    empty = np.zeros_like(line)
    assert line_precision_recall(line, empty, 4.0) == (0.0, 0.0)
    assert line_precision_recall(empty, line, 4.0) == (0.0, 0.0)
    assert line_precision_recall(empty, empty, 4.0) == (1.0, 1.0)
    s = line_scores([np.zeros((64, 64))], [line.astype(float)])
    assert s["line_precision"] == 0.0 and s["line_recall"] == 0.0 and s["line_f"] == 0.0


def test_f_is_harmonic_mean_of_mean_precision_and_recall():
    a, b, c, d = hlines([8]), hlines([24]), hlines([40]), hlines([56])
    # one view: P 1, R 1/4 -> F = 2 * 1 * 0.25 / 1.25 = 0.4 (not the arithmetic mean 0.625)
    s = line_scores([a.astype(float)], [(a | b | c | d).astype(float)])
    assert (s["line_precision"], s["line_recall"]) == (1.0, 0.25)
    assert s["line_f"] == pytest.approx(0.4)
    # two views: P 1, R 1/3 and P 1/2, R 1 -> F of the mean P and mean R
    v1 = (a, a | b | c)
    v2 = (a | b, a)
    pr = [line_precision_recall(x, y, 4.0) for x, y in (v1, v2)]
    assert pr == [(1.0, pytest.approx(1 / 3)), (0.5, 1.0)]
    s = line_scores([v1[0].astype(float), v2[0].astype(float)], [v1[1].astype(float), v2[1].astype(float)])
    P = np.mean([x[0] for x in pr])
    R = np.mean([x[1] for x in pr])
    assert s["line_precision"] == pytest.approx(P)
    assert s["line_recall"] == pytest.approx(R)
    assert s["line_f"] == pytest.approx(2 * P * R / (P + R), rel=1e-9)
    mean_of_f = np.mean([2 * p * r / (p + r) for p, r in pr])
    assert abs(s["line_f"] - mean_of_f) > 0.02  # F of the means, not the mean of per-view F


def test_threshold_suffix_and_custom_taus():
    target = np.zeros((32, 32), dtype=np.float32)
    target[10, 4:28] = 1.0
    curve = np.zeros_like(target)
    curve[10, 4:28] = 0.5   # not ink: ink is > threshold
    curve[20, 4:28] = 0.51  # ink, 10 px away
    s = line_scores([curve], [target], suffix="_visible")
    assert set(s) == {f"line_{m}{t}_visible" for m in ("precision", "recall", "f") for t in ("", "_2px")}
    assert s["line_precision_visible"] == 0.0 and s["line_recall_2px_visible"] == 0.0
    s = line_scores([curve], [target], taus=(10.0,))
    assert set(s) == {"line_precision_10px", "line_recall_10px", "line_f_10px"}
    assert s["line_precision_10px"] == 1.0
    s = line_scores([curve], [target], threshold=0.4)
    assert s["line_precision"] == 0.5 and s["line_recall"] == 1.0


def test_accepts_leading_unit_axes_and_checks_shapes():
    line = hlines([10]).astype(np.float32)
    assert line_scores([line[None, None]], [line[None]])["line_f"] == 1.0
    with pytest.raises(ValueError):
        line_scores([line], [line, line])
    with pytest.raises(ValueError):
        line_precision_recall(line > 0, np.zeros((10, 10), bool), 4.0)


# ----------------------------------------------------------------------------------------------
# tangle statistics
# ----------------------------------------------------------------------------------------------

T64 = np.linspace(0.0, 1.0, 64)


def test_straight_segment_has_no_turning_and_no_loop():
    line = np.stack([10 + 300 * T64, 20 + 100 * T64], -1)
    # repeated samples (zero-length segments) must not produce NaN or turning
    dup = np.repeat(line, 2, axis=0)
    st = tangle_stats(np.stack([line, dup[:64]])[None])
    assert st["turning"] == pytest.approx(0.0, abs=1e-9)
    assert st["loop_rate"] == 0.0
    assert st["crossings"] == 0.0  # the two copies overlap collinearly: no proper crossing


def test_half_circle_turning_is_pi():
    S = 64
    half = 100.0 * np.stack([np.cos(np.pi * T64), np.sin(np.pi * T64)], -1) + 200.0
    st = tangle_stats(half[None, None])
    # a polyline inscribed in a half circle turns pi / (S - 1) at each of its S - 2 inner samples
    assert st["turning"] == pytest.approx(math.pi * (S - 2) / (S - 1), rel=1e-9)
    assert st["turning"] == pytest.approx(math.pi, rel=0.02)
    assert st["loop_rate"] == 0.0


def test_turning_skips_zero_length_segments():
    # an L with the corner sample repeated three times: exactly pi/2, no NaN
    pts = np.array([[0, 0], [5, 0], [10, 0], [10, 0], [10, 0], [10, 5], [10, 10]], dtype=float)
    assert tangle_stats(pts[None, None])["turning"] == pytest.approx(math.pi / 2)
    # a polyline that is a single repeated point
    assert tangle_stats(np.full((1, 1, 8, 2), 3.0))["turning"] == 0.0


def test_curl_has_loop():
    r = 50.0
    curl = np.stack([r * np.cos(2.2 * np.pi * T64), r * np.sin(2.2 * np.pi * T64) + 30.0 * T64], -1)
    arc = np.stack([r * np.cos(1.8 * np.pi * T64), r * np.sin(1.8 * np.pi * T64) + 30.0 * T64], -1)
    st = tangle_stats(np.stack([curl + 300.0, arc])[None])  # 2 curves, 1 view, far apart
    assert st["loop_rate"] == 0.5  # the curl loops, the 0.9-turn arc does not
    assert st["crossings"] == 0.0
    assert st["turning"] == pytest.approx(0.5 * (2.2 + 1.8) * math.pi, rel=0.03)


def test_two_crossing_lines_one_crossing_per_curve():
    a = np.stack([100 * T64, 100 * T64], -1)
    b = np.stack([100 * T64, 100 - 100 * T64], -1)
    far = np.stack([300 + 50 * T64, 300 + 0 * T64], -1)
    assert tangle_stats(np.stack([a, b])[None])["crossings"] == 1.0
    assert tangle_stats(np.stack([a, b, far])[None])["crossings"] == pytest.approx(2.0 / 3.0)
    # view 2: b moved away -> no crossing there; mean over (curve, view)
    views = np.stack([np.stack([a, b]), np.stack([a, b + 500])])
    st = tangle_stats(views)
    assert st["crossings"] == 0.5
    assert st["loop_rate"] == 0.0


def test_matches_brute_force_on_random_walks():
    rng = np.random.default_rng(1)
    steps = rng.normal(size=(2, 6, 14, 2)) * 4.0
    p = np.cumsum(steps, axis=2) + rng.uniform(0, 20, size=(2, 6, 1, 2))
    st = tangle_stats(p)
    loop_rate, crossings = brute_tangle(p)
    assert 0 < loop_rate < 1 and crossings > 0  # the case is not trivial
    assert st["loop_rate"] == pytest.approx(loop_rate)
    assert st["crossings"] == pytest.approx(crossings)


def test_tangle_stats_at_metric_size():
    rng = np.random.default_rng(0)
    cp = rng.uniform(0, 512, size=(24, 40, 4, 2))
    t = T64[:, None]
    B = np.concatenate([(1 - t) ** 3, 3 * (1 - t) ** 2 * t, 3 * (1 - t) * t ** 2, t ** 3], 1)
    p = np.einsum("tk,vnkd->vntd", B, cp)  # (24, 40, 64, 2)
    st = tangle_stats(p)
    assert all(np.isfinite(v) for v in st.values())


# ----------------------------------------------------------------------------------------------
# hidden samples and visible renders (unit cube, camera on +x)
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cube_scene():
    o3d = pytest.importorskip("open3d")
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # [-0.5, 0.5]^3
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(m.faces, dtype=np.uint32)))
    return scene


def test_hidden_samples_cube(cube_scene):
    eye = np.array([3.0, 0.0, 0.0])
    pts = np.array([
        [-1.0, 0.0, 0.0],    # straight behind the cube: hidden
        [-1.0, 0.2, -0.2],   # behind: hidden
        [-0.5, 0.1, 0.1],    # on the back face: hidden
        [0.45, 0.0, 0.0],    # inside, 0.05 behind the front face: hidden
        [1.0, 0.0, 0.0],     # in front: visible
        [0.5, 0.1, 0.1],     # on the front face: visible
        [0.495, 0.0, 0.0],   # 0.005 behind the front face, within the 0.01 margin: visible
        [-1.0, 0.9, 0.0],    # behind, but the ray passes above the cube: visible
        [2.0, 5.0, -3.0],    # elsewhere in front: visible
    ])
    expected = np.array([True, True, True, True, False, False, False, False, False])
    np.testing.assert_array_equal(hidden_samples(pts, eye, cube_scene), expected)
    assert hidden_samples(np.zeros((0, 3)), eye, cube_scene).shape == (0,)


RES, W512 = 128, 12.0  # a 3 px stroke at 128^2


def _cam(res=RES):
    from pipeline.geometry.cameras import Camera

    return Camera(elev=0.0, azim=0.0, radius=2.2, fov_deg=60.0, res=res)  # eye = (2.2, 0, 0)


def test_render_visible_curves_front_and_behind(cube_scene):
    import torch

    from pipeline.geometry.cameras import project
    from pipeline.raster import rasterize_polylines, stroke_width_px

    cam = _cam()
    y = torch.linspace(-0.3, 0.3, 16, dtype=torch.float32)
    front = torch.stack([torch.full_like(y, 0.8), y, torch.zeros_like(y)], -1)
    behind = torch.stack([torch.full_like(y, -0.8), y, torch.zeros_like(y)], -1)

    ink_behind = render_visible_curves(behind[None], [cam], cube_scene, W512)
    assert ink_behind.shape == (1, 1, RES, RES)
    assert float(ink_behind.abs().max()) == 0.0

    ink = render_visible_curves(torch.stack([front, behind]), [cam, cam], cube_scene, W512)
    assert ink.shape == (2, 1, RES, RES)
    uv, _ = project(front, [cam])
    full = rasterize_polylines(uv[:, None], RES, stroke_width_px(RES, W512))
    # the fully visible front curve renders exactly as the plain rasterizer draws it
    torch.testing.assert_close(ink[0], full[0], atol=1e-6, rtol=0)
    torch.testing.assert_close(ink[1], full[0], atol=1e-6, rtol=0)
    u, v = uv[0, 8].tolist()
    assert float(ink[0, 0, int(v), int(u)]) > 0.9  # ink on the projected curve
    assert float(ink[0, 0, 5, 5]) == 0.0
    assert int((ink[0] > 0.5).sum()) > 10


def test_render_visible_curves_partly_hidden(cube_scene):
    import torch

    from pipeline.geometry.cameras import project
    from pipeline.raster import rasterize_polylines, stroke_width_px

    cam = _cam()
    # behind the cube along z: the ray from (2.2, 0, 0) to (-0.8, 0, z) enters the front face
    # (x = 0.5) at z * 1.7 / 3 -> hidden for |z| < 0.5 * 3 / 1.7 = 0.882
    z = torch.linspace(-1.2, 1.2, 25, dtype=torch.float64)
    pts = torch.stack([torch.full_like(z, -0.8), torch.zeros_like(z), z], -1)
    vis = (z.abs() > 0.5 * 3.0 / 1.7).numpy()
    np.testing.assert_array_equal(~hidden_samples(pts.numpy(), cam.eye, cube_scene), vis)
    ink = render_visible_curves(pts[None], [cam], cube_scene, W512)
    assert ink.dtype == torch.float64
    uv, _ = project(pts, [cam])
    runs = [uv[0, torch.from_numpy(vis) & (z < 0)], uv[0, torch.from_numpy(vis) & (z > 0)]]
    assert all(len(r) >= 2 for r in runs)
    width = stroke_width_px(RES, W512)
    expected = sum(rasterize_polylines(r[None, None], RES, width) for r in runs)  # disjoint pieces
    torch.testing.assert_close(ink, expected.clamp(max=1.0), atol=1e-6, rtol=0)
    # the hidden middle leaves the image centre blank, while the whole curve would cover it
    whole = rasterize_polylines(uv[:, None], RES, width)
    assert float(whole[0, 0, RES // 2, RES // 2]) > 0.9 and float(ink[0, 0, RES // 2, RES // 2]) == 0.0
    assert float(ink.max()) > 0.9


def test_render_visible_curves_skips_lone_visible_sample(cube_scene):
    import torch

    from pipeline.geometry.cameras import project
    from pipeline.raster import rasterize_polylines, stroke_width_px

    cam = _cam()
    # z = -0.9 is visible but its neighbour -0.8 is hidden: a lone sample, no segment, no ink;
    # z = 0.9 ... 1.2 is a visible run of 4 samples
    z = torch.linspace(-0.9, 1.2, 22, dtype=torch.float32)
    pts = torch.stack([torch.full_like(z, -0.8), torch.zeros_like(z), z], -1)
    vis = ~hidden_samples(pts.numpy(), cam.eye, cube_scene)
    np.testing.assert_array_equal(np.nonzero(vis)[0], [0, 18, 19, 20, 21])
    ink = render_visible_curves(pts[None], [cam], cube_scene, W512)
    uv, _ = project(pts, [cam])
    expected = rasterize_polylines(uv[:, None, 18:], RES, stroke_width_px(RES, W512))
    torch.testing.assert_close(ink, expected, atol=1e-6, rtol=0)
    u, v = uv[0, 0].tolist()
    assert float(ink[0, 0, int(v), int(u)]) == 0.0


def test_polyline_loops_agrees_with_every_pairing_of_the_tangle_stats():
    """polyline_loops pairs only the segments of polylines that turn by more than pi (one that turns less cannot
    cross itself); per polyline it gives what tangle_stats' pairing of all segments finds, on random cubics (many
    loop, many turn by about pi) and on a U-turn of exactly pi and a curl."""
    from pipeline.evaluate.lines import _segments, _turning, polyline_loops, tangle_stats

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 64)[:, None]
    basis = np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3], axis=-1)[:, 0]  # (64, 4)
    ctrl = rng.normal(size=(6, 50, 4, 2)) * 50.0
    cubics = np.einsum("sk,vnkd->vnsd", basis, ctrl)
    u = np.linspace(0.0, np.pi, 64)
    u_turn = np.stack([np.cos(u), np.sin(u)], -1) * 40.0
    w = np.linspace(-1.5, 1.5, 64)
    curl = np.stack([w ** 2 - 1.0, w * (w ** 2 - 1.0)], -1) * 30.0               # crosses itself at w = -1, 1
    extra = np.stack([u_turn, curl])[None].repeat(6, axis=0)
    p = np.concatenate([cubics, extra], axis=1)                                # (6, 52, 64, 2)
    got = polyline_loops(p)
    want = np.array([[tangle_stats(p[v, n][None, None])["loop_rate"] > 0 for n in range(p.shape[1])]
                     for v in range(p.shape[0])])
    assert np.array_equal(got, want)
    turn = _turning(*_segments(p, 1.0 + float(np.abs(p).max()))).reshape(p.shape[:2])
    assert 0.05 < want.mean() < 0.9 and ((turn > 2.5) & (turn < 4.0) & ~want).sum() > 10   # a hard test
    assert not got[:, -2].any() and got[:, -1].all()                            # the U-turn, the curl
