"""Command line of the reports (run from the repository root)::

    python -m pipeline.report report DIR [--keypoints FILE]   # DIR: a result folder or a batch folder
    python -m pipeline.report compare A B [--out FILE.md|DIR]  # two batch folders -> compare.md
"""

from __future__ import annotations

import argparse
import sys

from ..errors import UserError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.report", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("report", help="report.html of a result folder, or every report + index.html of a batch")
    r.add_argument("folder")
    r.add_argument("--keypoints", default=None, help="keypoint file of the run (draws the keypoint overlay)")
    c = sub.add_parser("compare", help="compare.md of two batch folders")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--out", default=None, help="a .md file or a folder (default results/compare-<A>-<B>/)")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "report":
            from . import report_folder

            for p in report_folder(args.folder, keypoints=args.keypoints):
                print(f"wir3d: wrote {p}")
        else:
            from .compare import write_compare

            print(f"wir3d: wrote {write_compare(args.a, args.b, args.out)}")
    except UserError as e:
        print(f"wir3d: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
