"""The bring-up against the simulated MCU's firmware model on virtual time: every step, a robot
wired wrong, and every way out of a run ending with the motors stopped."""

from __future__ import annotations

import pytest

from trackd.bringup.command import run_bringup, step_names
from trackd.bringup.link import LinkLost
from trackd.bringup.results import FAIL, PASS, SKIP
from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import FirmwareModel
from trackd.sim.mcu.world import StationaryWorld

from .helpers import ModelPipe, ScriptedBuilder, Wiring


def bring_up(wiring=None, world=None, builder=None, pipe=None, **model):
    world = world or StationaryWorld()
    pipe = pipe or ModelPipe(FirmwareModel(wiring or Wiring(world), **model))
    builder = builder or ScriptedBuilder(world)
    return run_bringup(pipe, builder, device="model"), world, builder, pipe


def statuses(findings):
    return {s.name: s.status for s in findings.steps}


def last_to_mcu(pipe):
    """The messages the bring-up wrote, decoded."""
    return [m for _, m in p.MessageStream(to_mcu=True).feed(bytes(pipe.written))]


def test_a_well_wired_robot_passes_every_step_and_nothing_moves_afterwards():
    findings, world, builder, pipe = bring_up()
    assert statuses(findings) == dict.fromkeys(step_names(), PASS), [s.line() for s in findings.steps]
    assert findings.link_options == {"invert_left": False, "invert_right": False}
    assert findings.exit_stop == "acknowledged" and pipe.closed
    assert world.motors == (0.0, 0.0)
    sent = last_to_mcu(pipe)
    assert isinstance(sent[-1], (p.SafeStop, p.HostHeartbeat)) and any(isinstance(m, p.SafeStop) for m in sent[-3:])
    # The builder was asked to put the robot on a stand before the first track moved.
    assert builder.asked.index("stand") < builder.asked.index("left-track")


def test_a_reversed_left_track_and_a_reversed_yaw_are_caught_by_their_steps():
    world = StationaryWorld()
    findings, *_ = bring_up(Wiring(world, left=-1, yaw=-1), world)
    assert findings.of(FAIL) == ["imu-yaw", "left-track"]
    yaw, left = findings.step("imu-yaw"), findings.step("left-track")
    assert yaw.hint.startswith("yaw falls when you turn left") and yaw.measured["yaw_change_deg"] < -80
    assert left.hint.startswith("left track turned backwards: swap its motor leads")
    assert "invert_left = true" in left.hint
    assert findings.link_options == {"invert_left": True, "invert_right": False}
    assert findings.step("imu-pitch").status == PASS and findings.step("right-track").status == PASS


def test_a_reversed_pitch_and_right_track_are_caught_by_their_steps():
    world = StationaryWorld()
    findings, *_ = bring_up(Wiring(world, right=-1, pitch=-1), world)
    assert findings.of(FAIL) == ["imu-pitch", "right-track"]
    assert findings.step("imu-pitch").hint.startswith("pitch falls when the nose goes up")
    assert findings.link_options == {"invert_left": False, "invert_right": True}


def test_tracks_on_each_others_outputs_are_told_apart_from_a_reversed_track():
    world = StationaryWorld()
    builder = ScriptedBuilder(world, answers={"left-track": "o", "right-track": "n"})
    findings, *_ = bring_up(world=world, builder=builder)
    assert "swap the two motors' plugs" in findings.step("left-track").hint
    assert "STBY on D10" in findings.step("right-track").hint
    assert findings.link_options == {}  # a direction nobody saw is not written down


def test_off_the_stand_nothing_moves_and_the_stops_are_still_checked():
    world = StationaryWorld()
    findings, world, builder, pipe = bring_up(world=world, builder=ScriptedBuilder(world, on_stand=False))
    moving = [n for n in step_names() if n.endswith("-track") or n.startswith("arm-")]
    assert set(findings.of(SKIP)) == set(moving)
    assert findings.step("dead-man").status == PASS and findings.step("e-stop").status == PASS
    assert all(v == 0 for _, left, right in world.motor_log for v in (left, right))
    assert not any(isinstance(m, p.ArmPrimitiveCommand) for m in last_to_mcu(pipe))


def test_a_robot_that_does_not_turn_far_enough_is_told_to_turn_further():
    world = StationaryWorld()
    builder = ScriptedBuilder(world)
    original = builder._move
    builder._move = lambda wait, attr, by, s: original(wait, attr, by / 10 if attr == "yaw_deg" and by > 0 else by, s)
    findings, *_ = bring_up(world=world, builder=builder)
    assert findings.step("imu-yaw").status == FAIL and "turn or tilt it further" in findings.step("imu-yaw").hint


def test_a_wrong_sonar_reading_and_no_echo_fail_with_their_fixes():
    world = StationaryWorld()
    findings, *_ = bring_up(world=world, builder=ScriptedBuilder(world, hand_cm=45.0))
    assert findings.step("sonar").status == FAIL and "45.0 cm with a hand at 20 cm" in findings.step("sonar").detail
    world = StationaryWorld()
    findings, *_ = bring_up(world=world, builder=ScriptedBuilder(world, hand_cm=float("nan")))
    assert findings.step("sonar").status == FAIL and "ECHO on D8" in findings.step("sonar").hint


