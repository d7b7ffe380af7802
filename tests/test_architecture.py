"""The house rules that keep the tree readable: no import cycle, leaf modules stay leaves, small modules."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PKG = REPO / "pipeline"
MAX_LINES = 450


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, top_level_only: bool) -> set[str]:
    """Project modules imported by ``path`` (absolute names)."""
    tree = ast.parse(path.read_text())
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and ast.unparse(node.test) in
                   ("TYPE_CHECKING", "typing.TYPE_CHECKING") for stmt in node.body for n in ast.walk(stmt)}
    nodes = tree.body if top_level_only else [n for n in ast.walk(tree) if id(n) not in typing_only]
    out: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("pipeline")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("pipeline"):
                continue
            out.add(target)
            for a in node.names:  # "from . import curves" imports a module
                if (REPO / Path(*f"{target}.{a.name}".split("."))).with_suffix(".py").is_file():
                    out.add(f"{target}.{a.name}")
    return out


def _graph(top_level_only: bool) -> dict[str, set[str]]:
    files = sorted(PKG.rglob("*.py"))
    names = {_module_name(f) for f in files}
    return {_module_name(f): {i for i in _imports(f, top_level_only) if i in names} for f in files}


def test_no_import_cycle_counting_imports_inside_functions():
    """Not at import time, and not through the lazy imports inside functions either (those under
    ``if TYPE_CHECKING:`` are for type checkers only and do not count)."""
    g = _graph(top_level_only=False)
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        state[n] = 1
        for m in g.get(n, ()):
            if m == n or m == n.rsplit(".", 1)[0]:
                continue  # a module importing its own package's __init__ is not a cycle
            if state.get(m) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(m):] + [m]))
            if not state.get(m):
                visit(m, path + [m])
        state[n] = 2

    for n in g:
        if not state.get(n):
            visit(n, [n])


def test_leaf_modules_stay_leaves():
    g = _graph(top_level_only=False)
    assert g["pipeline.io.atomic"] == set(), "atomic writes import nothing from the project"
    assert not any(m.startswith("pipeline.mesh") for m in g["pipeline.io.cache"] | g["pipeline.io.hashing"]), \
        "the cache layer knows nothing of meshes"
    assert all(not m.startswith("pipeline.models.clip") for m in g["pipeline.config.schema"]), \
        "the config schema must not import torch-heavy modules"


def test_library_does_not_import_luigi_or_tasks():
    for f in PKG.rglob("*.py"):
        text = f.read_text()
        assert "import luigi" not in text and "from tasks" not in text, f


def test_modules_are_small():
    files = [*PKG.rglob("*.py"), *(REPO / "wir3d_blender").rglob("*.py")]  # the Blender add-on too
    big = {str(f.relative_to(REPO)): n for f in files if (n := len(f.read_text().splitlines())) > MAX_LINES}
    assert not big, f"modules above {MAX_LINES} lines: {big}"


def test_no_one_letter_aliases_of_project_modules():
    """``from pipeline import metrics as M`` hides where a name lives; import the names themselves."""
    roots = ("pipeline", "tasks", "tests", "benchmarks")
    for f in [p for r in roots for p in (REPO / r).rglob("*.py")]:
        for node in ast.walk(ast.parse(f.read_text())):
            project = (isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("pipeline"))) \
                or (isinstance(node, ast.Import) and any(a.name.startswith("pipeline") for a in node.names))
            if project:
                for a in node.names:
                    assert not (a.asname and len(a.asname) == 1), f"{f}: '{a.name} as {a.asname}'"
