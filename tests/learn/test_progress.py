"""Training progress: an ETA, a readable log when not on a terminal, one voice under torchrun."""

from __future__ import annotations

import io
import re

import pytest

from trackd.cli import main
from trackd.learn.report import ProgressBar

from .conftest import demo_records, write_log


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def train_for(bar: ProgressBar, clock: Clock, steps: int, seconds_per_step: float = 1.0) -> None:
    for step in range(1, steps + 1):
        clock.t += seconds_per_step
        bar.update(step, loss=1.0 / step, accuracy=min(1.0, step / 20), val_accuracy=0.5 if step % 10 == 0 else None)


def test_a_log_gets_a_plain_line_every_few_seconds_with_an_eta():
    out, clock = io.StringIO(), Clock()
    bar = ProgressBar(60, out, interval_s=5.0, rank=0, clock=clock)
    train_for(bar, clock, 60)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert 11 <= len(lines) <= 13  # 60 s of training at one line per 5 s, and the final line
    halfway = next(line for line in lines if " 30/60 " in line)
    # Elapsed<remaining: 30 s done at 1 step/s leaves 30 s.
    assert "00:30<00:30" in halfway and "loss 0.0333" in halfway and "acc 100.0%" in halfway


def test_the_final_line_names_the_steps_done_also_when_stopped_early():
    out, clock = io.StringIO(), Clock()
    bar = ProgressBar(200, out, interval_s=5.0, rank=0, clock=clock)
    train_for(bar, clock, 37, seconds_per_step=0.5)
    bar.close()
    bar.close()  # closing twice (an error path and the normal one) still says it once
    final = out.getvalue().splitlines()
    assert final[-1].startswith("trained 37 of 200 steps in 00:18")
    assert "2.0 steps/s" in final[-1] and "loss 0.0270" in final[-1]
    assert sum(line.startswith("trained") for line in final) == 1


@pytest.mark.parametrize("tty", [False, True], ids=["log", "terminal"])
def test_a_non_zero_rank_prints_nothing(tty, monkeypatch):
    out, clock = (Terminal() if tty else io.StringIO()), Clock()
    bar = ProgressBar(30, out, interval_s=1.0, rank=1, clock=clock)
    train_for(bar, clock, 30)
    bar.close()
    assert out.getvalue() == ""
    # torchrun's RANK is enough, before (or without) a process group.
    monkeypatch.setenv("RANK", "3")
    bar = ProgressBar(30, out, interval_s=1.0, clock=clock)
    train_for(bar, clock, 30)
    bar.close()
    assert out.getvalue() == ""


def test_a_terminal_gets_a_bar_redrawn_in_place_then_the_final_line():
    out, clock = Terminal(), Clock()
    bar = ProgressBar(20, out, rank=0, clock=clock)
    train_for(bar, clock, 20)
    bar.close()
    text = out.getvalue()
    assert "\r" in text and re.search(r"20/20 \[[0-9:]+<00:00", text)
    assert text.splitlines()[-1].startswith("trained 20 of 20 steps")


def test_learn_train_into_a_log_writes_lines_not_carriage_returns(tmp_path, capsys):
    logs = [str(write_log(tmp_path / f"run{i}.tlog", sorted(demo_records(40, seed=i), key=lambda r: r.t)))
            for i in range(2)]
    tiny = ["--window", "4", "--hidden", "8", "--batch", "16", "--threads", "1", "--steps", "12"]
    assert main(["learn", "train", *logs, *tiny]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err
    assert re.search(r"^trained 12 of 12 steps in ", captured.err, re.M), captured.err
    assert "train accuracy" in captured.out  # the report itself is unchanged, on stdout
