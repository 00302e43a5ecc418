"""``trackd log view``: the page's data is the log's, its cuts are ``learn edit``'s, it needs nothing
from outside, and a simulated run's path is the one the simulator drove."""

from __future__ import annotations

import json
import math
import re

import pytest

from trackd.cli import main
from trackd.errors import InputError
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.summary import summarise
from trackd.log.writer import LogWriter
from trackd.model.records import Event, Tick

from .records_for_tests import a_demo_run


def write(path, records, **header):
    with LogWriter(path, make_header(None, **header)) as writer:
        for record in records:
            writer.write(record)
    return path


def with_idle_stretches(records):
    """a_demo_run, with the robot standing idle for a while, twice."""
    out = []
    for r in records:
        if isinstance(r, Tick) and (2.0 <= r.t < 3.0 or 20.0 <= r.t < 20.45):
            r = Tick(r.t, r.tick, r.mode, r.obs, r.obs_age_s, 4, 4, "teleop", r.policy_latency_ms, r.health)
        out.append(r)
    return out + [Event(21.0, "mark", "after the pause", {})]


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim")
    assert main(["sim", "record", "--course", "paper-demo", "--mistakes", "0.3", "--seed", "2", "--keep-failed",
                 "-o", str(folder)]) == 0
    (path,) = folder.glob("*.tdlog")
    return path


def embedded(page: str) -> dict:
    match = re.search(r'<script type="application/json" id="trackd-data">(.*?)</script>', page, re.S)
    return json.loads(match.group(1))


def test_the_page_embeds_each_runs_ticks_marks_idle_spans_and_outcome_as_the_log_holds_them(tmp_path, capsys,
                                                                                             sim_log):
    demo = write(tmp_path / "demo.tdlog", with_idle_stretches(a_demo_run(25.0)))
    out = tmp_path / "view.html"
    assert main(["log", "view", str(sim_log), str(demo), "-o", str(out)]) == 0
    assert "2 runs (1 with the robot's path)" in capsys.readouterr().out
    data = embedded(out.read_text())
    sim, plain = data["runs"]
    assert sim["outcome"]["outcome"] == "delivered" and plain["outcome"] is None
    for run, path in ((sim, sim_log), (plain, demo)):
        records = list(LogReader(path))
        origin = min(r.t for r in records)
        ticks = [r for r in records if isinstance(r, Tick)]
        assert run["ticks"]["t"] == pytest.approx([t.t - origin for t in ticks], abs=1e-4)
        assert run["ticks"]["applied"] == [t.applied for t in ticks]
        assert run["ticks"]["proposed"] == [t.proposed for t in ticks]
        for k in range(4):
            expected = [None if math.isnan(t.obs[k]) else t.obs[k] for t in ticks]
            assert run["ticks"]["obs"][k] == pytest.approx(expected, abs=1e-4)
        summary = summarise(path)
        assert run["duration_s"] == pytest.approx(summary.duration_s, abs=1e-4)
        assert [(m["t_s"], m["label"]) for m in run["marks"]] == [(pytest.approx(t, abs=1e-4), label)
                                                                  for t, label in summary.marks]
        assert run["idle_spans"] == [[pytest.approx(a, abs=1e-4), pytest.approx(b, abs=1e-4)]
                                     for a, b in summary.idle_spans]
        # The bands are the applied actions, each from its tick to the next (the last: to the end).
        for t, applied in zip(run["ticks"]["t"], run["ticks"]["applied"]):
            (band,) = [b for b in run["bands"] if b[0] <= t < b[1] or t == b[1] == run["duration_s"]]
            assert band[2] == applied
    assert [m["label"] for m in sim["marks"]] == ["oversteer", "ok"]
    assert [m["label"] for m in plain["marks"]] == ["topple", "after the pause"]
    assert set(data["palette"]["actions"]) >= {"4", "5", "40"}


