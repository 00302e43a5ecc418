"""Log files that are not files, and logs whose header or records ask for unbounded work: every
`trackd log` verb and every `trackd learn` verb that reads runs answers with one line and exit 2, or
a bounded result that says what it cut; none hangs."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackd.cli import main
from trackd.cli.log import add_arguments
from trackd.log.header import make_header
from trackd.log.writer import LogWriter
from trackd.model.records import Event, Tick

from .records_for_tests import a_run

TRACKD = str(Path(sys.executable).parent / "trackd")

#: Each `trackd log` verb, as a user would run it on one file.
LOG_VERBS = {
    "info": ["log", "info", "{log}"],
    "cat": ["log", "cat", "{log}"],
    "verify": ["log", "verify", "{log}"],
    "export": ["log", "export", "{log}", "-o", "{out}.npz"],
    "plot": ["log", "plot", "{log}", "-o", "{out}.png"],
    "view": ["log", "view", "{log}", "-o", "{out}.html"],
}
#: The `trackd learn` verbs that read runs.
LEARN_VERBS = {
    "dataset": ["learn", "dataset", "{log}", "--window", "3", "-o", "{out}.npz"],
    "edit": ["learn", "edit", "{log}", "--cut", "0:0.05", "-o", "{out}.tdlog"],
    "plot --run": ["learn", "plot", "--run", "{log}", "-o", "{out}.png"],
    "train": ["learn", "train", "{log}", "--steps", "1", "-o", "{out}.npz"],
    "correct": ["learn", "correct", "--init", "{policy}", "--out", "{out}.npz", "--steps", "1", "{log}"],
}
POLICY = Path(__file__).resolve().parents[2] / "trackd" / "data" / "policies" / "mobility.npz"


def test_the_verb_lists_are_the_clis():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert sorted(sub.choices) == sorted(LOG_VERBS)


def not_a_file(tmp_path, kind):
    if kind == "fifo":
        path = tmp_path / "run.tdlog"
        os.mkfifo(path)
        return path, "is a FIFO, not a regular file; give the log itself"
    if kind == "zero":
        return Path("/dev/zero"), "is a character device, not a regular file; give the log itself"
    path = tmp_path / "run.tdlog"
    path.mkdir()
    return path, "is a directory, not a regular file; give the log itself"


@pytest.mark.parametrize("kind", ["fifo", "zero", "directory"])
@pytest.mark.parametrize("verb", sorted(LOG_VERBS) + sorted(LEARN_VERBS))
def test_every_verb_refuses_a_log_that_is_not_a_file_in_one_line(tmp_path, kind, verb):
    path, expected = not_a_file(tmp_path, kind)
    argv = [a.format(log=path, out=tmp_path / "out", policy=POLICY) for a in {**LOG_VERBS, **LEARN_VERBS}[verb]]
    # A hang would be the bug: the timeout only keeps the suite from waiting for ever on it.
    out = subprocess.run([TRACKD, *argv], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 2, (argv, out.stderr)
    assert out.stderr.splitlines() == [f"trackd: error: {path}: {expected}"], (argv, out.stderr)


def sim_log(path, *, tick_hz=10.0, records=None):
    """A log that reads as a simulated run (a course description and a seed in its header)."""
    from trackd.sim.course_files import load_course

    header = make_header(None, course=load_course("paper-demo").to_dict(), seed=3)
    header["config"] = {"tick": {"rate_hz": tick_hz}}
    with LogWriter(path, header) as writer:
        for record in records if records is not None else a_run(30):
            writer.write(record)
    return path


@pytest.mark.parametrize("case", ["a tick rate of 1e9", "a tick rate of 1e-9", "a record at 1e11 s"])
def test_log_view_bounds_the_replay_a_header_or_a_record_asks_for(tmp_path, capsys, case):
    from trackd.log.view import run_data

    if case == "a record at 1e11 s":
        path = sim_log(tmp_path / "run.tdlog", records=a_run(30) + [Event(1e11, "mark", "late", {})])
        expected = "no path: replaying to 1e+11 s at these rates takes 6e+12 steps, far more than the log's 181 records"
    else:
        rate = 1e9 if "1e9" in case else 1e-9
        path = sim_log(tmp_path / "run.tdlog", tick_hz=rate)
        expected = ("no path: the header's tick rate_hz 1000000000.0 is outside (0, 100] Hz" if rate > 1 else
                    "no path: replaying to 5e+08 s at these rates takes 2.5e+10 steps")
    data = run_data(path)
    assert data["path_xy"] is None and data["path_note"].startswith(expected), data["path_note"]
    assert main(["log", "view", str(path), "-o", str(tmp_path / "v.html")]) == 0
    assert capsys.readouterr().err == ""


TEN_MB = 10 << 20


@pytest.fixture
def long_message_log(tmp_path):
    path = tmp_path / "long.tdlog"
    records = a_run(30)
    records.insert(60, Event(records[59].t, "mark", "m" * TEN_MB, {}))
    records.insert(90, Event(records[89].t, "fault", "f" * TEN_MB, {}))
    with LogWriter(path, make_header(None)) as writer:
        for record in records:
            writer.write(record)
    return path


def test_a_10_mb_event_message_is_cut_where_it_is_drawn_and_says_how_long_it_was(long_message_log, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from trackd.log.plot import LABEL_CHARS, draw_records
    from trackd.log.reader import LogReader
    from trackd.log.view import MESSAGE_CHARS, run_data

    reader = LogReader(long_message_log)
    fig, drawn = draw_records(reader.header, reader.read_all(), title="t")
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert f"mark: {'m' * LABEL_CHARS}… ({TEN_MB} characters)" in texts and drawn["events_drawn"] == 2
    data = run_data(long_message_log)
    assert [e["message"] for e in data["events"]] == [f"{c * MESSAGE_CHARS}… ({TEN_MB} characters)" for c in "mf"]
    assert data["marks"][0]["label"] == f"{'m' * MESSAGE_CHARS}… ({TEN_MB} characters)"


@pytest.mark.parametrize("verb", [LOG_VERBS["plot"], LOG_VERBS["view"], LEARN_VERBS["plot --run"], LOG_VERBS["info"]])
def test_every_drawing_verb_finishes_on_a_10_mb_event_message(long_message_log, tmp_path, verb):
    argv = [a.format(log=long_message_log, out=tmp_path / "out") for a in verb]
    out = subprocess.run([TRACKD, *argv], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    assert len(out.stdout) < 100_000  # log info prints the mark's label cut, not 10 MB of it


def test_a_plot_draws_at_most_200_events_and_says_so(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from trackd.log.plot import draw_records

    records = a_run(20) + [Event(0.5 + i * 1e-4, "mark", f"m{i}", {}) for i in range(5000)]
    fig, drawn = draw_records({}, records, title="many")
    assert drawn["events"] == 5000 and drawn["events_drawn"] == 200
    assert "the first 200 of 5000 events drawn" in fig._suptitle.get_text()
    assert sum(len(ax.texts) for ax in fig.axes) < 300


def test_a_tick_can_hold_a_long_mode_and_the_plot_still_draws(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from trackd.log.plot import draw_records

    records = [Tick(i * 0.1, i, "x" * 100_000, [0.0] * 4, [0.0] * 4, None, 0, "teleop", 0.0, []) for i in range(10)]
    fig, _ = draw_records({}, records, title="mode")
    assert all(len(t.get_text()) < 100 for ax in fig.axes for t in ax.texts)
