"""The error and warning contract.

* A :class:`UserError` is a mistake the user can fix. The CLI prints ``wir3d: error: <message>`` as one
  line on stderr and exits non-zero, never a traceback. Its subclasses let batch runs and reports tell the
  kinds apart: :class:`InputError` (a mesh, keypoint or curves file that cannot be used),
  :class:`ConfigError` (a preset, key or value), :class:`WeightsError` (pretrained weights missing or
  wrong), :class:`OutputError` (a result location that cannot be written).
* A repair or a fallback is a *warning*: :func:`warn` prints ``wir3d: warning: <message>`` once per
  process and records it in the active :class:`WarningLog` (a stage writes its log into its folder, and
  the result's ``metrics.json`` lists every stage's warnings under ``warnings``).
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Iterator

__all__ = ["UserError", "InputError", "ConfigError", "WeightsError", "OutputError", "WarningLog", "warn",
           "collect_warnings", "print_warning"]


class UserError(Exception):
    """A mistake in the user's input; the message is one line saying what is wrong and how to fix it."""

    kind = "user"

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class InputError(UserError):
    """An input file (mesh, keypoints, curves, edit) is missing or unusable."""

    kind = "input"


class ConfigError(UserError):
    """An unknown preset, config key or a value no run can use."""

    kind = "config"


class WeightsError(UserError):
    """Pretrained weights that were asked for are missing or are not the expected model."""

    kind = "weights"


class OutputError(UserError):
    """A result location that cannot be created or written."""

    kind = "output"


class WarningLog:
    """Warnings raised while a block runs (see :func:`collect_warnings`)."""

    def __init__(self) -> None:
        self.messages: list[str] = []

    def add(self, message: str) -> None:
        if message not in self.messages:
            self.messages.append(message)


_active: list[WarningLog] = []
_printed: set[str] = set()


def print_warning(message: str) -> None:
    """Print ``wir3d: warning: <message>`` on stderr, at most once per process for the same text."""
    message = " ".join(str(message).split())
    if message in _printed:
        return
    _printed.add(message)
    print(f"wir3d: warning: {message}", file=sys.stderr, flush=True)


def warn(message: str) -> None:
    """Report a repair or fallback: one printed line, recorded in every active :class:`WarningLog`."""
    message = " ".join(str(message).split())
    print_warning(message)
    for log in _active:
        log.add(message)


@contextmanager
def collect_warnings() -> Iterator[WarningLog]:
    """Record the warnings raised inside the block (nested blocks all see them)."""
    log = WarningLog()
    _active.append(log)
    try:
        yield log
    finally:
        _active.remove(log)
