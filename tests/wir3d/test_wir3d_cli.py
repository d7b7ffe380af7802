"""The wir3d command without a run: its help (from the luigi parameters and the README's table), one-line
errors before any work, the luigi settings it brings along, export / view / report."""

from __future__ import annotations

import configparser
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from wir3d import cli
from wir3d.runner import LUIGI_SETTINGS, parse_scheduler

COMMANDS = list(cli.TASK_COMMANDS) + list(cli.OTHER_COMMANDS)


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _options(parser_args: list[str]) -> dict[str, str]:
    """--flag (or the positional's metavar) -> its help, of one subcommand."""
    ap = cli.build_parser(parser_args)
    sub = next(a for a in ap._actions if a.dest == "command").choices[parser_args[0]]
    return {(a.option_strings[0] if a.option_strings else a.metavar): a.help for a in sub._actions if a.help}


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help(capsys, command):
    text = _help(capsys, command)
    assert text.startswith(f"usage: wir3d {command}")
    for opt in cli.TASK_COMMANDS.get(command, ("", "", "", ()))[3]:
        assert "--" + opt.replace("_", "-") in text, opt


def test_the_command_runs_from_any_folder_and_its_help_needs_no_pipeline(tmp_path):
    """The console script of pyproject.toml ([project.scripts], installed by make setup) and python -m wir3d."""
    exe = Path(sys.executable).parent / "wir3d"
    assert exe.is_file(), "no wir3d command in the virtualenv: run make setup"
    r = subprocess.run([str(exe), "abstract", "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--curves N" in r.stdout and "--scheduler HOST:PORT" in r.stdout, r.stderr
    code = "import sys, wir3d.cli; wir3d.cli.build_parser(['--help']); print('torch' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False", r.stderr       # `wir3d --help` is quick
    r = subprocess.run([sys.executable, "-m", "wir3d", "--help"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and all(c in r.stdout for c in COMMANDS)


def _readme_table() -> dict[str, str]:
    """The README's parameter table: flag (or MESH) -> meaning, markdown code marks removed."""
    text = (REPO / "README.md").read_text()
    table = text[text.index("| option | meaning |"):].split("\n\n")[0].splitlines()[2:]
    rows = {}
    for line in table:
        m = re.match(r"^\| `((?:--)?[A-Za-z][\w-]*)[^`]*` \| (.+) \|$", line)
        assert m, line
        rows[m.group(1)] = m.group(2).replace("`", "")
    return rows


def test_the_readme_table_is_the_help_of_wir3d_abstract():
    """One table: each README row is the help of that option (the luigi parameter's description)."""
    table = _readme_table()
    helps = _options(["abstract"])
    assert set(table) == set(helps) - {"-h"}, (sorted(table), sorted(helps))
    for flag, meaning in table.items():
        assert " ".join(meaning.split()) in " ".join(helps[flag].replace("%%", "%").split()), flag


def test_the_luigi_settings_are_those_of_the_repository_luigi_cfg():
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "luigi.cfg")
    assert {s: dict(cfg[s]) for s in LUIGI_SETTINGS} == LUIGI_SETTINGS


def _one_error_line(capsys, argv: list[str], needle: str, status: int = 2) -> None:
    assert cli.main(argv) == status
    cap = capsys.readouterr()
    lines = [l for l in cap.err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("wir3d: error: ") and needle in lines[0], cap.err
    assert "Traceback" not in cap.err + cap.out


@pytest.mark.parametrize("args,needle", [
    (["abstract", "{tmp}/nope.obj", "--preset", "smoke"], "not found"),
    (["abstract", "{spot}", "--preset", "does-not-exist"], "unknown preset"),
    (["abstract", "{spot}", "--preset", "smoke", "--set", "stage1.bogus=1"], "stage1.bogus"),
    (["abstract", "{spot}", "--preset", "smoke", "--curves", "-3"], "n_curves"),
    (["abstract", "{spot}", "--out", "{tmp}/file.txt"], "names an existing file"),
    (["abstract", "{spot}", "--scheduler", "nohost"], "HOST:PORT"),
    (["refine", "{tmp}", "--keypoints", "{tmp}/kp.json"], "not a WIR3D result folder"),
    (["deform", "{tmp}/none", "--edit", "{tmp}/e.json"], "does not exist"),
    (["batch", "{tmp}/none"], "is not a folder"),
    (["export", "{tmp}", "curves.obj", "nope"], "unknown format"),
    (["report", "{tmp}/none"], "none"),
    (["view", "{tmp}"], "not a result folder"),
])
def test_a_mistake_is_one_line_and_status_2_before_any_work(tmp_path, spot_path, capsys, monkeypatch, args, needle):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    (tmp_path / "file.txt").write_text("x")
    argv = [a.format(tmp=tmp_path, spot=spot_path) for a in args]
    _one_error_line(capsys, argv, needle)
    assert not (tmp_path / "cache").exists()           # nothing ran


def test_a_usage_mistake_is_one_line_too(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["abstract"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("wir3d: error: the following arguments are required: MESH")
    with pytest.raises(SystemExit):
        cli.main(["abstract", "x.obj", "--curves", "many"])
    assert capsys.readouterr().err.startswith("wir3d: error: argument --curves: invalid int value")


def test_scheduler_addresses():
    assert parse_scheduler("localhost:8082") == ("localhost", 8082)
    assert parse_scheduler("10.0.0.5:80") == ("10.0.0.5", 80)
    for bad in ("8082", "host:", "host:port", ":8082", "host:0"):
        with pytest.raises(Exception):
            parse_scheduler(bad)


def test_view_opens_the_viewer_of_a_result(tmp_path, monkeypatch, capsys):
    (tmp_path / "curves.json").write_text("{}")
    (tmp_path / "viewer.html").write_text("<html></html>")
    opened = []
    monkeypatch.setattr("webbrowser.open", lambda uri: opened.append(uri) or True)
    assert cli.main(["view", str(tmp_path)]) == 0
    assert opened == [(tmp_path / "viewer.html").resolve().as_uri()]
    assert capsys.readouterr().out == f"wir3d: opened {opened[0]}\n"
    monkeypatch.setattr("webbrowser.open", lambda uri: False)  # no browser (a server): say where it is
    assert cli.main(["view", str(tmp_path)]) == 0
    assert "no browser found; open file://" in capsys.readouterr().out


def test_curves_is_the_config_override_run_n_curves():
    args = cli.build_parser(["abstract"]).parse_args(["abstract", "m.obj", "--curves", "12", "--set", "run.seed=3"])
    task = cli._task("abstract", args)
    assert task.set == "run.seed=3 run.n_curves=12" and task.curves == 0
    args = cli.build_parser(["batch"]).parse_args(["batch", "meshes", "--curves", "8"])
    assert cli._task("batch", args).set == "run.n_curves=8"
    args = cli.build_parser(["abstract"]).parse_args(["abstract", "m.obj"])
    assert cli._task("abstract", args).set == ""        # the preset's


def test_the_layers_import_downwards_only():
    """pipeline/ knows nothing of luigi, tasks/ or wir3d/; tasks/ nothing of wir3d/ (which builds on both)."""
    for root, banned in (("pipeline", ("import luigi", "from tasks", "import tasks", "from wir3d", "import wir3d")),
                         ("tasks", ("from wir3d", "import wir3d"))):
        for f in (REPO / root).rglob("*.py"):
            text = f.read_text()
            assert not any(b in text for b in banned), f
    assert all(len(f.read_text().splitlines()) <= 450 for f in (REPO / "wir3d").glob("*.py"))
