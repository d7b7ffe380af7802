"""One validator at the door of every public op (in the spirit of kornia's ``KORNIA_CHECK_SHAPE``).

``check_shape(x, ["N", "4", "3"], "curves")`` accepts any size for a letter and the exact size for a
number; ``"*"`` as the first entry allows any number of leading dimensions. A mismatch raises
``ValueError`` naming the argument, the expected and the actual shape. Works for numpy arrays and torch
tensors alike (anything with ``.shape``).
"""

from __future__ import annotations

from typing import Any, Sequence

__all__ = ["check_shape", "check_positive"]


def _matches(shape: tuple[int, ...], spec: Sequence[str]) -> bool:
    spec = list(spec)
    if spec and spec[0] == "*":
        spec = spec[1:]
        if len(shape) < len(spec):
            return False
        shape = shape[len(shape) - len(spec):]
    elif len(shape) != len(spec):
        return False
    for dim, s in zip(shape, spec):
        if s.isdigit() and int(s) != dim:
            return False
    return True


def check_shape(x: Any, spec: Sequence[str], name: str = "input", *, min_len: int = 0) -> None:
    """Raise ``ValueError`` unless ``x.shape`` matches ``spec`` (and ``len(x) >= min_len``).

    Examples:
        >>> import numpy as np
        >>> check_shape(np.zeros((5, 4, 3)), ["N", "4", "3"], "curves")
        >>> check_shape(np.zeros((2, 5, 3)), ["*", "3"], "points")
    """
    shape = tuple(int(d) for d in getattr(x, "shape", ()))
    if not hasattr(x, "shape") or not _matches(shape, spec):
        want = "(" + ", ".join(spec) + ")"
        raise ValueError(f"{name} must be {want}, got {shape if hasattr(x, 'shape') else type(x).__name__}")
    if min_len and (not shape or shape[0] < min_len):
        raise ValueError(f"{name} needs at least {min_len} entries along its first axis, got {shape}")


def check_positive(value: float, name: str) -> None:
    """Raise ``ValueError`` unless ``value`` is a finite number > 0."""
    v = float(value)
    if not (v > 0 and v < float("inf")):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
