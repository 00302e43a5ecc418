"""``trackd bringup --port /dev/rfcomm0``: the steps in order, the SafeStop on every way out, the file.

Nothing moves before the handshake, the tracks and the arm only once the builder says the robot
is on a stand, and whatever ends the run — its last step, a failed step that cannot go on, a
lost link, Ctrl-C, a bug — ends in :func:`_stop_on_exit`: MotorCommand(0, 0) and SafeStop until
the MCU acknowledges it.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import signal

from trackd.bringup import motion, sensors
from trackd.bringup.bench import Bench
from trackd.bringup.builder import Builder, TerminalBuilder
from trackd.bringup.link import BringupError, Pipe, RobotLink
from trackd.bringup.results import FAIL, PASS, SKIP, Findings, StepResult, write_results
from trackd.model.actions import PrimitiveTable

DEFAULT_OUT = "trackd-bringup.toml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", default="/dev/rfcomm0", metavar="PATH",
                        help="the MCU's serial device (default /dev/rfcomm0: the HC-05 bound by rfcomm)")
    parser.add_argument("--baud", type=int, default=115200, help="the link's baud rate (default 115200)")
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="FILE",
                        help=f"where the results go, a TOML file `trackd config check` reads (default {DEFAULT_OUT})")
    parser.add_argument("--hand-cm", type=float, default=20.0, metavar="CM",
                        help="how far from the sonar you will hold your hand (default 20)")
    parser.add_argument("--duty", type=float, default=0.25, metavar="FRACTION",
                        help="track speed on the stand, 0.05..0.5 of full speed (default 0.25)")


def run(args: argparse.Namespace) -> int:
    from trackd.bringup.link import SerialPipe
    from trackd.errors import UsageError

    if not 0.05 <= args.duty <= 0.5:
        raise UsageError(f"--duty must lie in 0.05..0.5 (a bring-up runs the tracks slowly), got {args.duty:g}")
    if not 5.0 <= args.hand_cm <= 100.0:
        raise UsageError(f"--hand-cm must lie in 5..100 (the sonar's near range, an arm's length), got {args.hand_cm:g}")
    builder = TerminalBuilder()
    builder.say(f"trackd bringup on {args.port}: each step says PASS or FAIL, with the fix for a failure. "
                "Ctrl-C stops the motors and ends it.")
    try:
        pipe: Pipe | None = SerialPipe(args.port, args.baud)
    except BringupError as exc:
        findings = Findings(device=args.port, date=_now())
        detail, _, hint = str(exc).partition("; ")
        findings.steps.append(StepResult("port", FAIL, detail, hint=hint))
        builder.say(findings.steps[0].line())
        pipe = None
    if pipe is not None:
        # A closed terminal (SIGHUP: the ssh session dropped) or a `kill` ends the run as Ctrl-C
        # does, through the SafeStop, instead of leaving the tracks to the MCU's dead-man.
        old = {sig: signal.signal(sig, _terminated) for sig in (signal.SIGTERM, signal.SIGHUP)}
        try:
            findings = run_bringup(pipe, builder, device=args.port, hand_cm=args.hand_cm, duty=args.duty)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
    path = write_results(findings, args.out)
    with contextlib.suppress(OSError):  # the terminal may be gone: the file says it all
        builder.say(f"\n{findings.summary()}. Results in {path}: check them with `trackd config check {path}`.")
    if findings.interrupted:
        return 128 + findings.interrupted
    return 0 if findings.passed else 1


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the run is, so that it ends as Ctrl-C ends it."""


def _terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


def run_bringup(pipe: Pipe, builder: Builder, *, device: str, hand_cm: float = 20.0, duty: float = 0.25,
                primitives: PrimitiveTable | None = None) -> Findings:
    """Every step against the MCU behind ``pipe``; the pipe is closed on return."""
    findings = Findings(device=device, date=_now())
    link = RobotLink(pipe)
    bench = Bench(link, builder, findings, hand_cm=hand_cm, duty=duty)
    bench.record(StepResult("port", PASS, f"{device} open"))
    try:
        if sensors.handshake(bench):
            sensors.firmware(bench)
            sensors.rates(bench)
            sensors.imu_yaw(bench)
            sensors.imu_pitch(bench)
            sensors.sonar(bench)
            motion.stand(bench)
            motion.track(bench, "left")
            motion.track(bench, "right")
            motion.arm_poses(bench, primitives)
            motion.dead_man(bench)
            motion.e_stop(bench)
        else:
            for name in step_names(primitives)[2:]:
                bench.record(StepResult(name, SKIP, "skipped: no session with the MCU"))
    except KeyboardInterrupt as exc:
        signum = exc.args[0] if isinstance(exc, Terminated) else signal.SIGINT
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        findings.aborted = f"interrupted ({name})"
        findings.interrupted = int(signum)
    except BringupError as exc:
        findings.aborted = str(exc)
        builder.say(f"stopped: {exc}")
    finally:
        findings.exit_stop = _stop_on_exit(link, builder)
        pipe.close()
    return findings


def step_names(primitives: PrimitiveTable | None = None) -> list[str]:
    """Every step, in order."""
    table = primitives or PrimitiveTable.default()
    return (["port", "handshake", "firmware", "rates", "imu-yaw", "imu-pitch", "sonar", "left-track", "right-track"]
            + [f"arm-{p.name}" for p in table] + ["dead-man", "e-stop"])


def _stop_on_exit(link: RobotLink, builder: Builder) -> str:
    """MotorCommand(0, 0) and SafeStop until acknowledged; says how it went, in one line."""
    try:
        how = link.stop_on_exit()
    except KeyboardInterrupt:
        # A second Ctrl-C: the stop goes out once more, without waiting for its answer.
        try:
            link.hold_stop()
        except Exception as exc:  # the port is gone: nothing more can be sent
            builder.say(f"could not send the final SafeStop ({exc})")
        return "sent, not waited for (Ctrl-C again)"
    except BringupError as exc:
        message = ("not sent: the link is gone; the MCU's dead-man stops the tracks 300 ms after the last "
                   f"command it heard ({exc})")
        builder.say(f"final SafeStop {message}")
        return message
    if how == "acknowledged":
        return how
    if how == "no session":
        if not link.opened:
            return "not needed: no session was opened, so nothing moved"
        message = ("not sent: the session had ended, and an MCU ends a session with its motors stopped "
                   "(its dead-man stops them 300 ms after the last command too)")
    else:
        message = "not acknowledged in 0.5 s; the MCU's dead-man stops the tracks 300 ms after the last command"
    builder.say(f"final SafeStop {message}")
    return message


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")

