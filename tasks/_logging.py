"""Console output of the luigi entry point.

luigi logs a task failure with its traceback. A :class:`~pipeline.errors.UserError` is the user's
mistake, not a bug: it is printed as one line (``wir3d: error: ...``) and nothing else, and the run
exits non-zero through luigi's ``[retcode]`` settings (``luigi.cfg``). Other failures keep their
traceback. Set ``WIR3D_VERBOSE=1`` to see luigi's own INFO messages.
"""

from __future__ import annotations

import logging
import os
import sys

from pipeline.errors import UserError

_done = False


class _ConsoleFilter(logging.Filter):
    def __init__(self) -> None:
        super().__init__()
        self.user_errors: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, UserError):
            msg = str(exc)
            if msg in self.user_errors:
                return False
            self.user_errors.add(msg)
            record.msg, record.args, record.exc_info, record.exc_text = f"wir3d: error: {msg}", (), None, None
            return True
        if self.user_errors and record.levelno < logging.CRITICAL:
            return False  # after a user error, luigi's follow-up chatter adds nothing
        return True


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        if record.getMessage().startswith("wir3d: error:"):
            return record.getMessage()
        return super().format(record)


def setup_logging() -> None:
    """Install the console handler on luigi's loggers (once)."""
    global _done
    if _done:
        return
    _done = True
    verbose = os.environ.get("WIR3D_VERBOSE", "") not in ("", "0")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter("%(levelname)s: %(message)s"))
    handler.addFilter(_ConsoleFilter())
    for name in ("luigi-interface", "luigi", "luigi.scheduler"):
        lg = logging.getLogger(name)
        lg.handlers[:] = [handler]
        lg.propagate = False
        lg.setLevel(logging.INFO if verbose else logging.ERROR)
