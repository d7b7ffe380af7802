"""CLIP image encoders (OpenAI checkpoints through ``clip-anytorch``) and their weight loading.

Models
    RN101 (stage I), RN50x16 (stage II; RN50x64 and ViT-L/14 selectable), ViT-B/32 (evaluation).
    Any name of ``clip.available_models()`` works; :data:`ARCHITECTURES` holds the hyperparameters
    of the OpenAI checkpoints (the ones ``clip.model.build_model`` infers from their state dicts).

Activations (:class:`ClipEncoder.forward`)
    ResNets: ``[stem, layer1, layer2, layer3, layer4]`` (stem = after the stem's avgpool) and the
    attnpool output as the embedding. RN101 at 224^2: layer2 512x28x28, layer3 1024x14x14;
    RN50x16 at 384^2: 768x48x48, 1536x24x24.
    ViTs: the output of every residual block, patch tokens only (CLS dropped), reshaped to
    (B, width, grid, grid) so that spatial weighting is spatial; the embedding is ``encode_image``.

The networks are frozen (every parameter ``requires_grad=False``), always in eval mode, fp32 on the
CPU (fp16 is allowed on CUDA with ``half=True``). Only the visual tower is kept.

Weights
    Looked for in :func:`weights_dir` (explicit argument = config ``run.weights_dir``, else
    ``$WIR3D_WEIGHTS``) and then in the usual caches (``~/.cache/clip`` for CLIP, the torch hub
    checkpoint folder for the VGG/AlexNet backbones of LPIPS), under the file names of the official
    URLs (``RN101.pt``, ``RN50x16.pt``, ``ViT-B-32.pt``, ``vgg16-397923af.pth``, ...). A missing file
    is downloaded by the libraries' own code when the host is reachable (and ``$WIR3D_OFFLINE`` is
    not set); otherwise :class:`~pipeline.errors.UserError` names the file and how to get it, without
    waiting on the network. Files found on disk are loaded as they are (no SHA-256 check).
"""

from __future__ import annotations

import functools
import os
import urllib.parse
import warnings
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError, WeightsError
from . import weights as weight_files
from .weights import ENV_WEIGHTS, downloads_allowed, search_dirs, weights_dir as _weights_dir

__all__ = ["ARCHITECTURES", "CLIP_MEAN", "CLIP_STD", "ClipEncoder", "checkpoint_filename", "find_checkpoint",
           "random_state_dict", "load_clip_encoder", "require_clip_weights", "random_clip_encoder"]

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

# Hyperparameters of the OpenAI checkpoints, in the argument order of clip.model.CLIP:
# embed_dim, image_resolution, vision_layers, vision_width, vision_patch_size,
# context_length, vocab_size, transformer_width, transformer_heads, transformer_layers.
ARCHITECTURES: dict[str, tuple] = {
    "RN50": (1024, 224, (3, 4, 6, 3), 64, None, 77, 49408, 512, 8, 12),
    "RN101": (512, 224, (3, 4, 23, 3), 64, None, 77, 49408, 512, 8, 12),
    "RN50x4": (640, 288, (4, 6, 10, 6), 80, None, 77, 49408, 640, 10, 12),
    "RN50x16": (768, 384, (6, 8, 18, 8), 96, None, 77, 49408, 768, 12, 12),
    "RN50x64": (1024, 448, (3, 15, 36, 10), 128, None, 77, 49408, 1024, 16, 12),
    "ViT-B/32": (512, 224, 12, 768, 32, 77, 49408, 512, 8, 12),
    "ViT-B/16": (512, 224, 12, 768, 16, 77, 49408, 512, 8, 12),
    "ViT-L/14": (768, 224, 24, 1024, 14, 77, 49408, 768, 12, 12),
    "ViT-L/14@336px": (768, 336, 24, 1024, 14, 77, 49408, 768, 12, 12),
}

