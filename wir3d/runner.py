"""Running a luigi task of ``tasks`` in this process, from any folder: the ``wir3d`` command and the Python API.

luigi reads ``luigi.cfg`` from the working directory; the repository's file selects the local scheduler, two
workers, the project's logging and the exit codes. :func:`configure` sets the same values
(:data:`LUIGI_SETTINGS`, a test keeps the two in step) on luigi's configuration before a task is built, so the
command behaves the same in any folder; :func:`build` runs ``luigi.build`` and turns its summary into the exit
status the ``luigi`` command gives (``[retcode]``: 30 a task failed, ...).
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from typing import Iterator

from pipeline.errors import UserError

__all__ = ["LUIGI_SETTINGS", "configure", "build", "parse_scheduler", "quiet_env", "exit_status", "up_to_date"]

#: the settings of the repository's luigi.cfg
LUIGI_SETTINGS: dict[str, dict[str, str]] = {
    "core": {"local_scheduler": "true", "workers": "2", "no_configure_logging": "true",
             "parallel_scheduling": "false"},
    "worker": {"keep_alive": "false"},
    "retcode": {"already_running": "10", "missing_data": "20", "not_run": "25", "task_failed": "30",
                "scheduling_error": "35", "unhandled_exception": "40"},
}


def parse_scheduler(text: str) -> tuple[str, int]:
    """``HOST:PORT`` of a luigid -> (host, port).

    Raises:
        UserError: not HOST:PORT.
    """
    host, _, port = str(text).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--scheduler {text}: expected HOST:PORT of a luigid, e.g. localhost:8082")
    return host, int(port)


def configure(workers: int = 2, scheduler: str | None = None) -> None:
    """Set :data:`LUIGI_SETTINGS` (with ``workers``, and a central ``scheduler`` HOST:PORT if given) on luigi's
    configuration. With a central scheduler, stages another machine runs are not failures (exit 0, as
    ``make batch SCHEDULER=...``)."""
    import luigi.configuration

    if workers < 1:
        raise UserError(f"--workers {workers}: at least 1")
    settings = {section: dict(items) for section, items in LUIGI_SETTINGS.items()}
    settings["core"]["workers"] = str(workers)
    if scheduler:
        host, port = parse_scheduler(scheduler)
        settings["core"].update(local_scheduler="false", scheduler_host=host, scheduler_port=str(port))
        settings["retcode"].update(already_running="0", not_run="0")
    cfg = luigi.configuration.get_config()
    for section, items in settings.items():
        if not cfg.has_section(section):
            cfg.add_section(section)
        for key, value in items.items():
            cfg.set(section, key, value)


@contextmanager
def quiet_env(quiet: bool) -> Iterator[None]:
    """``WIR3D_QUIET`` for the block (the forked stage processes inherit it)."""
    from tasks._console import QUIET_ENV

    before = os.environ.get(QUIET_ENV)
    if quiet:
        os.environ[QUIET_ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = before


def exit_status(worker) -> int:
    """The exit status of ``luigi --module tasks ...`` for this run (``luigi.retcodes.run_with_retcodes``)."""
    from luigi import execution_summary
    from luigi.retcodes import retcode

    codes = retcode()
    sets = execution_summary._summary_dict(worker)
    root = execution_summary._root_task(worker)
    found = (
        (codes.missing_data, "still_pending_ext"), (codes.task_failed, "failed"),
        (codes.already_running, "run_by_other_worker"), (codes.scheduling_error, "scheduling_error"),
        (codes.not_run, "not_run"),
    )
    status = max((code if sets.get(name) else 0) for code, name in found)
    if status == 0 and root not in sets["completed"] and root not in sets["already_done"]:
        return codes.not_run
    return status


def up_to_date(result, task) -> bool:
    """``task`` was complete before the run (luigi ran nothing for it)."""
    from luigi import execution_summary

    return task in execution_summary._summary_dict(result.worker)["already_done"]


def build(task, workers: int = 2, scheduler: str | None = None) -> tuple[int, object]:
    """Run ``task`` (a luigi task of ``tasks``, made after :func:`configure`) and what it requires.

    Returns:
        (exit status, luigi's ``LuigiRunResult``).
    """
    import luigi

    import tasks

    tasks._T0, tasks._STARTED = time.perf_counter(), time.time()  # this run's seconds and stages
    kw: dict = {"workers": workers, "detailed_summary": True,
                "local_scheduler": not scheduler}
    if scheduler:
        host, port = parse_scheduler(scheduler)
        kw.update(scheduler_host=host, scheduler_port=port)
    result = luigi.build([task], **kw)
    return exit_status(result.worker), result
