"""Lockstep builds its parts with the daemon's assembly: async factories awaited, choices checked,
[channels] honoured — sensors run on virtual time, actuators take the commands."""

from __future__ import annotations

import asyncio
import sys
import types
from pathlib import Path

import pytest

from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.model.records import ImuSample
from trackd.sim import build_world
from trackd.sim.virtual_time import NothingToWaitFor, VirtualTimeLoop
from trackd.testing import run_on_course

FORWARD = 5  # arm middle, no steer, forward


class Forward:
    window = 1

    def reset(self):
        pass

    def step(self, observation):
        return FORWARD


class AsyncForwardPlugin:
    """A policy whose factory is a coroutine function, as a plugin that loads a model may have."""

    @hookimpl
    def trackd_register_policies(self, register):
        async def make(options, context):
            await asyncio.sleep(0)
            return Forward()

        register("async-forward", make, description="test")


FORWARD_EVERYWHERE = {"policies": {"mobility": {"plugin": "async-forward"}, "manipulation": {"plugin": "async-forward"}}}


def test_an_async_policy_factory_is_awaited_and_its_policy_drives():
    run = run_on_course([AsyncForwardPlugin()], FORWARD_EVERYWHERE, seconds=3.0)
    driving = [t for t in run.ticks if t.source == "policy"]
    assert driving and {t.applied for t in driving} == {FORWARD}
    assert run.result.sources["policy"] == len(driving)


class RollSensor:
    def __init__(self, context):
        self.clock = context.clock

    def counters(self):
        return {}

    def health(self):
        return []

    async def run(self, sink):
        while True:
            sink.on_imu(ImuSample(self.clock(), 0, 0.0, 0.0, 70.0))
            await asyncio.sleep(1 / 30)

    async def close(self):
        pass


class RollPlugin:
    @hookimpl
    def trackd_register_sensors(self, register):
        register("roll70", lambda options, context: RollSensor(context), provides=("imu",), description="test")


def test_a_sensor_plugin_test_in_fifteen_lines():
    # The guide's example (docs/plugins.md, "Testing a plugin"): a sensor chosen in [channels].
    run = run_on_course([RollPlugin()], {"channels": {"imu": "roll70"}}, seconds=5.0)
    assert run.ticks[-1].obs[2] == pytest.approx(70.0, abs=0.1)  # o_t's roll is the plugin's
    plain = run_on_course(seconds=5.0)
    assert plain.ticks[-1].obs[2] == pytest.approx(0.0, abs=5.0)


def test_a_sensor_samples_on_virtual_time_at_its_own_rate():
    run = run_on_course([RollPlugin()], {"channels": {"imu": "roll70"}}, seconds=2.0)
    stamps = [r.t for r in run.records if isinstance(r, ImuSample)]
    assert stamps[:3] == [0.0, pytest.approx(1 / 30), pytest.approx(2 / 30)]
    assert len(stamps) >= 60 and all(b - a == pytest.approx(1 / 30) for a, b in zip(stamps, stamps[1:]))
    assert all(r.roll_deg == 70.0 for r in run.records if isinstance(r, ImuSample))  # the world's are dropped


def test_a_bad_channel_option_is_the_daemons_one_line_error():
    with pytest.raises(TrackdError) as caught:
        run_on_course([RollPlugin()], {"channels": {"imu": "roll70", "options": {"imu": {"bus": 1}}}}, seconds=1.0)
    assert "channels.options.imu" in str(caught.value) and "\n" not in str(caught.value)
    with pytest.raises(TrackdError, match="unknown imu sensor 'nosuch'"):
        run_on_course(config={"channels": {"imu": "nosuch"}}, seconds=1.0)


class CrashingSensor(RollSensor):
    async def run(self, sink):
        await asyncio.sleep(0.5)
        raise OSError("bus gone")


