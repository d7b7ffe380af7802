"""Keypoint detection: back-projection of per-pixel features onto the visible vertices, KMeans, the vertex
nearest each centre, geometric features, the overlay picture (the authors' bugs are not reproduced)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from keypoint_helpers import raycast_views, two_colour_sphere

from pipeline.geometry.cameras import view_grid
from pipeline.keypoints.detect import (backproject, cluster_keypoints, kmeans, nearest_to_centres, overlay_picture,
                                       vertex_visibility)
from pipeline.keypoints.features import curvature, geometric_features, texture_colours, vertex_normals


@pytest.fixture(scope="module")
def sphere_views():
    V, F, uv, tex, region = two_colour_sphere()
    cams = view_grid(2, 6, (0.0, 40.0), 2.2, 60.0, 64)
    rgb, depth = raycast_views(V, F, uv, tex, cams)
    return V, F, uv, tex, region, cams, rgb, depth


def test_backprojection_of_a_two_colour_texture_puts_one_keypoint_on_each_region(sphere_views):
    V, F, uv, tex, region, cams, rgb, depth = sphere_views
    p, vis = vertex_visibility(V, cams, depth, 0.02)
    # the pixel colours themselves are the "feature maps" (C = 3, one cell per pixel)
    feats, counts = backproject([(list(range(len(cams))), rgb)], p, vis)
    seen = counts.numpy() > 0
    assert seen.mean() > 0.9
    red = (feats[:, 0] > feats[:, 2]).numpy()
    assert (red[seen] == region[seen]).mean() > 0.98  # a transposed lookup scores ~0.77 here
    res = cluster_keypoints(feats, torch.from_numpy(seen), 2, seed=0)
    ids = res["vertex_ids"]
    assert sorted(region[ids].tolist()) == [False, True], "the two clusters' keypoints land on the two regions"
    assert res["cluster_sizes"][0] >= res["cluster_sizes"][1] and sum(res["cluster_sizes"]) == seen.sum()
    labels = res["labels"].numpy()
    assert set(labels[~seen].tolist()) <= {-1}


def test_backprojection_reads_feature_map_cells_by_row_and_column(sphere_views):
    V, F, uv, tex, region, cams, rgb, depth = sphere_views
    p, vis = vertex_visibility(V, cams, depth, 0.02)
    # an 8 x 8 map: channel 0 = 1 in the top four rows of cells, channel 1 = 1 in the left four columns
    fm = torch.zeros(1, 2, 8, 8)
    fm[:, 0, :4, :] = 1.0
    fm[:, 1, :, :4] = 1.0
    got, counts = backproject([([0], fm)], p, vis)
    v0, x, y = vis[0], p[0, :, 0], p[0, :, 1]
    assert got.shape == (len(V), 2) and torch.equal(counts, v0.long())
    assert torch.all(got[v0 & (y < 0.4), 0] > 0.99) and torch.all(got[v0 & (y > 0.6), 0] < 0.01)
    assert torch.all(got[v0 & (x < 0.4), 1] > 0.99) and torch.all(got[v0 & (x > 0.6), 1] < 0.01)
    assert torch.all(got[~v0] == 0)


def test_occluded_vertices_get_nothing_from_a_view(sphere_views):
    V, F, uv, tex, region, cams, rgb, depth = sphere_views
    _, vis = vertex_visibility(V, cams[:1], depth[:1], 0.02)
    cos = (V @ cams[0].eye) / (0.9 * 2.2)
    facing = cos > 0.6  # clearly on the camera's side (the silhouette is at cos = 0.9 / 2.2)
    away = cos < 0.2
    assert vis[0, torch.from_numpy(facing)].float().mean() > 0.95
    assert not vis[0, torch.from_numpy(away)].any()


def test_kmeans_is_deterministic_and_finds_blobs():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [5, 5], [0, 5]], dtype=np.float32)
    x = torch.from_numpy(np.concatenate([c + 0.3 * rng.normal(size=(100, 2)) for c in centres]).astype(np.float32))
    a = kmeans(x, 3, restarts=3, seed=1)
    b = kmeans(x, 3, restarts=3, seed=1)
    assert torch.equal(a[0], b[0]) and a[2] == b[2]
    truth = np.repeat(np.arange(3), 100)
    for c in range(3):  # every true blob is one cluster
        assert len(set(a[0].numpy()[truth == c].tolist())) == 1
    picks = nearest_to_centres(x, a[0], a[1])
    assert len(set(int(a[0][i]) for i in picks)) == 3
    with pytest.raises(ValueError):
        kmeans(x[:2], 3)


def test_geometric_features_with_the_texture_colour_separate_the_regions(sphere_views):
    V, F, uv, tex, region, *_ = sphere_views
    img = (tex * 255).astype(np.uint8)
    col = texture_colours(uv, img)
    inner = np.abs(uv[:, 1] - 0.7) > 0.03  # away from the colour boundary (bilinear mixes there)
    assert np.allclose(col[region & inner][:, 0], 0.9, atol=0.01)
    assert np.allclose(col[~region & inner][:, 2], 0.9, atol=0.01)
    x, used = geometric_features(V, F, uv=uv, texture=img, weights=(1, 1, 2, 1, 1))
    assert used == ["normal", "curvature", "colour", "position"]
    res = cluster_keypoints(torch.from_numpy(x), torch.ones(len(V), dtype=torch.bool), 2, seed=0)
    assert sorted(region[res["vertex_ids"]].tolist()) == [False, True]
    # without texture, colour is left out; a zero weight leaves a group out
    _, used = geometric_features(V, F, weights=(1, 0, 1, 1, 1))
    assert used == ["normal", "position"]
    # per-vertex colours (a scan's): the same regions from the vertices' own colour
    colors = np.where(region[:, None], [230, 25, 25], [25, 25, 230]).astype(np.uint8)
    xc, used = geometric_features(V, F, colors=colors, weights=(1, 1, 2, 1, 1))
    assert used == ["normal", "curvature", "colour", "position"]
    res = cluster_keypoints(torch.from_numpy(xc), torch.ones(len(V), dtype=torch.bool), 2, seed=0)
    assert sorted(region[res["vertex_ids"]].tolist()) == [False, True]


def test_normals_and_curvature_of_a_sphere():
    V, F, *_ = two_colour_sphere(2)
    n = vertex_normals(V, F)
    assert np.allclose(n, V / np.linalg.norm(V, axis=1, keepdims=True), atol=0.03)
    k = curvature(V, F)
    assert np.all(k > 0) and k.std() / k.mean() < 0.2  # convex and nearly constant


def test_overlay_picture(tmp_path, sphere_views):
    from PIL import Image

    V, F, uv, tex, region, cams, rgb, depth = sphere_views
    p, vis = vertex_visibility(V, cams[:1], depth[:1], 0.02)
    i = int(np.nonzero(vis[0].numpy() & ~region)[0][0])  # a visible vertex on the blue part
    kp = torch.tensor(V[[i]], dtype=torch.float32)
    overlay_picture(rgb, cams, depth, kp, tmp_path / "kp.png", views=[0, 3, 6])
    im = np.asarray(Image.open(tmp_path / "kp.png").convert("RGB"))
    assert im.shape == (256, 3 * 256, 3)  # 64 px renders drawn enlarged four times
    x, y = (p[0, i] * 256).long().tolist()
    assert tuple(im[y, x]) == (220, 20, 20)  # the red disc on the blue surface of view 0
