"""The optimisation loop of one stage (stage I and stage II share it).

Per iteration: pick the next training view(s) (each view once per epoch, seeded permutation), sample the
3D curves, project the samples with the camera, rasterize them, and descend the image loss plus the
view (NDC) regulariser, the surface-adherence term and the optional priors (length, bending, fold, 3D
evidence attraction, 3D coverage of a fixed subset of the surface samples), with Adam. With a precision
guard (``coverage_floor``, :mod:`pipeline.optimize.guard`) the coverage weight is adjusted at every
validation: halved towards 0 while the curves' line precision on the training views is below the floor,
doubled (up to ``w_coverage_max``) while it is above and coverage misses its target, so strokes leave the
lines for coverage only as far as precision allows.

Curves whose length stays below ``prune_length`` for ``prune_patience`` iterations are *dead* and dropped,
as the authors' code does (a stage may end with fewer curves than its budget). Re-initialising them where
coverage was worst never fired on the eight quality meshes and left the tree (``benchmarks/results/
ablation-cpu.md``).

The result is the best curve set by the loss on a fixed set of validation views evaluated every
``val_every`` iterations (not the noisy single-iteration loss); with the guard, sets that meet the precision
floor come first, scored with coverage at ``w_coverage_max``, the others without coverage. Everything runs
on ``StageInputs.device`` (curves, projection, rasterizer, the loss, which the caller put there); the random
numbers come from CPU generators, so a CUDA run draws the same views and samples as a CPU run. Every
``checkpoint_every`` iterations the whole state (curves, Adam, RNG states, pruning counters, best-so-far)
is written atomically (on the CPU), so a killed stage resumes where it stopped and ends with exactly the
curves of an uninterrupted run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..config.schema import StageConfig
from ..evidence.select import line_support as sample_line_support
from ..geometry.curves import evaluate, lengths
from ..geometry.cameras import Camera, project
from ..geometry.distance import MeshDistance
from ..losses.base import ImageLoss
from ..losses.regularizers import bending_prior, coverage_term, fold_prior, length_prior, ndc_loss
from ..raster import rasterize_polylines
from . import guard
from .checkpoint import CKPT_VERSION, load_checkpoint, save_checkpoint
from .schedule import validation_views, view_schedule

__all__ = ["StageInputs", "StageResult", "optimize_stage"]


@dataclass
class StageInputs:
    """What a stage optimises against.

    Attributes:
        cameras: the V training cameras (one resolution R for all).
        loss: image loss holding one target per training view (ImageLoss protocol).
        init: (n, 4, 3) initial curves (optimised).
        surface_points: (P, 3) surface samples (a fixed subset of them is the coverage term's).
        mesh: exact distance to the mesh for the adherence term (None disables it).
        frozen: (M, 4, 3) curves drawn but not optimised (stage II: the stage-I curves).
        width: stroke width in pixels at resolution R.
        evidence: 3D line-evidence attraction ``evidence(samples (n, S, 3), frozen samples | None) -> scalar``
            (see :class:`pipeline.losses.evidence.EvidenceAttraction`) or None.
        device: where the optimisation runs (the loss must be there too); results come back on the CPU.
        guard_lines: (V, R, R) line ink of the training views (their Freestyle renders; > 0.5 is a line, bool
            works too), for the precision guard of the coverage term (``coverage_floor``); None: no guard.
    """

    cameras: list[Camera]
    loss: ImageLoss
    init: torch.Tensor
    surface_points: np.ndarray
    mesh: MeshDistance | None = None
    frozen: torch.Tensor | None = None
    width: float = 1.3
    evidence: Callable | None = None
    device: torch.device | str = "cpu"
    guard_lines: torch.Tensor | np.ndarray | None = None


@dataclass
class StageResult:
    curves: torch.Tensor               # (K, 4, 3) best live curves of this stage
    best_iter: int
    best_val: float
    iterations: int
    history: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    resumed_from: int = 0


class _Stage:
    def __init__(self, inp: StageInputs, cfg: StageConfig, seed: int) -> None:
        self.inp, self.cfg, self.seed = inp, cfg, int(seed)
        self.res = inp.cameras[0].res
        self.dev = dev = torch.device(inp.device)
        self.frozen = (inp.frozen.detach().float().to(dev) if inp.frozen is not None and len(inp.frozen)
                       else torch.zeros(0, 4, 3, device=dev))
        self.params = torch.nn.Parameter(inp.init.detach().float().clone().to(dev))
        self.opt = torch.optim.Adam([self.params], lr=cfg.lr)
        self.gen = torch.Generator().manual_seed(self.seed + 104729)
        n = len(self.params)
        self.short = torch.zeros(n, dtype=torch.long, device=dev)
        self.alive = torch.ones(n, dtype=torch.bool, device=dev)
        self.t_render = torch.linspace(0.0, 1.0, cfg.samples_per_curve, device=dev)
        sp = torch.as_tensor(np.asarray(inp.surface_points), dtype=torch.float32)
        self.cover_points = sp[:: max(1, len(sp) // max(1, cfg.coverage_points))].to(dev)  # fixed subset
        self.val_views = validation_views(len(inp.cameras), cfg.n_val_views)
        self.loss_state0 = _loss_state(inp.loss)
        self.best = (self.params.detach().clone(), self.alive.clone())
        self.best_val = float("inf")
        self.best_rank = 1 << 30
        self.best_iter = -1
        self.history: list[dict] = []
        self.it = 0
        self.w_cov = float(cfg.w_coverage)
        self.near = self._guard_maps()
        self.spare: torch.Tensor | None = None   # (n,) share of each curve's coverage pull (coverage_spare_lines)
        if self.near is not None:  # the guard starts the coverage term only on curves that are on lines
            self.w_cov = float(cfg.w_coverage) if self.guard_precision() >= cfg.coverage_floor else 0.0
            self.update_spare()

    # -- the precision guard of the coverage term (pipeline/optimize/guard.py) --------------------
    def _guard_maps(self) -> torch.Tensor | None:
        """(V, R, R) line neighbourhoods of all training views (the 8 validation views alone missed the
        novel-view precision by up to 0.03), or None without the guard."""
        cfg, lines = self.cfg, self.inp.guard_lines
        if cfg.coverage_floor <= 0 or cfg.w_coverage <= 0 or lines is None:
            return None
        return guard.near_maps(lines, self.res, cfg.coverage_floor_px, self.dev, views=len(self.inp.cameras))

    def _drawn(self) -> tuple[torch.Tensor, torch.Tensor]:
        mask = torch.cat([torch.ones(len(self.frozen), dtype=torch.bool, device=self.dev), self.alive])
        return torch.cat([self.frozen, self.params.detach()], dim=0), mask

    def guard_precision(self) -> float:
        """Line precision of all live and frozen curves on the training views."""
        return guard.line_precision(*self._drawn(), self.t_render, self.inp.cameras, self.near, self.inp.width)

    def line_support(self) -> torch.Tensor:
        """(n,) share of each live curve's samples (over all training views) on the line neighbourhoods."""
        samples = evaluate(self.params.detach().double(), self.t_render.double()).cpu().numpy()
        sup = sample_line_support(samples, self.inp.cameras, near=self.near.cpu().numpy())
        return torch.as_tensor(sup, dtype=torch.float32, device=self.dev)

    def update_spare(self) -> None:
        if self.near is not None and self.cfg.coverage_spare_lines:
            self.spare = 1.0 - self.line_support()

    def guard_measure(self) -> dict[str, float]:
        """The guard's precision and the coverage term of the current curves."""
        curves, mask = self._drawn()
        with torch.no_grad():
            cov = coverage_term(self.cover_points, evaluate(curves[mask], self.t_render).reshape(-1, 3),
                                self.cfg.cover_cap)
        return {"guard_precision": self.guard_precision(), "guard_coverage": float(cov)}

    def checkpoint_score(self) -> tuple[tuple[int, float], dict]:
        """How good the current curves are, lower is better, and what was measured.

        Without the guard: (0, validation loss). With it, curve sets that meet the precision floor come first,
        scored with the coverage term at its largest weight (they may trade lines for coverage); the others
        are scored without the coverage term (they may not)."""
        if self.near is None:
            val = self.validate()
            return (0, val), {"val": val}
        g = self.guard_measure()
        ok = g["guard_precision"] >= self.cfg.coverage_floor
        val = self.validate(guard.top_weight(self.cfg) if ok else 0.0)
        return (0 if ok else 1, val), {"val": val, **g}

    # -- one forward pass ----------------------------------------------------------------------
    def objective(self, curves: torch.Tensor, alive: torch.Tensor, views: list[int],
                  adherence_t: torch.Tensor | None, w_coverage: float | None = None
                  ) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.cfg
        w_cov = self.w_cov if w_coverage is None else float(w_coverage)
        allc = torch.cat([self.frozen, curves], dim=0)
        mask = torch.cat([torch.ones(len(self.frozen), dtype=torch.bool, device=self.dev), alive])
        pts = evaluate(allc, self.t_render)                               # (Ca, S, 3)
        cams = [self.inp.cameras[v] for v in views]
        uv, _ = project(pts, cams)                                          # (B, Ca, S, 2)
        ink = rasterize_polylines(uv, self.res, self.inp.width, curve_mask=mask)
        vids = torch.tensor(views, dtype=torch.long)
        loss = self.inp.loss
        if getattr(loss, "uses_points", False):
            img, parts = loss(ink, vids, uv[:, mask].reshape(len(views), -1, 2))
        else:
            img, parts = loss(ink, vids)
        total = img
        parts = dict(parts)
        parts["image"] = float(img.detach())
        new_uv = uv[:, len(self.frozen):][:, alive]
        if cfg.w_ndc > 0 and new_uv.numel():
            nd = ndc_loss(new_uv, self.res, cfg.ndc_reduction)
            parts["ndc"] = float(nd.detach())
            total = total + cfg.w_ndc * nd
        if cfg.w_adherence > 0 and self.inp.mesh is not None and alive.any():
            t = adherence_t if adherence_t is not None else self.t_render
            d = self.inp.mesh(evaluate(curves[alive], t)).mean()
            parts["adherence"] = float(d.detach())
            total = total + cfg.w_adherence * d
        if cfg.w_length > 0 and alive.any():
            lp = length_prior(lengths(curves[alive], 32), cfg.min_length)
            parts["length"] = float(lp.detach())
            total = total + cfg.w_length * lp
        if cfg.w_smooth > 0 and alive.any():
            bp = bending_prior(curves[alive])
            parts["bending"] = float(bp.detach())
            total = total + cfg.w_smooth * bp
        if cfg.w_fold > 0 and alive.any():
            fp = fold_prior(curves[alive], cfg.fold_max_ratio)
            parts["fold"] = float(fp.detach())
            total = total + cfg.w_fold * fp
        if cfg.w_evidence > 0 and self.inp.evidence is not None and alive.any():
            t = adherence_t if adherence_t is not None else self.t_render
            ev = self.inp.evidence(evaluate(curves[alive], t), evaluate(self.frozen, t) if len(self.frozen) else None)
            parts["evidence"] = float(ev.detach())
            total = total + cfg.w_evidence * ev
        if w_cov > 0 and alive.any():
            cp = pts
            if self.spare is not None:  # same values, each curve's pull scaled
                nf, w = len(self.frozen), self.spare.to(pts.dtype)[:, None, None]
                live = pts[nf:]
                cp = torch.cat([pts[:nf], live * w + live.detach() * (1.0 - w)])
            cv = coverage_term(self.cover_points, cp[mask].reshape(-1, 3), cfg.cover_cap)
            parts["coverage"] = float(cv.detach())
            total = total + w_cov * torch.relu(cv - cfg.coverage_target)
        parts["total"] = float(total.detach())
        return total, parts

    def validate(self, w_coverage: float | None = None) -> float:
        """Mean objective on the validation views, the coverage term at ``w_coverage`` (default: the
        configured weight, not the guard's current one, so that validations stay comparable)."""
        loss = self.inp.loss
        saved = _loss_state(loss)
        _load_loss_state(loss, self.loss_state0)
        w = self.cfg.w_coverage if w_coverage is None else w_coverage
        with torch.no_grad():
            vals = [float(self.objective(self.params, self.alive, [v], None, w)[0]) for v in self.val_views]
        _load_loss_state(loss, saved)
        return float(np.mean(vals))

    # -- pruning -------------------------------------------------------------------------------
    def prune(self) -> None:
        """Curves shorter than ``prune_length`` for more than ``prune_patience`` iterations are dead: dropped."""
        cfg = self.cfg
        with torch.no_grad():
            lens = lengths(self.params, 32)
        short = (lens < cfg.prune_length) & self.alive
        self.short = torch.where(short, self.short + 1, torch.zeros_like(self.short))
        dead = self.short > cfg.prune_patience
        self.alive &= ~dead
        self.short[dead] = 0

    # -- checkpoints ---------------------------------------------------------------------------
    def state(self) -> dict:
        """The resumable state, every tensor on the CPU (a checkpoint loads on any device)."""
        return {"version": CKPT_VERSION, "it": self.it, "params": self.params.detach().cpu().clone(),
                "opt": _cpu(self.opt.state_dict()), "gen": self.gen.get_state(), "short": self.short.cpu(),
                "alive": self.alive.cpu(), "best": _cpu(self.best), "best_val": self.best_val,
                "best_iter": self.best_iter, "history": self.history,
                "w_cov": self.w_cov, "best_rank": self.best_rank,
                "spare": None if self.spare is None else self.spare.cpu().clone(),
                "loss_state": _loss_state(self.inp.loss), "torch_rng": torch.get_rng_state()}

    def load(self, s: dict) -> None:
        self.it = int(s["it"])
        with torch.no_grad():
            self.params.copy_(s["params"])
        self.opt.load_state_dict(s["opt"])  # Adam moves its moments to the parameter's device
        self.gen.set_state(s["gen"])
        self.short, self.alive = s["short"].to(self.dev), s["alive"].to(self.dev)
        self.best = tuple(t.to(self.dev) for t in s["best"])
        self.best_val, self.best_iter = float(s["best_val"]), int(s["best_iter"])
        self.history = list(s["history"])
        self.w_cov, self.best_rank = float(s["w_cov"]), int(s["best_rank"])
        self.spare = None if s["spare"] is None else s["spare"].to(self.dev)
        _load_loss_state(self.inp.loss, s["loss_state"])
        torch.set_rng_state(s["torch_rng"])


def _cpu(obj):
    """``obj`` with every tensor inside (dicts, lists, tuples) copied to the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, dict):
        return {k: _cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_cpu(v) for v in obj)
    return obj


def _loss_state(loss: object) -> dict:
    fn = getattr(loss, "state_dict", None)
    return fn() if callable(fn) else {}


def _load_loss_state(loss: object, state: dict) -> None:
    fn = getattr(loss, "load_state_dict", None)
    if callable(fn):
        fn(state)


def optimize_stage(inp: StageInputs, cfg: StageConfig, *, seed: int, checkpoint: str | Path | None = None,
                   signature: str = "", progress: Callable[[int, int, dict], None] | None = None,
                   show_bar: bool = True, desc: str = "stage") -> StageResult:
    """Optimise ``inp.init`` against ``inp.loss``; see the module docstring.

    Args:
        inp: cameras, loss, initial/frozen curves, surface samples, mesh distance.
        cfg: the stage's configuration.
        seed: seeds view order and adherence samples.
        checkpoint: file for resumable state (resumed if it exists and ``signature`` matches).
        signature: identifies the inputs/config a checkpoint belongs to.
        progress: called as ``progress(it, total, parts)`` every few iterations.

    Returns:
        :class:`StageResult` with the best live curves (K, 4, 3).
    """
    if len(inp.cameras) == 0:
        raise ValueError("a stage needs at least one training view")
    if inp.init.ndim != 3 or inp.init.shape[1:] != (4, 3):
        raise ValueError(f"init must be (n, 4, 3), got {tuple(inp.init.shape)}")
    st = _Stage(inp, cfg, seed)
    ckpt = Path(checkpoint) if checkpoint else None
    resumed_from = 0
    if ckpt is not None and ckpt.is_file():
        saved = load_checkpoint(ckpt)
        if saved and saved.get("version") == CKPT_VERSION and saved.get("signature") == signature:
            st.load(saved["state"])
            resumed_from = st.it
    t0 = time.perf_counter()
    total_it = cfg.iterations
    bar = None
    if show_bar:
        from tqdm import tqdm

        # disable=None: a bar on a terminal, silence in logs and pipes
        bar = tqdm(total=total_it, initial=st.it, desc=desc, leave=False, dynamic_ncols=True, mininterval=1.0,
                   disable=None)
    n_views = len(inp.cameras)
    while st.it < total_it:
        views = view_schedule(st.it, n_views, cfg.views_per_iter, seed)
        t_adh = torch.rand(20, generator=st.gen).to(st.dev)
        st.opt.zero_grad(set_to_none=True)
        total, parts = st.objective(st.params, st.alive, views, t_adh)
        if total.requires_grad:  # every active term can be constant (e.g. the guard holding coverage at 0)
            total.backward()
        st.opt.step()
        st.prune()
        st.it += 1
        if st.it % cfg.val_every == 0 or st.it == total_it:
            (rank, val), measured = st.checkpoint_score()
            parts.update(measured)
            if st.near is not None:
                st.w_cov = guard.next_weight(st.w_cov, measured["guard_precision"], measured["guard_coverage"], cfg)
                st.update_spare()
                parts["w_coverage"] = st.w_cov
            st.history.append({"it": st.it, **parts})
            if (rank, val) < (st.best_rank, st.best_val):
                st.best_rank, st.best_val, st.best_iter = rank, val, st.it
                st.best = (st.params.detach().clone(), st.alive.clone())
        if ckpt is not None and (st.it % cfg.checkpoint_every == 0) and st.it < total_it:
            save_checkpoint(ckpt, {"version": CKPT_VERSION, "signature": signature, "state": st.state()})
        if bar is not None:
            bar.update(1)
            if st.it % 20 == 0:
                bar.set_postfix(loss=f"{parts['total']:.4f}")
        if progress is not None and (st.it % 50 == 0 or st.it == total_it):
            progress(st.it, total_it, parts)
    if bar is not None:
        bar.close()
    if total_it == 0:
        st.best_val = st.validate()
        st.best_iter = 0
    best_curves, best_alive = st.best
    # Curves still shorter than the pruning length (dots not yet dead for long enough) are dropped.
    keep = best_alive & (lengths(best_curves, 32) >= cfg.prune_length)
    return StageResult(curves=best_curves[keep].cpu().clone(), best_iter=st.best_iter, best_val=st.best_val,
                       iterations=total_it, history=st.history,
                       seconds=time.perf_counter() - t0, resumed_from=resumed_from)
