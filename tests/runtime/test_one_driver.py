"""The daemon and lockstep are one program: the same samples give the same decisions, tick by tick.

The daemon runs here whole — its assembly, its tasks, its tick loop, its shutdown — on a
virtual-time event loop (its clock is that loop's), so the one thing swapped is what it waits on:
the wire is a link replaying a sample stream recorded from a lockstep run, and the policy thread
is a call on the loop (the lockstep call, latency 0). Every tick record must then equal
lockstep's, field for field.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

import pytest

from trackd import hookimpl
from trackd.config import ChannelsSection, load_config
from trackd.core.tick import call_policy
from trackd.interfaces import LinkState
from trackd.model.records import ImuSample, SonarSample, Tick
from trackd.plugins import PluginHost
from trackd.runtime.daemon import Daemon
from trackd.sim import build_world
from trackd.sim.session import assemble
from trackd.sim.virtual_time import VirtualTimeLoop

ROOT = Path(__file__).resolve().parents[2]
COURSE, SEED, SECONDS = "random:90001", 90001, 20.0
#: The roll sensor's period: dyadic, so no sample of it ever falls on a tick's instant (k / 10).
ROLL_PERIOD_S = 1 / 32


class ReplayLink:
    """A link that delivers a recorded stream, each sample at its own time on the loop's clock."""

    def __init__(self, stream: list) -> None:
        self.stream = stream
        self.motors: list[tuple[float, float]] = []

    state = LinkState.UP

    def counters(self):
        return {}

    async def run(self, sink) -> None:
        loop = asyncio.get_running_loop()
        sink.on_link_state(LinkState.UP, "replay")
        for sample in self.stream:
            deliver = sink.on_imu if isinstance(sample, ImuSample) else sink.on_sonar
            if sample.t <= loop.time():
                deliver(sample)
            else:
                loop.call_at(sample.t, deliver, sample)
        await asyncio.Event().wait()

    def send_motors(self, v_left, v_right):
        self.motors.append((v_left, v_right))

    def send_arm(self, primitive_index):
        pass

    def stop_now(self):
        self.motors.append((0.0, 0.0))

    def release_stop(self):
        pass

    def health(self):
        return []

    async def safe_stop(self, timeout_s):
        return True

    async def close(self):
        pass


class RollSensor:
    """An IMU that reads a constant 70° roll (right side down), stamped with the run's clock."""

    def __init__(self, context) -> None:
        self.clock = context.clock
        self.samples = 0

    def counters(self):
        return {"samples": self.samples}

    def health(self):
        return []

    async def run(self, sink) -> None:
        await asyncio.sleep(ROLL_PERIOD_S / 2)
        while True:
            t = self.clock()
            self.samples += 1
            sink.on_imu(ImuSample(t, int(t * 1000), 0.0, 0.0, 70.0))
            await asyncio.sleep(ROLL_PERIOD_S)

    async def close(self):
        pass


class Plugins:
    def __init__(self) -> None:
        self.stream: list = []
        self.link: ReplayLink | None = None

    @hookimpl
    def trackd_register_transports(self, register):
        def make(options, context):
            self.link = ReplayLink(self.stream)
            return self.link

        register("replay", make, description="a recorded sample stream")

    @hookimpl
    def trackd_register_sensors(self, register):
        register("roll70", lambda options, context: RollSensor(context), provides=("imu",), description="70° roll")


class InlinePolicyCall:
    """The daemon's policy thread as lockstep calls the policy: on the loop, latency 0."""

    busy_since = None

    async def call_within(self, policy, observation, budget_s):
        return call_policy(policy, observation, None), None

    def close(self):
        pass


@pytest.fixture
def setup(tmp_path):
    plugins = Plugins()
    host = PluginHost()
    host.register(plugins, "one-driver-test")
    config = load_config(ROOT / "etc" / "trackd-sim-learned.toml", host)
    return host, plugins, config


