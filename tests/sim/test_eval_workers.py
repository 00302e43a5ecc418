"""``sim eval --workers N`` gives the same report for any N, and shows its progress by the rule
the training bar follows: redrawn in place on a terminal, a line every few seconds in a pipe."""

from __future__ import annotations

import io
import json

from trackd.cli import main
from trackd.sim.evaluate import EvalProgress
from trackd.sim.lockstep import CourseResult


def test_one_and_two_workers_give_the_same_report(capsys):
    reports = []
    for workers in ("1", "2"):
        assert main(["sim", "eval", "--policy", "expert", "-n", "3", "--seed", "40", "--json",
                     "--workers", workers]) == 0
        printed = capsys.readouterr()
        reports.append(json.loads(printed.out))  # the progress went to stderr, not into the JSON
    assert reports[0] == reports[1]
    assert [r["course"] for r in reports[0]["runs"]] == ["random-40-d0.5", "random-41-d0.5", "random-42-d0.5"]


def test_workers_below_one_is_one_line(capsys):
    assert main(["sim", "eval", "--policy", "expert", "-n", "2", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "--workers must be at least 1, got 0" in err and len(err.strip().splitlines()) == 1


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def result(success: bool) -> CourseResult:
    return CourseResult("c", 0, "delivered" if success else "stalled", "", 10.0, 9.0 if success else None, 100)


def test_on_a_terminal_the_progress_is_one_line_redrawn_and_cleared():
    stream, clock = Tty(), [0.0]
    progress = EvalProgress(3, stream, clock=lambda: clock[0])
    for i, ok in enumerate((True, False, True)):
        clock[0] += 2.0
        progress(i, result(ok))
    progress.close()
    text = stream.getvalue()
    assert "\n" not in text and text.count("\r\x1b[2K") == 4  # three redraws, then cleared
    assert "sim eval: 1/3 courses, 1 delivered, 2 s, ~4 s left" in text
    assert "sim eval: 3/3 courses, 2 delivered, 6 s" in text


def test_in_a_pipe_a_plain_line_every_interval_and_no_carriage_return():
    stream, clock = io.StringIO(), [0.0]
    progress = EvalProgress(20, stream, interval_s=5.0, clock=lambda: clock[0])
    for i in range(20):
        clock[0] += 1.0
        progress(i, result(True))
    progress.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert [line.split(",")[0] for line in lines] == [f"sim eval: {n}/20 courses" for n in (5, 10, 15, 20)]


def test_a_difficulty_range_is_spread_evenly_over_the_courses():
    from trackd.sim.evaluate import eval_courses
    from trackd.sim.generator import random_course

    pairs = eval_courses(5, 3000, (0.5, 1.0))
    assert [seed for _, seed in pairs] == [3000, 3001, 3002, 3003, 3004]
    expected = [random_course(3000 + i, d) for i, d in enumerate((0.5, 0.625, 0.75, 0.875, 1.0))]
    assert [c for c, _ in pairs] == expected  # LO first, HI last, each course its own seed
    assert [c for c, _ in eval_courses(2, 3000, 0.7)] == [random_course(3000, 0.7), random_course(3001, 0.7)]


def test_sim_eval_over_a_difficulty_range_says_so(capsys):
    assert main(["sim", "eval", "--policy", "expert", "-n", "2", "--seed", "3100", "--difficulty", "0.5..1"]) == 0
    out = capsys.readouterr().out
    assert "on 2 courses (random courses, difficulty 0.5..1) from seed 3100" in out
    assert "success rate" in out
