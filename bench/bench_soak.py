"""Soak: the daemon on the learned simulator config for an hour, with its clients, and its memory.

    .venv/bin/python bench/bench_soak.py                    # 60 minutes
    .venv/bin/python bench/bench_soak.py --minutes 10       # a shorter run
    .venv/bin/python bench/bench_soak.py --minutes 6 --tracemalloc /tmp/snaps   # where memory grows

``trackd run`` runs as its own process on a copy of ``etc/trackd-sim-learned.toml`` (the learned
controllers under the delivery state machine, in real time) with the ``web`` sink added beside
``msgpack``. Without ``--demo`` the daemon does not stop when the course ends: the robot stays
at the wall it delivered to, the policies keep ticking and every record is still logged, so one
course serves a run of any length. While it runs: one ``trackctl watch`` on a pseudo-terminal
(as an operator's screen), a ``status`` request every 100 ms on a fresh connection each (as a
script polling ``trackctl status``), and one page of the web view (a client reading ``/events``,
which is what an open page does).

It reports the task rates and overruns, the safe stops by kind (``fault_trips``, counted from
READY), the clients' counts, and the daemon's RSS (``/proc/PID/status`` VmRSS every 10 s): at
READY + 1 min, at the end, and its slope (least squares, kB/min) over the last 30 minutes — or
the last half of a shorter run — beside the slope over the first half as the same run's baseline
(warm-up). ``--tracemalloc DIR`` starts the daemon under tracemalloc (12 frames; it slows it and
doubles its memory, so read only its differences), dumps a snapshot to DIR each minute and prints
the 15 allocation sites that grew most between the second snapshot and the last.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import pty
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: The daemon under tracemalloc: a snapshot each ``interval`` seconds, then trackd's own CLI.
TRACED = r"""
import sys, threading, time, tracemalloc
folder, interval = sys.argv[1], float(sys.argv[2])
tracemalloc.start(12)
def snapshots():
    n = 0
    while True:
        time.sleep(interval)
        tracemalloc.take_snapshot().dump(f"{folder}/snap-{n:03d}.tracemalloc")
        n += 1
threading.Thread(target=snapshots, daemon=True).start()
from trackd.cli import main
sys.argv = ["trackd", *sys.argv[3:]]
sys.exit(main())
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(folder: Path, port: int) -> Path:
    """The learned config with its paths made absolute, its files in ``folder``, the view added."""
    text = (ROOT / "etc" / "trackd-sim-learned.toml").read_text()
    text = text.replace('"../', f'"{ROOT}/')
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{folder}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{folder}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{folder}/run/ctl.sock"', text)
    text = re.sub(r"(?m)^sinks = .*$", 'sinks = ["msgpack", "web"]', text)
    text += f"\n[log.options.web]\nport = {port}\n"
    path = folder / "soak.toml"
    path.write_text(text)
    return path


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def slope_kb_per_min(points: list[tuple[float, int]]) -> float:
    """Least-squares slope of (seconds, kB) points, in kB per minute."""
    if len(points) < 2:
        return float("nan")
    n = len(points)
    mx = sum(t for t, _ in points) / n
    my = sum(v for _, v in points) / n
    sxx = sum((t - mx) ** 2 for t, _ in points)
    sxy = sum((t - mx) * (v - my) for t, v in points)
    return sxy / sxx * 60.0 if sxx else float("nan")


class Clients:
    """The status poller and the page, each on its own thread, counting what they got."""

    def __init__(self, socket_path: str, port: int) -> None:
        self.socket_path = socket_path
        self.port = port
        self.stop = threading.Event()
        self.polls = self.poll_errors = 0
        self.page_bytes = self.page_opens = self.page_errors = 0
        self.last_poll_error = ""
        self.threads = [threading.Thread(target=self._poll, daemon=True), threading.Thread(target=self._page, daemon=True)]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            if t.ident is not None:
                t.join(5)

    def _poll(self) -> None:
        from trackd.ctl.client import ControlClient
        from trackd.errors import TrackdError

        due = time.monotonic()
        while not self.stop.is_set():
            try:
                with ControlClient(self.socket_path, timeout_s=2.0) as client:
                    client.request("status")
                self.polls += 1
            except TrackdError as exc:
                self.poll_errors += 1
                self.last_poll_error = str(exc)
            due += 0.1
            self.stop.wait(max(0.0, due - time.monotonic()))

    def _page(self) -> None:
        while not self.stop.is_set():
            try:
                conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
                conn.request("GET", "/events")
                response = conn.getresponse()
                self.page_opens += 1
                while not self.stop.is_set():
                    chunk = response.read1(65536)
                    if not chunk:
                        break
                    self.page_bytes += len(chunk)
                conn.close()
            except OSError:
                self.page_errors += 1
            self.stop.wait(1.0)  # a browser's EventSource reconnects after a pause too


