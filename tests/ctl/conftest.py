"""A real control server on a real socket, serving a fake daemon, on an event loop in a thread.

The test itself stays synchronous and talks to the socket like ``trackctl`` does.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from trackd.config import ControlSection
from trackd.ctl.protocol import Refused
from trackd.runtime.control_server import ControlServer


@dataclass
class FakeDaemon:
    """Records what the operator asked for; refuses what a real daemon would."""

    calls: list[tuple[str, Any]] = field(default_factory=list)
    estopped: bool = False
    mode: str = "auto"
    #: status() blocks on this when set, standing in for a request the daemon is slow to serve.
    status_gate: threading.Event | None = None

    def status(self) -> dict[str, Any]:
        self.calls.append(("status", None))
        return {
            "version": "0.1.0",
            "pid": 4242,
            "uptime_s": 3725.0,
            "mode": self.mode,
            "mission_mode": "mobility",
            "health": {"ok": not self.estopped, "reasons": ["e-stop"] if self.estopped else []},
            "estop": {"latched": self.estopped, "reason": "operator" if self.estopped else ""},
            "link": {"state": "up", "reason": "", "counters": {"rx_frames": 1200, "crc_errors": 0}},
            "tasks": {
                "imu": {"rate_hz": 30.01, "target_hz": 30, "jitter_ms": {"p50": 0.4, "p99": 1.2, "max": 3.1}, "overruns": 0, "skipped": 0,
                        "work_ms": {"mean": 0.3, "max": 2.1}},
                "tick": {"rate_hz": 10.0, "target_hz": 10, "jitter_ms": {"p50": 0.5, "p99": 1.5, "max": 2.0}, "overruns": 1, "skipped": 0},
            },
            "action": {"proposed": 13, "applied": 4, "source": "override"},
            "policy": {"name": "idle", "latency_ms": 0.02, "latency_p99_ms": 0.05},
            "log": {"file": "runs/run-1.msgpack", "records": 99},
            "nan": float("nan"),
        }

    def estop(self, reason: str) -> None:
        self.calls.append(("estop", reason))
        self.estopped = True

    def resume(self) -> None:
        self.calls.append(("resume", None))
        if not self.estopped:
            raise Refused("no e-stop is latched")
        self.estopped = False

    def override(self, action_id: int, seconds: float) -> None:
        self.calls.append(("override", (action_id, seconds)))
        if self.estopped:
            raise Refused("e-stop is latched; trackctl resume first")
        if action_id >= 45:
            raise Refused(f"action {action_id} is outside this robot's 45 classes")

    def set_mode(self, name: str) -> None:
        self.calls.append(("mode", name))
        self.mode = name

    def mark(self, label: str) -> None:
        self.calls.append(("mark", label))
        if label == "crash":
            raise RuntimeError("a bug in the daemon")


class ServedDaemon:
    def __init__(self, directory: Path, **control: Any) -> None:
        self.target = FakeDaemon()
        self.config = ControlSection(**({"socket": str(directory / "ctl.sock"), "group": ""} | control))
        self.path = self.config.socket
        self.loop = asyncio.new_event_loop()
        self.server = ControlServer(self.target, self.config)
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def __enter__(self) -> ServedDaemon:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(10)
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()


@pytest.fixture
def socket_dir() -> Iterator[Path]:
    # Short (AF_UNIX paths are at most 107 bytes) and traversable by the unprivileged users
    # the permission tests become.
    directory = Path(tempfile.mkdtemp(prefix="trackctl-", dir="/tmp"))
    os.chmod(directory, 0o755)
    yield directory
    shutil.rmtree(directory, ignore_errors=True)


@pytest.fixture
def served(socket_dir: Path) -> Iterator[ServedDaemon]:
    with ServedDaemon(socket_dir, request_timeout_s=0.3, idle_timeout_s=5.0) as daemon:
        yield daemon
