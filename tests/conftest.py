"""Shared fixtures. Paths to the shared benchmark meshes are used in place (never copied)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_MESHES = (REPO / ".." / "shared" / "meshes").resolve()


def shared_mesh(name: str) -> Path:
    p = SHARED_MESHES / name / f"{name}.obj"
    if not p.is_file():
        pytest.skip(f"shared mesh {p} not available")
    return p


@pytest.fixture
def spot_path() -> Path:
    return shared_mesh("spot")


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
