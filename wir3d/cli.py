"""The ``wir3d`` command (``python -m wir3d``): a subcommand per job, each a thin layer over what exists.

::

    wir3d abstract MESH [--preset NAME] [--curves N] [--up AXIS] [--out DIR] [--seed N] [--set "k=v ..."] ...
    wir3d refine RESULT --keypoints FILE [--curves-per-keypoint N] [--iterations N] [--out DIR]
    wir3d deform RESULT --edit FILE [--out DIR] [--tau T] [--top-k K]
    wir3d batch DATASET [--preset NAME] [--curves N] [--out DIR] [--set "k=v ..."] [--up AXIS]
    wir3d compare A B [--out FILE.md]       wir3d report RESULT [--keypoints FILE]
    wir3d export RESULT [FORMAT ...]        wir3d view RESULT

``abstract``, ``refine``, ``deform`` and ``batch`` build the luigi task of ``tasks`` (``Abstract``, ``Refine``,
``Deform``, ``Batch``) and run it in this process (:mod:`wir3d.runner`: the local scheduler unless
``--scheduler HOST:PORT``, ``--workers`` stages at once, from any folder); their options are the task's luigi
parameters, each with the parameter's description as its help (the README's table), so
``luigi --module tasks Abstract --mesh M ...`` is the same run. ``--curves N`` is the config override
``run.n_curves=N``. ``report``, ``compare`` and ``export`` call ``python -m pipeline.report`` and
``python -m pipeline.export``.

Exit status: 0 done; 2 a mistake in the input, printed as one line ``wir3d: error: ...``; otherwise the code of
luigi.cfg's ``[retcode]`` (30: a stage failed, its traceback above).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.errors import UserError

__all__ = ["main", "build_parser", "TASK_COMMANDS", "RUN_OPTIONS"]

#: subcommand -> (luigi task of ``tasks``, its positional parameter and metavar, its options, summary)
TASK_COMMANDS: dict[str, tuple[str, str, str, tuple[str, ...], str]] = {
    "abstract": ("Abstract", "mesh", "MESH", ("preset", "curves", "up", "out", "seed", "encoder", "keypoints", "set"),
                 "a mesh -> sparse 3D curves, metrics, report.html and exports in a result folder"),
    "refine": ("Refine", "run", "RESULT", ("keypoints", "curves_per_keypoint", "iterations", "out"),
               "new curves around keypoints, the result's curves kept (a new result folder)"),
    "deform": ("Deform", "run", "RESULT", ("edit", "out", "tau", "top_k"),
               "the result's cleaned mesh deformed by moving its curves (edit.json, e.g. from viewer.html)"),
    "batch": ("Batch", "dataset", "DATASET", ("preset", "curves", "out", "set", "up"),
              "every mesh file under a folder through abstract; summary.csv / .md / .json and index.html"),
}
OTHER_COMMANDS = {
    "compare": "two batch folders side by side -> compare.md",
    "report": "report.html of a result folder (or every report and index.html of a batch folder)",
    "export": "write a result folder's exports again (curves.obj / .ply, svg/, curves.blend, viewer.html, ...)",
    "view": "open a result's viewer.html in the browser (written first if missing)",
}
#: options of every task subcommand that are not parameters of its task (name, metavar, type, help)
RUN_OPTIONS: tuple[tuple[str, str | None, type | None, str], ...] = (
    ("workers", "N", int, "independent stages run at once; 2 by default, so the novel-view and turntable renders "
                          "overlap the optimisation (same curves)"),
    ("scheduler", "HOST:PORT", str, "a central luigid to share the work with (default: the local scheduler)"),
    ("quiet", None, None, "no progress or stage lines; warnings, errors and the final wir3d: done: line stay"),
)
CURVES_HELP = "the abstraction level: the most strokes a result holds (run.n_curves; default: the preset's)"
METAVARS = {"preset": "NAME", "out": "DIR", "seed": "N", "encoder": "MODE", "keypoints": "FILE", "set": '"k=v ..."',
            "up": "AXIS", "curves": "N", "edit": "FILE", "curves_per_keypoint": "N", "iterations": "N", "tau": "T",
            "top_k": "K"}


class _Parser(argparse.ArgumentParser):
    """A usage mistake is one line ``wir3d: error: ...`` (exit status 2), like every other input mistake."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"wir3d: error: {message} (see {self.prog} --help)\n")


def _help(text: str) -> str:
    return " ".join(str(text).split()).replace("%", "%%")


def _param_type(param) -> type:
    import luigi

    if isinstance(param, luigi.IntParameter):
        return int
    if isinstance(param, luigi.FloatParameter):
        return float
    return str


def _presets() -> str:
    from pipeline.config.presets import CONFIG_DIR

    return ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))


def _add_task_options(sp: argparse.ArgumentParser, name: str) -> None:
    from luigi.parameter import _no_value

    import tasks

    task_name, positional, metavar, options, _ = TASK_COMMANDS[name]
    cls = getattr(tasks, task_name)
    params = dict(cls.get_params())
    sp.add_argument(positional, metavar=metavar, help=_help(params[positional].description or ""))
    for opt in options:
        flag = "--" + opt.replace("_", "-")
        if opt == "curves":  # the config override run.n_curves (Abstract's own --curves says what it means)
            p = dict(tasks.Abstract.get_params()).get("curves")
            sp.add_argument(flag, type=int, metavar="N", help=_help(getattr(p, "description", None) or CURVES_HELP))
            continue
        p = params[opt]
        text = p.description or ""
        if opt == "preset":
            text += f" (one of: {_presets()})"
        required = p._default is _no_value
        sp.add_argument(flag, dest=opt, type=_param_type(p), metavar=METAVARS.get(opt, "VALUE"), required=required,
                        help=_help(text))
    for opt, mv, typ, text in RUN_OPTIONS:
        if typ is None:
            sp.add_argument(f"--{opt}", action="store_true", help=_help(text))
        else:
            sp.add_argument(f"--{opt}", type=typ, metavar=mv, default=2 if opt == "workers" else None,
                            help=_help(text))


