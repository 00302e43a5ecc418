"""The steps that move the robot, each only on a stand: the tracks, the arm's poses, and the two
ways the MCU stops by itself: the dead-man (no command for 300 ms) and SafeStop (latched until
the next command).

Without a stand, the tracks and the arm are skipped, and the dead-man and the e-stop are checked
on the MCU's reports alone, with the motors at 0 throughout.
"""

from __future__ import annotations

from trackd.bringup.bench import Bench
from trackd.bringup.builder import YES_NO, Question
from trackd.bringup.link import Heard
from trackd.bringup.results import FAIL, PASS, SKIP, StepResult
from trackd.mcu import wire as p
from trackd.model.actions import PrimitiveTable

#: The MCU's dead-man (docs/protocol.md) and the slack its FaultReport may take to arrive here.
DEADMAN_MS = 300
DEADMAN_CHECK_MS = 10
LINK_SLACK_S = 0.3
#: A SafeStop must be acknowledged within this (the daemon's safe_stop_timeout_s).
SAFE_STOP_ACK_S = 0.5
#: How long a SafeStop must hold with no further command.
LATCH_S = 1.0
#: Driving before the dead-man and e-stop tests, so that there is something to stop.
RUN_UP_S = 0.5

_NOT_ON_STAND = "skipped: the robot is not on a stand"

_TRACK_ANSWERS = (("f", "it drove forward"), ("b", "it drove backward"), ("o", "the other track moved"),
                  ("n", "nothing moved"))


def stand(bench: Bench) -> None:
    answer = bench.ask(Question("stand", "Put the robot on a stand: both tracks off the ground, and the arm free "
                                         "to move through its whole reach. Is it on a stand?", YES_NO))
    bench.on_stand = answer == "y"
    if not bench.on_stand:
        bench.say("Not on a stand: the tracks and the arm will not move; the dead-man and the e-stop are checked "
                  "on the MCU's reports only.")


def track(bench: Bench, side: str) -> None:
    name = f"{side}-track"
    if not bench.on_stand:
        bench.record(StepResult(name, SKIP, _NOT_ON_STAND))
        return
    other = "right" if side == "left" else "left"
    duty = bench.duty
    bench.say(f"{name}: the {side.upper()} track turns forward for {bench.track_s:g} s at {duty:.0%}. Hands clear.")
    bench.link.pump(1.0)
    start = bench.link.now()
    bench.link.drive(duty if side == "left" else 0.0, duty if side == "right" else 0.0, bench.track_s)
    stopped = [h for h in bench.link.of(p.Heartbeat, start) if h.message.state == p.MCU_DEADMAN_STOPPED]  # type: ignore[attr-defined]
    answer = bench.ask(Question(name, f"The {side} track should have turned forward (the way that drives the robot "
                                      "forward). What did you see?", _TRACK_ANSWERS))
    option = f"invert_{side}"
    if answer == "f":
        bench.findings.link_options[option] = False
        bench.record(StepResult(name, PASS, f"the {side} track drove forward"))
    elif answer == "b":
        bench.findings.link_options[option] = True
        bench.record(StepResult(name, FAIL, f"the {side} track drove backward",
                                hint=f"{side} track turned backwards: swap its motor leads "
                                     f"({'AO1/AO2' if side == 'left' else 'BO1/BO2'} on the TB6612FNG) or set "
                                     f"{option} = true in [link.options] (this file has it)"))
    elif answer == "o":
        bench.record(StepResult(name, FAIL, f"the {other} track moved when the {side} one was driven",
                                hint="the tracks' motors are on each other's outputs: swap the two motors' plugs "
                                     "(A is the left track, B the right), then run the bring-up again"))
    else:
        why = (" (the MCU stopped for its dead-man meanwhile: the link lost our commands)" if stopped else "")
        bench.record(StepResult(name, FAIL, f"the {side} track did not move{why}",
                                hint="check the motor supply on VM, STBY on D10, the PWM and IN pins (docs/firmware.md, "
                                     "wiring), and the motor's leads; a motor that hums but does not turn needs more "
                                     "than --duty"))


def arm_poses(bench: Bench, primitives: PrimitiveTable | None = None) -> None:
    table = primitives or PrimitiveTable.default()
    link = bench.link
    for index, primitive in enumerate(table):
        name = f"arm-{primitive.name}"
        if not bench.on_stand:
            bench.record(StepResult(name, SKIP, _NOT_ON_STAND))
            continue
        bench.say(f"{name}: the arm moves to its {primitive.name} pose ({primitive.moving_time_s:g} s).")
        start = link.now()
        link.hold_arm(index, primitive.moving_time_s + 0.5)
        if p.FAULT_ARM in bench.faults_since(start):
            bench.record(StepResult(name, FAIL, "the MCU reports an arm fault: the servo driver does not answer",
                                    hint="check the PCA9685: address 0x40, SDA on A4, SCL on A5, its logic supply; "
                                         "servo power on its V+ terminal"))
            continue
        answer = bench.ask(Question(name, f"Is the arm at its {primitive.name} pose ({primitive.description})?", YES_NO))
        if answer == "y":
            bench.record(StepResult(name, PASS, f"the arm reached {primitive.name}"))
        else:
            joints = ", ".join(f"{j:g}" for j in primitive.joints)
            bench.record(StepResult(name, FAIL, f"the arm did not reach {primitive.name}",
                                    hint=f"check which servo is off: channels 0..5 of the PCA9685 are joints 1..6, "
                                         f"the targets ({joints} deg) are in firmware/src/arm.c; a servo that "
                                         "jitters or sags needs its own power on V+"))
    if bench.on_stand and len(table):
        link.hold_arm(0, table[0].moving_time_s + 0.5)  # back to the idle pose


