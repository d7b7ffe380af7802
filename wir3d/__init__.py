"""wir3d: abstract a 3D mesh into sparse 3D cubic Bézier curves (the WIR3D method).

The ``wir3d`` command (:mod:`wir3d.cli`) and the Python API (:func:`abstract`, :func:`load_result`) over the
luigi tasks of ``tasks`` and the library ``pipeline`` (which knows nothing of luigi or of this package).
"""

from __future__ import annotations

from .api import Result, RunError, abstract, load_result

__version__ = "0.1.0"
__all__ = ["abstract", "load_result", "Result", "RunError", "__version__"]
