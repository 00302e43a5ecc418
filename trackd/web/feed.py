"""What the control loop hands the web view, and how it reaches each page.

The loop's only work is :meth:`Feed.write`: a bounded deque append of the record it already
has. Everything else — draining, encoding (each tick once, as JSON, kept for the history), the
status snapshot and the fan-out — runs in the view's own publisher task, at its own rate, and
only while a page is watching. Each page has a bounded queue; :meth:`Clients.broadcast` never
waits: a page whose queue is full is dropped on the spot (its connection aborted), so a slow or
hostile browser can hold nothing but its own queue.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackd.logsetup import get_logger
from trackd.model.records import Event, Record, Tick

log = get_logger("trackd.web")

#: Records the loop may queue between two publisher runs (~25 s of ticks): more is dropped, counted.
PENDING_RECORDS = 256


def _num(value: float, digits: int = 2) -> float | None:
    return round(value, digits) if isinstance(value, (int, float)) and math.isfinite(value) else None


def encode_tick(tick: Tick) -> str:
    """[t, tick, yaw_err, pitch, roll, distance, proposed, applied, source, mode] as JSON."""
    return json.dumps([round(tick.t, 3), tick.tick, *(_num(v) for v in tick.obs), tick.proposed, tick.applied,
                       tick.source, tick.mode], separators=(",", ":"), allow_nan=False)


def pose_of(world: Any) -> list[float] | None:
    """[x m, y m, yaw deg] of a simulated robot (None for a real one or a stationary world)."""
    robot = getattr(world, "robot", None)
    if robot is None:
        return None
    return [round(robot.x, 3), round(robot.y, 3), round(robot.yaw_deg, 1)]


def course_of(world: Any) -> dict[str, Any] | None:
    """What the page needs to draw a simulated course top-down: corridor, blocks, features."""
    course = getattr(world, "course", None)
    if course is None:
        return None
    return {
        "name": course.name,
        "length_m": course.length_m,
        "width_m": course.corridor_width_m,
        "time_limit_s": course.time_limit_s,
        "blocks": [[round(b.cx, 3), round(b.cy, 3), round(b.length, 3), round(b.width, 3), round(b.height * 100, 1),
                    round(math.degrees(b.yaw), 1)] for b in course.blocks],
        "features": [[f.kind, f.x_m] for f in course.features],
    }


class Feed:
    """The loop-side buffer and the encoded history a new page starts from."""

    def __init__(self, history_ticks: int, clock: Callable[[], float]) -> None:
        self.clock = clock
        self._pending: deque[Record] = deque(maxlen=PENDING_RECORDS)
        self.history: deque[str] = deque(maxlen=history_ticks)
        self.trail: deque[str] = deque(maxlen=history_ticks)
        self.events: deque[str] = deque(maxlen=50)
        self.overflowed = 0

    def write(self, record: Record) -> None:
        """Called on the control loop for every record: ticks and events are kept, samples not."""
        if isinstance(record, (Tick, Event)):
            if len(self._pending) == PENDING_RECORDS:
                self.overflowed += 1
            self._pending.append(record)

    def take(self) -> tuple[list[str], list[str]]:
        """Encoded ticks and events written since the last call, also added to the history."""
        ticks: list[str] = []
        events: list[str] = []
        while self._pending:
            record = self._pending.popleft()
            if isinstance(record, Tick):
                ticks.append(encode_tick(record))
            else:
                events.append(json.dumps([round(record.t, 3), record.kind, record.message[:200]]))
        self.history.extend(ticks)
        self.events.extend(events)
        return ticks, events

    def add_pose(self, pose: list[float] | None, t: float) -> str | None:
        if pose is None:
            return None
        encoded = json.dumps([round(t, 3), *pose])
        self.trail.append(encoded)
        return encoded


@dataclass(eq=False)
class Client:
    """One watching page: its queue and what to abort when it falls behind."""

    peer: str
    queue: asyncio.Queue[bytes]
    abort: Callable[[], None]
    sent: int = 0
    dropped: bool = False
    reason: str = field(default="")


class Clients:
    def __init__(self, max_clients: int, queue_frames: int) -> None:
        self.max_clients = max_clients
        self.queue_frames = queue_frames
        self.active: set[Client] = set()
        self.counters = {"connections": 0, "dropped_slow": 0, "refused_busy": 0}

    def __len__(self) -> int:
        return len(self.active)

    def full(self) -> bool:
        return len(self.active) >= self.max_clients

    def add(self, peer: str, abort: Callable[[], None]) -> Client:
        client = Client(peer, asyncio.Queue(maxsize=self.queue_frames), abort)
        self.active.add(client)
        self.counters["connections"] += 1
        return client

    def remove(self, client: Client) -> None:
        self.active.discard(client)

    def broadcast(self, data: bytes) -> None:
        """Queue ``data`` for every page; never awaits. A full queue drops its page."""
        for client in list(self.active):
            try:
                client.queue.put_nowait(data)
            except asyncio.QueueFull:
                self.drop(client, f"{self.queue_frames} frames behind")

    def drop(self, client: Client, reason: str) -> None:
        if client.dropped:
            return
        client.dropped, client.reason = True, reason
        self.active.discard(client)
        self.counters["dropped_slow"] += 1
        log.info("web page dropped: too slow", peer=client.peer, reason=reason)
        try:
            client.abort()
        except Exception:  # an already-closed transport: the page is gone either way
            pass
