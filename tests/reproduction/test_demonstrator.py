"""The reproduction's demonstrator: it completes what a policy must, idles where demos are cut."""

from __future__ import annotations

from trackd.config import load_config
from trackd.learn.dataset import read_run
from trackd.learn.edit import remove_spans
from trackd.model.actions import IDLE_ID
from trackd.plugins import get_host
from trackd.sim.course import parse_course
from trackd.sim.generator import random_course
from trackd_reproduction.courses import KINDS, demo_course
from trackd_reproduction.record import record_demo

WINDOWS = {"mobility": 25, "manipulation": 55}


def _config(host):
    return load_config("etc/trackd-sim-learned.toml", host)


def test_every_demo_course_is_delivered_and_its_mistakes_cut_at_idle(tmp_path):
    host = get_host()
    config = _config(host)
    for kind in KINDS:
        demo = record_demo(kind, demo_course(kind, 1), 1, config, WINDOWS, tmp_path, mistakes=0.3, host=host)
        assert demo.result.success, (kind, demo.result.reason)
        run = read_run(demo.path)
        assert all(t.source == "teleop" for t in run.ticks)
        # remove_spans refuses any end that is not idle: the recorded spans must all be accepted.
        if demo.mistake_spans:
            trimmed = remove_spans(run, demo.mistake_spans, host.primitives())
            assert len(trimmed.ticks) < len(run.ticks)


def test_mistakes_produce_spans_to_cut(tmp_path):
    host = get_host()
    demo = record_demo("pushes", demo_course("pushes", 1), 1, _config(host), WINDOWS, tmp_path, mistakes=0.5, host=host)
    assert demo.result.success
    assert demo.mistake_spans
    assert all(a < b for a, b in demo.mistake_spans)


def test_each_mode_starts_with_the_policy_window_of_idle(tmp_path):
    host = get_host()
    demo = record_demo("manipulation", demo_course("manipulation", 2), 2, _config(host), WINDOWS, tmp_path,
                       mistakes=0.0, host=host)
    ticks = read_run(demo.path).ticks
    starts = [i for i, t in enumerate(ticks) if i == 0 or t.mode != ticks[i - 1].mode]
    assert [ticks[i].mode for i in starts] == ["mobility", "manipulation", "mobility"]
    for i in starts:
        m = WINDOWS[ticks[i].mode]
        assert all(t.applied == IDLE_ID for t in ticks[i : i + m - 1])


def test_braced_arm_passes_a_large_obstacle_and_a_stair(tmp_path):
    host = get_host()
    course = parse_course({"name": "arm", "length_m": 4.0, "feature": [
        {"kind": "large", "x_m": 0.8, "height_cm": 10.0, "length_cm": 20.0},
        {"kind": "stair", "x_m": 1.8, "steps": 3, "rise_cm": 6.0, "run_cm": 7.0}]})
    demo = record_demo("arm", course, 5, _config(host), WINDOWS, tmp_path, mistakes=0.0, host=host)
    assert demo.result.success, demo.result.reason


def test_the_demonstrator_delivers_on_random_courses(tmp_path):
    host = get_host()
    config = _config(host)
    outcomes = [record_demo("r", random_course(s), s, config, WINDOWS, tmp_path, mistakes=0.0, host=host).result.outcome
                for s in range(20_000, 20_010)]
    assert outcomes.count("delivered") == 10, outcomes
