"""The e-stop, end to end: latency at the MCU, and whether it latches under attack.

One run, one table. The daemon runs as ``trackd run`` in a subprocess (soft RLIMIT_NOFILE 1024,
as systemd gives a service by default) on the serial link to a simulated MCU in a second
process. The MCU is :class:`trackd.sim.mcu.sim.SimulatedMcu` with its firmware's ``receive``
wrapped to timestamp every MotorCommand and SafeStop as it arrives (CLOCK_MONOTONIC, shared by
all processes), so latency is measured where it matters: at the MCU.

1. Latency: ``cycles`` times: override forward, wait until the MCU sees the motors driving,
   wait a random fraction of a tick, then e-stop the way ``trackctl estop`` does; time from just before the client's request to
   the first MotorCommand(0,0) and the first SafeStop at the MCU; resume. Quiet, then while
   ``flooders`` clients send ``status`` back to back.
2. Latched out of ``cycles``: resume, then e-stop; an e-stop counts when the daemon confirmed
   it (what makes ``trackctl estop`` exit 0) within ``--timeout``. "SafeStop at MCU" counts, of
   the e-stops that followed a successful resume, those that put a new SafeStop on the wire
   within 0.5 s (an e-stop right after a resume must reach the motors too). Quiet; while ``connectors``
   processes loop connect() on the control socket (the listen backlog stays full); while one
   process holds ``idle`` connections open (past the daemon's 1024-fd soft limit); while
   ``flooders`` clients flood ``status``.
3. With real users (root only; otherwise the rows say why: bench/estop_users.py): a second
   daemon as its own user, under a hidden /proc and 1024 descriptors soft and hard, with the web
   view on; latched out of ``cycles`` from a supplementary-group member, quiet, then while a user
   outside the group holds every web and control connection it can; then from a member that no
   database knows (the lookup fails: it must latch).

    .venv/bin/python bench/bench_estop.py [--cycles 100] [--timeout 1] [--flooders 4]
                                          [--connectors 2] [--idle 1100] [--label AFTER]
                                          [--only-users]
"""

from __future__ import annotations

import argparse
import bisect
import os
import random
import resource
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import estop_users as eu

DAEMON_SOFT_NOFILE = 1024


# ---------------------------------------------------------------------------------------------
# The simulated MCU, recording what reaches it