def dead_man(bench: Bench) -> None:
    """No command for 300 ms: the MCU must stop the motors by itself and say so."""
    link = bench.link
    if bench.on_stand:
        bench.say(f"dead-man: both tracks turn for {RUN_UP_S:g} s, then trackd goes quiet; they must stop by themselves.")
        link.pump(1.0)
        end = link.now() + RUN_UP_S
        while link.now() < end:
            link.motors(bench.duty, bench.duty)
            link.pump(0.1)
    else:
        link.motors(0.0, 0.0)
    last = link.last_command_t
    assert last is not None
    # From here on, HostHeartbeats only: they keep the session, never the motors.
    while link.now() - last < DEADMAN_MS / 1000 + LINK_SLACK_S and not _deadman_reports(bench, last):
        link.pump(0.01)
    reports = _deadman_reports(bench, last)
    link.motors(0.0, 0.0)  # whatever the MCU did: from here the tracks are commanded to stand
    if not reports:
        bench.record(StepResult("dead-man", FAIL, f"no dead-man FaultReport within {DEADMAN_MS / 1000 + LINK_SLACK_S:g} s "
                                "of the last command",
                                hint="the MCU does not stop by itself when trackd goes quiet: never drive it until its "
                                     "firmware has docs/protocol.md's dead-man rule (the reference firmware has)"))
        return
    report = reports[0]
    detail = report.message.detail  # type: ignore[attr-defined]
    seen_ms = (report.t - last) * 1000
    measured = {"mcu_ms": detail, "seen_after_ms": round(seen_ms)}
    text = f"stopped {detail} ms after the last command (seen here after {seen_ms:.0f} ms)"
    if detail > DEADMAN_MS + DEADMAN_CHECK_MS:
        bench.record(StepResult("dead-man", FAIL, text, measured=measured,
                                hint=f"the dead-man tripped late: the firmware must check it at least every "
                                     f"{DEADMAN_CHECK_MS} ms (docs/protocol.md, dead-man rule)"))
        return
    if bench.on_stand:
        answer = bench.ask(Question("deadman-stopped", "Did both tracks stop by themselves, under a second after they "
                                                       "started?", YES_NO))
        if answer != "y":
            bench.record(StepResult("dead-man", FAIL, text + ", but the tracks kept turning", measured=measured,
                                    hint="the motor driver does not follow the MCU's stop: check STBY on D10 and the "
                                         "IN pins (a stop is IN1 = IN2 = 0 and duty 0)"))
            return
    bench.record(StepResult("dead-man", PASS, text, measured=measured))


def _deadman_reports(bench: Bench, since: float) -> list[Heard]:
    return [h for h in bench.link.of(p.FaultReport, since) if h.message.code == p.FAULT_DEADMAN]  # type: ignore[attr-defined]


def e_stop(bench: Bench) -> None:
    """SafeStop: acknowledged at once, motors 0, and SAFE_STOPPED held with no further command."""
    link = bench.link
    session = link.session
    if bench.on_stand:
        bench.say(f"e-stop: both tracks turn for {RUN_UP_S:g} s, then trackd sends SafeStop; they must stop at once.")
        link.pump(1.0)
        end = link.now() + RUN_UP_S
        while link.now() < end:
            link.motors(bench.duty, bench.duty)
            link.pump(0.1)
    # One SafeStop (resent only until acknowledged), then HostHeartbeats alone: the latch is the MCU's.
    start = link.now()
    token, data = session.begin_safe_stop(start)
    link.send(data)
    while not session.safe_stop_acked(token) and link.now() - start < SAFE_STOP_ACK_S:
        link.pump(0.01)
    if not session.safe_stop_acked(token):
        session.cancel_safe_stop(token)
        link.motors(0.0, 0.0)
        bench.record(StepResult("e-stop", FAIL, f"no SafeStopAck within {SAFE_STOP_ACK_S:g} s",
                                hint="the firmware must answer every SafeStop at once (docs/protocol.md, safe stop); "
                                     "never drive it until it does"))
        return
    acked = link.of(p.SafeStopAck, start)[0]
    ack_ms = (acked.t - start) * 1000
    link.pump(LATCH_S)
    states = [h.message.state for h in link.of(p.Heartbeat, acked.t)]  # type: ignore[attr-defined]
    measured = {"ack_ms": round(ack_ms, 1), "held_s": LATCH_S}
    text = f"SafeStopAck after {ack_ms:.0f} ms"
    if not states or any(state != p.MCU_SAFE_STOPPED for state in states):
        shown = ", ".join(p.MCU_STATE_NAMES.get(s, str(s)) for s in dict.fromkeys(states)) or "no Heartbeat"
        bench.record(StepResult("e-stop", FAIL, f"{text}, but the MCU did not hold it for {LATCH_S:g} s ({shown})",
                                measured=measured,
                                hint="SafeStop must latch: SAFE_STOPPED until the next motor or arm command "
                                     "(docs/protocol.md, safe stop)"))
        return
    if bench.on_stand:
        answer = bench.ask(Question("estop-stopped", "Did both tracks stop at once when trackd sent SafeStop?", YES_NO))
        if answer != "y":
            bench.record(StepResult("e-stop", FAIL, f"{text}, latched, but the tracks kept turning", measured=measured,
                                    hint="the motor driver does not follow the MCU's stop: check STBY on D10 and the "
                                         "IN pins (a stop is IN1 = IN2 = 0 and duty 0)"))
            return
    bench.record(StepResult("e-stop", PASS, f"{text}, held for {LATCH_S:g} s with no command", measured=measured))
