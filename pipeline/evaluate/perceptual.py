"""Perceptual metrics of metrics.md (LPIPS-Alex, CLIP^img ViT-B/32), only where pretrained weights exist.

Nothing is downloaded here and random-weight networks are never used: a metric whose pretrained weights
are not on disk is reported as ``None`` together with a note saying why.
"""

from __future__ import annotations

import torch

__all__ = ["resize224", "clip_image_score", "lpips_score", "perceptual_metrics"]


def resize224(rgb: torch.Tensor) -> torch.Tensor:
    """(V, 3, H, W) -> (V, 3, 224, 224), antialiased bilinear (the perceptual metrics' resolution)."""
    import torch.nn.functional as F

    if rgb.shape[-1] == 224:
        return rgb
    return F.interpolate(rgb, size=(224, 224), mode="bilinear", antialias=True, align_corners=False)


def clip_image_score(curve_rgb: torch.Tensor, target_rgb: torch.Tensor, encoder) -> float:
    """CLIP^img: mean over views of ``(1 + cos(e_curve, e_target)) / 2`` with the encoder's final embedding.

    Args:
        curve_rgb, target_rgb: (V, 3, H, W) in [0, 1] (white background).
        encoder: a :class:`pipeline.models.clip.ClipEncoder` (ViT-B/32 for the binding metric).
    """
    import torch.nn.functional as F

    with torch.no_grad():
        res = encoder.input_res
        a = F.interpolate(curve_rgb, size=(res, res), mode="bilinear", antialias=True, align_corners=False)
        b = F.interpolate(target_rgb, size=(res, res), mode="bilinear", antialias=True, align_corners=False)
        ea = encoder(encoder.normalize(a))[1]
        eb = encoder(encoder.normalize(b))[1]
        cos = F.cosine_similarity(ea, eb, dim=-1)
    return float(((1.0 + cos) / 2.0).mean())


def lpips_score(curve_rgb: torch.Tensor, target_rgb: torch.Tensor, model) -> float:
    """Mean LPIPS over views at 224^2 (inputs (V, 3, H, W) in [0, 1]; the model takes [-1, 1])."""
    with torch.no_grad():
        d = model(resize224(curve_rgb) * 2.0 - 1.0, resize224(target_rgb) * 2.0 - 1.0)
    return float(d.mean())


def perceptual_metrics(curve_ink: torch.Tensor, target_rgb: torch.Tensor, *, weights_dir: str | None = None
                       ) -> dict:
    """LPIPS (AlexNet, v0.1) and CLIP^img (ViT-B/32) on the novel views, or ``None`` with the reason.

    Nothing is downloaded here and random-weight networks are never used: a metric whose pretrained
    weights are not on disk is reported as ``None`` together with a note saying why.
    """
    from ..errors import UserError
    from ..models.encoder import resolve_encoder
    from ..models.lpips import build_lpips

    curve_rgb = (1.0 - curve_ink).clamp(0, 1).expand(-1, 3, -1, -1)
    out: dict = {"lpips": None, "clip_img": None, "perceptual_note": []}
    try:
        out["lpips"] = lpips_score(curve_rgb, target_rgb, build_lpips("alex", weights_dir=weights_dir,
                                                                      download=False))
    except UserError as e:
        out["perceptual_note"].append(f"lpips: {e}")
    try:
        choice = resolve_encoder("clip", "ViT-B/32", weights_dir=weights_dir, download=False)
        out["clip_img"] = clip_image_score(curve_rgb, target_rgb, choice.encoder)
    except UserError as e:
        out["perceptual_note"].append(f"clip_img: {e}")
    out["perceptual_note"] = "; ".join(out["perceptual_note"]) or None
    return out