def start_watch(config: Path) -> tuple[subprocess.Popen[bytes], int, threading.Thread]:
    """``trackctl watch`` on a pseudo-terminal, its screen read and thrown away."""
    master, slave = pty.openpty()
    env = {**os.environ, "TERM": "xterm", "LINES": "40", "COLUMNS": "120"}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "trackctl"), "--config", str(config), "watch"],
                            stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True)
    os.close(slave)

    def drain() -> None:
        while True:
            try:
                if not os.read(master, 65536):
                    return
            except OSError:
                return

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    return proc, master, reader


def status(socket_path: str) -> dict:
    from trackd.ctl.client import ControlClient

    with ControlClient(socket_path, timeout_s=10.0) as client:
        return client.request("status")


def wait_ready(socket_path: str, daemon: subprocess.Popen[bytes], limit_s: float = 180.0) -> dict:
    from trackd.errors import TrackdError

    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise SystemExit(f"the daemon exited with status {daemon.returncode} before READY")
        try:
            result = status(socket_path)
            if result.get("ready"):
                return result
        except TrackdError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"the daemon was not READY within {limit_s:g} s")


def tracemalloc_report(folder: Path) -> None:
    import tracemalloc

    snaps = sorted(folder.glob("snap-*.tracemalloc"))
    if len(snaps) < 3:
        print(f"tracemalloc: {len(snaps)} snapshot(s) in {folder}; need 3 (run longer)")
        return
    first, last = tracemalloc.Snapshot.load(str(snaps[1])), tracemalloc.Snapshot.load(str(snaps[-1]))
    filters = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, "<frozen importlib._bootstrap*>")]
    first, last = first.filter_traces(filters), last.filter_traces(filters)
    total = sum(s.size for s in last.statistics("filename")) - sum(s.size for s in first.statistics("filename"))
    print(f"tracemalloc: {snaps[1].name} -> {snaps[-1].name}, traced memory {total / 1024:+.1f} kB; most grown sites:")
    for stat in last.compare_to(first, "traceback")[:15]:
        print(f"  {stat.size_diff / 1024:+9.1f} kB {stat.count_diff:+7d} blocks")
        for frame in stat.traceback.format()[-8:]:
            print(f"      {frame.strip()}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0, help="how long the daemon runs after READY (default 60)")
    parser.add_argument("--tracemalloc", metavar="DIR", help="run the daemon under tracemalloc, snapshots in DIR")
    parser.add_argument("--snapshot-s", type=float, default=60.0, help="seconds between tracemalloc snapshots")
    parser.add_argument("--keep", action="store_true", help="keep the run's folder (config, logs, daemon.err)")
    args = parser.parse_args()

    folder = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    port = free_port()
    config = write_config(folder, port)
    socket_path = f"{folder}/run/ctl.sock"
    run_args = ["run", "--config", str(config), "--duration", str(int(args.minutes * 60 + 180))]
    if args.tracemalloc:
        snaps = Path(args.tracemalloc)
        snaps.mkdir(parents=True, exist_ok=True)
        for old in snaps.glob("snap-*.tracemalloc"):
            old.unlink()
        command = [sys.executable, "-c", TRACED, str(snaps), str(args.snapshot_s), *run_args]
    else:
        command = [str(Path(sys.executable).parent / "trackd"), *run_args]
    errors = (folder / "daemon.err").open("wb")  # the daemon writes it as long as it runs
    daemon = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=errors)
    watch = None
    clients = Clients(socket_path, port)
    samples: list[tuple[float, int]] = []
    try:
        at_ready = wait_ready(socket_path, daemon)
        ready = time.monotonic()
        watch, _master, _reader = start_watch(config)
        clients.start()
        end = ready + args.minutes * 60
        print(f"soak: pid {daemon.pid}, {args.minutes:g} min from READY, config {config}", file=sys.stderr, flush=True)
        next_note = ready + 300
        while time.monotonic() < end:
            if daemon.poll() is not None:
                raise SystemExit(f"the daemon exited with status {daemon.returncode} during the soak; see {folder}/daemon.err")
            value = rss_kb(daemon.pid)
            if value is not None:
                samples.append((time.monotonic() - ready, value))
            if time.monotonic() >= next_note:
                print(f"  {samples[-1][0] / 60:5.1f} min  RSS {samples[-1][1] / 1024:6.1f} MB", file=sys.stderr, flush=True)
                next_note += 300
            time.sleep(min(10.0, max(0.0, end - time.monotonic())))
        final = status(socket_path)
        final_at = time.monotonic()
        watch_alive = watch.poll() is None
    finally:
        clients.close()
        if watch is not None and watch.poll() is None:
            os.killpg(watch.pid, signal.SIGTERM)
            watch.wait(10)
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGINT)
            try:
                daemon.wait(30)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()

    if not args.keep:
        shutil.rmtree(folder, ignore_errors=True)
    minutes = args.minutes
    load = os.getloadavg()
    print(f"  load average at the end (1/5/15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(f"soak: {minutes:g} min of the learned config in real time, msgpack + web sinks; "
          f"clients: trackctl watch, status every 100 ms, one /events page")
    print(f"  {'task':<9} {'rate Hz':>8} {'target':>7} {'overruns':>9} {'skipped':>8}")
    for name, task in sorted(final.get("tasks", {}).items()):
        print(f"  {name:<9} {task.get('rate_hz', float('nan')):>8.3f} {task.get('target_hz', float('nan')):>7.1f} "
              f"{task.get('overruns', 0):>9} {task.get('skipped', 0):>8}")
    # Samples are handled as they arrive (no task of their own): their rate is the link's count.
    span = final_at - ready
    for name, counter in (("imu", "imu_samples"), ("sonar", "sonar_samples")):
        got = (final["link"]["counters"][counter] - at_ready["link"]["counters"][counter]) / span
        print(f"  {name + ' in':<9} {got:>8.3f} {'30.0' if name == 'imu' else '20.0':>7} {'-':>9} {'-':>8}   samples from the link")
    before, after = at_ready.get("fault_trips", {}), final.get("fault_trips", {})
    trips = {k: after.get(k, 0) - before.get(k, 0) for k in sorted(set(before) | set(after))}
    trips = {k: v for k, v in trips.items() if v}
    print(f"  safe stops after READY, by kind: {json.dumps(trips) if trips else 'none'}")
    print(f"  e-stop latched at the end: {final.get('estop', {}).get('latched')}; plugin errors: {final.get('plugin_errors') or 'none'}; "
          f"sink errors: {final.get('sink_errors', 0)}; log records dropped: {final.get('log', {}).get('dropped_queue_full', 0)}")
    print(f"  clients: {clients.polls} status polls ({clients.poll_errors} failed{': ' + clients.last_poll_error if clients.poll_errors else ''}), "
          f"page {clients.page_bytes / 1e6:.1f} MB in {clients.page_opens} open(s) ({clients.page_errors} failed), "
          f"watch {'still running' if watch_alive else 'had exited'}")
    if samples:
        total_s = samples[-1][0]
        window = min(30 * 60, total_s / 2)
        late = [p for p in samples if p[0] >= total_s - window]
        early = [p for p in samples if p[0] <= total_s / 2]
        at_min = next((v for t, v in samples if t >= 60), samples[0][1])
        print(f"  RSS: {samples[0][1] / 1024:.1f} MB at READY, {at_min / 1024:.1f} MB at +1 min, "
              f"{samples[-1][1] / 1024:.1f} MB at the end ({total_s / 60:.1f} min), peak {max(v for _, v in samples) / 1024:.1f} MB")
        print(f"  RSS slope: last {window / 60:.0f} min {slope_kb_per_min(late):+.1f} kB/min; "
              f"baseline, first {total_s / 120:.0f} min {slope_kb_per_min(early):+.1f} kB/min")
    if args.tracemalloc:
        tracemalloc_report(Path(args.tracemalloc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
