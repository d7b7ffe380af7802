"""LPIPS (v0.1 linear heads shipped with the ``lpips`` package) on a VGG or AlexNet backbone."""

from __future__ import annotations

import os
import urllib.parse
import warnings
from pathlib import Path

import torch
from torch import nn

from ..errors import ConfigError, WeightsError
from .weights import ENV_WEIGHTS, downloads_allowed, search_dirs, user_dir

__all__ = ["LPIPS_MODES", "build_lpips"]

LPIPS_MODES = ("vgg", "alex", "vgg-random", "alex-random")


#: torchvision's ImageNet backbones of LPIPS (``VGG16_Weights.IMAGENET1K_V1`` / ``AlexNet_Weights.IMAGENET1K_V1``; a
#: test checks them against torchvision): known here so that a run without them need not import torchvision (1-2 s)
BACKBONE_URLS = {"vgg": "https://download.pytorch.org/models/vgg16-397923af.pth",
                 "alex": "https://download.pytorch.org/models/alexnet-owt-7be5be79.pth"}


def _backbone_url(net: str) -> str:
    return BACKBONE_URLS[net]


def build_lpips(mode: str, *, weights_dir: str | os.PathLike | None = None,
                download: bool | None = None) -> nn.Module:
    """A frozen ``lpips.LPIPS`` (v0.1 linear heads, shipped with the package) in eval mode.

    Modes: ``vgg`` (optimisation, as the supplement says) / ``alex`` with the ImageNet backbone
    from the weights directory or ``torch.hub.get_dir()/checkpoints`` (``vgg16-397923af.pth``,
    ``alexnet-owt-7be5be79.pth``; downloaded there by torch hub when online), ``vgg-random`` /
    ``alex-random`` with a randomly initialised backbone (``pnet_rand=True``; tests and timing only).

    Inputs of the returned module are RGB in [-1, 1] (``lpips`` applies its own ImageNet scaling).
    Attributes set: ``is_random``, ``label``.
    """
    if mode not in LPIPS_MODES:
        raise ConfigError(f"unknown LPIPS mode '{mode}' (choose one of {', '.join(LPIPS_MODES)})")
    net = mode.split("-")[0]
    random_init = mode.endswith("-random")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = None
        if not random_init:  # find / fetch the backbone before building (or importing) anything
            url = _backbone_url(net)
            fname = os.path.basename(urllib.parse.urlparse(url).path)
            hub = Path(torch.hub.get_dir()) / "checkpoints"
            dirs = search_dirs(weights_dir, hub)
            path = next((d / fname for d in dirs if (d / fname).is_file()), None)
            if path is None and not downloads_allowed(download, url):
                raise WeightsError(
                    f"LPIPS-{net} backbone weights not found: no file {fname} in "
                    f"{' or '.join(str(d) for d in dirs)}; download {url} on a machine with network "
                    f"and copy it into {dirs[0]} (or point config run.weights_dir / ${ENV_WEIGHTS} "
                    f"to its folder)")
            from torchvision import models as tvm

            try:
                if path is None:
                    target = user_dir(weights_dir) or hub
                    target.mkdir(parents=True, exist_ok=True)
                    sd = torch.hub.load_state_dict_from_url(url, model_dir=str(target), map_location="cpu",
                                                            progress=False)
                else:
                    sd = torch.load(path, map_location="cpu", weights_only=True)
                ref = tvm.vgg16(weights=None) if net == "vgg" else tvm.alexnet(weights=None)
                ref.load_state_dict(sd)
            except Exception as e:
                msg = str(e).splitlines()[0] if str(e) else type(e).__name__
                raise WeightsError(f"could not load the LPIPS-{net} backbone {path or fname}: "
                                f"{type(e).__name__}: {msg}") from None
        # Random trunk first (no download); the linear heads are the ones shipped with lpips.
        import lpips

        model = lpips.LPIPS(net=net, pnet_rand=True, verbose=False)
        if ref is not None:
            # lpips' slices keep torchvision's feature indices as module names.
            for sl in (getattr(model.net, f"slice{i}") for i in range(1, model.net.N_slices + 1)):
                for idx, mod in sl.named_children():
                    mod.load_state_dict(ref.features[int(idx)].state_dict())
    for p in model.parameters():
        p.requires_grad_(False)
    model.eval()
    model.is_random = random_init
    model.label = f"lpips-{net}" + (" (random backbone - for tests and timing only)" if random_init else "")
    return model
