"""Seconds per iteration of the semantic losses (forward + backward), on this machine.

Run from the repository root::

    .venv/bin/python benchmarks/losses.py [--repeats 3] [--only stage1,stage2,...]

Random weights (``clip-random``, LPIPS ``vgg-random``): the same architectures, so the same cost as
the real checkpoints. One view per iteration; the curve image is a learnable ink image (sigmoid of a
logit tensor) at the CLIP input size; the time covers building the augmentations, the CLIP forward
of the curve (with grad) and of the target (no grad), the loss, LPIPS where used, and the backward
pass to the ink. Median over ``--repeats`` timed iterations after one warm-up iteration.

Cases
    stage1            RN101 at 224^2, 4 augs, eq. 2 (layer2 + layer3, lambda_fc 0.1, cosine).
    stage1-unfused    the same with the BatchNorms kept as separate layers (ClipEncoder(fuse_bn=False));
                      every other case folds them into the convolutions (the default).
    stage1-cached     stage1 with cache_targets=True (target features of a fixed augmentation pool).
    stage1-chlast     stage1 with channels-last convolutions.
    stage2            RN50x16 at 384^2, 4 augs, keypoint weight map (eq. 5, lambda_fc 75) + LPIPS-VGG
                      (lambda 0.1) on 5 pairs at 224^2: the un-augmented pair + the 4 augmented pairs.
    stage2-clip       stage2 without LPIPS (CLIP part only).
    stage2-cached     stage2 with cache_targets=True (CLIP targets cached; LPIPS still runs both).
    lpips5            LPIPS-VGG alone on 5 pairs at 224^2 (forward + backward to one side).

Writes ``benchmarks/results/losses.json`` (median and min times, the other processes' CPU share during
each timed iteration, thread count, device).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.models.clip import ClipEncoder, _random_clip  # noqa: E402
from pipeline.models.encoder import resolve_encoder  # noqa: E402
from pipeline.models.lpips import build_lpips  # noqa: E402
from pipeline.keypoints.maps import keypoint_weight_maps  # noqa: E402
from pipeline.losses.semantic import SemanticLoss  # noqa: E402
from pipeline.geometry.cameras import Camera  # noqa: E402

REFERENCE = {  # the numbers, measured on this machine type
    "stage1": "RN101 at 224^2: 0.8-0.95 s/iter",
    "stage2-clip": "RN50x16 at 384^2: 5.4-6.4 s/iter",
    "lpips5": "LPIPS-VGG on 5 images at 224^2: 2.3-6.5 s",
}


def _target(res: int) -> torch.Tensor:
    t = torch.ones(1, 3, res, res)
    a, b, w = res // 4, 3 * res // 4, max(2, res // 60)
    t[:, :, res // 3: res // 3 + w, a:b] = 0.0
    t[:, :, a:b, res // 2: res // 2 + w] = 0.0
    t[:, :, b - w: b, a: res // 2] = 0.0
    return t


# ---- CPU accounting: the machine is shared, so every timing records how busy the others were ----
_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _jiffies() -> tuple[int, int]:
    """(busy jiffies of the whole machine, jiffies of this process)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    busy = sum(v) - v[3] - (v[4] if len(v) > 4 else 0)  # all but idle and iowait
    with open("/proc/self/stat") as f:
        st = f.read().rsplit(")", 1)[1].split()
    return busy, int(st[11]) + int(st[12])


def _others_share(j0, j1, seconds: float) -> float:
    """Fraction of the machine's CPU used by OTHER processes between two _jiffies() samples."""
    cores = os.cpu_count() or 1
    return max(0.0, ((j1[0] - j0[0]) - (j1[1] - j0[1])) / (_HZ * cores * max(seconds, 1e-9)))


def _wait_quiet(max_wait: float, threshold: float = 0.1) -> float:
    """Wait (up to max_wait s) for a 1-s window in which others use < threshold of the CPU."""
    t_end = time.perf_counter() + max_wait
    while True:
        j0, t0 = _jiffies(), time.perf_counter()
        time.sleep(1.0)
        share = _others_share(j0, _jiffies(), time.perf_counter() - t0)
        if share < threshold or time.perf_counter() > t_end:
            return share


def _timed(step, repeats: int, wait: float, max_share: float = 0.15) -> tuple[list[float], list[float]]:
    """Warm-up, then timed iterations until ``repeats`` of them ran while the other processes used
    < ``max_share`` of the CPU (at most 3 * repeats tries). Returns (times, others' shares) of all
    timed tries; the caller reports the clean ones."""
    step()  # warm-up
    times, others = [], []
    for _ in range(3 * repeats):
        if wait > 0:
            _wait_quiet(wait)
        j0, t0 = _jiffies(), time.perf_counter()
        step()
        dt = time.perf_counter() - t0
        times.append(dt)
        others.append(_others_share(j0, _jiffies(), dt))
        if sum(o < max_share for o in others) >= repeats:
            break
    return times, others


