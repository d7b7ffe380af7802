"""Write (again) the exports of a result folder: ``python -m pipeline.export RESULT_DIR [FORMAT ...]``.

For result folders made before a format existed, or to refresh one: the curves (and any extra fields,
e.g. a refinement's keypoints) come from the folder's ``curves.json``, the config and the cached stage
folders from :func:`pipeline.export.context.discover_context`. ``curves.json`` itself is rewritten last
with the same content.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import UserError
from ..geometry.frame import Frame
from . import EXPORTERS, export_result
from .context import discover_context
from .curves_json import read_curves_json

STANDARD = {"format", "version", "frame", "normalization", "curves"}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[0] + "\nformats: " + " ".join(EXPORTERS))
        return 0 if argv else 2
    out = Path(argv[0])
    formats = argv[1:] or None
    try:
        bad = [f for f in formats or [] if f not in EXPORTERS]
        if bad:
            raise UserError(f"unknown format(s) {' '.join(bad)}; choose from {' '.join(EXPORTERS)}")
        curves, stages, doc = read_curves_json(out / "curves.json")
        ctx = discover_context(out)
        ctx.doc_extra = {k: v for k, v in doc.items() if k not in STANDARD}
        extra = [{k: v for k, v in c.items() if k not in ("points", "stage")} for c in doc["curves"]]
        ctx.curve_extra = extra if any(extra) else None
        paths = export_result(curves, stages, Frame.from_dict(doc["normalization"]), out, formats, context=ctx)
    except UserError as e:
        print(f"wir3d: error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(f"wir3d: wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
