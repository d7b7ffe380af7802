"""The neural SDF Phi of the adherence term: an MLP on Gaussian Fourier features (paper: "neural SDF").

Network (the authors' ``SDF(positional=True)``): ``gamma(x) = [x, sin(2 pi x B), cos(2 pi x B)]`` with
``B`` a (3, n_features) matrix of N(0, scale^2) entries, then ``layers`` hidden Linear + ReLU of width
``hidden`` and a Linear to one value. Unlike the authors' code (official-code.md section 3), ``B`` is a
registered *buffer*, so it is in the state dict and a saved model reloads exactly, in any process.

Training (:func:`fit_sdf`): a fixed pool of points, mostly near the surface (surface samples plus
Gaussian offsets at ``near_sigmas``) and ``uniform_fraction`` of them uniform in the cube [-1.1, 1.1]^3,
whose target distances come from open3d once (signed for a mesh closed after welding by position,
unsigned otherwise: :func:`pipeline.geometry.distance.distance_kind`); L1 loss, Adam, cosine decay.
The fit error is ``mean |Phi - true|`` on held-out points within ``eval_band`` of the surface.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from ..checks import check_shape

__all__ = ["FourierFeatures", "SDFNet", "save_sdf", "load_sdf", "training_points", "band_points", "fit_sdf",
           "fit_error", "predict"]


class FourierFeatures(nn.Module):
    """``x (..., 3) -> [x, sin(2 pi x B), cos(2 pi x B)] (..., 3 + 2 n)``; ``B`` is a buffer (saved)."""

    def __init__(self, n_features: int = 256, scale: float = 5.0, *, generator: torch.Generator | None = None
                 ) -> None:
        super().__init__()
        B = torch.randn(3, int(n_features), generator=generator, dtype=torch.float32) * float(scale)
        B = B[:, torch.argsort(B.norm(dim=0))]  # columns by frequency, as the authors sort them
        self.register_buffer("B", B)

    @property
    def out_dim(self) -> int:
        return 3 + 2 * int(self.B.shape[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (2.0 * math.pi) * (x @ self.B.to(x.dtype))
        return torch.cat([x, torch.sin(z), torch.cos(z)], dim=-1)


class SDFNet(nn.Module):
    """Phi: (..., 3) points in the normalised frame -> (...) distances.

    Args:
        n_features, scale: the Fourier features (authors: 256, 5).
        hidden, layers: width and number of the ReLU hidden layers (authors: 515, 3).
        kind: ``"signed"`` or ``"unsigned"`` (what the targets were; stored with the model).
        seed: seeds ``B`` and the initial weights.
    """

    def __init__(self, n_features: int = 256, scale: float = 5.0, hidden: int = 515, layers: int = 3, *,
                 kind: str = "signed", seed: int = 0) -> None:
        super().__init__()
        if kind not in ("signed", "unsigned"):
            raise ValueError(f"kind must be signed or unsigned, got {kind!r}")
        self.hparams = {"n_features": int(n_features), "scale": float(scale), "hidden": int(hidden),
                        "layers": int(layers), "kind": kind}
        gen = torch.Generator().manual_seed(int(seed))
        self.features = FourierFeatures(n_features, scale, generator=gen)
        dims = [self.features.out_dim] + [int(hidden)] * int(layers)
        mods: list[nn.Module] = []
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed) + 1)
            for a, b in zip(dims, dims[1:]):
                mods += [nn.Linear(a, b), nn.ReLU()]
            mods.append(nn.Linear(dims[-1], 1))
        self.mlp = nn.Sequential(*mods)

    @property
    def kind(self) -> str:
        return self.hparams["kind"]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.features(x)).squeeze(-1)


def save_sdf(path: str | Path, model: SDFNet, meta: dict[str, Any] | None = None) -> None:
    """Write the model (hyperparameters + state dict, the Fourier matrix included) atomically."""
    from ..io.atomic import atomic_open

    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with atomic_open(Path(path), "wb") as f:
        torch.save({"format": "wir3d-sdf", "version": 1, "hparams": dict(model.hparams), "state_dict": state,
                    "meta": dict(meta or {})}, f)


def load_sdf(path: str | Path, device: str | torch.device = "cpu") -> SDFNet:
    """A model written by :func:`save_sdf`, frozen, in eval mode, on ``device``."""
    d = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(d, dict) or d.get("format") != "wir3d-sdf":
        raise ValueError(f"{path} is not a WIR3D SDF model")
    h = d["hparams"]
    model = SDFNet(h["n_features"], h["scale"], h["hidden"], h["layers"], kind=h["kind"])
    model.load_state_dict(d["state_dict"])
    for p in model.parameters():
        p.requires_grad_(False)
    return model.eval().to(device)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True).clip(1e-12)


def training_points(vertices, faces, n: int, near_sigmas, uniform_fraction: float, seed: int) -> np.ndarray:
    """(n, 3) float32: surface samples plus N(0, sigma^2) offsets (equal shares per sigma) and
    ``uniform_fraction * n`` points uniform in [-1.1, 1.1]^3."""
    from ..geometry.sampling import sample_surface

    rng = np.random.default_rng(seed)
    n_uni = int(round(n * float(uniform_fraction)))
    n_near = n - n_uni
    surf = sample_surface(vertices, faces, n=max(n_near, 1), seed=seed)[:n_near]
    sig = np.repeat(np.asarray(near_sigmas, dtype=np.float64), -(-n_near // len(near_sigmas)))[:n_near]
    near = surf + rng.normal(size=(n_near, 3)) * sig[:, None]
    uni = rng.uniform(-1.1, 1.1, size=(n_uni, 3))
    return np.concatenate([near, uni]).astype(np.float32)


def band_points(vertices, faces, n: int, band: float, seed: int) -> np.ndarray:
    """(n, 3) float32 held-out points within ``band`` of the surface: surface samples moved by a random
    direction times a uniform length in [0, band] (so their distance to the surface is at most ``band``)."""
    from ..geometry.sampling import sample_surface

    rng = np.random.default_rng(seed)
    surf = sample_surface(vertices, faces, n=n, seed=seed)
    return (surf + _unit(rng, n) * rng.uniform(0.0, band, size=(n, 1))).astype(np.float32)


@torch.no_grad()
def fit_error(model: SDFNet, points: np.ndarray, truth: np.ndarray, device: str | torch.device = "cpu") -> float:
    """``mean |Phi(points) - truth|``."""
    check_shape(points, ["N", "3"], "points")
    pred = predict(model, points, device)
    return float(np.mean(np.abs(pred - np.asarray(truth, dtype=np.float64))))


@torch.no_grad()
def predict(model: SDFNet, points: np.ndarray, device: str | torch.device = "cpu", chunk: int = 65536) -> np.ndarray:
    """Phi at (N, 3) points, float64 numpy."""
    dev = torch.device(device)
    out = [model(torch.as_tensor(points[i:i + chunk], dtype=torch.float32, device=dev)).double().cpu()
           for i in range(0, len(points), chunk)]
    return torch.cat(out).numpy() if out else np.zeros(0)


def fit_sdf(vertices, faces, distance, *, n_features: int = 256, scale: float = 5.0, hidden: int = 515,
            layers: int = 3, steps: int = 20000, batch: int = 1024, lr: float = 1e-3, train_points: int = 500000,
            near_sigmas=(0.005, 0.02, 0.08), uniform_fraction: float = 0.1, eval_points: int = 10000,
            eval_band: float = 0.05, seed: int = 0, device: str | torch.device = "cpu",
            progress: Callable[[int, int, float], None] | None = None) -> tuple[SDFNet, dict[str, Any]]:
    """Fit Phi to ``distance`` (a :class:`~pipeline.geometry.distance.MeshDistance`; its ``kind`` says
    signed or unsigned). Returns the frozen model and its meta (kind, seconds, fit error, sizes).

    Random numbers come from CPU generators seeded with ``seed`` (the same pool, batches and initial
    weights on every device).
    """
    dev = torch.device(device)
    t0 = time.perf_counter()
    pts = training_points(vertices, faces, train_points, near_sigmas, uniform_fraction, seed)
    tgt = distance.field(pts).astype(np.float32)
    ev_pts = band_points(vertices, faces, eval_points, eval_band, seed + 7_919)
    ev_tgt = distance.field(ev_pts)
    t_data = time.perf_counter() - t0
    model = SDFNet(n_features, scale, hidden, layers, kind=distance.kind, seed=seed).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(steps), 1), eta_min=lr * 0.01)
    X = torch.from_numpy(pts).to(dev)
    Y = torch.from_numpy(tgt).to(dev)
    gen = torch.Generator().manual_seed(int(seed) + 104_729)
    model.train()
    last = float("nan")
    for it in range(int(steps)):
        idx = torch.randint(0, len(X), (int(batch),), generator=gen).to(dev)
        loss = (model(X[idx]) - Y[idx]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if progress is not None and ((it + 1) % 200 == 0 or it + 1 == steps):
            last = float(loss.detach())
            progress(it + 1, int(steps), last)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    t_fit = time.perf_counter() - t0 - t_data
    err = fit_error(model, ev_pts, ev_tgt, dev)
    meta = {"kind": distance.kind, "fit_error": err, "eval_points": int(eval_points), "eval_band": float(eval_band),
            "train_points": int(train_points), "steps": int(steps), "batch": int(batch),
            "parameters": int(sum(p.numel() for p in model.parameters())), "hparams": dict(model.hparams),
            "data_seconds": round(t_data, 3), "train_seconds": round(t_fit, 3),
            "seconds": round(time.perf_counter() - t0, 3), "device": dev.type,
            "final_batch_loss": None if math.isnan(last) else last}
    return model, meta