class CrashingPlugin:
    @hookimpl
    def trackd_register_sensors(self, register):
        register("crashing", lambda options, context: CrashingSensor(context), provides=("imu",), description="test")


class WaitingPlugin:
    @hookimpl
    def trackd_register_policies(self, register):
        async def make(options, context):
            await asyncio.Event().wait()  # a device that never answers

        register("waiting", make, description="test")


def test_a_factory_that_waits_on_a_device_is_one_line_in_lockstep():
    with pytest.raises(TrackdError, match="waits on a device or a socket"):
        run_on_course([WaitingPlugin()], {"policies": {"mobility": {"plugin": "waiting"}}}, seconds=1.0)


def test_a_sensor_that_crashes_ends_the_run_with_one_line():
    with pytest.raises(TrackdError, match=r"task sensor:imu crashed at 0\.50 s: OSError: bus gone"):
        run_on_course([CrashingPlugin()], {"channels": {"imu": "crashing"}}, seconds=2.0)


class RecordingTracks:
    def __init__(self):
        self.commands = []
        self.stops = 0

    def send_motors(self, v_left, v_right):
        self.commands.append((v_left, v_right))

    def stop_now(self):
        self.stops += 1

    def release_stop(self):
        pass

    def health(self):
        return []

    async def close(self):
        pass


class TracksPlugin:
    def __init__(self):
        self.tracks = RecordingTracks()

    @hookimpl
    def trackd_register_actuators(self, register):
        register("recording", lambda options, context: self.tracks, provides=("tracks",), description="test")


def test_an_actuator_plugin_takes_the_tracks_from_the_world():
    plugin = TracksPlugin()
    run = run_on_course([plugin, AsyncForwardPlugin()], {"channels": {"tracks": "recording"}, **FORWARD_EVERYWHERE},
                        seconds=3.0)
    assert plugin.tracks.commands and set(plugin.tracks.commands) == {(1.0, 1.0)}
    assert run.parts.tracks is plugin.tracks
    world = run.parts.link.world  # lockstep's link: the world, whose tracks no longer get commands
    assert world.robot.x == build_world("paper-demo", 0).robot.x
    moved = run_on_course([AsyncForwardPlugin()], FORWARD_EVERYWHERE, seconds=3.0).parts.link.world
    assert moved.robot.x > world.robot.x + 0.1


def test_virtual_time_runs_timers_of_one_instant_in_order_and_blocking_calls_inline():
    loop = VirtualTimeLoop()
    seen = []
    for i in range(20):
        loop.call_at(1.0, seen.append, i)
    loop.call_at(0.5, lambda: seen.append(loop.run_in_executor(None, loop.time).result()))
    loop.run_until(0.9)
    assert seen == [0.5] and loop.time() == 0.9
    loop.run_until(1.0)
    assert seen == [0.5, *range(20)]
    with pytest.raises(NothingToWaitFor, match="nothing is scheduled"):
        loop.run_until_complete(asyncio.Event().wait())
    loop.close()


def test_the_guides_sensor_example_runs_as_written(monkeypatch):
    guide = (Path(__file__).resolve().parents[2] / "docs" / "plugins.md").read_text()
    block = guide.split("Any kind fits in a few lines — a sensor:\n\n```python\n", 1)[1].split("```", 1)[0]
    module = types.ModuleType("trackd_guide_example")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    exec(compile(block, "docs/plugins.md", "exec"), module.__dict__)
    module.test_the_observation_rolls()


def test_a_spawned_task_that_waits_lives_until_it_is_cancelled():
    import gc
    import weakref

    async def waits():
        await asyncio.Event().wait()  # nothing but the task refers to the event

    loop = VirtualTimeLoop()
    task = weakref.ref(loop.spawn("teleop", waits()))
    loop.run_until(0.0)
    gc.collect()
    assert task() is not None and not task().done()  # asyncio alone would have collected it
    loop.cancel_all()
    assert task() is None or task().cancelled()
    loop.close()
