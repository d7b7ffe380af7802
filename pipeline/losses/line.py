"""The weight-free line loss, used whenever CLIP weights are unavailable (an ``ImageLoss``).

``LineLoss`` = multi-scale L2 over a Gaussian pyramid (so far-away curves still get a gradient) plus a
chamfer term in image space. The L2 is taken in its normalised form, the soft Dice
``1 - 2<A, B> / (|A|^2 + |B|^2)`` per level: a plain L2 between sparse line images is lowered by drawing
*less* ink (|A - B|^2 = |A|^2 + |B|^2 - 2<A, B>), which is what makes curves shrink and slide off the
shapes; Dice keeps the attraction term and removes that bias. In the chamfer term every target line
pixel pulls its nearest curve sample (target -> curve) and every curve sample is pulled onto the nearest
target line through the target's distance transform (curve -> target).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

__all__ = ["gaussian_pyramid", "LineLoss"]


def _blur_down(x: torch.Tensor) -> torch.Tensor:
    """``blur(x)[..., ::2, ::2]``: the separable 5-tap binomial blur [1 4 6 4 1] / 16 with zero padding (outside =
    white paper), computed only where the subsampling keeps it. (B, C, H, W) -> (B, C, ceil(H/2), ceil(W/2)).

    Shifted adds, not conv2d (several times faster for one channel on the CPU); the rows first, then the columns.
    """
    H, W = x.shape[-2:]
    p = F.pad(x, (2, 2, 0, 0))
    x = (p[..., 0:W:2] + p[..., 4 : W + 4 : 2] + 4.0 * (p[..., 1 : W + 1 : 2] + p[..., 3 : W + 3 : 2])
         + 6.0 * p[..., 2 : W + 2 : 2]) / 16.0
    p = F.pad(x, (0, 0, 2, 2))
    return (p[..., 0:H:2, :] + p[..., 4 : H + 4 : 2, :] + 4.0 * (p[..., 1 : H + 1 : 2, :] + p[..., 3 : H + 3 : 2, :])
            + 6.0 * p[..., 2 : H + 2 : 2, :]) / 16.0


def _blur_down_adjoint(g: torch.Tensor, n: int, dim: int) -> torch.Tensor:
    """The adjoint of one pass of :func:`_blur_down` along ``dim`` (input size ``n``): the output gradient ``g``
    spread back with the weights / 16. The taps are summed in the order autograd sums them (2, 4, 0, then 1, 3),
    so the gradient is bitwise the one autograd computes through :func:`_blur_down` (tests check it)."""
    q = g / 16.0
    taps = {2: q * 6.0, 4: q, 0: q, 1: q * 4.0, 3: q * 4.0}
    shape = list(g.shape)
    shape[dim] = n + 4
    acc = g.new_zeros(shape)
    for k, c in taps.items():
        idx = [slice(None)] * g.ndim
        idx[dim] = slice(k, n + k, 2)
        acc[tuple(idx)] += c
    return acc.narrow(dim, 2, n)


class _BlurDown(torch.autograd.Function):
    """:func:`_blur_down` with a hand-written backward: autograd's would allocate and zero a padded image for
    each of the ten shifted slices (a third of the pyramid loss's time)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.hw = tuple(x.shape[-2:])
        return _blur_down(x)

    @staticmethod
    @once_differentiable
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        H, W = ctx.hw
        return _blur_down_adjoint(_blur_down_adjoint(g, H, g.ndim - 2), W, g.ndim - 1)


def gaussian_pyramid(x: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """Gaussian pyramid: level 0 is ``x``; level l+1 = 5-tap binomial blur of level l, subsampled by 2.

    Args:
        x: (B, C, H, W).
        levels: number of levels (>= 1).

    Returns:
        list of ``levels`` tensors (B, C, H / 2^l, W / 2^l).
    """
    if x.ndim != 4:
        raise ValueError(f"x must be (B, C, H, W), got {tuple(x.shape)}")
    out = [x]
    for _ in range(levels - 1):
        if min(out[-1].shape[-2:]) < 4:
            break
        out.append(_BlurDown.apply(out[-1]))
    return out


def _nearest(q: torch.Tensor, pts: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
    """For each query point ``q`` (K, 2), the index of its nearest of ``pts`` (M, 2) (no gradient), among those
    within ``radius`` (0 = any distance); returns (indices (K',), bool mask (K,) of the queries that have one)."""
    from scipy.spatial import cKDTree

    with torch.no_grad():
        tree = cKDTree(pts.detach().cpu().double().numpy())
        dist, idx = tree.query(q.detach().cpu().double().numpy(),
                               distance_upper_bound=radius if radius > 0 else np.inf)
    near = torch.from_numpy(np.isfinite(dist)).to(q.device)
    return torch.from_numpy(idx[np.isfinite(dist)]).to(q.device), near


class LineLoss:
    """Weight-free line-drawing loss against fixed target ink maps.

    Args:
        targets: (N, 1, H, W) target ink in [0, 1], one per training view.
        levels: Gaussian pyramid levels (>= 4 recommended).
        w_pyramid: weight of the pyramid term (mean over levels of the soft Dice loss, in [0, 1]).
        w_chamfer: weight of the two chamfer terms (squared distances in units of the image side).
        n_target_points: target line pixels kept per view for the target -> curve term (fixed, seeded).
        chamfer_radius: target -> curve pairs further apart than this many pixels pull no more (their
            squared distance is clamped): a target line no curve is near does not drag a stroke across the
            body onto it. 0 = no clamp (every target pixel pulls its nearest curve sample).
        seed: seeds that subsample.
    """

    uses_points = True

    def __init__(self, targets: torch.Tensor, *, levels: int = 5, w_pyramid: float = 1.0,
                 w_chamfer: float = 1.0, n_target_points: int = 1024, chamfer_radius: float = 0.0,
                 seed: int = 0) -> None:
        if targets.ndim != 4 or targets.shape[1] != 1:
            raise ValueError(f"targets must be (N, 1, H, W), got {tuple(targets.shape)}")
        from scipy.ndimage import distance_transform_edt

        self.targets = targets.float()
        self.res = targets.shape[-1]
        self.w_pyramid, self.w_chamfer = float(w_pyramid), float(w_chamfer)
        self.chamfer_radius = float(chamfer_radius)
        self.levels = levels
        self.pyr = gaussian_pyramid(self.targets, levels)
        self.energy = [p.pow(2).sum(dim=(1, 2, 3)) for p in self.pyr]
        rng = np.random.default_rng(seed)
        pts, cnt, dts = [], [], []
        for t in self.targets[:, 0].numpy():
            mask = t > 0.5
            yx = np.argwhere(mask)
            if len(yx) > n_target_points:
                yx = yx[rng.choice(len(yx), n_target_points, replace=False)]
            padded = np.zeros((n_target_points, 2), np.float32)
            padded[: len(yx)] = yx[:, ::-1] + 0.5   # (u, v) pixel centres
            pts.append(padded)
            cnt.append(len(yx))
            dt = distance_transform_edt(~mask) if mask.any() else np.full(t.shape, float(self.res))
            dts.append((dt / self.res) ** 2)
        self.tpts = torch.from_numpy(np.stack(pts))
        self.tcount = torch.tensor(cnt)
        self.dt2 = torch.from_numpy(np.stack(dts).astype(np.float32))[:, None]   # squared, image-side units

    def to(self, device: torch.device | str) -> "LineLoss":
        """Move the targets (pyramid, sampled line pixels, distance transforms) to ``device``; returns self."""
        dev = torch.device(device)
        self.targets = self.targets.to(dev)
        self.pyr = [p.to(dev) for p in self.pyr]
        self.energy = [e.to(dev) for e in self.energy]
        self.tpts, self.dt2 = self.tpts.to(dev), self.dt2.to(dev)
        return self

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass

    def __call__(self, ink: torch.Tensor, view_ids: torch.Tensor,
                 uv: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """ink (B, 1, H, W); view_ids (B,); uv (B, M, 2) projected curve samples in pixels (optional)."""
        if ink.shape[1:] != self.targets.shape[1:]:
            raise ValueError(f"ink must be (B, 1, {self.res}, {self.res}), got {tuple(ink.shape)}")
        parts: dict[str, float] = {}
        total = ink.new_zeros(())
        if self.w_pyramid > 0:
            pyr = gaussian_pyramid(ink, self.levels)
            pl = ink.new_zeros(())
            for lvl, p in enumerate(pyr):
                vid = view_ids.to(p.device)
                t = self.pyr[lvl][vid]
                inter = (p * t).sum(dim=(1, 2, 3))
                denom = p.pow(2).sum(dim=(1, 2, 3)) + self.energy[lvl][vid]
                pl = pl + (1.0 - 2.0 * inter / denom.clamp_min(1e-8)).mean()
            pl = pl / len(pyr)
            parts["pyramid"] = float(pl.detach())
            total = total + self.w_pyramid * pl
        if self.w_chamfer > 0 and uv is not None and uv.shape[1] > 0:
            t2c = ink.new_zeros(())
            c2t = ink.new_zeros(())
            for b, v in enumerate(view_ids.tolist()):
                n = int(self.tcount[v])
                if n == 0:
                    continue
                q = self.tpts[v, :n]
                # Nearest curve sample found without autograd (a k-d tree of the curve samples, searched only
                # within the clamp radius: a pair further apart pulls no more); the distance is then recomputed
                # for the chosen pairs only, so the backward is O(K) and finite at d = 0.
                nn_idx, near = _nearest(q, uv[b], self.chamfer_radius)
                d2 = (q[near] - uv[b][nn_idx]).pow(2).sum(-1)
                if self.chamfer_radius > 0:
                    d2 = d2.clamp(max=self.chamfer_radius ** 2)
                    d2 = torch.cat([d2, d2.new_full((n - len(nn_idx),), self.chamfer_radius ** 2)])
                t2c = t2c + d2.mean() / self.res ** 2
                grid = (uv[b] / self.res * 2.0 - 1.0).view(1, 1, -1, 2)
                dt = F.grid_sample(self.dt2[v : v + 1], grid, mode="bilinear", padding_mode="border",
                                   align_corners=False)
                c2t = c2t + dt.mean()
            B = len(view_ids)
            parts["chamfer_t2c"] = float(t2c.detach()) / B
            parts["chamfer_c2t"] = float(c2t.detach()) / B
            total = total + self.w_chamfer * (t2c + c2t) / B
        return total, parts
