"""Where pretrained weights are looked for, and whether a download may be tried.

The user's weights directory is config ``run.weights_dir`` if non-empty, else ``$WIR3D_WEIGHTS``, else
the CLIP cache ``~/.cache/clip``; each model family then also looks in its own usual cache. A missing file
is downloaded by the libraries' own code only when the host answers (and ``$WIR3D_OFFLINE`` is not set),
so an offline machine fails fast with a one-line :class:`~pipeline.errors.WeightsError`.
"""

from __future__ import annotations

import os
import socket
import urllib.parse
from pathlib import Path

__all__ = ["ENV_WEIGHTS", "ENV_OFFLINE", "CLIP_DEFAULT_CACHE", "weights_dir", "user_dir", "search_dirs",
           "downloads_allowed"]

ENV_WEIGHTS = "WIR3D_WEIGHTS"
ENV_OFFLINE = "WIR3D_OFFLINE"
CLIP_DEFAULT_CACHE = "~/.cache/clip"


def weights_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The user's weights directory: ``explicit`` (config ``run.weights_dir``) if non-empty, else
    ``$WIR3D_WEIGHTS`` if set, else the CLIP cache ``~/.cache/clip``.

    CLIP checkpoints and the LPIPS backbones are looked for here first, then in the usual caches
    (``~/.cache/clip``, ``torch.hub.get_dir()/checkpoints``); downloads go here.
    """
    if explicit is not None and str(explicit).strip():
        return Path(str(explicit)).expanduser()
    env = os.environ.get(ENV_WEIGHTS, "").strip()
    if env:
        return Path(env).expanduser()
    return Path(CLIP_DEFAULT_CACHE).expanduser()




def user_dir(explicit: str | os.PathLike | None) -> Path | None:
    """The directory the user named (argument or env), or None for 'the default caches'."""
    if explicit is not None and str(explicit).strip():
        return Path(str(explicit)).expanduser()
    env = os.environ.get(ENV_WEIGHTS, "").strip()
    return Path(env).expanduser() if env else None


def search_dirs(explicit: str | os.PathLike | None, default: Path) -> list[Path]:
    user = user_dir(explicit)
    dirs = [user] if user is not None else []
    if default not in dirs:
        dirs.append(default)
    return dirs


def downloads_allowed(download: bool | None, url: str) -> bool:
    """Whether to try a download: ``download`` if given, else unless ``$WIR3D_OFFLINE`` is set;
    then a 3-second TCP probe of the host, so an offline machine fails fast instead of hanging."""
    if download is None:
        download = os.environ.get(ENV_OFFLINE, "").strip().lower() in ("", "0", "false", "no")
    if not download:
        return False
    host = urllib.parse.urlparse(url).hostname
    try:
        with socket.create_connection((host, 443), timeout=3.0):
            return True
    except OSError:
        return False

