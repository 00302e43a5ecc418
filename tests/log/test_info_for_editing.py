"""`trackd log info` shows what editing a demo needs: marks, idle spans, the outcome by name."""

import json

from trackd.cli import main
from trackd.log.summary import idle_spans
from trackd.log.writer import LogWriter
from trackd.model.actions import IDLE_ID
from trackd.model.records import Event, Tick


def tick(n, applied):
    t = 0.1 * n
    return Tick(t=t, tick=n, mode="mobility", obs=[0.0, 0.0, 0.0, 100.0], obs_age_s=[0.0] * 4,
                proposed=applied, applied=applied, source="teleop", policy_latency_ms=0.0, health=[])


def write_demo(path):
    actions = [IDLE_ID] * 3 + [5] * 10 + [IDLE_ID] * 5 + [5] * 10 + [IDLE_ID] * 2
    with LogWriter(path, {"config": {}}) as writer:
        for n, applied in enumerate(actions):
            writer.write(tick(n, applied))
        writer.write(Event(0.55, "mark", "pushed"))
        writer.write(Event(2.95, "sim-outcome", "parcel delivered at the door", {"outcome": "delivered"}))


def test_idle_spans_are_runs_of_consecutive_idle_ticks_and_a_gap_ends_one():
    ticks = [(0.0, True), (0.1, True), (0.2, False), (0.3, True), (0.4, True), (1.4, True)]
    assert idle_spans(ticks, 0.1, 0.0) == [(0.0, 0.1), (0.3, 0.4), (1.4, 1.4)]


def test_log_info_lists_marks_idle_spans_and_the_outcome_by_name(tmp_path, capsys):
    path = tmp_path / "demo.tdlog"
    write_demo(path)
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "outcome   delivered (parcel delivered at the door)" in out
    assert "marks     0.55 s 'pushed'" in out
    assert "idle      3 spans where `trackd learn edit` may cut or join" in out
    assert main(["log", "info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(s["start_s"], s["end_s"]) for s in info["idle_spans"]] == [(0.0, 0.2), (1.3, 1.7), (2.8, 2.9)]
    assert info["outcome"]["outcome"] == "delivered" and info["marks"] == [{"t_s": 0.55, "label": "pushed"}]


def write_daemon_run(path, shutdown: Event, *, verdict: Event | None = None):
    with LogWriter(path, {"config": {}}) as writer:
        for n in range(5):
            writer.write(tick(n, IDLE_ID))
        if verdict is not None:
            writer.write(verdict)
        writer.write(shutdown)


def test_a_real_time_run_that_a_course_ended_names_the_course_outcome(tmp_path, capsys):
    path = tmp_path / "run.tdlog"
    write_daemon_run(path, Event(0.6, "shutdown", "course ended: left-corridor",
                                 {"ticks": 5, "outcome": "left-corridor"}))
    assert main(["log", "info", str(path)]) == 0
    assert "outcome   left-corridor (course ended: left-corridor)" in capsys.readouterr().out


def test_a_robot_run_is_stopped_with_the_reason_it_stopped(tmp_path, capsys):
    path = tmp_path / "run.tdlog"
    write_daemon_run(path, Event(0.6, "shutdown", "SIGTERM", {"ticks": 5, "outcome": None}))
    assert main(["log", "info", "--json", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["outcome"] == {"outcome": "stopped", "reason": "SIGTERM"}


def test_a_lockstep_verdict_wins_over_the_shutdown_event(tmp_path, capsys):
    path = tmp_path / "run.tdlog"
    write_daemon_run(path, Event(0.6, "shutdown", "course ended", {"outcome": "delivered"}),
                     verdict=Event(0.5, "sim-outcome", "y=-0.31 m at x=12.1 m", {"outcome": "left-corridor"}))
    assert main(["log", "info", "--json", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["outcome"]["outcome"] == "left-corridor"


def test_a_log_cut_short_has_no_outcome(tmp_path, capsys):
    path = tmp_path / "run.tdlog"
    with LogWriter(path, {"config": {}}) as writer:
        writer.write(tick(0, IDLE_ID))
    assert main(["log", "info", str(path)]) == 0
    assert "outcome" not in capsys.readouterr().out
