"""Keypoint detection (paper supplement "Keypoint Detection", after Backto3D): per-vertex features,
KMeans, and the vertex whose feature is nearest each cluster centre.

Back-projection (the CLIP path): every training view is encoded, its spatial feature map (C, h, w) covers
the image (cell (r, c) = rows [r H/h, (r+1) H/h), row 0 at the top), each vertex visible in the view (depth
test against the view's depth map, :func:`pipeline.keypoints.maps.project_keypoints`) reads the map
bilinearly at its projected pixel, and the features are averaged per vertex over the views that see it.
This is the authors' intended scheme without their bugs (official-code.md section 4): images are
(N, 3, H, W) RGB (channels, not rows), and the lookup uses x = column, y = row from the top.

Clustering: KMeans (k-means++ seeds, ``restarts`` runs, lowest inertia) on the features of the vertices
seen at least once; with a feature dimension above 64 the features are first projected on their 64
principal directions (seeded, recorded).
"""

from __future__ import annotations

from typing import Callable, Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ..checks import check_shape
from ..geometry.cameras import Camera
from .maps import project_keypoints

__all__ = ["vertex_visibility", "backproject", "clip_feature_maps", "kmeans", "nearest_to_centres",
           "cluster_keypoints", "overlay_picture", "PCA_DIM"]

PCA_DIM = 64


