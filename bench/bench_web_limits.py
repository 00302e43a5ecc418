"""What a local client can hold of the web view, and what malformed requests cost in the log.

The view runs in this process (its default settings, a fake daemon behind it). Measured: how long
an idle keep-alive connection, a connection that never sends a request and one that never reads
its answers keep their slots (up to ``--wait`` seconds); how many connections one peer holds when
it opens ``--open``; and, for ``--requests`` each of a non-ASCII token, a duplicate Host header and
a missing one, the answers and the tracebacks logged.

    .venv/bin/python bench/bench_web_limits.py [--wait 60] [--open 2000] [--requests 1000] [--label AFTER]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource
import socket
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


async def held_for(port: int, first: bytes, wait_s: float) -> float | None:
    """Seconds until the view closes a connection that sent ``first`` (reading all it answers);
    None: still open after ``wait_s``."""
    sock = socket.socket()
    sock.connect(("127.0.0.1", port))
    sock.sendall(first)
    sock.setblocking(False)
    started = time.monotonic()
    try:
        while time.monotonic() - started < wait_s:
            await asyncio.sleep(0.05)
            try:
                if sock.recv(65536) == b"":
                    return time.monotonic() - started
            except BlockingIOError:
                continue
            except ConnectionResetError:
                return time.monotonic() - started
        return None
    finally:
        sock.close()


async def never_reads(port: int, wait_s: float) -> float | None:
    """A client that pipelines requests for the page's script and never reads an answer."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    sock.sendall(b"GET /app.js HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n" * 500)
    started = time.monotonic()
    try:
        while time.monotonic() - started < wait_s:
            await asyncio.sleep(0.05)
            try:
                sock.send(b"\r\n", socket.MSG_DONTWAIT)  # fails once the view has aborted it
            except BlockingIOError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                return time.monotonic() - started
        return None
    finally:
        sock.close()


async def hold_many(view, count: int, for_s: float = 3.0) -> int:
    """Open ``count`` connections at once; the most the view held open at any moment after."""
    port, socks, most = view.port, [], 0
    for _ in range(count):
        s = socket.socket()
        s.setblocking(False)
        try:
            s.connect(("127.0.0.1", port))
        except BlockingIOError:
            pass
        socks.append(s)
    started = time.monotonic()
    while time.monotonic() - started < for_s:
        await asyncio.sleep(0.05)
        most = max(most, len(view._runner.server.connections))  # aiohttp's own list, in either tree
    for s in socks:
        s.close()
    return most


async def malformed(port: int, raw: bytes, n: int) -> dict[str, int]:
    answers: dict[str, int] = {}
    for _ in range(n):
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(raw)
        line = (await reader.readline()).decode(errors="replace").split(" ", 2)
        status = line[1] if len(line) > 1 else "none"
        answers[status] = answers.get(status, 0) + 1
        writer.close()
    return answers


async def run(args: argparse.Namespace) -> None:
    from tests.web.conftest import FakeControl
    from trackd.web.options import WebOptions
    from trackd.web.server import WebView
    from trackd.web.token import TOKEN_HEADER, TokenFile

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    # Everything logged (aiohttp's and trackd's lines both go to stderr) lands in one file.
    log_file = tempfile.TemporaryFile()
    saved_stderr = os.dup(2)
    os.dup2(log_file.fileno(), 2)
    directory = Path(tempfile.mkdtemp(prefix="bench-web-"))
    os.chmod(directory, 0o700)
    control = FakeControl()
    view = WebView(WebOptions(port=0), TokenFile(directory / "web.token", os.getegid(), ""), control=control,
                   estop=control.estop, clock=time.monotonic)
    await view.start()
    port = view.port
    request = b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    rows = {
        "idle keep-alive connection (after one request)": await held_for(port, request, args.wait),
        "connection that sends nothing": await held_for(port, b"", args.wait),
        "half a request, never finished": await held_for(port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n", args.wait),
        "client that never reads its answers": await never_reads(port, args.wait),
    }
    cases = {
        "non-ASCII token": (f"POST /api/estop HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n{TOKEN_HEADER}: ".encode()
                            + b"\xc3\xa9\xff\r\n\r\n"),
        "duplicate Host": b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: evil.example\r\n\r\n",
        "missing Host": b"GET /api/status HTTP/1.1\r\n\r\n",
    }
    answers = {}
    for name, raw in cases.items():
        before = _logged(log_file).count(b"Traceback")
        answers[name] = (await malformed(port, raw, args.requests), _logged(log_file).count(b"Traceback") - before)
    held = await hold_many(view, args.open)
    await view.close()
    sys.stderr.flush()
    os.dup2(saved_stderr, 2)
    log = _logged(log_file).decode(errors="replace")
    print(f"# {args.label + ': ' if args.label else ''}{' '.join(sys.argv)}   ({os.cpu_count()} CPUs)")
    print(f"{'a connection that is':<50} slot held for")
    for name, seconds in rows.items():
        print(f"{name:<50} {'still open after ' + format(args.wait, 'g') + ' s' if seconds is None else format(seconds, '.1f') + ' s'}")
    print(f"{'connections one peer holds, of ' + str(args.open) + ' opened':<50} {held}")
    print()
    print(f"{'malformed request, x' + str(args.requests):<30} {'answers':<30} tracebacks logged")
    for name, (status, tracebacks) in answers.items():
        print(f"{name:<30} {', '.join(f'{k} x{v}' for k, v in sorted(status.items())):<30} {tracebacks}")
    print(f"log: {len(log.splitlines())} lines, {len(log) / 1e6:.2f} MB")


def _logged(log_file) -> bytes:
    sys.stderr.flush()
    log_file.seek(0)
    return log_file.read()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--wait", type=float, default=60.0)
    parser.add_argument("--open", type=int, default=2000)
    parser.add_argument("--requests", type=int, default=1000)
    parser.add_argument("--label", default="")
    asyncio.run(run(parser.parse_args()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