def test_a_silent_imu_fails_the_rates_with_its_wiring():
    world = StationaryWorld(imu_silent=True)
    findings, *_ = bring_up(world=world)
    assert findings.step("rates").status == FAIL and "the IMU does not answer" in findings.step("rates").hint
    assert findings.step("imu-yaw").status == FAIL


def test_a_refused_handshake_says_why_and_skips_the_rest():
    findings, world, _, pipe = bring_up(schema_hash=0x12345678)
    handshake = findings.step("handshake")
    assert handshake.status == FAIL and "schema 0x12345678" in handshake.detail and "flash the firmware" in handshake.hint
    assert findings.of(SKIP) == step_names()[2:]
    assert world.motor_log == [] and findings.exit_stop == "not needed: no session was opened, so nothing moved"


class SilentPipe(ModelPipe):
    def exchange(self, data, wait_s):
        super().exchange(data, wait_s)
        return b""


def test_an_mcu_that_never_answers_fails_the_handshake_with_the_wiring_to_check():
    world = StationaryWorld()
    findings, *_ = bring_up(world=world, pipe=SilentPipe(FirmwareModel(world)))
    assert findings.step("handshake").detail == "no HelloAck within 2 s"
    assert "AT+UART=115200" in findings.step("handshake").hint


class InterruptWhileDriving(ModelPipe):
    """Ctrl-C arrives while the tracks turn (the first time the world's motors run)."""

    def __init__(self, model, world):
        super().__init__(model)
        self.world = world
        self.fired = False

    def exchange(self, data, wait_s):
        out = super().exchange(data, wait_s)
        if not self.fired and self.world.motors != (0.0, 0.0):
            self.fired = True
            raise KeyboardInterrupt
        return out


def test_ctrl_c_while_a_track_turns_stops_it_with_an_acknowledged_safe_stop():
    world = StationaryWorld()
    pipe = InterruptWhileDriving(FirmwareModel(Wiring(world)), world)
    findings, *_ = bring_up(world=world, pipe=pipe)
    assert pipe.fired and findings.interrupted and findings.aborted == "interrupted (Ctrl-C)"
    assert findings.exit_stop == "acknowledged"
    assert world.motors == (0.0, 0.0) and pipe.model.state == p.MCU_SAFE_STOPPED
    assert not findings.passed


def test_the_input_ending_mid_run_still_ends_with_the_motors_stopped():
    world = StationaryWorld()
    builder = ScriptedBuilder(world)

    def hang_up(question):
        if question.id == "right-track":
            from trackd.bringup.link import BringupError

            raise BringupError("the input ended before an answer to: ...")

    builder.before_answer = hang_up
    findings, world, _, pipe = bring_up(world=world, builder=builder)
    assert findings.aborted.startswith("the input ended") and not findings.interrupted
    assert findings.exit_stop == "acknowledged" and pipe.model.state == p.MCU_SAFE_STOPPED
    assert world.motors == (0.0, 0.0)


class VanishingPipe(ModelPipe):
    """The device goes away (the HC-05 drops) once the arm starts moving."""

    def __init__(self, model, world):
        super().__init__(model)
        self.world = world

    def exchange(self, data, wait_s):
        if self.world.arm != 0 or getattr(self, "gone", False):
            self.gone = True
            raise LinkLost("model: the device went away (Input/output error)")
        return super().exchange(data, wait_s)


def test_a_link_lost_mid_step_ends_the_run_in_one_line_and_says_the_stop_could_not_be_sent():
    world = StationaryWorld()
    pipe = VanishingPipe(FirmwareModel(Wiring(world)), world)
    findings, *_ = bring_up(world=world, pipe=pipe)
    assert findings.aborted == "model: the device went away (Input/output error)"
    assert findings.exit_stop.startswith("not sent: the link is gone; the MCU's dead-man stops the tracks")
    assert pipe.closed


def test_a_bug_in_a_step_still_stops_the_motors_before_it_propagates(monkeypatch):
    from trackd.bringup import motion

    def broken(bench, side):
        bench.link.motors(0.25, 0.25)
        raise RuntimeError("a bug")

    monkeypatch.setattr(motion, "track", broken)
    world = StationaryWorld()
    pipe = ModelPipe(FirmwareModel(Wiring(world)))
    with pytest.raises(RuntimeError, match="a bug"):
        run_bringup(pipe, ScriptedBuilder(world), device="model")
    assert pipe.model.state == p.MCU_SAFE_STOPPED and world.motors == (0.0, 0.0) and pipe.closed


def test_an_mcu_that_resets_mid_run_ends_it_with_the_session_lost():
    world = StationaryWorld()
    builder = ScriptedBuilder(world)
    pipe = ModelPipe(FirmwareModel(Wiring(world)))

    def reset(question):
        if question.id == "stand":  # a brown-out: the MCU starts over, silent, waiting for a Hello
            pipe.model = FirmwareModel(Wiring(world), now=pipe.t)

    builder.before_answer = reset
    findings, *_ = bring_up(world=world, builder=builder, pipe=pipe)
    assert findings.aborted.startswith("the session with the MCU ended (no valid frame for ")
    assert findings.exit_stop.startswith("not sent: the session had ended")
    assert "left-track" not in [s.name for s in findings.steps if s.status == PASS]
    assert world.motors == (0.0, 0.0)
