"""The ``wir3d abstract`` subprocess behind the "Abstract" button (plain Python: no bpy).

A reader thread copies the command's output (stdout and stderr together) line by line into a queue; the
modal operator's timer calls :meth:`Job.poll` on Blender's main thread, which drains the queue, keeps the
latest line as the progress text and the ``wir3d: error: ...`` line for the report. Nothing here touches
Blender data, so the thread never does either.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import threading
from collections import deque
from pathlib import Path

__all__ = ["UP_AXES", "command", "find_executable", "Job"]

#: the --up values of the wir3d command
UP_AXES = ("x", "y", "z", "-x", "-y", "-z")


def find_executable(value: str) -> str | None:
    """The ``wir3d`` executable named by ``value``: a path to an executable file, or a name on ``PATH``."""
    value = (value or "wir3d").strip()
    p = Path(os.path.expanduser(value))
    if (os.sep in value or (os.altsep and os.altsep in value)) and p.is_file() and os.access(p, os.X_OK):
        return str(p)
    return shutil.which(value)


def command(executable: str, mesh: str | Path, preset: str, curves: int, up: str, out: str | Path) -> list[str]:
    """``wir3d abstract MESH --preset P --curves N --up U --out DIR`` as an argument list."""
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    # "--up=-z": a value starting with "-" must be glued to its option
    return [executable, "abstract", str(mesh), "--preset", str(preset), "--curves", str(int(curves)),
            f"--up={up}", "--out", str(out)]


class Job:
    """One running command; :meth:`poll` from the main thread, :meth:`cancel` to stop it."""

    def __init__(self, argv: list[str], cwd: str | None = None) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.argv = list(argv)
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, errors="replace", bufsize=1,
                                     cwd=cwd, env=env)
        self._lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name="wir3d-output", daemon=True)
        self._reader.start()
        self.latest = ""
        self.error: str | None = None
        self.tail: deque[str] = deque(maxlen=20)
        self.returncode: int | None = None

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:  # text mode: "\r" (a redrawn progress bar) also ends a line
            self._lines.put(line)
        self.proc.stdout.close()

    def _drain(self) -> None:
        while True:
            try:
                line = self._lines.get_nowait().strip()
            except queue.Empty:
                return
            if not line:
                continue
            self.tail.append(line)
            if line.startswith("wir3d: error:"):
                self.error = line
            self.latest = line

    def poll(self) -> int | None:
        """Read what the command printed since the last call; its exit code once it has ended (and all its
        output is read), else None."""
        self._drain()
        if self.returncode is None and self.proc.poll() is not None:
            self._reader.join(timeout=5)
            self._drain()
            self.returncode = self.proc.returncode
        return self.returncode

    def failure(self) -> str:
        """What to report when the command failed: its ``wir3d: error:`` line, else its last line."""
        if self.error:
            return self.error
        last = self.tail[-1] if self.tail else "no output"
        return f"wir3d exited with code {self.returncode}: {last}"

    def cancel(self) -> None:
        """Stop the command (terminate, then kill after 5 s)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.poll()
