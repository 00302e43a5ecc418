"""The daemon on the firmware's clock (trackd/sim/mcu/rig_clock.py): its ticks follow emulated
time, a dead link is stopped by the host's silence limit and by the firmware's dead-man on that
clock, and inference costs the emulated time it took."""

from __future__ import annotations

import time

import pytest

from trackd.sim.mcu.radio import RadioSettings
from trackd.sim.mcu.rig_clock import ChargedPolicyWorker
from trackd.sim.mcu.rig_daemon import bench_config, drive_course
from trackd.sim.virtual_time import VirtualTimeLoop

from .rig_helpers import ROOT, rig_binary  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(300)

CONFIG = ROOT / "etc" / "trackd-firmware-learned.toml"
#: `make demo`'s course: the robot drives forward from the first ticks.
COURSE, SEED = "random:90001", 90001
#: The firmware's dead-man (docs/protocol.md): tracks stop 300 ms after the last command.
DEADMAN_S = 0.300


def test_the_daemons_ticks_follow_the_firmwares_clock(tmp_path, firmware_elf_bno055, rig_binary):  # noqa: F811
    config = bench_config(CONFIG, tmp_path)
    run = drive_course(config, str(firmware_elf_bno055), COURSE, SEED, rig=str(rig_binary),
                       radio=RadioSettings(kind="direct"), max_emulated_s=6.0, keep_ticks=True)
    print(f"{run.ticks} ticks in {run.emulated_s:.2f} s emulated, {run.wall_s:.2f} s wall")
    ticks = run.tick_times
    assert len(ticks) >= 55, ticks
    # 10 Hz of the firmware's seconds: the loop's time stands still while the daemon works, so
    # every tick is exactly on its deadline, whatever the wall clock did meanwhile.
    gaps = [b - a for a, b in zip(ticks, ticks[1:])]
    assert max(abs(g - 0.1) for g in gaps) < 1e-3, gaps
    assert ticks[-1] <= run.emulated_s
    # The whole path ran: the firmware drove the tracks on the daemon's commands, a wire gave
    # no spurious stop, and the firmware acknowledged the daemon's final SafeStop.
    assert any(left > 0 and right > 0 for _, left, right in run.motor_log), run.motor_log
    assert run.motor_log[-1][1:] == (0, 0)
    assert run.safe_stops == []
    assert run.final_stop_acked is True
    assert (run.resets, run.uart_lost, run.reopens, run.crashed_tasks) == (0, 0, 0, [])


def test_a_dead_link_is_stopped_on_the_firmwares_clock(tmp_path, firmware_elf_bno055, rig_binary):  # noqa: F811
    # The radio loses every byte both ways from 4 s on. The host must call it a safe stop within
    # its silence limit (3 IMU periods ≈ 100 ms) and the firmware must stop the tracks within its
    # dead-man of the last command it got, both counted in emulated time; later the host closes
    # and reopens the port (1.25 s of silence), which the dead link never answers.
    dead_at = 4.0
    config = bench_config(CONFIG, tmp_path)
    run = drive_course(config, str(firmware_elf_bno055), COURSE, SEED, rig=str(rig_binary),
                       radio=RadioSettings(kind="direct"), max_emulated_s=7.0, dead_link_at_s=dead_at)
    print(f"safe stops {run.safe_stops}, motors {run.motor_log[-4:]}, reopens {run.reopens}")
    driving = [t for t, left, right in run.motor_log if t < dead_at and (left or right)]
    assert driving, "the tracks never drove before the link died"
    stops_after = [(t, why) for t, why in run.safe_stops if t >= dead_at]
    assert stops_after, run.safe_stops
    t_stop, why = stops_after[0]
    assert t_stop - dead_at <= 0.2, (t_stop, why)
    assert "silent" in why or "old" in why, why
    after = [(t, left, right) for t, left, right in run.motor_log if t >= dead_at]
    assert after and after[0][1:] == (0, 0), after
    assert after[0][0] - dead_at <= DEADMAN_S + 0.002, after
    assert all((left, right) == (0, 0) for _, left, right in after), after
    assert run.reopens >= 1
    assert run.final_stop_acked is False  # nothing can answer over a dead link
    assert run.resets == 0


def test_inference_costs_the_emulated_time_it_took():
    loop = VirtualTimeLoop()
    worker = ChargedPolicyWorker()

    def slow_policy() -> str:
        time.sleep(0.03)
        return "action"

    async def call() -> tuple[str, float]:
        start = loop.time()
        result = await worker.submit(slow_policy)
        return result, loop.time() - start

    task = loop.create_task(call())
    loop.run_until(1.0)
    result, took = task.result()
    assert result == "action"
    assert took >= 0.03  # at least the wall time it ran; never free
    assert worker.calls == 1 and worker.charged_s >= 0.03


def test_a_failing_policy_fails_its_future_not_the_loop():
    loop = VirtualTimeLoop()
    worker = ChargedPolicyWorker()

    def broken() -> None:
        raise ValueError("bad window")

    async def call() -> BaseException | None:
        try:
            await worker.submit(broken)
        except ValueError as exc:
            return exc
        return None

    task = loop.create_task(call())
    loop.run_until(1.0)
    assert isinstance(task.result(), ValueError)
    assert loop.crashes == []


@pytest.mark.slow
def test_the_daemon_delivers_on_the_demo_course_on_the_firmwares_clock(tmp_path, firmware_elf_bno055, rig_binary):  # noqa: F811
    # test_rig_daemon.py's course, on the emulated clock instead of the wall clock: it cannot
    # fall behind on a loaded machine, and it takes a fraction of the course's time.
    config = bench_config(CONFIG, tmp_path)
    run = drive_course(config, str(firmware_elf_bno055), COURSE, SEED, rig=str(rig_binary),
                       radio=RadioSettings(kind="direct"))
    print(f"{run.outcome} at {run.emulated_s:.1f} s emulated in {run.wall_s:.1f} s wall; stops {run.safe_stops}")
    assert run.outcome == "delivered", (run.reason, run.safe_stops)
    assert run.final_stop_acked is True
    assert (run.resets, run.uart_lost, run.reopens, run.crashed_tasks) == (0, 0, 0, [])
    assert 150 <= run.stack_high_water <= 384