def serve_mcu(link: str, conn: Any) -> None:
    import asyncio

    from trackd.mcu import wire as p
    from trackd.sim.mcu.sim import SimulatedMcu
    from trackd.sim.mcu.world import make_world

    class RecordingMcu(SimulatedMcu):
        """Timestamps each motor command and safe stop the moment the MCU reads it."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            stream = p.MessageStream()
            receive = self.firmware.receive

            def recording_receive(data: bytes, now: float) -> list[bytes]:
                t = time.monotonic()
                for _, message in stream.feed(data):
                    if isinstance(message, p.MotorCommand):
                        conn.send((t, "motor", message.left, message.right))
                    elif isinstance(message, p.SafeStop):
                        conn.send((t, "safestop", message.token, 0))
                return receive(data, now)

            self.firmware.receive = recording_receive  # type: ignore[method-assign]

    mcu = RecordingMcu(make_world("stationary", 0), link_path=link, step_s=0.002)

    async def run() -> None:
        mcu.open()
        conn.send((time.monotonic(), "ready", 0, 0))
        await mcu.serve()

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        asyncio.run(run())
    finally:
        mcu.close()


class Wire:
    """What the MCU received, in arrival order, filled by a thread from the MCU process."""

    def __init__(self, conn: Any) -> None:
        self.times: list[float] = []
        self.events: list[tuple[float, str, int, int]] = []
        self.cond = threading.Condition()
        self._conn = conn
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                event = self._conn.recv()
            except (EOFError, OSError):
                return
            with self.cond:
                self.times.append(event[0])
                self.events.append(event)
                self.cond.notify_all()

    def first(self, after: float, match: Callable[[tuple[float, str, int, int]], bool], timeout: float) -> float | None:
        """Arrival time of the first event after ``after`` that ``match`` accepts, or None."""
        deadline = time.monotonic() + timeout
        with self.cond:
            start = bisect.bisect_right(self.times, after)
            while True:
                for i in range(start, len(self.events)):
                    if match(self.events[i]):
                        return self.events[i][0]
                start = len(self.events)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)


def is_driving(e: tuple[float, str, int, int]) -> bool:
    return e[1] == "motor" and (e[2], e[3]) != (0, 0)


def is_motor_zero(e: tuple[float, str, int, int]) -> bool:
    return e[1] == "motor" and (e[2], e[3]) == (0, 0)


def is_safestop(e: tuple[float, str, int, int]) -> bool:
    return e[1] == "safestop"


# ---------------------------------------------------------------------------------------------
# The client side: what trackctl does


def estop(path: str, timeout_s: float) -> tuple[bool, str]:
    """E-stop as ``trackctl estop`` does; (confirmed by the daemon, why not)."""
    from trackd.ctl import client
    from trackd.errors import TrackdError

    try:
        try:  # trackctl's e-stop sender, where it lives in this tree
            from trackd.ctl import estop_client as sender
        except ImportError:
            sender = client
        send = getattr(sender, "send_estop", None)
        if send is not None:
            send(path, "bench", timeout_s=timeout_s)
        else:  # a tree from before the datagram path: trackctl estop was one stream request
            with client.ControlClient(path, timeout_s) as c:
                c.request("estop", {"reason": "bench"})
        return True, ""
    except TrackdError as exc:
        return False, f"exit {exc.exit_code}"


def request(path: str, cmd: str, args: dict[str, Any] | None = None, timeout_s: float = 1.0) -> dict[str, Any] | None:
    from trackd.ctl.client import ControlClient
    from trackd.errors import TrackdError

    try:
        with ControlClient(path, timeout_s) as c:
            return c.request(cmd, args)
    except TrackdError:
        return None


# ---------------------------------------------------------------------------------------------
# Attackers (each in its own process)


def flood(path: str, stop: Any) -> None:
    from trackd.ctl.client import ControlClient
    from trackd.errors import TrackdError

    while not stop.is_set():
        try:
            with ControlClient(path, 2.0) as c:
                while not stop.is_set():
                    c.request("status")
        except TrackdError:
            time.sleep(0.01)


def connect_loop(path: str, stop: Any) -> None:
    while not stop.is_set():
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(path)
        except OSError:
            pass
        s.close()


def hold_idle(path: str, count: int, stop: Any, held: Any) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, min(hard, count + 200)), hard))
    conns: list[socket.socket] = []
    while not stop.is_set():
        alive = []
        for s in conns:  # replace the ones the daemon closed
            try:
                if s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"":
                    s.close()
                    continue
            except BlockingIOError:
                pass
            except OSError:
                s.close()
                continue
            alive.append(s)
        conns = alive
        while len(conns) < count and not stop.is_set():
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            try:
                s.connect(path)
            except BlockingIOError:
                s.close()
                break  # backlog full: try again on the next round
            except OSError:
                s.close()
                break
            conns.append(s)
        held.value = len(conns)
        time.sleep(0.05)
    for s in conns:
        s.close()


# ---------------------------------------------------------------------------------------------
# The runs


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def latency_run(path: str, wire: Wire, cycles: int, timeout_s: float) -> tuple[list[float], list[float], int]:
    from trackd.model.actions import action_id

    forward = action_id(0, 0, 1)
    rng = random.Random(0)
    motors: list[float] = []
    safestops: list[float] = []
    missed = 0
    for _ in range(cycles):
        request(path, "resume")
        t_drive = time.monotonic()
        if request(path, "override", {"action_id": forward, "seconds": 600}) is None or \
                wire.first(t_drive, is_driving, 2.0) is None:
            missed += 1
            continue
        time.sleep(rng.uniform(0.0, 0.1))  # at a random phase of the 10 Hz tick
        t0 = time.monotonic()
        ok, _ = estop(path, timeout_s)
        t_motor = wire.first(t0, is_motor_zero, 1.0)
        t_stop = wire.first(t0, is_safestop, 1.0)
        if not ok or t_motor is None or t_stop is None:
            missed += 1
            continue
        motors.append((t_motor - t0) * 1000)
        safestops.append((t_stop - t0) * 1000)
    request(path, "resume")
    return motors, safestops, missed


def latch_run(path: str, wire: Wire, cycles: int, timeout_s: float,
              send: Callable[[str, float], tuple[bool, str]] = estop) -> dict[str, Any]:
    """``send`` e-stops (by default from this process, as root): an operator elsewhere."""
    confirmed = stopped = resumed = 0
    failures: dict[str, int] = {}
    for _ in range(cycles):
        was_resumed = request(path, "resume", timeout_s=timeout_s) is not None
        resumed += was_resumed
        t0 = time.monotonic()
        ok, why = send(path, timeout_s)
        if ok:
            confirmed += 1
            if was_resumed and wire.first(t0, is_safestop, 0.5) is not None:
                stopped += 1
        else:
            failures[why] = failures.get(why, 0) + 1
    return {"confirmed": confirmed, "stopped": stopped, "resumed": resumed, "failures": failures}


def write_config(directory: Path, link: str, group: str = "", web_port: int = 0) -> Path:
    config = directory / "trackd.toml"
    config.write_text(f"""
