"""tasks._console: the live progress line of an optimising stage, plain lines for logs, --quiet."""

from __future__ import annotations

import io
import re
import sys

import pytest

from tasks import StageTask
from tasks._console import CLEAR_LINE, PLAIN_INTERVAL, QUIET_ENV, StageProgress, say, stage_console


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def _feed(progress: StageProgress, clock: FakeClock, total: int, seconds_per_report: float) -> None:
    """Reports every 50 iterations, as pipeline.optimize.loop makes them."""
    for it in range(50, total + 1, 50):
        clock.t += seconds_per_report
        progress(it, total, {"total": 1.0 / it, "line": 0.5})


@pytest.fixture(autouse=True)
def _not_quiet(monkeypatch):
    monkeypatch.delenv(QUIET_ENV, raising=False)


def test_plain_lines_come_at_most_once_per_interval_and_say_the_iteration_and_time_left():
    clock, out = FakeClock(), io.StringIO()
    p = StageProgress("stage II (spot.obj)", stream=io.StringIO(), plain=out, tty=False, clock=clock)
    _feed(p, clock, 1500, 1.3)                        # 30 reports over 39 s
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 == p.lines                  # at 10.4, 20.8, 31.2 s: one per 10 s
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
    first = lines[0]
    assert first.startswith("wir3d: stage II (spot.obj): iteration 400/1500, loss 0.0025, 00:10 elapsed, ")
    # 350 iterations in 9.1 s since the first report: 1100 left at 38.5 it/s -> 28.6 s
    assert first.endswith("00:28 left")
    its = [int(re.search(r"iteration (\d+)/", l).group(1)) for l in lines]
    assert its == sorted(its) and len(set(its)) == 3


def test_a_slow_stage_gets_a_line_per_interval_not_per_report():
    clock, out = FakeClock(), io.StringIO()
    p = StageProgress("stage I (cow.obj)", stream=io.StringIO(), plain=out, tty=False, clock=clock)
    _feed(p, clock, 2000, 4.0)                         # a report every 4 s for 160 s
    stamps = [int(m) * 60 + int(s) for m, s in re.findall(r"(\d\d):(\d\d) elapsed", out.getvalue())]
    assert len(stamps) == 13 and all(b - a >= PLAIN_INTERVAL for a, b in zip(stamps, stamps[1:]))


def test_on_a_terminal_the_line_is_redrawn_in_place_at_every_report_and_cleared_at_the_end():
    clock, err = FakeClock(), FakeTTY()
    p = StageProgress("stage I (spot.obj)", stream=err, plain=io.StringIO(), clock=clock, width=100)
    assert p.tty
    _feed(p, clock, 300, 1.0)
    text = err.getvalue()
    draws = text.split("\r")[1:]
    assert len(draws) == 6 and "\n" not in text
    assert "iteration 300/300" in draws[-1] and "%|" in draws[-1] and "left" in draws[-1]
    assert [re.search(r"iteration (\d+)", d).group(1) for d in draws] == ["50", "100", "150", "200", "250", "300"]
    assert draws[0].endswith("? left\x1b[K") and draws[1].endswith("00:04 left\x1b[K")  # 50 it/s from the 2nd report
    p.close()
    assert err.getvalue().endswith(CLEAR_LINE)


def test_quiet_draws_nothing_and_keeps_only_the_final_line(monkeypatch, capsys):
    monkeypatch.setenv(QUIET_ENV, "1")
    clock, err, out = FakeClock(), FakeTTY(), io.StringIO()
    p = StageProgress("stage I (spot.obj)", stream=err, plain=out, clock=clock)
    _feed(p, clock, 600, 5.0)
    assert err.getvalue() == "" and out.getvalue() == ""
    say("stage I (spot.obj)")
    say("done: results/spot: 40 curves", final=True)
    assert capsys.readouterr().out == "wir3d: done: results/spot: 40 curves\n"


def test_a_stage_sees_a_stderr_that_is_no_terminal_and_whose_lines_clear_the_bar(monkeypatch):
    tty = FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    with stage_console():
        assert not sys.stderr.isatty()                 # the pipeline's own tqdm bars stay off
        print("wir3d: warning: one", file=sys.stderr)
        sys.stderr.write("wir3d: warn")                # a line written in pieces is cleared once
        sys.stderr.write("ing: two\n")
    assert sys.stderr is tty
    assert tty.getvalue() == f"{CLEAR_LINE}wir3d: warning: one\n{CLEAR_LINE}wir3d: warning: two\n"
    plain = io.StringIO()
    monkeypatch.setattr(sys, "stderr", plain)
    with stage_console():
        print("wir3d: warning: three", file=sys.stderr)
    assert plain.getvalue() == "wir3d: warning: three\n"  # logs get the text as it is


def test_only_a_report_with_a_loss_draws_the_line():
    """The renders report images (no loss): they keep their stage line and luigi's percentage only."""
    drawn, status, percent = [], [], []

    class Stub:
        _bar = staticmethod(lambda d, t, p: drawn.append(d))
        _status = staticmethod(status.append)
        set_progress_percentage = staticmethod(percent.append)

    StageTask._progress(Stub(), 6, 24, {})
    StageTask._progress(Stub(), 50, 1500, {"total": 0.25})
    assert drawn == [50] and status == ["iteration 50/1500 loss 0.2500"] and percent == [25, 3]
