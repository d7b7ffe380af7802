"""CLIP semantic loss (paper eq. 2), localized keypoint loss (eqs. 3-5), LPIPS, paired augmentations.

Semantic loss, per training view and augmentation (stage I: eq. 2 with lambda_fc = 0.1)::

    L = sum_l w_l * mean((A_l(curve) - A_l(target))^2) + lambda_fc * dist(E(curve), E(target))

``A_l`` are the activations of :class:`~pipeline.models.clip.ClipEncoder` (layer weights
``(0, 0, 1, 1, 0)`` select layer2 and layer3, the paper's l = 3, 4), ``E`` the final embedding,
``dist`` = ``1 - cos`` (``fc_distance='cosine'``, the paper's text) or the mean squared difference
(``'mse'``, the authors' code). Terms are means over augmentations and views.

Localized keypoint loss (stage II: eq. 5 plus LPIPS)::

    L = sum_l w_l * mean((W_l * (A_l(curve) - A_l(target)))^2)
        + lambda_fc * mean_s(mean(W) * dist) + lambda_lpips * LPIPS(curve, target)

``W`` is the (augmented) keypoint weight map of the view (:func:`pipeline.keypoints.maps.keypoint_weight_maps`), ``W_l`` it
resampled bilinearly to layer l's grid; it multiplies the difference *before* squaring (eq. 4). The
fc term of each sample is weighted by the mean of its map (eq. 5).

Augmentations (``num_augs`` per view, 4 in the paper; no un-augmented copy for CLIP)
    RandomPerspective(distortion 0.5, fill 0) then RandomResizedCrop(R, scale exactly 0.8, ratio 1),
    then CLIP normalisation. The parameters are drawn from a seeded ``torch.Generator`` (continuous
    versions of torchvision's distributions) and applied as ONE ``grid_sample`` warp (perspective
    homography composed with the crop) to the curve render, the target and the weight map alike,
    so they stay aligned; the warp is differentiable w.r.t. the curve render. The images' fill is 0
    (black, as torchvision's ``fill=0`` on RGB); the weight map's fill is its base value, so a map
    without keypoints stays the constant base.

LPIPS (``lpips_weight > 0``)
    ``lpips`` (VGG for optimisation) on 1 + num_augs pairs at ``lpips_res`` (224): the un-augmented
    resized pair plus the same augmentations as CLIP (same parameters, warped straight to 224^2),
    inputs mapped to [-1, 1] (lpips' own ImageNet scaling layer does the rest). Plain LPIPS mean
    (the authors' robust wrapper is not used). Not weighted by the keypoint map.
"""

from __future__ import annotations


from collections import OrderedDict
from typing import Sequence

import torch
import torch.nn.functional as F

from .augment import aug_grid, resize, sample_aug_params, warp

__all__ = ["layer_weight_maps", "SemanticLoss"]


def layer_weight_maps(weight: torch.Tensor, sizes: Sequence[tuple[int, int]]) -> list[torch.Tensor]:
    """Resample (B, 1, H, W) weight maps bilinearly (antialiased) to each layer's (h, w)."""
    out = []
    for hw in sizes:
        hw = tuple(int(s) for s in hw)
        if tuple(weight.shape[-2:]) == hw:
            out.append(weight)
        else:
            out.append(F.interpolate(weight, size=hw, mode="bilinear", align_corners=False, antialias=True))
    return out