def _add_other_options(sp: argparse.ArgumentParser, name: str) -> None:
    if name == "compare":
        sp.add_argument("a", metavar="A", help="batch folder A")
        sp.add_argument("b", metavar="B", help="batch folder B")
        sp.add_argument("--out", metavar="FILE", help="a .md file or a folder (default results/compare-<A>-<B>/)")
    elif name == "report":
        sp.add_argument("result", metavar="RESULT", help="a result folder or a batch folder")
        sp.add_argument("--keypoints", metavar="FILE", help="keypoint file of the run (draws the keypoint overlay)")
    elif name == "export":
        from pipeline.export import EXPORTERS

        sp.add_argument("result", metavar="RESULT", help="a result folder")
        sp.add_argument("formats", metavar="FORMAT", nargs="*",
                        help=f"what to write (default: every format): {' '.join(EXPORTERS)}")
    elif name == "view":
        sp.add_argument("result", metavar="RESULT", help="a result folder")


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the subcommand named in ``argv`` (all of them when None) gets its options, so
    ``wir3d --help`` does not import the pipeline."""
    from . import __doc__ as pkg_doc, __version__

    ap = _Parser(prog="wir3d", description=(pkg_doc or "").strip().splitlines()[0],
                 epilog="wir3d COMMAND --help lists a command's options.")
    ap.add_argument("--version", action="version", version=f"wir3d {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = next((a for a in argv if not a.startswith("-")), None) if argv is not None else None
    for name, summary in [(n, spec[-1]) for n, spec in TASK_COMMANDS.items()] + list(OTHER_COMMANDS.items()):
        sp = sub.add_parser(name, help=summary, description=summary)
        if argv is None or chosen == name:
            (_add_task_options if name in TASK_COMMANDS else _add_other_options)(sp, name)
    return ap


def _task(name: str, args: argparse.Namespace):
    import tasks

    task_name, positional, _, options, _ = TASK_COMMANDS[name]
    kw = {opt: getattr(args, opt) for opt in options if opt != "curves" and getattr(args, opt) is not None}
    kw[positional] = getattr(args, positional)
    if "curves" in options and args.curves:  # 0: the preset's
        kw["set"] = f"{kw.get('set', '')} run.n_curves={args.curves}".strip()
    return getattr(tasks, task_name)(**kw)


def _input_problem(task) -> UserError | None:
    """The mistake in the input that stops the run before any work (the check the task itself makes)."""
    import tasks

    if isinstance(task, tasks.Batch):
        try:
            task.items
        except UserError as e:
            return e
        return None
    return task.resolved if isinstance(task.resolved, UserError) else None


def _run_task(name: str, args: argparse.Namespace) -> int:
    from .runner import LUIGI_SETTINGS, build, configure, quiet_env, up_to_date

    configure(args.workers, args.scheduler)
    task = _task(name, args)
    problem = _input_problem(task)
    if problem is not None:
        raise problem
    with quiet_env(args.quiet):
        status, result = build(task, args.workers, args.scheduler)
    if status == 0 and up_to_date(result, task):  # luigi ran nothing: say so rather than nothing
        from tasks import say

        say(f"done: {_out(task)}: up to date (written by an earlier run; nothing to do)", final=True)
    elif status == int(LUIGI_SETTINGS["retcode"]["scheduling_error"]):  # luigi logs why at a level not shown
        print("wir3d: error: the run could not be scheduled (a task's requires() or complete() raised); "
              "WIR3D_VERBOSE=1 shows the traceback", file=sys.stderr)
    return status


def _out(task) -> Path:
    r = getattr(task, "resolved", None)
    return r["out"] if isinstance(r, dict) else task.out_dir()


def _view(result: str) -> int:
    import webbrowser

    folder = Path(result).expanduser()
    if not (folder / "curves.json").is_file():
        raise UserError(f"{result} is not a result folder (no curves.json); run wir3d abstract first")
    page = folder / "viewer.html"
    if not page.is_file():
        from pipeline.export.__main__ import main as export_main

        if export_main([str(folder), "viewer.html"]) != 0:
            return 2
    uri = page.resolve().as_uri()
    if webbrowser.open(uri):
        print(f"wir3d: opened {uri}")
    else:
        print(f"wir3d: no browser found; open {uri}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(argv).parse_args(argv)
    try:
        if args.command in TASK_COMMANDS:
            return _run_task(args.command, args)
        if args.command == "view":
            return _view(args.result)
        if args.command == "export":
            from pipeline.export.__main__ import main as export_main

            return export_main([args.result, *args.formats])
        from pipeline.report.__main__ import main as report_main

        if args.command == "report":
            return report_main(["report", args.result] + (["--keypoints", args.keypoints] if args.keypoints else []))
        return report_main(["compare", args.a, args.b] + (["--out", args.out] if args.out else []))
    except UserError as e:
        print(f"wir3d: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nwir3d: interrupted; the same command resumes the run", file=sys.stderr)
        return 130
