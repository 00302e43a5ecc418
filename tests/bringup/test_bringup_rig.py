"""The bring-up against the real firmware (the paper's MPU-6050 build) on the emulated ATmega328P,
in emulated time: the rig's world is the robot, moved by the scripted builder; a robot wired wrong
is caught by the steps that should catch it, and the file it writes is a config the serial link
drives with."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.firmware.conftest import firmware_elf  # noqa: F401  (fixture)
from tests.firmware.rig_helpers import rig_binary  # noqa: F401  (fixture)
from trackd.bringup.command import run_bringup, step_names
from trackd.bringup.results import FAIL, PASS, write_results
from trackd.mcu import wire as p
from trackd.sim.mcu.rig_world import FirmwareRig
from trackd.sim.mcu.world import StationaryWorld

from .helpers import RigPipe, ScriptedBuilder, Wiring

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]


def bring_up_in_rig(elf, rig, wiring, world, **pipe_options):
    bridge = FirmwareRig(wiring, str(elf), uart="ctl", speed="max", step_us=1000, rig=str(rig))
    try:
        bridge.run_for(0.05)  # boot
        pipe = RigPipe(bridge, **pipe_options)
        builder = ScriptedBuilder(world)
        findings = run_bringup(pipe, builder, device="rig")
        return findings, builder, bridge, pipe
    finally:
        bridge.close()


def test_the_firmware_on_a_well_wired_robot_passes_every_step(firmware_elf, rig_binary):  # noqa: F811
    world = StationaryWorld()
    findings, builder, bridge, _ = bring_up_in_rig(firmware_elf, rig_binary, Wiring(world), world)
    assert {s.name: s.status for s in findings.steps} == dict.fromkeys(step_names(), PASS), \
        [s.line() for s in findings.steps]
    assert findings.firmware_id == "trackd-fw 1.0 mpu6050"
    assert findings.exit_stop == "acknowledged"
    # The pins say it: after the run the TB6612FNG drives neither track.
    assert bridge.motors == (0, 0) and world.motors == (0.0, 0.0)
    assert 300 <= findings.step("dead-man").measured["mcu_ms"] <= 310  # docs/protocol.md: within 310 ms


def test_a_wrongly_wired_robot_is_caught_by_the_yaw_and_left_track_steps(firmware_elf, rig_binary, tmp_path):  # noqa: F811
    from trackd.cli import main
    from trackd.config import load_config
    from trackd.plugins import get_host

    world = StationaryWorld()
    findings, builder, *_ = bring_up_in_rig(firmware_elf, rig_binary, Wiring(world, left=-1, yaw=-1), world)
    assert findings.of(FAIL) == ["imu-yaw", "left-track"], [s.line() for s in findings.steps]
    yaw = findings.step("imu-yaw")
    assert yaw.hint.startswith("yaw falls when you turn left: define MPU_YAW_SIGN as -1 in firmware/avr/board.h")
    assert findings.step("left-track").hint.startswith("left track turned backwards: swap its motor leads")
    assert findings.exit_stop == "acknowledged" and world.motors == (0.0, 0.0)

    # docs/robot-setup.md shows this run: the same steps, the same verdicts, the same fixes.
    shown = _doc_sample()
    assert [line.split(":")[0] for line in shown if line.startswith("[")] == \
        [s.line().split(":")[0] for s in findings.steps]
    assert [line.strip() for line in shown if line.strip().startswith("fix:")] == \
        [f"fix: {s.hint}" for s in findings.steps if s.hint]

    # The file is a config: config check reads it and notes the failures; the link takes its signs.
    path = write_results(findings, tmp_path / "bringup.toml")
    assert main(["config", "check", str(path)]) == 0
    config = load_config(path, get_host())
    assert config.link.options["invert_left"] is True and config.link.options["invert_right"] is False
    assert config.bringup.failed == ["imu-yaw", "left-track"]
    assert config.bringup.hints["imu-yaw"] == yaw.hint


def test_ctrl_c_while_the_left_track_turns_leaves_the_firmware_safe_stopped(firmware_elf, rig_binary):  # noqa: F811
    world = StationaryWorld()
    fired = []

    def interrupt_when_moving():
        if not fired and world.motors != (0.0, 0.0):
            fired.append(world.time_s)
            raise KeyboardInterrupt

    findings, builder, bridge, pipe = bring_up_in_rig(firmware_elf, rig_binary, Wiring(world), world,
                                                      on_step=interrupt_when_moving)
    assert fired and findings.interrupted and findings.exit_stop == "acknowledged"
    assert bridge.motors == (0, 0)
    assert findings.step("left-track") is None and builder.asked[-1] == "stand"
    # The firmware's last word: SafeStopAck, then Heartbeats of SAFE_STOPPED.
    said = [m for _, m in p.MessageStream(to_mcu=False).feed(bytes(pipe.received))]
    acks = [i for i, m in enumerate(said) if isinstance(m, p.SafeStopAck)]
    beats = [m.state for m in said[acks[-1]:] if isinstance(m, p.Heartbeat)]
    assert acks and beats and set(beats) == {p.MCU_SAFE_STOPPED}


def _doc_sample() -> list[str]:
    text = (Path(__file__).resolve().parents[2] / "docs" / "robot-setup.md").read_text(encoding="utf-8")
    block = text.split("<!-- bringup-sample -->", 1)[1].split("```", 2)[1]
    return block.strip().splitlines()