def test_a_cut_is_shown_allowed_exactly_where_learn_edit_accepts_one(tmp_path):
    from trackd.learn.dataset import read_run
    from trackd.learn.edit import _require_idle, snap_span
    from trackd.log.view import run_data

    demo = write(tmp_path / "demo.tdlog", with_idle_stretches(a_demo_run(25.0)))
    cuts = run_data(demo)["cuts"]
    run = read_run(demo)
    origin = min(r.t for r in run.records)
    probes = sorted({round(t.t - origin + d, 4) for t in run.ticks for d in (-0.05, 0.0)} | {0.0})
    assert cuts == [[1.99, 2.99], [19.99, 20.39]]  # (the tick before, the last idle tick] of each stretch
    for t in probes:
        try:
            _require_idle(run, run.ticks, origin + t, "cut", None)
            accepted = True
        except InputError:
            accepted = False
        shown = any((a < t or a == t == 0.0) and t <= b + 1e-6 for a, b in cuts)
        assert shown == accepted, t
    # Where it is refused, --snap moves the end to an idle state inside a window the page shows.
    (moved, _), notes = snap_span(run, (10.0, float("inf")))
    assert notes and any(a < moved <= b for a, b in cuts)


def test_a_simulated_runs_path_is_the_one_the_simulator_drove(sim_log):
    from trackd.log.view import run_data
    from trackd.sim.course import parse_course

    header = LogReader(sim_log).header
    data = run_data(sim_log)
    path = data["path_xy"]
    assert data["path_note"] == ""  # the replay met the log's tick times and its outcome
    assert len(path["x"]) == len(data["ticks"]["t"]) and path["t"] == data["ticks"]["t"]
    course = parse_course(header["course"])
    assert path["x"][0] < 0.5 and abs(path["x"][-1] - course.wall_x) < 0.6
    assert data["course"]["wall_x"] == course.wall_x and data["course"]["features"]


def test_a_replay_that_parts_from_the_log_says_so(sim_log, tmp_path):
    from trackd.log.plot import action_names
    from trackd.log.replay import replay_path

    reader = LogReader(sim_log)
    records = list(reader)
    ticks = [i for i, r in enumerate(records) if isinstance(r, Tick)]
    late = records[ticks[100]]
    records[ticks[100]] = Tick(late.t + 0.05, late.tick, late.mode, late.obs, late.obs_age_s, late.proposed,
                               late.applied, late.source)
    path = replay_path(reader.header, records, action_names(reader.header))
    assert path.note == f"path replayed up to 9.90 s: tick {late.tick} is at 10.050 s in the log, 10.000 s on replay"
    assert len(path.t) == 100


def test_the_page_is_self_contained(tmp_path, sim_log):
    out = tmp_path / "view.html"
    assert main(["log", "view", str(sim_log), "-o", str(out)]) == 0
    page = out.read_text()
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=", page, re.I)
    assert "@import" not in page and "url(" not in page and "fetch(" not in page and "XMLHttpRequest" not in page


def test_a_value_cannot_close_the_data_element(tmp_path):
    demo = write(tmp_path / "demo.tdlog", a_demo_run(3.0) + [Event(1.0, "mark", "</script><b>x", {})])
    out = tmp_path / "view.html"
    assert main(["log", "view", str(demo), "-o", str(out)]) == 0
    data = embedded(out.read_text())
    assert data["runs"][0]["marks"][0]["label"] == "</script><b>x"


def test_a_damaged_log_is_viewed_with_the_skip_said_in_one_line(tmp_path, capsys):
    path = write(tmp_path / "run.tdlog", a_demo_run(10.0))
    data = bytearray(path.read_bytes())
    offsets = [o for o, _ in LogReader(path).entries()]
    data[offsets[50] + 14] ^= 0x40
    damaged = tmp_path / "damaged.tdlog"
    damaged.write_bytes(bytes(data))
    out = tmp_path / "view.html"
    assert main(["log", "view", str(damaged), "-o", str(out)]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"trackd log view: {damaged}: skipped ")
    run = embedded(out.read_text())["runs"][0]
    assert run["skipped"] and len(run["ticks"]["t"]) == 100 - sum(
        1 for o, r in LogReader(path).entries() if o == offsets[50] and isinstance(r, Tick))


def test_a_missing_run_is_one_line(tmp_path, capsys):
    assert main(["log", "view", str(tmp_path / "nope.tdlog"), "-o", str(tmp_path / "v.html")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "no such log file" in line and not (tmp_path / "v.html").exists()


def test_each_action_has_the_palettes_colour_on_the_page(tmp_path):
    from trackd.colors import action_colour
    from trackd.log.view import run_data

    records = a_demo_run(3.0) + [Tick(3.5, 99, "mobility", [0.0] * 4, [0.0] * 4, None, 50, "teleop")]
    data = run_data(write(tmp_path / "demo.tdlog", records))
    assert data["action_colours"] == {str(a): action_colour(a) for a in (5, 50)}
