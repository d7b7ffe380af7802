"""The Makefile: ``make`` alone is ``make help``, and it lists every target with its ``## target: text`` line."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from conftest import REPO

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


def _targets() -> list[str]:
    text = (REPO / "Makefile").read_text()
    return [m.group(1) for m in re.finditer(r"^([A-Za-z][\w-]*):(?!=)", text, re.M)]


def test_make_alone_lists_every_target_with_its_comment():
    text = (REPO / "Makefile").read_text()
    targets = _targets()
    assert {"help", "setup", "demo", "test", "test-fast"} <= set(targets)
    listed = {}
    for args in ([], ["help"]):
        r = subprocess.run(["make", "-s", *args], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        listed[tuple(args)] = r.stdout
    assert listed[()] == listed[("help",)]                                    # help is the default goal
    lines = {line.split()[0]: line.split(None, 1)[1] for line in listed[()].splitlines() if line.strip()}
    assert list(lines) == targets                                            # every target, in file order
    for t in targets:
        comment = re.search(rf"^## {re.escape(t)}: *(.*)$", text, re.M)
        assert comment and lines[t] == comment.group(1).strip(), t


def test_demo_target_builds_the_procedural_mesh_and_abstracts_it():
    r = subprocess.run(["make", "--no-print-directory", "-n", "demo", "DEMO_PRESET=smoke"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    cmds = [c for c in r.stdout.splitlines() if not c.startswith("make")]  # a make inside `make test` adds directory lines
    assert cmds[0].endswith("python -m pipeline.mesh.procedural demo results/demo-mesh")
    assert cmds[1].endswith("wir3d abstract results/demo-mesh/demo.obj --preset smoke --out results/demo")
    r = subprocess.run(["make", "--no-print-directory", "-n", "demo"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert "--preset quick " in r.stdout                                     # the first look: under two minutes
