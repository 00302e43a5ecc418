"""Lockstep runs drive the daemon's own Controller on virtual time, deterministically."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from trackd.config import Config
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.records import Event, ImuSample, SonarSample, Tick
from trackd.sim import build_world
from trackd.sim.lockstep import LockstepRunner
from trackd.sim.session import run_course, sim_config


def _record(path, seed, host, header):
    config = sim_config(Config(), teleop="expert", teleop_options={"seed": seed, "mistakes": 0.2})
    with LogWriter(path, header) as writer:
        return run_course("paper-demo", seed, config, emit=writer.write, host=host)


def test_same_seed_gives_the_same_run_byte_for_byte(tmp_path, sim_host):
    header = make_header(None, course="paper-demo", seed=7)
    first = _record(tmp_path / "a.tdlog", 7, sim_host, header)
    second = _record(tmp_path / "b.tdlog", 7, sim_host, header)
    assert first.outcome == second.outcome == "delivered"
    assert (tmp_path / "a.tdlog").read_bytes() == (tmp_path / "b.tdlog").read_bytes()
    other = _record(tmp_path / "c.tdlog", 8, sim_host, header)
    assert (tmp_path / "c.tdlog").read_bytes() != (tmp_path / "a.tdlog").read_bytes()
    assert other.ticks != first.ticks or other.time_s != first.time_s


def test_expert_teleop_run_is_a_demonstration(tmp_path, sim_host):
    header = make_header(None, course="paper-demo", seed=0)
    result = _record(tmp_path / "demo.tdlog", 0, sim_host, header)
    records = list(LogReader(tmp_path / "demo.tdlog"))
    ticks = [r for r in records if isinstance(r, Tick)]
    assert result.success and len(ticks) == result.ticks
    assert {t.source for t in ticks} == {"teleop"}
    assert {t.mode for t in ticks} == {"mobility", "manipulation"}  # the mission saw the door
    imu = [r for r in records if isinstance(r, ImuSample)]
    sonar = [r for r in records if isinstance(r, SonarSample)]
    duration = ticks[-1].t
    assert len(imu) / duration == pytest.approx(30, rel=0.02)  # a few IMU reads drop out
    assert len(sonar) / duration == pytest.approx(20, rel=0.01)
    assert len(ticks) / duration == pytest.approx(10, rel=0.01)
    outcome = [r for r in records if isinstance(r, Event) and r.kind == "sim-outcome"]
    assert outcome and outcome[-1].data["outcome"] == "delivered"


def test_expert_as_policy_through_the_controller(sim_host):
    result = run_course("test-variants", 2, sim_config(policy="expert"), host=sim_host, trace=True)
    assert result.outcome == "delivered"
    assert set(result.sources) == {"policy"}
    assert result.trace[-1].x < result.trace[-2].x + 1e-9  # it backed away from the door


def test_idle_policy_leaves_the_robot_where_it_is(sim_host):
    world = build_world("paper-demo", 0)
    x0 = world.robot.x
    config = sim_config(policy="idle")
    result = run_course("paper-demo", 0, config, host=sim_host, world=world)
    assert result.outcome == "timeout"
    assert world.robot.x == x0 and world.robot.yaw_deg == 0.0


class _StandIn:
    """The controller's lockstep surface, recording what it is fed."""

    def __init__(self):
        self.events = []

    def on_link_state(self, state, reason):
        self.events.append(("link", state.value))

    def on_imu(self, sample):
        self.events.append(("imu", sample.t))

    def on_sonar(self, sample):
        self.events.append(("sonar", sample.t))

    def tick(self, now):
        self.events.append(("tick", now))
        return Tick(now, len(self.events), "mobility", [], [], None, 4, "policy")

    def actuation(self, tick):
        return SimpleNamespace(v_left=0, v_right=0, arm=None, stop=False)

    def emit(self, record):
        self.events.append(("emit", record.kind))


def test_runner_feeds_samples_before_the_tick_of_the_same_instant():
    world = build_world("paper-demo", 0)
    world.imu.dropout = 0.0
    stand_in = _StandIn()
    LockstepRunner(world, stand_in).run(max_time_s=1.0)
    kinds = [k for k, _ in stand_in.events]
    assert kinds[0] == "link" and kinds[-1] == "emit"
    assert kinds[1:4] == ["imu", "sonar", "tick"]  # t = 0: IMU, sonar, then the tick
    assert kinds.count("imu") == 31 and kinds.count("sonar") == 21 and kinds.count("tick") == 11
    times = [t for k, t in stand_in.events if k in ("imu", "sonar", "tick")]
    assert times == sorted(times)