def vertex_visibility(vertices, cameras: Sequence[Camera], depths: torch.Tensor | None, depth_tol: float
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(p (N, V, 2) normalised image coordinates (x = column / res, y = row / res), visible (N, V))``."""
    v = torch.as_tensor(np.asarray(vertices), dtype=torch.float32)
    check_shape(v, ["V", "3"], "vertices")
    return project_keypoints(v, cameras, depths, depth_tol=depth_tol)


def backproject(maps: Iterable[tuple[Sequence[int], torch.Tensor]], p: torch.Tensor, visible: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Average per vertex of the feature maps over the views that see it.

    Args:
        maps: ``(view ids, feature maps (b, C, h, w))`` batches, each map covering its whole image.
        p: (N, V, 2) projected vertices in normalised image units [0, 1] (x = column, y = row, top = 0).
        visible: (N, V) bool.

    Returns:
        ``(features (V, C) float32 on the maps' device, counts (V,) int64)``; unseen vertices are 0.
    """
    total = counts = None
    for views, fm in maps:
        check_shape(fm, ["B", "C", "H", "W"], "feature maps")
        vid = torch.as_tensor(list(views), dtype=torch.long)
        dev = fm.device
        grid = (p[vid].to(dev, torch.float32) * 2.0 - 1.0)[:, None]           # (b, 1, V, 2): x, y in [-1, 1]
        f = F.grid_sample(fm.float(), grid, mode="bilinear", padding_mode="border", align_corners=False)
        f = f[:, :, 0].transpose(1, 2)                                          # (b, V, C)
        w = visible[vid].to(dev, torch.float32)[..., None]
        if total is None:
            total = torch.zeros(f.shape[1], f.shape[2], device=dev)
            counts = torch.zeros(f.shape[1], dtype=torch.long, device=dev)
        total += (f * w).sum(0)
        counts += visible[vid].to(dev).sum(0)
    if total is None:
        raise ValueError("no feature maps to back-project")
    return total / counts.clamp_min(1)[:, None].float(), counts.cpu()


def clip_feature_maps(encoder, rgb: torch.Tensor, layer: int, views: Sequence[int], batch: int = 4
                      ) -> Iterable[tuple[list[int], torch.Tensor]]:
    """``(view ids, activations[layer] (b, C, h, w))`` of the CLIP encoder for the RGB renders (N, 3, H, W)
    in [0, 1], in batches (no gradient)."""
    check_shape(rgb, ["N", "3", "H", "W"], "renders")
    R = encoder.input_res
    views = list(views)
    for i in range(0, len(views), batch):
        vid = views[i:i + batch]
        x = rgb[vid].to(encoder.device)
        if tuple(x.shape[-2:]) != (R, R):
            x = F.interpolate(x, size=(R, R), mode="bilinear", align_corners=False, antialias=True)
        with torch.no_grad():
            acts, _ = encoder(encoder.normalize(x))
        yield vid, acts[layer].float()


def _pca(x: torch.Tensor, dim: int, seed: int) -> torch.Tensor:
    if x.shape[1] <= dim:
        return x
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        _, _, v = torch.pca_lowrank(x, q=dim, center=True, niter=4)
    return (x - x.mean(0)) @ v[:, :dim]


def kmeans(x: torch.Tensor, k: int, *, restarts: int = 10, iters: int = 100, seed: int = 0
           ) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Lloyd's KMeans with k-means++ seeds; ``(labels (N,), centres (k, D), inertia)`` of the best run.

    Deterministic for a seed (a CPU generator draws every seed point); an emptied cluster restarts at the
    point furthest from its centre.
    """
    check_shape(x, ["N", "D"], "features")
    n = x.shape[0]
    if not 1 <= k <= n:
        raise ValueError(f"cannot make {k} clusters of {n} points")
    x = x.float()
    gen = torch.Generator().manual_seed(int(seed))
    best: tuple[torch.Tensor, torch.Tensor, float] | None = None
    for _ in range(int(restarts)):
        idx = [int(torch.randint(n, (1,), generator=gen))]
        d2 = (x - x[idx[0]]).pow(2).sum(1)
        for _ in range(1, k):
            w = d2.clamp_min(0).cpu().double()
            j = int(torch.multinomial(w / w.sum(), 1, generator=gen)) if float(w.sum()) > 0 else \
                int(torch.randint(n, (1,), generator=gen))
            idx.append(j)
            d2 = torch.minimum(d2, (x - x[j]).pow(2).sum(1))
        centres = x[idx].clone()
        for _ in range(int(iters)):
            dist = torch.cdist(x, centres).pow(2)
            md, labels = dist.min(1)
            new = torch.zeros_like(centres).index_add_(0, labels, x)
            cnt = torch.bincount(labels, minlength=k)
            for c in torch.nonzero(cnt == 0).flatten().tolist():  # empty: restart at the worst-fit point
                j = int(md.argmax())
                new[c], cnt[c], md[j] = x[j], 1, 0.0
            new = new / cnt[:, None].float()
            moved = float((new - centres).abs().max())
            centres = new
            if moved < 1e-6:
                break
        dist = torch.cdist(x, centres).pow(2)
        md, labels = dist.min(1)
        inertia = float(md.sum())
        if best is None or inertia < best[2]:
            best = (labels, centres, inertia)
    assert best is not None
    return best


def nearest_to_centres(x: torch.Tensor, labels: torch.Tensor, centres: torch.Tensor) -> list[int]:
    """Per cluster, the index of its member nearest its centre (the keypoint vertex)."""
    out = []
    for c in range(len(centres)):
        members = torch.nonzero(labels == c).flatten()
        d = (x[members] - centres[c]).pow(2).sum(1)
        out.append(int(members[int(d.argmin())]))
    return out


def cluster_keypoints(features: torch.Tensor, candidates: torch.Tensor, k: int, *, restarts: int = 10,
                      seed: int = 0) -> dict:
    """KMeans of the candidate vertices' features and the keypoint vertex of every cluster.

    Args:
        features: (V, D) per-vertex features.
        candidates: (V,) bool, the vertices that may be keypoints (seen in a view).
        k: clusters (at most the number of candidates).

    Returns:
        ``{"vertex_ids": [k], "cluster_sizes": [k], "labels": (V,) int (-1 off the candidates), "inertia",
        "feature_dim", "pca_dim"}``.
    """
    check_shape(features, ["V", "D"], "features")
    cand = torch.nonzero(torch.as_tensor(candidates).cpu()).flatten()
    if len(cand) == 0:
        raise ValueError("no vertex is seen in any view: nothing to cluster")
    k = min(int(k), len(cand))
    x = features[cand.to(features.device)].float().cpu()
    x = _pca(x, PCA_DIM, seed)
    labels, centres, inertia = kmeans(x, k, restarts=restarts, seed=seed)
    picks = nearest_to_centres(x, labels, centres)
    full = torch.full((features.shape[0],), -1, dtype=torch.long)
    full[cand] = labels
    order = sorted(range(k), key=lambda c: -int((labels == c).sum()))  # largest cluster first
    return {"vertex_ids": [int(cand[picks[c]]) for c in order],
            "cluster_sizes": [int((labels == c).sum()) for c in order],
            "labels": full, "inertia": inertia, "feature_dim": int(features.shape[1]), "pca_dim": int(x.shape[1])}


def overlay_picture(rgb: torch.Tensor, cameras: Sequence[Camera], depths: torch.Tensor | None,
                    keypoints: torch.Tensor, path, *, views: Sequence[int], depth_tol: float = 0.02,
                    label: Callable[[int], str] | None = None) -> None:
    """A strip of surface renders with the keypoints: filled red discs where visible, hollow grey rings
    where occluded, each with its index."""
    from PIL import Image, ImageDraw

    from ..io.atomic import atomic_open

    views = list(views)
    p, vis = project_keypoints(keypoints, [cameras[v] for v in views],
                               None if depths is None else depths[views], depth_tol=depth_tol)
    up = max(1, 256 // int(rgb.shape[-1]))  # small renders are drawn enlarged (at least 256 px wide)
    H, W = rgb.shape[-2] * up, rgb.shape[-1] * up
    strip = Image.new("RGB", (W * len(views), H), (255, 255, 255))
    r = max(3, W // 80)
    for n, v in enumerate(views):
        img = Image.fromarray((rgb[v].permute(1, 2, 0).clamp(0, 1).numpy() * 255).astype(np.uint8))
        img = img.resize((W, H), Image.BILINEAR) if up > 1 else img
        draw = ImageDraw.Draw(img)
        for i in range(len(keypoints)):
            x, y = float(p[n, i, 0]) * W, float(p[n, i, 1]) * H
            if not (0 <= x < W and 0 <= y < H):
                continue
            if bool(vis[n, i]):
                draw.ellipse([x - r, y - r, x + r, y + r], fill=(220, 20, 20), outline=(0, 0, 0))
                draw.text((x + r + 1, y - r), label(i) if label else str(i), fill=(0, 0, 0))
            else:
                draw.ellipse([x - r, y - r, x + r, y + r], outline=(150, 150, 150))
        strip.paste(img, (n * W, 0))
    with atomic_open(path, "wb") as f:
        strip.save(f, format="PNG")
