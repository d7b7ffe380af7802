"""What the stage tasks print while they run: stage lines, live progress, ``--quiet``.

* ``say(msg)``: one line ``wir3d: <msg>`` on stdout (stage started, ``done: ...`` summaries). With
  ``WIR3D_QUIET=1`` (``wir3d ... --quiet``) only the lines marked ``final`` (a command's last line, the
  ``wir3d: done: ...`` summary) are printed; warnings and errors (stderr) always are.
* :class:`StageProgress`: the progress of one optimising stage (``progress(it, total, parts)`` of
  ``pipeline.optimize.loop``, every 50 iterations). Where stderr is a terminal it is one line redrawn in place
  there (``\\r``: stage, iteration, loss, elapsed, time left, a tqdm-formatted bar); elsewhere (logs, CI, a
  pipe) a plain line on stdout at most every :data:`PLAIN_INTERVAL` seconds, with no carriage return or
  escape code. Stages without a loss (the renders) draw nothing: their luigi progress percentage only.
* :func:`stage_console`: the block a stage runs in. luigi runs each stage in a forked process, so two
  stages can write to the terminal at once: every whole line written there (stage lines, warnings) first
  clears the line a progress bar may hold, and the bar is redrawn at its next update. The pipeline's own
  tqdm bars (the optimisation loop's, the renders') see a stderr that is not a terminal, so only this
  module draws on it.
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator, TextIO

QUIET_ENV = "WIR3D_QUIET"
#: seconds between two plain progress lines of one stage (when stderr is not a terminal)
PLAIN_INTERVAL = 10.0
CLEAR_LINE = "\r\x1b[K"
_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| iteration {n_fmt}/{total_fmt}{postfix}, {elapsed} elapsed, {remaining} left"
_PLAIN = "{desc}: iteration {n_fmt}/{total_fmt}{postfix}, {elapsed} elapsed, {remaining} left"

__all__ = ["say", "quiet", "StageProgress", "stage_console", "QUIET_ENV", "PLAIN_INTERVAL"]


def quiet() -> bool:
    """``WIR3D_QUIET`` is set (and not 0): progress and stage lines are off."""
    return os.environ.get(QUIET_ENV, "") not in ("", "0")


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _columns(stream: TextIO) -> int:
    """The width of the terminal ``stream`` is (not $COLUMNS, which a parent process may have set for itself)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns or 100
    except (AttributeError, ValueError, OSError):
        return 100


def _real_stderr() -> TextIO:
    err = sys.stderr
    return err.stream if isinstance(err, _LineClearing) else err


def say(msg: str, final: bool = False) -> None:
    """A line ``wir3d: <msg>`` on stdout (stderr is kept for errors and warnings); ``final``: printed even
    when quiet (a command's last line)."""
    if quiet() and not final:
        return
    err = _real_stderr()
    if _is_tty(err):  # a progress bar may hold the terminal's current line
        err.write(CLEAR_LINE)
        err.flush()
    print(f"wir3d: {msg}", flush=True)


class StageProgress:
    """Live progress of one stage; call it as ``progress(done, total, parts)`` (``parts["total"]``: the loss).

    Args:
        title: e.g. ``stage II (spot.obj)``.
        stream: where a terminal line is drawn (default: stderr); plain lines go to ``plain`` (stdout).
        tty: draw in place (default: whether ``stream`` is a terminal).
        clock: seconds, monotonic (a fake one in tests).
        interval: the least seconds between two plain lines.
    """

    def __init__(self, title: str, stream: TextIO | None = None, plain: TextIO | None = None,
                 tty: bool | None = None, clock: Callable[[], float] = time.monotonic,
                 interval: float = PLAIN_INTERVAL, width: int | None = None) -> None:
        self.title = title
        self.stream = stream if stream is not None else _real_stderr()
        self.plain = plain if plain is not None else sys.stdout
        self.tty = _is_tty(self.stream) if tty is None else tty
        self.clock = clock
        self.interval = interval
        self.width = width
        self.t0 = clock()
        self.first: tuple[int, float] | None = None  # (iteration, time) of the first report: the rate's origin
        self.last_plain: float | None = None
        self.drawn = False
        self.lines = 0  # lines written (plain) or redraws (terminal)

    def rate(self, done: int, now: float) -> float | None:
        """Iterations per second since the first report (None until there are two)."""
        if self.first is None or done <= self.first[0] or now <= self.first[1]:
            return None
        return (done - self.first[0]) / (now - self.first[1])

    def line(self, done: int, total: int, parts: dict, now: float, bar: bool) -> str:
        """The progress text: with a bar (terminal) or without (plain)."""
        from tqdm import tqdm

        loss = parts.get("total")
        postfix = f", loss {loss:.4f}" if isinstance(loss, (int, float)) else ""
        fmt = (_FORMAT if bar else _PLAIN).replace("{postfix}", postfix)
        width = self.width or min(120, _columns(self.stream))
        rate = self.rate(done, now)  # None at the first report: the time left is "?" (the setup is no iteration)
        return tqdm.format_meter(done, max(total, 1), now - self.t0, ncols=width if bar else None,
                                 prefix=f"wir3d: {self.title}", bar_format=fmt, rate=rate,
                                 initial=done if rate is None else 0)

    def __call__(self, done: int, total: int, parts: dict) -> None:
        if quiet():
            return
        now = self.clock()
        if self.first is None:
            self.first = (done, now)
        if self.tty:
            self.stream.write("\r" + self.line(done, total, parts, now, bar=True) + "\x1b[K")
            self.stream.flush()
            self.drawn = True
            self.lines += 1
        elif self.last_plain is None and now - self.t0 >= self.interval or \
                self.last_plain is not None and now - self.last_plain >= self.interval:
            print(self.line(done, total, parts, now, bar=False), file=self.plain, flush=True)
            self.last_plain = now
            self.lines += 1

    def close(self) -> None:
        """Clear the terminal line (the stage's next output starts on an empty line)."""
        if self.drawn:
            self.stream.write(CLEAR_LINE)
            self.stream.flush()
            self.drawn = False


class _LineClearing:
    """A stderr seen by a running stage: not a terminal (the pipeline's tqdm bars stay off; this module draws the
    progress), and on a terminal each line written starts by clearing the line a progress bar may hold."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.clear = _is_tty(stream)
        self.at_line_start = True

    def write(self, text: str) -> int:
        if self.clear and self.at_line_start and text:
            self.stream.write(CLEAR_LINE)
        if text:
            self.at_line_start = text.endswith("\n")
        return self.stream.write(text)

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


@contextmanager
def stage_console() -> Iterator[None]:
    """Run a stage's work with :class:`_LineClearing` as ``sys.stderr`` (restored after)."""
    before = sys.stderr
    sys.stderr = _LineClearing(_real_stderr())
    try:
        yield
    finally:
        sys.stderr = before