[daemon]
log_level = "warning"
runtime_dir = "{directory}/run"
state_dir = "{directory}/state"

[link]
transport = "serial"

[link.options]
device = "{link}"

[mission]
controller = "delivery"

[policies.mobility]
plugin = "idle"

[policies.manipulation]
plugin = "idle"

[control]
socket = "{directory}/run/ctl.sock"
group = "{group}"

[log]
sinks = ["msgpack"{', "web"' if web_port else ""}]
""" + (f"\n[log.options.web]\nport = {web_port}\n" if web_port else ""))
    return config


def start_daemon(config: Path, log_file: Path) -> subprocess.Popen[bytes]:
    def limit() -> None:
        _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        resource.setrlimit(resource.RLIMIT_NOFILE, (DAEMON_SOFT_NOFILE, hard))

    out = open(log_file, "wb")
    return subprocess.Popen([sys.executable, "-m", "trackd", "run", "--config", str(config)],
                            stdout=out, stderr=subprocess.STDOUT, preexec_fn=limit)


def wait_ready(path: str, daemon: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise SystemExit(f"the daemon exited with status {daemon.returncode} before it was ready")
        status = request(path, "status")
        if status and status.get("ready") and (status.get("link") or {}).get("state") == "up":
            return
        time.sleep(0.2)
    raise SystemExit(f"the daemon was not ready within {timeout_s:g} s")


def main() -> int:
    import multiprocessing

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=100)
    parser.add_argument("--timeout", type=float, default=1.0, help="each e-stop's --timeout (s)")
    parser.add_argument("--flooders", type=int, default=4)
    parser.add_argument("--connectors", type=int, default=2)
    parser.add_argument("--idle", type=int, default=1100)
    parser.add_argument("--show-log", action="store_true", help="print the daemon's output")
    parser.add_argument("--label", default="", help="printed in the header (BEFORE, AFTER)")
    parser.add_argument("--only-users", action="store_true",
                        help="only the scenarios with real users (the daemon as its own user; needs root)")
    args = parser.parse_args()
    if args.only_users:
        rows = eu.scenarios(args)
        print(f"# {args.label + ': ' if args.label else ''}{' '.join(sys.argv)}   ({os.cpu_count()} CPUs)")
        eu.report(args, rows)
        return 0

    ctx = multiprocessing.get_context("fork")
    directory = Path(tempfile.mkdtemp(prefix="bench-estop-", dir="/tmp"))
    (directory / "run").mkdir()
    link = str(directory / "mcu")
    path = str(directory / "run" / "ctl.sock")
    receiver, sender = ctx.Pipe(duplex=False)
    mcu = ctx.Process(target=serve_mcu, args=(link, sender), daemon=True)
    mcu.start()
    sender.close()
    wire = Wire(receiver)
    if wire.first(0.0, lambda e: e[1] == "ready", 30) is None:
        raise SystemExit("the simulated MCU did not start")
    log_file = directory / "daemon.log"
    daemon = start_daemon(write_config(directory, link), log_file)
    rows: dict[str, Any] = {}
    try:
        wait_ready(path, daemon)
        started = time.monotonic()
        rows["lat quiet"] = latency_run(path, wire, args.cycles, args.timeout)

        def check_alive(phase: str) -> None:
            if daemon.poll() is not None:
                tail = "\n".join(log_file.read_text(errors="replace").splitlines()[-5:])
                raise SystemExit(f"the daemon exited with status {daemon.returncode} during {phase}:\n{tail}")

        check_alive("the quiet latency run")

        def attack(target: Callable[..., None], n: int) -> tuple[Any, list[Any]]:
            stop = ctx.Event()
            procs = [ctx.Process(target=target, args=(path, stop), daemon=True) for _ in range(n)]
            for p in procs:
                p.start()
            return stop, procs

        def end(stop: Any, procs: list[Any]) -> None:
            stop.set()
            for p in procs:
                p.join(10)
                if p.is_alive():
                    p.kill()
            time.sleep(0.5)

        stop, procs = attack(flood, args.flooders)
        time.sleep(0.5)
        rows["lat flood"] = latency_run(path, wire, args.cycles, args.timeout)
        end(stop, procs)
        check_alive("the flood latency run")

        rows["quiet"] = latch_run(path, wire, args.cycles, args.timeout)
        check_alive("the quiet e-stops")
        stop, procs = attack(connect_loop, args.connectors)
        time.sleep(0.5)
        rows["connect"] = latch_run(path, wire, args.cycles, args.timeout)
        end(stop, procs)
        check_alive("the connect() loop")

        held = ctx.Value("i", 0)
        stop = ctx.Event()
        holder = ctx.Process(target=hold_idle, args=(path, args.idle, stop, held), daemon=True)
        holder.start()
        deadline = time.monotonic() + 10
        while held.value < args.idle and time.monotonic() < deadline:
            time.sleep(0.1)
        rows["idle held"] = held.value
        rows["idle"] = latch_run(path, wire, args.cycles, args.timeout)
        rows["idle held after"] = held.value
        end(stop, [holder])
        check_alive("the idle connections")

        stop, procs = attack(flood, args.flooders)
        time.sleep(0.5)
        rows["flood"] = latch_run(path, wire, args.cycles, args.timeout)
        end(stop, procs)
        check_alive("the status flood")
        elapsed = time.monotonic() - started
        status = request(path, "status", timeout_s=3.0) or {}
        rows["users"] = eu.scenarios(args)
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(20)
        except subprocess.TimeoutExpired:
            daemon.kill()
        mcu.terminate()
        mcu.join(5)
    log_text = log_file.read_text(errors="replace")
    if args.show_log:
        print(log_text)
    report(args, rows, status, log_text, elapsed)
    shutil.rmtree(directory, ignore_errors=True)
    return 0


def report(args: argparse.Namespace, rows: dict[str, Any], status: dict[str, Any], log_text: str, elapsed: float) -> None:
    print(f"# {args.label + ': ' if args.label else ''}{' '.join(sys.argv)}   ({os.cpu_count()} CPUs, {elapsed:.0f} s)")
    print("# daemon: trackd run on the serial link to a simulated MCU in another process, "
          f"soft RLIMIT_NOFILE {DAEMON_SOFT_NOFILE}")
    print()
    print(f"{'e-stop latency at the MCU, ms':<38} {'n':>4}  {'MotorCommand(0,0) p50/p99/max':>30}  {'SafeStop p50/p99/max':>24}")
    quiet_p99 = None
    for key, name in (("lat quiet", "quiet"), ("lat flood", f"{args.flooders} clients flooding status")):
        motors, stops, missed = rows[key]
        cell_m = f"{statistics.median(motors):.1f}/{percentile(motors, .99):.1f}/{max(motors):.1f}" if motors else "-"
        cell_s = f"{statistics.median(stops):.1f}/{percentile(stops, .99):.1f}/{max(stops):.1f}" if stops else "-"
        extra = f"  ({missed} cycles without a measurement)" if missed else ""
        print(f"{name:<38} {len(motors):>4}  {cell_m:>30}  {cell_s:>24}{extra}")
        if key == "lat quiet" and motors:
            quiet_p99 = percentile(motors, .99)
        elif quiet_p99 and motors:
            print(f"{'  flood/quiet MotorCommand(0,0) p99':<38} {percentile(motors, .99) / quiet_p99:>9.2f}x")
    print()
    print(f"{'e-stops confirmed (timeout ' + format(args.timeout, 'g') + ' s)':<38} {'latched':>9}  {'SafeStop at MCU':>16}  failures")
    for key, name in (("quiet", "quiet"), ("connect", f"connect() loop, {args.connectors} processes"),
                      ("idle", f"{args.idle} idle connections"), ("flood", f"{args.flooders} clients flooding status")):
        row = rows[key]
        failures = ", ".join(f"{why} x{n}" for why, n in sorted(row["failures"].items())) or "-"
        print(f"{name:<38} {row['confirmed']:>5}/{args.cycles:<3}  {row['stopped']:>9}/{row['resumed']:<6}  {failures}")
    print(f"  idle connections the attacker held: {rows['idle held']} at the start, {rows['idle held after']} at the end")
    tracebacks = log_text.count("Traceback")
    emfile = log_text.count("Too many open files") + log_text.count("out of system resource")
    print(f"daemon output: {len(log_text.splitlines())} lines, {tracebacks} tracebacks, {emfile} mention EMFILE")
    print(f"daemon control counters: {status.get('control')}")
    print()
    eu.report(args, rows["users"])


if __name__ == "__main__":
    sys.exit(main())
