"""The steps that move nothing: the handshake, the firmware id, the rates, the IMU's signs and
the sonar. Signs are docs/protocol.md's: turning left (counter-clockwise seen from above) makes
yaw grow, lifting the nose makes pitch grow.
"""

from __future__ import annotations

import statistics

from trackd.bringup.bench import Bench, median_angle, wrap_deg
from trackd.bringup.builder import Question
from trackd.bringup.results import FAIL, PASS, StepResult
from trackd.mcu import wire as p

#: How long the rates are counted over.
RATES_S = 2.0
#: A rate within this fraction of the one the HelloAck announced passes.
RATE_TOLERANCE = 0.2
#: A turn of about 90 degrees must show at least this much yaw; a tilt of 20-30 degrees this pitch.
YAW_MIN_DEG = 20.0
PITCH_MIN_DEG = 8.0
#: A hand-held distance passes within the larger of these.
SONAR_TOLERANCE_CM = 5.0
SONAR_TOLERANCE = 0.25

_HANDSHAKE_HINT = ("check that the firmware is flashed (make -C firmware upload), the HC-05 is set to 115200 baud "
                   "(AT+UART=115200,0,0), its TXD goes to D0 and its RXD to D1 through a divider, and the MCU is powered")


def handshake(bench: Bench) -> bool:
    """Hello until an accepting HelloAck. Nothing after it runs without a session."""
    link = bench.link
    start = link.now()
    ack = link.handshake()
    bench.ack = ack
    if ack is not None:
        bench.record(StepResult("handshake", PASS, f"HelloAck accepted: protocol {ack.protocol_version}, schema "
                                f"0x{ack.schema_hash:08X}", measured={"ms": round((link.now() - start) * 1000)}))
        return True
    refusals = [h.message for h in link.of(p.HelloAck, start)]
    if refusals:
        refusal = refusals[-1]
        assert isinstance(refusal, p.HelloAck)
        why = {p.HELLO_BAD_VERSION: f"protocol version {refusal.protocol_version}, this trackd speaks {p.PROTOCOL_VERSION}",
               p.HELLO_BAD_SCHEMA: f"schema 0x{refusal.schema_hash:08X}, this trackd's is 0x{p.SCHEMA_HASH:08X}"}
        bench.record(StepResult("handshake", FAIL, f"the MCU refused the handshake: {why.get(refusal.result, refusal.result)}",
                                hint="flash the firmware of this trackd version (make -C firmware upload), or make "
                                     "your firmware's protocol version and schema hash those of docs/protocol.md"))
    elif link.bytes_in and not link.heard:
        bench.record(StepResult("handshake", FAIL, f"{link.bytes_in} bytes arrived in 2 s but not one valid frame",
                                hint="the baud rates differ: set the HC-05 to 115200 (AT+UART=115200,0,0) and "
                                     "[link.options] baud to match, or check for noise on D0/D1"))
    else:
        bench.record(StepResult("handshake", FAIL, "no HelloAck within 2 s", hint=_HANDSHAKE_HINT))
    return False


def firmware(bench: Bench) -> None:
    ack = bench.ack
    assert ack is not None
    name = bench.firmware_id
    bench.findings.firmware_id = name
    bench.record(StepResult("firmware", PASS, f"firmware id {name!r}" if name else "the firmware sent no id",
                            measured={"imu_period_ms": ack.imu_period_ms, "sonar_period_ms": ack.sonar_period_ms}))