def record_lockstep(config, host, seconds=SECONDS):
    """A lockstep run: its result, the samples its controller got and its ticks, in order, and the run."""
    records: list = []
    run = assemble(build_world(COURSE, SEED, primitives=host.primitives()), config, emit=records.append, host=host)
    try:
        result = run.run(max_time_s=seconds)
    finally:
        run.close()
    samples = [r for r in records if isinstance(r, (ImuSample, SonarSample))]
    return result, samples, [r for r in records if isinstance(r, Tick)], run


def run_daemon(config, host, tmp_path, stream, plugins):
    """The daemon on virtual time over ``stream``: its ticks, and the daemon."""
    plugins.stream[:] = stream
    daemon_config = replace(
        config,
        link=replace(config.link, transport="replay", options={}),
        log=replace(config.log, sinks=[], options={}),
        control=replace(config.control, socket=""),
        daemon=replace(config.daemon, runtime_dir=str(tmp_path / "run"), state_dir=str(tmp_path)),
    )
    loop = VirtualTimeLoop()
    records: list = []
    try:
        daemon = Daemon(daemon_config, host, duration_s=SECONDS + 0.05, install_signals=False,
                        clock=loop.time, control=False, policy_worker=InlinePolicyCall)
        original = daemon._emit
        daemon._emit = lambda record: (records.append(record), original(record))[1]
        loop.run_until_complete(daemon.run())
    finally:
        loop.close()
    return [r for r in records if isinstance(r, Tick)], daemon


def _compare(daemon_ticks, lockstep_ticks):
    assert len(lockstep_ticks) == int(SECONDS * 10) + 1
    assert len(daemon_ticks) == len(lockstep_ticks)
    for ours, theirs in zip(daemon_ticks, lockstep_ticks):
        assert ours.to_dict() == theirs.to_dict(), f"tick {theirs.tick} at {theirs.t:.1f} s differs"


def test_one_sample_stream_gives_the_daemon_and_lockstep_the_same_decisions(setup, tmp_path):
    host, plugins, config = setup
    _result, samples, lockstep_ticks, _run = record_lockstep(config, host)
    daemon_ticks, daemon = run_daemon(config, host, tmp_path, samples, plugins)
    _compare(daemon_ticks, lockstep_ticks)
    # The decisions drove: the learned controllers moved the robot, and the daemon commanded it.
    assert {t.source for t in lockstep_ticks} >= {"policy"} and len({t.applied for t in lockstep_ticks}) > 1
    assert any(m != (0.0, 0.0) for m in plugins.link.motors)
    assert set(daemon.result.tasks) == {"tick", "watchdog"}


def test_a_sensor_plugin_changes_lockstep_exactly_as_it_changes_the_daemon(setup, tmp_path):
    host, plugins, config = setup
    rolled = replace(config, channels=ChannelsSection(imu="roll70"))
    _plain, _samples, plain_ticks, _run = record_lockstep(config, host)
    _result, samples, lockstep_ticks, run = record_lockstep(rolled, host)
    # In lockstep now: the world's IMU is dropped for the plugin's, and o_t's roll is the plugin's.
    assert run.parts.sensors["imu"].samples >= SECONDS * 32
    assert all(s.roll_deg == 70.0 for s in samples if isinstance(s, ImuSample))
    assert lockstep_ticks[-1].obs[2] == pytest.approx(70.0, abs=0.01)
    assert [t.applied for t in lockstep_ticks] != [t.applied for t in plain_ticks]
    # The daemon's link sends the world's sonar and a level IMU, which [channels] drops for the plugin.
    sonar = [s for s in samples if isinstance(s, SonarSample)]
    level = [ImuSample(k / 30, k * 33, 0.0, 0.0, 0.0) for k in range(int(SECONDS * 30) + 1)]
    stream = sorted(sonar + level, key=lambda s: s.t)
    daemon_ticks, daemon = run_daemon(rolled, host, tmp_path, stream, plugins)
    _compare(daemon_ticks, lockstep_ticks)
    assert daemon.driver.dropped["link.imu"] > 0 and "link.sonar" not in daemon.driver.dropped
