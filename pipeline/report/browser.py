"""Open a report page in headless Chromium: a screenshot and the page's own image check.

Debian's ``chromium`` (``make setup`` installs it). The flags keep it from reaching the network or waiting
for it (without them it hangs on a machine with no network), and a fresh ``--user-data-dir`` per call keeps
runs apart. The page (:mod:`pipeline.report.html`) marks ``<body data-images="ok">`` once every image has
loaded; :func:`check_page` reads it back from ``--dump-dom``.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FLAGS", "find_chromium", "screenshot", "check_page", "PageCheck", "blank_share", "page_problems"]

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--mute-audio")


def find_chromium() -> str | None:
    """The Chromium executable on PATH (``chromium``, ``chromium-browser``, ``google-chrome``) or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("chromium not found on PATH (make setup installs the Debian package)")
    with tempfile.TemporaryDirectory(prefix="wir3d-chromium-") as profile:
        return subprocess.run([exe, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                              text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def screenshot(page: Path, png: Path, size: tuple[int, int] = (1280, 2000), timeout: float = 60.0) -> Path:
    """A PNG of ``page`` as a ``size`` (width, height) window. Raises on a browser failure or timeout."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    r = _run([f"--screenshot={png}", f"--window-size={size[0]},{size[1]}", "--virtual-time-budget=5000",
              Path(page).resolve().as_uri()], timeout)
    if not png.is_file():
        raise RuntimeError(f"chromium wrote no screenshot (exit {r.returncode}): {r.stderr[-500:]}")
    return png


@dataclass
class PageCheck:
    title: str
    images: str  # "ok" | "failed" | "pending" (the check did not run)
    image_count: int
    bad: str
    text_length: int


def check_page(page: Path, timeout: float = 60.0) -> PageCheck:
    """Load ``page`` and read back its image check and title from the DOM."""
    r = _run(["--dump-dom", "--virtual-time-budget=5000", Path(page).resolve().as_uri()], timeout)
    dom = r.stdout
    body = re.search(r"<body([^>]*)>", dom)
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body.group(1))) if body else {}
    title = re.search(r"<title>(.*?)</title>", dom, re.S)
    text = re.sub(r"<[^>]+>", "", re.sub(r"<(script|style)[^>]*>.*?</\1>", "", dom, flags=re.S))
    return PageCheck(title=title.group(1) if title else "", images=attrs.get("data-images", ""),
                     image_count=int(attrs.get("data-image-count", "0") or 0), bad=attrs.get("data-images-bad", ""),
                     text_length=len(text.split()))


def blank_share(png: Path) -> float:
    """Share of the screenshot's pixels that differ clearly from its background (median grey level)."""
    import numpy as np
    from PIL import Image

    a = np.asarray(Image.open(png).convert("L"), dtype=np.float32)
    return float((np.abs(a - np.median(a)) > 40).mean())


def page_problems(page: Path, png: Path, size: tuple[int, int] = (1100, 1400), min_ink: float = 0.01) -> list[str]:
    """Open ``page`` headless: what is wrong with it (``[]``: every image loaded, the page has text and its
    screenshot ``png`` is not blank)."""
    c = check_page(page)
    problems = []
    if c.images != "ok":
        problems.append(f"image check {c.images!r} ({c.image_count} images; not loaded: {c.bad or '-'})")
    if c.text_length < 20:
        problems.append(f"only {c.text_length} words of text")
    share = blank_share(screenshot(page, png, size))
    if share < min_ink:
        problems.append(f"screenshot {png} is blank ({share:.4f} of the pixels differ from the background)")
    return problems
