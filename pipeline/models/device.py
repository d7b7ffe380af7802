"""Where tensors live: ``run.device = auto | cpu | cuda`` resolved to a :class:`torch.device`.

``auto`` is CUDA when a CUDA device is visible, else the CPU. Asking for ``cuda`` on a machine without one
is a :class:`~pipeline.errors.ConfigError` (one line, before any work). :func:`device_label` names the
device actually used (``"cuda (NVIDIA H100 80GB HBM3)"`` or ``"cpu"``) for metrics.json and benchmarks.
"""

from __future__ import annotations

import torch

from ..errors import ConfigError

__all__ = ["DEVICES", "resolve_device", "planned_device", "device_label", "use_amp"]

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """``"auto" | "cpu" | "cuda"`` (or ``"cuda:N"``) -> the torch device a run uses.

    Raises:
        ConfigError: an unknown name, or ``cuda`` without a CUDA device.
    """
    name = str(name).strip().lower()
    base = name.split(":", 1)[0]
    if base not in DEVICES:
        raise ConfigError(f"unknown device '{name}' (choose one of {', '.join(DEVICES)})")
    if base == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if base == "cuda" and not torch.cuda.is_available():
        raise ConfigError("run.device = cuda but no CUDA device is visible to torch; "
                          "use run.device=auto or run.device=cpu")
    return torch.device(name)


def planned_device(name: str) -> str:
    """The device type a run will use (``"cpu"`` or ``"cuda"``), for cache keys (external ``device``)."""
    return resolve_device(name).type


def device_label(device: torch.device | str) -> str:
    """``"cpu"`` or ``"cuda (<GPU name>)"``."""
    dev = torch.device(device)
    if dev.type != "cuda":
        return dev.type
    return f"cuda ({torch.cuda.get_device_name(dev)})"


def use_amp(amp: bool, device: torch.device | str) -> bool:
    """Half precision for the CLIP encoders: only where asked for AND on CUDA (the CPU runs fp32)."""
    return bool(amp) and torch.device(device).type == "cuda"