def rates(bench: Bench) -> None:
    """ImuReport and SonarReport at the announced periods, Heartbeats at 5 Hz, no part silent."""
    ack = bench.ack
    assert ack is not None
    link = bench.link
    start = link.now()
    errors_before = _rx_errors(bench, 0.0)
    link.pump(RATES_S)
    span = link.now() - start
    imu_hz = len(link.of(p.ImuReport, start)) / span
    sonar_hz = len(link.of(p.SonarReport, start)) / span
    beat_hz = len(link.of(p.Heartbeat, start)) / span
    want_imu = 1000 / ack.imu_period_ms if ack.imu_period_ms else 0.0
    want_sonar = 1000 / ack.sonar_period_ms if ack.sonar_period_ms else 0.0
    faults = bench.faults_since(start)
    errors = _rx_errors(bench, start) - errors_before
    detail = (f"IMU {imu_hz:.1f} Hz (announced {want_imu:.1f}), sonar {sonar_hz:.1f} Hz (announced {want_sonar:.1f}), "
              f"Heartbeat {beat_hz:.1f} Hz")
    measured = {"imu_hz": imu_hz, "sonar_hz": sonar_hz, "heartbeat_hz": beat_hz, "rx_errors": errors}
    problems = []
    if p.FAULT_IMU in faults or imu_hz == 0:
        problems.append("the IMU does not answer: check SDA on A4, SCL on A5, its 5 V and ground, and its address "
                        "(MPU-6050 0x68 with AD0 low; BNO055 0x28 and the firmware built with IMU=bno055)")
    elif not _near(imu_hz, want_imu):
        problems.append(f"the IMU reports at {imu_hz:.1f} Hz, not {want_imu:.1f}: the MCU's loop is too slow or "
                        "the link loses frames (check the HC-05's baud and signal)")
    if p.FAULT_SONAR in faults or sonar_hz == 0:
        problems.append("the sonar does not answer: check TRIG on D9, ECHO on D8 and its 5 V")
    elif not _near(sonar_hz, want_sonar):
        problems.append(f"the sonar reports at {sonar_hz:.1f} Hz, not {want_sonar:.1f}: the link loses frames")
    if beat_hz < 4.0:
        problems.append(f"Heartbeats at {beat_hz:.1f} Hz, under the protocol's 5 Hz: the link loses frames")
    if errors > 0:
        problems.append(f"the MCU discarded {errors} of our frames: noise on the link or a baud rate off by more "
                        "than 2 %")
    if problems:
        bench.record(StepResult("rates", FAIL, detail, hint="; ".join(problems), measured=measured))
    else:
        bench.record(StepResult("rates", PASS, detail, measured=measured))


def imu_yaw(bench: Bench) -> None:
    _imu_sign(bench, "imu-yaw", "yaw", YAW_MIN_DEG, Question(
        "turn-left", "Now turn it LEFT (counter-clockwise seen from above) by about a quarter turn, hold it "
        "there, and press Enter."),
        ready=Question("still", "Put the robot on the floor, keep it still, and press Enter."))


def imu_pitch(bench: Bench) -> None:
    _imu_sign(bench, "imu-pitch", "pitch", PITCH_MIN_DEG, Question(
        "nose-up", "Now lift its NOSE (the front) by 20 to 30 degrees, hold it there, and press Enter."),
        ready=Question("level", "Turn the robot back, put it down level, keep it still, and press Enter."))


def _imu_sign(bench: Bench, name: str, axis: str, least: float, question: Question,
              ready: Question | None = None) -> None:
    bench.say(f"{name}: the {axis} sign ({'turn left: yaw grows' if axis == 'yaw' else 'nose up: pitch grows'}).")
    if ready is not None:
        bench.ask(ready)
    before = bench.imu_window(0.5)
    bench.ask(question)
    after = bench.imu_window(0.5)
    if not before or not after:
        bench.record(StepResult(name, FAIL, "no ImuReport arrived", hint="see the rates step: the IMU does not answer"))
        return
    changes = {a: _change(before, after, a) for a in ("yaw", "pitch", "roll")}
    change = changes[axis]
    measured = {f"{a}_change_deg": round(v, 2) for a, v in changes.items()}
    other = max((a for a in changes if a != axis), key=lambda a: abs(changes[a]))
    did = "you turned it left" if axis == "yaw" else "you lifted the nose"
    if change >= least:
        bench.record(StepResult(name, PASS, f"{axis} {change:+.1f} deg when {did}", measured=measured))
    elif change <= -least:
        bench.record(StepResult(name, FAIL, f"{axis} {change:+.1f} deg when {did}",
                                hint=f"{axis} {'falls when you turn left' if axis == 'yaw' else 'falls when the nose goes up'}: "
                                     + sign_hint(bench.firmware_id, axis), measured=measured))
    elif abs(changes[other]) >= least:
        bench.record(StepResult(name, FAIL, f"{other} changed ({changes[other]:+.1f} deg), not {axis} "
                                f"({change:+.1f} deg), when {did}",
                                hint="the IMU is mounted turned: mount the breakout flat, component side up, its x "
                                     "arrow pointing forward (docs/firmware.md, bill of materials)", measured=measured))
    else:
        bench.record(StepResult(name, FAIL, f"{axis} changed by only {change:+.1f} deg when {did}",
                                hint=f"turn or tilt it further (at least {least:g} deg), and check the IMU is fixed "
                                     "to the chassis, not loose on its wires", measured=measured))