def _import_clip():
    """``import clip`` (clip-anytorch) with its pkg_resources deprecation warning silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import clip  # noqa: F401
        import clip.model  # noqa: F401
    return clip



@functools.lru_cache(maxsize=1)
def clip_models() -> dict[str, str]:
    """clip-anytorch's table of OpenAI checkpoints (model name -> URL), read from its source without importing it:
    ``import clip`` takes about 3 s (torchvision), and every run asks for a checkpoint's file name at start-up."""
    import ast
    import importlib.util

    try:
        spec = importlib.util.find_spec("clip")
        src = Path(list(spec.submodule_search_locations)[0]) / "clip.py"
        for node in ast.parse(src.read_text()).body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_MODELS" for t in node.targets):
                return dict(ast.literal_eval(node.value))
    except Exception:  # an unexpected layout: the library itself says
        pass
    return dict(_import_clip().clip._MODELS)


def _clip_url(model_name: str) -> str:
    models = clip_models()
    if model_name not in models:
        raise ConfigError(f"unknown CLIP model '{model_name}' (available: {', '.join(models)})")
    return models[model_name]


def checkpoint_filename(model_name: str) -> str:
    """File name of an OpenAI CLIP checkpoint, e.g. ``RN101.pt``, ``ViT-B-32.pt`` (from its URL)."""
    return os.path.basename(urllib.parse.urlparse(_clip_url(model_name)).path)


def find_checkpoint(model_name: str, weights_dir: str | os.PathLike | None = None) -> Path | None:
    """Path of the checkpoint file of ``model_name`` in the search directories, or None."""
    fname = checkpoint_filename(model_name)
    for d in search_dirs(weights_dir, Path(weight_files.CLIP_DEFAULT_CACHE).expanduser()):
        p = d / fname
        if p.is_file():
            return p
    return None


# --------------------------------------------------------------------------------------------------
# Random networks in the OpenAI format
# --------------------------------------------------------------------------------------------------
def _arch(model_name: str) -> tuple:
    if model_name not in ARCHITECTURES:
        raise ConfigError(f"unknown CLIP model '{model_name}' (available: {', '.join(ARCHITECTURES)})")
    return ARCHITECTURES[model_name]


