"""Helpers of the export tests: a small cleaned-mesh folder (textured sphere) and headless Chromium."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture
def clean_folder(tmp_path) -> Path:
    """A ``clean`` stage folder: a textured sphere of radius 0.8 (normalised frame), 642 vertices."""
    import trimesh
    from PIL import Image

    folder = tmp_path / "clean"
    folder.mkdir()
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    uv = np.column_stack([0.5 + np.arctan2(V[:, 2], V[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(V[:, 1] / 0.8) / np.pi])
    for name in ("mesh.npz", "render_mesh.npz"):
        np.savez(folder / name, vertices=V, faces=F, uv=uv, center=np.zeros(3), scale=np.float64(1.0))
    checker = ((np.indices((64, 64)).sum(0) // 8) % 2 * 80 + 150).astype(np.uint8)
    Image.fromarray(np.stack([checker] * 3, axis=-1)).save(folder / "texture.png")
    return folder


def sphere_curves(n: int = 6, seed: int = 0) -> torch.Tensor:
    """``n`` curves (n, 4, 3) lying just outside the radius-0.8 sphere, on its camera-facing side."""
    g = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, e = g.uniform(0.3, 1.3), g.uniform(-0.5, 0.5)
        d = g.uniform(0.3, 0.6)
        ts = np.linspace(0, 1, 4)
        pts = [[np.cos(e + 0.3 * d * t) * np.cos(a + d * t), np.sin(e + 0.3 * d * t), np.cos(e + 0.3 * d * t)
                * np.sin(a + d * t)] for t in ts]
        out.append(0.81 * np.asarray(pts))
    return torch.tensor(np.asarray(out), dtype=torch.float32)


def chromium(args: list[str], profile: Path, timeout: float = 90) -> subprocess.CompletedProcess:
    """Run headless Chromium (Debian's ``chromium``) with a fresh profile."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("the viewer tests need headless Chromium: apt-get install -y chromium (make setup)")
    profile.mkdir(parents=True, exist_ok=True)
    return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                          text=True, timeout=timeout)


def page_test_output(dom: str) -> dict:
    """The JSON the viewer's test mode writes into ``<pre id="wir3d-test">``."""
    m = re.search(r'<pre id="wir3d-test">(.*?)</pre>', dom, re.S)
    assert m and m.group(1).strip(), "the viewer wrote no test output"
    return json.loads(html.unescape(m.group(1)))


def page_data(page: str) -> dict:
    """The data JSON embedded in a ``viewer.html``."""
    m = re.search(r'<script id="wir3d-data" type="application/json">(.*?)</script>', page, re.S)
    return json.loads(m.group(1))