def _change(before: list[p.ImuReport], after: list[p.ImuReport], axis: str) -> float:
    a, b = median_angle(before, axis), median_angle(after, axis)
    assert a is not None and b is not None
    return b - a if axis == "pitch" else wrap_deg(b - a)


def sign_hint(firmware_id: str, axis: str) -> str:
    """Where the sign of ``axis`` is flipped, for the build the firmware id names."""
    build = firmware_id.lower()
    macro = axis.upper()
    if "mpu6050" in build:
        return (f"define MPU_{macro}_SIGN as -1 in firmware/avr/board.h (the default, 1, is in firmware/src/fusion.h), "
                "then make -C firmware upload; or mount the breakout flat, component side up, x arrow forward")
    if "bno055" in build:
        default = "-1" if axis == "yaw" else "1"
        flipped = "1" if axis == "yaw" else "-1"
        return (f"define IMU_{macro}_SIGN as {flipped} in firmware/avr/board.h (the default, {default}, is in "
                "firmware/src/units.h), then make -C firmware IMU=bno055 upload")
    return f"flip the {axis} sign in your firmware (docs/protocol.md, ImuReport: yaw grows turning left, pitch nose up)"


def sonar(bench: Bench) -> None:
    link = bench.link
    hand = bench.hand_cm
    bench.ask(Question("hand", f"Put the robot down level. Hold a flat hand (or a book) {hand:g} cm in front of "
                               "the sonar, square to it, and press Enter; keep holding it for a second."))
    start = link.now()
    link.pump(1.0)
    readings = [h.message.distance_mm for h in link.of(p.SonarReport, start)]  # type: ignore[attr-defined]
    echoes = [mm / 10 for mm in readings if mm != p.NO_ECHO]
    if not readings:
        bench.record(StepResult("sonar", FAIL, "no SonarReport arrived", hint="see the rates step: the sonar does not answer"))
        return
    if len(echoes) < len(readings) / 2:
        bench.record(StepResult("sonar", FAIL, f"no echo in {len(readings) - len(echoes)} of {len(readings)} readings "
                                f"with a hand at {hand:g} cm",
                                hint="check ECHO on D8 and TRIG on D9 (not swapped), that the sonar faces forward "
                                     "unobstructed, and hold the hand square to it", measured={"readings": len(readings)}))
        return
    distance = statistics.median(echoes)
    measured = {"distance_cm": round(distance, 1), "hand_cm": hand}
    if abs(distance - hand) <= max(SONAR_TOLERANCE_CM, SONAR_TOLERANCE * hand):
        bench.record(StepResult("sonar", PASS, f"{distance:.1f} cm with a hand at {hand:g} cm", measured=measured))
    else:
        bench.record(StepResult("sonar", FAIL, f"{distance:.1f} cm with a hand at {hand:g} cm",
                                hint="the sonar hears something else: clear its view (nothing within its 15-degree "
                                     "cone but the hand), hold the hand square; a constant factor off is the firmware's "
                                     "speed of sound (docs/firmware.md: mm = us x 0.1715)", measured=measured))


def _near(rate: float, want: float) -> bool:
    return want > 0 and abs(rate - want) <= RATE_TOLERANCE * want


def _rx_errors(bench: Bench, since: float) -> int:
    beats = bench.link.of(p.Heartbeat, since)
    return beats[-1].message.rx_errors if beats else 0  # type: ignore[attr-defined]
