"""End to end on a real pseudo-terminal: the serial transport against the simulated MCU.

Real time is unavoidable here, so every wait has a generous ceiling and nothing asserts on
speed; the timing rules themselves are tested on virtual time (test_session, test_firmware).
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from collections.abc import Callable

import pytest

from trackd.interfaces import Link, LinkState
from trackd.sim.mcu.sim import SimulatedMcu
from trackd.sim.mcu.world import StationaryWorld
from trackd_plugins.serial_link import SerialLink, SerialOptions

pytestmark = pytest.mark.timeout(60)


class RecordingSink:
    def __init__(self) -> None:
        self.imu: list = []
        self.sonar: list = []
        self.states: list[tuple[LinkState, str]] = []

    def on_imu(self, sample) -> None:
        self.imu.append(sample)

    def on_sonar(self, sample) -> None:
        self.sonar.append(sample)

    def on_link_state(self, state: LinkState, reason: str) -> None:
        self.states.append((state, reason))


async def until(condition: Callable[[], bool], ceiling_s: float = 10.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + ceiling_s
    while not condition():
        if loop.time() > deadline:
            raise AssertionError("condition not reached within the ceiling")
        await asyncio.sleep(0.01)


def run_link_against_mcu(tmp_path, scenario, sink: RecordingSink | None = None, **mcu_kwargs) -> None:
    async def main() -> None:
        world = StationaryWorld(yaw_deg=-30.0, distance_cm=55.0)
        mcu = SimulatedMcu(world, link_path=str(tmp_path / "mcu"), **mcu_kwargs)
        link = SerialLink(SerialOptions(device=mcu.open(), reconnect_initial_s=0.05, reconnect_max_s=0.2))
        nonlocal sink
        sink = sink if sink is not None else RecordingSink()
        tasks = [asyncio.create_task(mcu.serve()), asyncio.create_task(link.run(sink))]
        try:
            await scenario(mcu, link, sink, world)
        finally:
            await link.close()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())


def test_link_comes_up_streams_samples_and_drives_the_world(tmp_path):
    async def scenario(mcu, link, sink, world):
        assert isinstance(link, Link)
        await until(lambda: link.state is LinkState.UP)
        await until(lambda: len(sink.imu) >= 5 and len(sink.sonar) >= 3)
        assert sink.imu[-1].yaw_deg == -30.0 and sink.sonar[-1].distance_cm == 55.0
        assert sink.imu[-1].t_mcu_ms > sink.imu[0].t_mcu_ms and sink.imu[-1].t >= sink.imu[0].t
        link.send_motors(0.5, -0.5)
        link.send_arm(1)
        await until(lambda: world.motors == (0.5, -0.5) and world.arm == 1)
        assert await link.safe_stop(5.0)
        assert world.motors == (0.0, 0.0)
        assert link.counters()["safe_stops_acked"] == 1

    run_link_against_mcu(tmp_path, scenario)


def test_pulled_link_is_reported_down_then_reconnects_with_a_fresh_handshake(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP)
        link.send_motors(0.3, 0.3)
        await until(lambda: world.motors == (0.3, 0.3))
        mcu.disconnect(0.3)
        await until(lambda: link.state is not LinkState.UP)
        assert sink.states[-1][0] is LinkState.DOWN
        # Commands while down are dropped, never queued for later.
        link.send_motors(1.0, 1.0)
        assert link.counters()["commands_dropped"] >= 1
        await until(lambda: link.state is LinkState.UP and link.counters()["reconnects"] >= 1)
        assert link.counters()["handshakes"] >= 2 and mcu.firmware.sessions >= 2
        # The new session starts from standstill, whatever was commanded before the loss.
        assert world.motors == (0.0, 0.0)
        downs = [reason for state, reason in sink.states if state is LinkState.DOWN]
        assert any(r.startswith("device lost") for r in downs)

    run_link_against_mcu(tmp_path, scenario)


def test_a_short_stall_is_a_silence_not_a_reconnect(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP)
        link.send_motors(0.3, 0.3)
        await until(lambda: world.motors == (0.3, 0.3))
        mcu.stall(0.2)
        await until(lambda: link.counters()["silences"] >= 1)
        assert any(r.startswith("silent") and "session kept" in r for s, r in sink.states if s is LinkState.DOWN)
        link.send_motors(1.0, 1.0)  # dropped while silent, never queued
        await until(lambda: link.state is LinkState.UP)
        assert sink.states[-1][1].startswith("frames again")
        # Same port, same session: no Hello stopped the motors, and the next command drives.
        assert link.counters()["reconnects"] == 0 and mcu.firmware.sessions == 1
        assert world.motors == (0.3, 0.3)
        link.send_motors(0.4, 0.4)
        await until(lambda: world.motors == (0.4, 0.4))

    run_link_against_mcu(tmp_path, scenario)


def test_a_stall_past_the_mcus_session_timeout_reopens_and_handshakes(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP)
        mcu.stall(1.6)
        await until(lambda: link.counters()["session_timeouts"] >= 1)
        assert any("session has timed out" in r for s, r in sink.states if s is LinkState.DOWN)
        await until(lambda: link.state is LinkState.UP and link.counters()["reconnects"] >= 1)
        assert mcu.firmware.sessions == 2

    run_link_against_mcu(tmp_path, scenario)


def test_a_noisy_link_still_streams_and_counts_the_damage(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP, 20)
        await until(lambda: link.counters()["crc_errors"] + link.counters()["cobs_errors"]
                    + link.counters()["length_errors"] > 0, 20)
        await until(lambda: len(sink.imu) >= 10, 20)
        assert all(s.yaw_deg == -30.0 for s in sink.imu)  # nothing corrupted got through

    from trackd.sim.mcu.faults import FaultSettings

    run_link_against_mcu(tmp_path, scenario, faults=FaultSettings(flip_rate=0.003, garbage_per_s=4, seed=5))


def test_a_missing_device_is_reported_and_retried_not_raised(tmp_path):
    async def main():
        link = SerialLink(SerialOptions(device=str(tmp_path / "nothing"), reconnect_initial_s=0.02, reconnect_max_s=0.05))
        sink = RecordingSink()
        task = asyncio.create_task(link.run(sink))
        await until(lambda: link.counters()["open_failures"] >= 2)
        assert link.state is LinkState.DOWN
        assert "cannot open" in sink.states[-1][1] and "nothing" in sink.states[-1][1]
        assert not await link.safe_stop(0.05)  # nobody to acknowledge it
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(main())


def test_sim_mcu_command_prints_its_path_and_serves(tmp_path):
    link_path = tmp_path / "mcu-cli"
    proc = subprocess.Popen(
        [sys.executable, "-m", "trackd", "sim-mcu", "--link", str(link_path), "--course", "stationary"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline().strip()
        assert line == str(link_path) and os.path.islink(line)

        async def main():
            link = SerialLink(SerialOptions(device=line))
            sink = RecordingSink()
            task = asyncio.create_task(link.run(sink))
            await until(lambda: link.state is LinkState.UP and len(sink.imu) >= 2, 20)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

        asyncio.run(main())
    finally:
        proc.terminate()
        proc.wait(10)
    assert not link_path.exists()  # it cleans up after itself


def test_the_mcu_never_replaces_a_real_file_with_its_link(tmp_path):
    from trackd.errors import InputError

    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(InputError, match="not a symlink"):
        SimulatedMcu(StationaryWorld(), link_path=str(precious)).open()
    assert precious.read_text() == "keep me"


def test_closing_the_link_reports_down_without_counting_a_loss(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP)
        await link.close()
        await until(lambda: link.state is LinkState.DOWN)
        assert sink.states[-1] == (LinkState.DOWN, "link closed")
        assert link.counters()["device_losses"] == 0

    run_link_against_mcu(tmp_path, scenario)


def test_scheduled_disconnects_are_survived(tmp_path):
    from trackd.sim.mcu.faults import FaultSettings

    async def scenario(mcu, link, sink, world):
        await until(lambda: link.counters()["reconnects"] >= 2 and link.state is LinkState.UP, 20)
        assert mcu.faults.counters["disconnects"] >= 2

    run_link_against_mcu(tmp_path, scenario, faults=FaultSettings(disconnect_every_s=0.4, disconnect_s=0.2))


def test_a_failing_sink_is_counted_and_does_not_take_the_link_down(tmp_path):
    class BrokenSink(RecordingSink):
        def on_imu(self, sample) -> None:
            raise RuntimeError("sink bug")

    async def scenario(mcu, link, sink, world):
        await until(lambda: link.counters()["sink_errors"] >= 3 and len(sink.sonar) >= 3)
        assert link.state is LinkState.UP and link.counters()["reconnects"] == 0

    run_link_against_mcu(tmp_path, scenario, sink=BrokenSink())
