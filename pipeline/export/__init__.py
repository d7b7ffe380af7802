"""Result exports, one module per format behind one table (like trimesh's ``exchange/export.py``).

:data:`EXPORTERS` maps a file name in the result folder to its writer
``write(curves (N, 4, 3) normalised, stages (N,), center (3,), scale, out_dir) -> Path``; adding a format is
one module and one entry. ``curves.json`` is written last by :func:`export_result`: a result folder whose
``curves.json`` exists is complete.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import torch

from . import curves_json

__all__ = ["EXPORTERS", "export_result"]

Writer = Callable[[torch.Tensor, Sequence[int], Sequence[float], float, Path], Path]

EXPORTERS: dict[str, Writer] = {
    "curves.json": curves_json.write_result,
}


def export_result(curves: torch.Tensor, stages: Sequence[int], center: Sequence[float], scale: float,
                  out_dir: Path, formats: Sequence[str] | None = None) -> list[Path]:
    """Write every format of :data:`EXPORTERS` (or ``formats``) into ``out_dir``; ``curves.json`` last."""
    names = list(formats or EXPORTERS)
    names.sort(key=lambda n: n == "curves.json")
    return [EXPORTERS[n](curves, stages, center, scale, Path(out_dir)) for n in names]