def _time_loss(loss, res: int, repeats: int, wait: float):
    logit = torch.full((1, 1, res, res), -3.0)
    logit[..., res // 5: res // 5 + 3, res // 5: 4 * res // 5] = 3.0
    logit.requires_grad_(True)

    def step():
        total, _ = loss(torch.sigmoid(logit), torch.tensor([0]))
        total.backward()
        logit.grad = None

    return _timed(step, repeats, wait)


def _time_lpips(lp, repeats: int, wait: float):
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(5, 3, 224, 224, generator=g) * 2 - 1).requires_grad_(True)
    y = torch.rand(5, 3, 224, 224, generator=g) * 2 - 1

    def step():
        lp(x, y).mean().backward()
        x.grad = None

    return _timed(step, repeats, wait)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--wait-quiet", type=float, default=60.0,
                    help="before each timed iteration wait up to this many seconds for the other processes "
                         "to use < 10%% of the CPU (0 = do not wait)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "losses.json"))
    args = ap.parse_args(argv)
    only = {s for s in args.only.split(",") if s}
    want = lambda name: not only or name in only  # noqa: E731

    torch.manual_seed(0)
    results = []
    load_before = os.getloadavg()

    def record(name: str, desc: str, timing) -> None:
        times, others = timing
        clean = [t for t, o in zip(times, others) if o < 0.15]
        use = clean or times
        med = statistics.median(use)
        results.append({"case": name, "what": desc, "median_s": round(med, 4), "min_s": round(min(use), 4),
                        "clean_iterations": len(clean), "contended": not clean,
                        "times_s": [round(t, 4) for t in times],
                        "others_cpu_share": [round(o, 3) for o in others]})
        print(f"{name:14s} {med:8.3f} s/iter  median of {len(use)} {'clean' if clean else 'CONTENDED'} "
              f"[{', '.join(f'{t:.2f}s/{100 * o:.0f}%' for t, o in zip(times, others))}]  {desc}", flush=True)

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device cpu, "
          f"load average {load_before[0]:.2f}", flush=True)

    kw = dict(layer_weights=(0, 0, 1, 1, 0), fc_weight=0.1, fc_distance="cosine", num_augs=4, seed=0)
    if want("stage1-unfused"):
        model = _random_clip("RN101", 0)
        enc = ClipEncoder(model.visual, "RN101", random_init=True, fuse_bn=False)
        record("stage1-unfused", "stage1 without BatchNorm folding", _time_loss(
            SemanticLoss(enc, _target(224), **kw), 224, args.repeats, args.wait_quiet))
        del enc, model
    if any(want(n) for n in ("stage1", "stage1-cached", "stage1-chlast")):
        enc = resolve_encoder("clip-random", "RN101", seed=0).encoder
        if want("stage1"):
            record("stage1", "RN101 224^2, 4 augs, eq. 2", _time_loss(SemanticLoss(enc, _target(224), **kw), 224,
                                                                         args.repeats, args.wait_quiet))
        if want("stage1-cached"):
            record("stage1-cached", "stage1 + cache_targets", _time_loss(
                SemanticLoss(enc, _target(224), cache_targets=True, **kw), 224, args.repeats, args.wait_quiet))
        if want("stage1-chlast"):
            enc.use_channels_last(True)
            record("stage1-chlast", "stage1 + channels-last", _time_loss(SemanticLoss(enc, _target(224), **kw),
                                                                         224, args.repeats, args.wait_quiet))
            enc.use_channels_last(False)
        del enc

    lp = None
    if any(want(n) for n in ("stage2", "stage2-cached", "lpips5")):
        lp = build_lpips("vgg-random")
    if want("lpips5"):
        record("lpips5", "LPIPS-VGG, 5 pairs at 224^2, fwd+bwd", _time_lpips(lp, args.repeats, args.wait_quiet))

    if any(want(n) for n in ("stage2", "stage2-clip", "stage2-cached")):
        enc = resolve_encoder("clip-random", "RN50x16", seed=0).encoder
        R = enc.input_res
        cam = [Camera(20.0, 40.0, res=R)]
        kp = torch.tensor([[0.3, 0.2, 0.1], [-0.4, 0.1, 0.3], [0.0, -0.5, 0.0]])
        wmaps = keypoint_weight_maps(kp, cam, None, sigma=0.1, base=1.0, res=R)
        kw = dict(layer_weights=(0, 0, 1, 1, 0), fc_weight=75.0, fc_distance="cosine", num_augs=4,
                  weight_maps=wmaps, seed=0)
        if want("stage2"):
            record("stage2", "RN50x16 384^2, 4 augs, eq. 5 + LPIPS-VGG (1 + 4 pairs at 224^2)", _time_loss(
                SemanticLoss(enc, _target(R), lpips_weight=0.1, lpips_model=lp, **kw), R, args.repeats, args.wait_quiet))
        if want("stage2-clip"):
            record("stage2-clip", "RN50x16 384^2, 4 augs, eq. 5 (no LPIPS)", _time_loss(
                SemanticLoss(enc, _target(R), **kw), R, args.repeats, args.wait_quiet))
        if want("stage2-cached"):
            record("stage2-cached", "stage2 + cache_targets", _time_loss(
                SemanticLoss(enc, _target(R), lpips_weight=0.1, lpips_model=lp, cache_targets=True, **kw),
                R, args.repeats, args.wait_quiet))

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    out = {
        "benchmark": "semantic losses, seconds per iteration (forward + backward), one view",
        "device": "cpu", "cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
        "torch": torch.__version__, "weights": "random (clip-random, lpips vgg-random): same cost as real weights",
        "repeats": args.repeats, "statistic": "median of the clean iterations (others < 15% of the CPU) after 1 warm-up iteration",
        "loadavg_before": [round(x, 2) for x in load_before], "results": results, "reference": REFERENCE,
        "note": ("the machine is shared: before each timed iteration the benchmark waits (up to --wait-quiet s) "
                 "for the other processes to go quiet, and others_cpu_share records the fraction of all cores "
                 "they used during each iteration; shares well above 0 inflate that time"),
    }
    path = Path(args.out)
    if only and path.is_file():  # a partial run updates the cases it ran
        try:
            old = json.loads(path.read_text())
            keep = [r for r in old.get("results", []) if r["case"] not in {r["case"] for r in results}]
            out["results"] = keep + results
        except (ValueError, KeyError):
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
