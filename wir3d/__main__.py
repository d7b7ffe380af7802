"""``python -m wir3d ...``: the ``wir3d`` command."""

from .cli import main

raise SystemExit(main())