# --------------------------------------------------------------------------------------------------
# The loss
# --------------------------------------------------------------------------------------------------
class SemanticLoss:
    """CLIP semantic / localized keypoint loss; implements the project's ``ImageLoss`` protocol.

    Args:
        encoder: a :class:`~pipeline.models.clip.ClipEncoder` (frozen).
        targets: (N, 3, H, W) RGB in [0, 1], white background, one per training view.
        layer_weights: weight per activation of the encoder (missing trailing entries are 0).
        fc_weight: lambda_fc.
        fc_distance: ``'cosine'`` (1 - cos) or ``'mse'`` (mean squared difference).
        num_augs: augmentations per view (0 = the resized image only).
        weight_maps: (N, 1, H', W') keypoint weight maps (:func:`pipeline.keypoints.maps.keypoint_weight_maps`) or None
            (unweighted, eq. 2).
        lpips_weight: lambda_lpips; > 0 needs ``lpips_model`` (:func:`pipeline.models.lpips.build_lpips`).
        seed: seed of the augmentation generator.
        cache_targets: opt-in speed-up: every view gets a FIXED pool of ``num_augs`` augmentations
            (drawn from ``(seed, view)``), whose target activations / embeddings are computed once
            and cached (LRU, at most ``cache_max_mb``). This trades augmentation diversity for
            skipping the target's forward pass.
        lpips_res: side at which LPIPS compares images.
        cache_max_mb: memory bound of the target cache (least recently used views are dropped).
        weight_base: the maps' base value, used as their fill outside a warped image (None = the
            smallest map value).

    Calling it with ``ink (B, 1, H, W)`` (1 = black line) and ``view_ids (B,)`` returns
    ``(loss, {"sem_conv", "sem_fc", "lpips", "sem_total"})``.
    """

    uses_points = False

    def __init__(self, encoder, targets: torch.Tensor, *, layer_weights: Sequence[float] = (0, 0, 1, 1, 0),
                 fc_weight: float = 0.1, fc_distance: str = "cosine", num_augs: int = 4,
                 weight_maps: torch.Tensor | None = None, lpips_weight: float = 0.0, lpips_model=None,
                 seed: int = 0, cache_targets: bool = False, lpips_res: int = 224,
                 cache_max_mb: float = 4096.0, weight_base: float | None = None) -> None:
        if encoder is None:
            raise ValueError("SemanticLoss needs a CLIP encoder (encoder mode 'lines' uses the line loss)")
        if targets.ndim != 4 or targets.shape[1] != 3:
            raise ValueError(f"targets must be (N, 3, H, W) RGB, got {tuple(targets.shape)}")
        n_layers = len(encoder.layer_names)
        lw = [float(w) for w in layer_weights]
        if len(lw) > n_layers:
            raise ValueError(f"{len(lw)} layer weights for {n_layers} activations of {encoder.name}")
        if fc_distance not in ("cosine", "mse"):
            raise ValueError(f"fc_distance must be 'cosine' or 'mse', got '{fc_distance}'")
        if lpips_weight > 0 and lpips_model is None:
            raise ValueError("lpips_weight > 0 needs an lpips_model (see build_lpips)")
        if weight_maps is not None and (weight_maps.ndim != 4 or weight_maps.shape[0] != targets.shape[0]
                                        or weight_maps.shape[1] != 1):
            raise ValueError(f"weight_maps must be (N={targets.shape[0]}, 1, H, W), got {tuple(weight_maps.shape)}")
        self.encoder = encoder
        self.device = encoder.device
        self.targets = targets.float().to(self.device)  # on the encoder's device once, not per step
        self.n_views = int(targets.shape[0])
        self.layers = [(i, w) for i, w in enumerate(lw) if w != 0.0]
        self.fc_weight = float(fc_weight)
        self.fc_distance = fc_distance
        self.num_augs = int(num_augs)
        self.weight_maps = None if weight_maps is None else weight_maps.float().to(self.device)
        if weight_base is None:
            weight_base = 1.0 if weight_maps is None else float(weight_maps.amin())
        self.map_fill = float(weight_base)  # weight of the area a warp brings in from outside
        self.lpips_weight = float(lpips_weight)
        self.lpips_model = lpips_model.to(self.device) if self.lpips_weight > 0 else None
        self.lpips_res = int(lpips_res)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.cache_targets = bool(cache_targets)
        self.cache_max_bytes = float(cache_max_mb) * 2 ** 20
        self._cache: OrderedDict[int, dict] = OrderedDict()
        self._cache_bytes = 0
        self.label = encoder.label

    # -- state ------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The augmentation generator state (for an exact resume)."""
        return {"generator": self.generator.get_state(), "seed": self.seed}

    def load_state_dict(self, d: dict) -> None:
        self.generator.set_state(d["generator"])

    # -- helpers ----------------------------------------------------------------------------------
    def _params(self, view_ids: torch.Tensor) -> torch.Tensor:
        A = self.num_augs
        if not self.cache_targets:
            return sample_aug_params(len(view_ids) * A, self.generator)
        out = []
        for v in view_ids.tolist():
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + 7919 * int(v) + 1)
            out.append(sample_aug_params(A, g))
        return torch.cat(out)

    def _augment(self, img: torch.Tensor, grid: torch.Tensor | None, res: int, fill: float = 0.0) -> torch.Tensor:
        """(B, C, h, w) -> (B * A, C, res, res): resize, repeat per augmentation, warp."""
        img = resize(img, res)
        if grid is None:
            return img
        img = img.repeat_interleave(self.num_augs, dim=0)
        return warp(img, grid, fill)

    def _encode(self, rgb: torch.Tensor) -> tuple[list[torch.Tensor | None], torch.Tensor]:
        acts, emb = self.encoder(self.encoder.normalize(rgb))
        keep = {i for i, _ in self.layers}
        return [a if i in keep else None for i, a in enumerate(acts)], emb

    def _target_features(self, view_ids: torch.Tensor, grid: torch.Tensor | None):
        """Target activations / embeddings (no grad), from the cache where enabled."""
        R = self.encoder.input_res
        if not self.cache_targets:
            with torch.no_grad():
                tgt = self._augment(self.targets[view_ids].to(self.device), grid, R)
                return self._encode(tgt)
        A = max(self.num_augs, 1)
        vids = view_ids.tolist()
        missing = list(dict.fromkeys(v for v in vids if v not in self._cache))
        if missing:
            mv = torch.tensor(missing, dtype=torch.long)
            sub = None if grid is None else aug_grid(self._params(mv).to(self.device), R)
            with torch.no_grad():
                tgt = self._augment(self.targets[mv].to(self.device), sub, R)
                acts, emb = self._encode(tgt)
            for k, v in enumerate(missing):
                sl = slice(k * A, (k + 1) * A)
                entry = {"acts": [None if a is None else a[sl].clone() for a in acts], "emb": emb[sl].clone()}
                nbytes = sum(a.numel() * a.element_size() for a in entry["acts"] if a is not None)
                nbytes += entry["emb"].numel() * entry["emb"].element_size()
                entry["bytes"] = nbytes
                self._cache[v] = entry
                self._cache_bytes += nbytes
        for v in vids:
            self._cache.move_to_end(v)
        entries = [self._cache[v] for v in vids]
        acts = [None if a is None else torch.cat([e["acts"][l] for e in entries]) for l, a in enumerate(entries[0]["acts"])]
        emb = torch.cat([e["emb"] for e in entries])
        while self._cache_bytes > self.cache_max_bytes and len(self._cache) > len(set(vids)):
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= old["bytes"]
        return acts, emb

    # -- the loss ---------------------------------------------------------------------------------
    def _check(self, ink: torch.Tensor, view_ids) -> torch.Tensor:
        if ink.ndim != 4 or ink.shape[1] != 1:
            raise ValueError(f"ink must be (B, 1, H, W), got {tuple(ink.shape)}")
        view_ids = torch.as_tensor(view_ids, dtype=torch.long).reshape(-1).cpu()
        B = ink.shape[0]
        if view_ids.numel() != B:
            raise ValueError(f"{view_ids.numel()} view ids for {B} images")
        if B and (int(view_ids.min()) < 0 or int(view_ids.max()) >= self.n_views):
            raise ValueError(f"view ids must be in [0, {self.n_views}), got {view_ids.tolist()}")
        return view_ids

    def _views(self, ink: torch.Tensor, view_ids: torch.Tensor):
        """The augmented curve renders and weight maps, and the shared warp (consumes the generator)."""
        R = self.encoder.input_res
        params = self._params(view_ids) if self.num_augs > 0 else None
        grid = None if params is None else aug_grid(params.to(self.device), R)
        curve = (1.0 - ink.to(self.device)).expand(-1, 3, -1, -1)
        cur = self._augment(curve, grid, R)
        wmap = None
        if self.weight_maps is not None:
            wmap = self._augment(self.weight_maps[view_ids].to(self.device), grid, R, fill=self.map_fill)
        return curve, cur, wmap, params, grid

    def augment(self, ink: torch.Tensor, view_ids) -> dict[str, torch.Tensor | None]:
        """What the encoder sees for one call (for tests and debugging; advances the generator like
        a loss call): ``curve`` and ``target`` (B * A, 3, R, R) RGB in [0, 1] before CLIP
        normalisation, ``weight`` (B * A, 1, R, R) or None, ``params`` (B * A, 10) or None."""
        view_ids = self._check(ink, view_ids)
        _, cur, wmap, params, grid = self._views(ink, view_ids)
        with torch.no_grad():
            tgt = self._augment(self.targets[view_ids].to(self.device), grid, self.encoder.input_res)
        return {"curve": cur, "target": tgt, "weight": wmap, "params": params}

    def __call__(self, ink: torch.Tensor, view_ids: torch.Tensor, uv: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, float]]:
        view_ids = self._check(ink, view_ids)
        R = self.encoder.input_res
        A = self.num_augs
        curve, cur, wmap, params, grid = self._views(ink, view_ids)
        acts_x, emb_x = self._encode(cur)
        acts_y, emb_y = self._target_features(view_ids, grid)

        conv = torch.zeros((), device=self.device)
        if self.layers:
            sizes = [tuple(acts_x[i].shape[-2:]) for i, _ in self.layers]
            wl = layer_weight_maps(wmap, sizes) if wmap is not None else [None] * len(sizes)
            for (i, w), m in zip(self.layers, wl):
                d = acts_x[i] - acts_y[i]
                if m is not None:
                    d = d * m  # eq. 4: weight the difference, then square
                conv = conv + w * d.pow(2).mean()

        if self.fc_distance == "cosine":
            dist = 1.0 - F.cosine_similarity(emb_x, emb_y, dim=-1)
        else:
            dist = (emb_x - emb_y).pow(2).mean(-1)
        if wmap is not None:
            dist = dist * wmap.mean(dim=(1, 2, 3))  # eq. 5: mean-pooled weight per sample
        fc = dist.mean()
        total = conv + self.fc_weight * fc

        lp = torch.zeros((), device=self.device)
        if self.lpips_model is not None:
            Lr = self.lpips_res
            tgt = self.targets[view_ids].to(self.device)
            xs, ys = [resize(curve, Lr)], [resize(tgt, Lr)]
            if grid is not None:
                g2 = aug_grid(params.to(self.device), Lr)
                xs.append(warp(resize(curve, R).repeat_interleave(A, 0), g2))
                ys.append(warp(resize(tgt, R).repeat_interleave(A, 0), g2))
            x = torch.cat(xs) * 2.0 - 1.0
            y = torch.cat(ys) * 2.0 - 1.0
            lp = self.lpips_model(x, y).mean()
            total = total + self.lpips_weight * lp

        info = {"sem_conv": float(conv.detach()), "sem_fc": float(fc.detach()), "lpips": float(lp.detach()),
                "sem_total": float(total.detach())}
        return total, info