def _calibration_images(n: int, res: int, generator: torch.Generator) -> torch.Tensor:
    """``n`` synthetic CLIP-normalised images: white paper with smooth dark blobs and strokes."""
    low = torch.rand(n, 1, 12, 12, generator=generator)
    field = F.interpolate(low, size=(res, res), mode="bicubic", align_corners=False)
    ink = torch.sigmoid((field - 0.75) * 40.0) + torch.sigmoid((0.03 - (field - 0.5).abs()) * 200.0)
    rgb = (1.0 - ink.clamp(0, 1)).expand(n, 3, res, res)
    mean = torch.tensor(CLIP_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(CLIP_STD).view(1, 3, 1, 1)
    return (rgb - mean) / std


def _calibrate_batchnorm(visual: nn.Module, res: int, seed: int, n: int = 1) -> None:
    """Data-dependent init of a random ModifiedResNet: residual-branch gates (bn3) set to 1 and every
    BatchNorm's running statistics set from one batch of synthetic line images, so activations are
    well scaled instead of vanishing (CLIP's own init zero-gates the residual branches). Same
    architecture and cost as the real network."""
    bns = [m for m in visual.modules() if isinstance(m, nn.BatchNorm2d)]
    if not bns:
        return
    for name, p in visual.named_parameters():
        if name.startswith("layer") and name.endswith(".bn3.weight"):  # not the stem's bn3
            nn.init.ones_(p)
    x = _calibration_images(n, res, torch.Generator().manual_seed(int(seed) + 12345))
    modes = [(m, m.momentum) for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the calibration batch
    visual.train()
    with torch.no_grad():
        visual(x)
    for m, mom in modes:
        m.momentum = mom
    visual.eval()


def _random_clip(model_name: str, seed: int):
    clip = _import_clip()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = clip.model.CLIP(*_arch(model_name))
    _calibrate_batchnorm(model.visual, int(model.visual.input_resolution), seed)
    return model.eval()


def random_state_dict(model_name: str, seed: int = 0, *, fp16: bool = True) -> dict[str, torch.Tensor]:
    """A randomly initialised CLIP state dict in the OpenAI checkpoint format.

    Same keys and shapes as the official file (conv / linear / attention weights in fp16 when
    ``fp16``, as OpenAI ships them, plus the ``input_resolution``, ``context_length`` and
    ``vocab_size`` entries). ``torch.save``-d under :func:`checkpoint_filename` it is accepted by
    ``clip.load`` and so by :func:`load_clip_encoder` (for tests; its outputs mean nothing).
    """
    clip = _import_clip()
    model = _random_clip(model_name, seed)
    if fp16:
        clip.model.convert_weights(model)
    sd = {k: v.detach().clone() for k, v in model.state_dict().items()}
    arch = _arch(model_name)
    sd["input_resolution"] = torch.tensor(arch[1])
    sd["context_length"] = torch.tensor(arch[5])
    sd["vocab_size"] = torch.tensor(arch[6])
    return sd


# --------------------------------------------------------------------------------------------------
# The encoder
# --------------------------------------------------------------------------------------------------
def _resample_pos_embedding(pe: torch.Tensor, old_grid: int, new_grid: int) -> torch.Tensor:
    """(1 + g^2, D) positional embedding with a leading CLS/mean row -> grid ``new_grid``."""
    if old_grid == new_grid:
        return pe
    cls, grid = pe[:1], pe[1:]
    D = grid.shape[1]
    g = grid.float().reshape(old_grid, old_grid, D).permute(2, 0, 1).unsqueeze(0)
    g = F.interpolate(g, size=(new_grid, new_grid), mode="bicubic", align_corners=False)
    g = g.squeeze(0).permute(1, 2, 0).reshape(new_grid * new_grid, D).to(pe.dtype)
    return torch.cat([cls, g], dim=0)


def _fuse_batchnorm(visual: nn.Module) -> int:
    """Fold every eval-mode BatchNorm of a ModifiedResNet into the convolution before it (conv ->
    conv with bias, BN -> Identity). Same function up to float rounding, fewer kernels. Returns
    the number of folded pairs."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    pairs = []  # (parent, conv name, bn name)
    pairs += [(visual, f"conv{i}", f"bn{i}") for i in (1, 2, 3)]
    for layer in (visual.layer1, visual.layer2, visual.layer3, visual.layer4):
        for blk in layer:
            pairs += [(blk, f"conv{i}", f"bn{i}") for i in (1, 2, 3)]
            if blk.downsample is not None:
                pairs.append((blk.downsample, "0", "1"))
    for parent, c, b in pairs:
        conv, bn = getattr(parent, c), getattr(parent, b)
        with torch.no_grad():
            fused = fuse_conv_bn_eval(conv.eval(), bn.eval())
        setattr(parent, c, fused)
        setattr(parent, b, nn.Identity())
    return len(pairs)


class ClipEncoder(nn.Module):
    """Frozen CLIP image tower that returns intermediate activations and the embedding.

    Args:
        visual: ``clip.model.ModifiedResNet`` or ``clip.model.VisionTransformer``.
        name: model name (``RN101``, ...).
        random_init: True for randomly initialised weights (labelled in :attr:`label`).
        device: torch device.
        half: fp16 weights and activations; honoured on CUDA only (fp32 on the CPU).
        res: input side; None = the model's own. Another value resamples the positional embedding
            (bicubic) and must be a multiple of 32 (ResNets) / the patch size (ViTs).
        fuse_bn: fold the (frozen, eval-mode) BatchNorms of a ResNet into its convolutions, a pure
            speed-up (same outputs up to float rounding; see benchmarks/losses.py).

    Attributes:
        input_res: input side R; :meth:`forward` takes (B, 3, R, R) CLIP-normalised images.
        layer_names: names of the activations returned by :meth:`forward`.
        is_vit, is_random, label, name, embed_dim.
    """

    def __init__(self, visual: nn.Module, name: str, *, random_init: bool = False,
                 device: str | torch.device = "cpu", half: bool = False, res: int | None = None,
                 fuse_bn: bool = True) -> None:
        super().__init__()
        clip = _import_clip()
        self.name = name
        self.is_random = bool(random_init)
        self.is_vit = isinstance(visual, clip.model.VisionTransformer)
        native = int(visual.input_resolution)
        res = native if res is None or int(res) <= 0 else int(res)
        if res != native:
            self._set_resolution(visual, native, res)
        self.input_res = res
        self.channels_last = False
        self.embed_dim = int(visual.output_dim)
        if self.is_vit:
            self.layer_names = [f"resblock{i}" for i in range(len(visual.transformer.resblocks))]
        else:
            self.layer_names = ["stem", "layer1", "layer2", "layer3", "layer4"]
        device = torch.device(device)
        self.half = bool(half) and device.type == "cuda"
        visual = visual.float().eval()
        self.fused_bn = bool(fuse_bn) and not self.is_vit
        if self.fused_bn:
            _fuse_batchnorm(visual)
        if self.half:
            clip.model.convert_weights(visual)
        self.visual = visual.to(device)
        for p in self.visual.parameters():
            p.requires_grad_(False)
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1).to(device), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1).to(device), persistent=False)
        super().train(False)
        label = name
        if res != native:
            label += f" @{res}px"
        self.label = label + (" (random init - for tests and timing only)" if self.is_random else "")

    def _set_resolution(self, visual: nn.Module, native: int, res: int) -> None:
        if self.is_vit:
            ps = int(visual.conv1.kernel_size[0])
            if res % ps:
                raise WeightsError(f"CLIP input size {res} must be a multiple of the patch size {ps} of {self.name}")
            with torch.no_grad():
                pe = _resample_pos_embedding(visual.positional_embedding.data, native // ps, res // ps)
            visual.positional_embedding = nn.Parameter(pe)
        else:
            if res % 32:
                raise WeightsError(f"CLIP input size {res} must be a multiple of 32 for {self.name}")
            ap = visual.attnpool
            with torch.no_grad():
                pe = _resample_pos_embedding(ap.positional_embedding.data, native // 32, res // 32)
            ap.positional_embedding = nn.Parameter(pe)
        visual.input_resolution = res

    def use_channels_last(self, enabled: bool = True) -> "ClipEncoder":
        """Channels-last weights and inputs for the ResNet convolutions (a speed option; see
        benchmarks/losses.py for whether it pays on a given machine). No effect on the values
        beyond float rounding."""
        self.channels_last = bool(enabled) and not self.is_vit
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        for m in self.visual.modules():
            if isinstance(m, nn.Conv2d):
                m.weight.data = m.weight.data.contiguous(memory_format=fmt)
        return self

    def train(self, mode: bool = True) -> "ClipEncoder":  # always eval: BN statistics stay frozen
        return super().train(False)

    @property
    def device(self) -> torch.device:
        return self.mean.device

    @property
    def dtype(self) -> torch.dtype:
        return self.visual.conv1.weight.dtype

    def normalize(self, rgb: torch.Tensor) -> torch.Tensor:
        """RGB in [0, 1] -> CLIP-normalised input."""
        return (rgb - self.mean.to(rgb.dtype)) / self.std.to(rgb.dtype)

    def forward(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """x: (B, 3, R, R) normalised -> (activations [(B, C_l, h_l, w_l)], embedding (B, D)), fp32."""
        R = self.input_res
        if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[-2:]) != (R, R):
            raise ValueError(f"{self.name} expects (B, 3, {R}, {R}) input, got {tuple(x.shape)}")
        x = x.to(self.dtype)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        acts, emb = self._vit(x) if self.is_vit else self._resnet(x)
        return [a.float() for a in acts], emb.float()

    def _resnet(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        v = self.visual
        x = v.relu1(v.bn1(v.conv1(x)))
        x = v.relu2(v.bn2(v.conv2(x)))
        x = v.relu3(v.bn3(v.conv3(x)))
        x = v.avgpool(x)
        acts = [x]
        for layer in (v.layer1, v.layer2, v.layer3, v.layer4):
            x = layer(x)
            acts.append(x)
        return acts, v.attnpool(x)

    def _vit(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        v = self.visual
        x = v.conv1(x)  # (B, W, g, g)
        B, W, g, _ = x.shape
        x = x.reshape(B, W, g * g).permute(0, 2, 1)
        cls = v.class_embedding.to(x.dtype).view(1, 1, W).expand(B, 1, W)
        x = torch.cat([cls, x], dim=1) + v.positional_embedding.to(x.dtype)
        x = v.ln_pre(x).permute(1, 0, 2)  # LND
        acts = []
        for blk in v.transformer.resblocks:
            x = blk(x)
            acts.append(x[1:].permute(1, 2, 0).reshape(B, W, g, g))  # patch tokens -> grid
        emb = v.ln_post(x[0])
        if v.proj is not None:
            emb = emb @ v.proj
        return acts, emb


def _check_architecture(model: nn.Module, model_name: str, path: Path) -> None:
    arch = _arch(model_name)
    v = model.visual
    res, layers, width = arch[1], arch[2], arch[3]
    if isinstance(layers, tuple):
        got = (getattr(v, "input_resolution", None),
               tuple(len(getattr(v, f"layer{i}", ())) for i in range(1, 5)) if hasattr(v, "layer1") else None,
               v.layer1[0].conv1.out_channels if hasattr(v, "layer1") else None)
    else:
        got = (getattr(v, "input_resolution", None),
               len(v.transformer.resblocks) if hasattr(v, "transformer") else None,
               v.conv1.out_channels)
    if got != (res, layers, width):
        raise WeightsError(f"{path} does not hold a {model_name} checkpoint (input {got[0]}, layers {got[1]}, "
                        f"width {got[2]}; expected {res}, {layers}, {width})")


def _missing_clip_message(model_name: str, weights_dir) -> str:
    url, fname, target = _clip_url(model_name), checkpoint_filename(model_name), _weights_dir(weights_dir)
    dirs = " or ".join(str(d) for d in search_dirs(weights_dir, Path(weight_files.CLIP_DEFAULT_CACHE).expanduser()))
    return (f"CLIP weights for {model_name} not found: no file {fname} in {dirs}; download {url} "
            f"on a machine with network and copy it into {target} (or point config "
            f"run.weights_dir / ${ENV_WEIGHTS} to its folder), or use encoder 'lines' or 'auto'")


def require_clip_weights(model_name: str, *, weights_dir: str | os.PathLike | None = None,
                         download: bool | None = None) -> Path | None:
    """Cheap up-front check (nothing is loaded): the checkpoint path if present, None if it is
    absent but would be downloaded; raises the same one-line :class:`WeightsError` as
    :func:`load_clip_encoder` when it is absent and no download is possible."""
    path = find_checkpoint(model_name, weights_dir)
    if path is not None:
        return path
    if downloads_allowed(download, _clip_url(model_name)):
        return None
    raise WeightsError(_missing_clip_message(model_name, weights_dir))


def load_clip_encoder(model_name: str, *, weights_dir: str | os.PathLike | None = None,
                      device: str | torch.device = "cpu", half: bool = False, res: int | None = None,
                      download: bool | None = None) -> ClipEncoder:
    """The real OpenAI CLIP ``model_name`` as a :class:`ClipEncoder`.

    The checkpoint (``checkpoint_filename(model_name)``) is taken from the weights directory or
    ``~/.cache/clip``; if it is absent and downloads are possible, ``clip.load`` downloads it there.
    Raises :class:`WeightsError` (one line naming the file) when it is absent offline or unreadable.
    """
    fname = checkpoint_filename(model_name)
    path = require_clip_weights(model_name, weights_dir=weights_dir, download=download)  # before the 3 s import
    clip = _import_clip()
    target = _weights_dir(weights_dir)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if path is not None:
                model, _ = clip.load(str(path), device="cpu", jit=False)
            else:
                target.mkdir(parents=True, exist_ok=True)
                model, _ = clip.load(model_name, device="cpu", jit=False, download_root=str(target))
                path = target / fname
    except Exception as e:  # unreadable file, failed download, checksum mismatch
        where = path if path is not None else target / fname
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise WeightsError(f"could not load CLIP {model_name} from {where}: {type(e).__name__}: {msg}") from None
    _check_architecture(model, model_name, Path(path))
    visual = model.visual
    del model
    return ClipEncoder(visual, model_name, random_init=False, device=device, half=half, res=res)


def random_clip_encoder(model_name: str, *, seed: int = 0, device: str | torch.device = "cpu",
                        half: bool = False, res: int | None = None) -> ClipEncoder:
    """A randomly initialised ``model_name`` (exact architecture, CLIP's own init), labelled random."""
    model = _random_clip(model_name, seed)
    return ClipEncoder(model.visual, model_name, random_init=True, device=device, half=half, res=res)

