"""``trackd sim record --driver keyboard``: a person drives the simulated robot in real time.

The person is scripted: key bytes written to the pseudo-terminal the command reads, as a
terminal sends them. The course is 3 m long with a 4 s limit, so each run costs about 4 s of
real time plus the start.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trackd.cli import main
from trackd.learn.dataset import build_windows, read_run
from trackd.log.reader import LogReader
from trackd.model.actions import PrimitiveTable, action_id
from trackd.model.records import Event, Tick

ROOT = Path(__file__).resolve().parents[2]
SHORT_COURSE = "name = 'short'\nlength_m = 3\ntime_limit_s = 4\n"
FORWARD, TURN_RIGHT, TURN_LEFT = action_id(0, 0, 1), action_id(0, 1, 0), action_id(0, -1, 0)


class Terminal:
    """``trackd ARGS`` with a pseudo-terminal as its standard input, output and error."""

    def __init__(self, *args: str, cwd: Path) -> None:
        self.master, slave = os.openpty()
        self.process = subprocess.Popen([sys.executable, "-m", "trackd", *args], stdin=slave, stdout=slave,
                                        stderr=slave, cwd=cwd)
        os.close(slave)
        self.seen = b""

    def read(self, seconds: float) -> None:
        """What the command writes in the next ``seconds`` (it is read, so it never blocks)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if ready:
                try:
                    self.seen += os.read(self.master, 4096)
                except OSError:  # the command ended: the terminal hung up
                    time.sleep(0.05)

    def wait_for(self, text: str, limit_s: float = 60.0) -> None:
        end = time.monotonic() + limit_s
        while text.encode() not in self.seen:
            assert self.process.poll() is None, self.text()
            assert time.monotonic() < end, f"no {text!r} in {self.text()!r}"
            self.read(0.05)

    def keys(self, data: bytes, repeat: int = 1, every_s: float = 0.2) -> None:
        """``data`` ``repeat`` times, ``every_s`` apart (a held key, as auto-repeat sends it)."""
        for _ in range(repeat):
            os.write(self.master, data)
            self.read(every_s)

    def finish(self, limit_s: float = 60.0) -> int:
        end = time.monotonic() + limit_s
        while self.process.poll() is None and time.monotonic() < end:
            self.read(0.1)
        if self.process.poll() is None:
            self.process.kill()
        self.read(0.1)
        os.close(self.master)
        return self.process.wait()

    def text(self) -> str:
        return self.seen.decode(errors="replace").replace("\r\x1b[2K", "\n")


@pytest.fixture
def course(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT_COURSE)
    return path


def ticks_and_outcome(path: Path) -> tuple[dict, list[Tick], dict]:
    reader = LogReader(path)
    records = list(reader)
    outcome = [r for r in records if isinstance(r, Event) and r.kind == "sim-outcome"]
    return reader.header, [r for r in records if isinstance(r, Tick)], outcome[-1].data


def test_a_person_drives_a_demonstration_with_the_keyboard_until_ctrl_c(tmp_path, course):
    term = Terminal("sim", "record", "--driver", "keyboard", "--course", str(course), "--seed", "5",
                    "-o", str(tmp_path / "demos"), "--keep-failed", cwd=tmp_path)
    term.wait_for("press Enter to start")
    term.read(0.3)  # the course has not started: nobody has taken the sticks
    assert b"mobility:" not in term.seen  # no driving line before then
    term.keys(b"\r")  # take the sticks: the course starts
    term.keys(b"w", repeat=6)  # forward, held
    term.keys(b"d", repeat=4)  # turn right in place, held
    term.process.send_signal(signal.SIGINT)  # the driver is done
    code = term.finish()
    shown = term.text()
    assert code == 0, shown
    assert "keyboard teleop (qwerty):" in shown and "4 deliver" in shown  # the key map, arm primitives included
    assert "x  0." in shown and "mobility: you" in shown  # the driving line, redrawn
    path = tmp_path / "demos" / "demo-short-s5.tdlog"
    assert f"{path.name}: stopped in" in shown and "stopped by the driver (Ctrl-C)" in shown
    assert "1 of 1 runs kept" in shown

    header, ticks, outcome = ticks_and_outcome(path)
    assert header["course"]["name"] == "short" and header["seed"] == 5
    assert header["recorder"] == "trackd sim record --driver keyboard"
    assert header["expert"]["driver"] == "keyboard" and not header["expert"]["corrections"]
    assert ticks and all(t.source == "teleop" for t in ticks)  # engaged from the first tick
    applied = [t.applied for t in ticks]
    assert FORWARD in applied and TURN_RIGHT in applied
    assert applied.index(FORWARD) < applied.index(TURN_RIGHT)  # in the order the keys came
    assert outcome["outcome"] == "stopped" and outcome["course"] == "short"
    # learn train reads it as any demo: the windows it labels carry the keys' actions.
    windows = build_windows([read_run(path)], mode="mobility", window=5, classes=PrimitiveTable.default().num_classes)
    assert {FORWARD, TURN_RIGHT} <= set(windows.y.tolist())


def test_a_person_corrects_the_learned_policies_holding_the_dead_man(tmp_path, course):
    term = Terminal("sim", "record", "--driver", "keyboard", "--correct", "--config",
                    str(ROOT / "etc" / "trackd-sim-learned.toml"), "--course", str(course),
                    "-o", str(tmp_path / "fixes"), cwd=tmp_path)
    term.wait_for("the policies drive in")
    term.wait_for("mobility: policy")  # the course has started, the policy at the sticks
    term.keys(b"\r")  # take over
    term.keys(b"a", repeat=4)  # turn left in place, held
    code = term.finish()  # the course ends itself at its time limit
    shown = term.text()
    assert code == 0, shown
    path = tmp_path / "fixes" / "corrections-short-s0.tdlog"
    assert f"{path.name}: timeout in 4.0 s" in shown and "taking over 1 time" in shown
    assert "1 correction runs, 1 takeovers" in shown

    header, ticks, outcome = ticks_and_outcome(path)
    assert header["recorder"] == "trackd sim record --driver keyboard --correct"
    assert header["expert"]["corrections"] and header["course"]["name"] == "short"
    sources = [t.source for t in ticks]
    first = sources.index("teleop")
    assert first > 0 and set(sources[:first]) == {"policy"}  # the policies drove until the take-over
    assert TURN_LEFT in [t.applied for t in ticks[first:] if t.source == "teleop"]
    assert outcome["outcome"] == "timeout"


def test_ctrl_c_before_the_start_records_nothing(tmp_path, course):
    term = Terminal("sim", "record", "--driver", "keyboard", "--course", str(course), "-o", str(tmp_path / "d"),
                    cwd=tmp_path)
    term.wait_for("press Enter to start")
    term.process.send_signal(signal.SIGINT)
    code = term.finish()
    assert code == 1 and "stopped before the start of seed 0: nothing recorded" in term.text()
    assert list((tmp_path / "d").iterdir()) == []


def test_the_keyboard_driver_without_a_terminal_is_one_line(tmp_path, course, capsys):
    # Under pytest standard input is no terminal.
    assert main(["sim", "record", "--driver", "keyboard", "--course", str(course), "-o", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "--driver keyboard reads the keys from the terminal" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()


def test_a_person_makes_their_own_mistakes(tmp_path, capsys):
    assert main(["sim", "record", "--driver", "keyboard", "--mistakes", "0.1", "-o", str(tmp_path)]) == 2
    assert "--mistakes is the demonstrator's" in capsys.readouterr().err


def test_the_parser_offers_the_drivers_the_recorder_knows():
    from trackd.cli import sim as cli_sim
    from trackd.sim import record

    assert cli_sim.DRIVERS == record.DRIVERS and cli_sim.PEOPLE == record.PEOPLE
