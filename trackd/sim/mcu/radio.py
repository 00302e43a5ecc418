"""The radio between host and MCU: a wire, or a Bluetooth serial-port-profile (SPP) link.

An HC-05 over RFCOMM is reliable and in order, but not prompt: every byte takes 10–60 ms, and
now and then the radio goes quiet for 150–250 ms (retransmissions, a Wi-Fi neighbour, a
scan) and then delivers everything it held in one burst. This model does exactly that: each
chunk handed in gets a delivery time of ``now`` plus a uniformly drawn latency, never earlier
than the chunk before it (no reordering), and a chunk that would arrive during a gap arrives
when the gap ends. Both directions share the gaps (one radio) and draw their own latencies.
Seeded, so a run repeats.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from trackd.config.settings import setting

RADIO_KINDS = ("direct", "spp")


@dataclass
class RadioSettings:
    #: "direct": bytes pass at once (a wire); "spp": a Bluetooth SPP link, latency and gaps.
    kind: str = setting("direct", choices=RADIO_KINDS)
    latency_min_ms: float = setting(10.0, ge=0, le=1000)
    latency_max_ms: float = setting(60.0, ge=0, le=1000)
    #: Mean seconds between the starts of two gaps (exponential; 0: no gaps).
    gap_every_s: float = setting(30.0, ge=0, le=86400)
    gap_min_ms: float = setting(150.0, ge=0, le=10000)
    gap_max_ms: float = setting(250.0, ge=0, le=10000)
    seed: int = 0

    def check(self) -> list[tuple[str, str]]:
        problems = []
        if self.latency_min_ms > self.latency_max_ms:
            problems.append(("latency_min_ms", f"must not exceed latency_max_ms ({self.latency_max_ms:g})"))
        if self.gap_min_ms > self.gap_max_ms:
            problems.append(("gap_min_ms", f"must not exceed gap_max_ms ({self.gap_max_ms:g})"))
        if self.gap_every_s and self.gap_every_s * 1000 <= self.gap_max_ms:
            problems.append(("gap_every_s", f"must exceed the longest gap ({self.gap_max_ms:g} ms), or be 0"))
        return problems


class Radio:
    """Delivery times for both directions; :meth:`send` queues, :meth:`due` hands back in order."""

    def __init__(self, settings: RadioSettings | None = None, now: float = 0.0) -> None:
        self.settings = settings or RadioSettings()
        self.rng = random.Random(self.settings.seed)
        self.counters = {"gaps": 0, "gap_ms_total": 0, "delayed_chunks": 0}
        self._queues: dict[str, deque[tuple[float, bytes]]] = {"to_host": deque(), "to_mcu": deque()}
        self._last: dict[str, float] = {"to_host": now, "to_mcu": now}
        self._gap_start = self._gap_end = -1.0
        self._next_gap = self._draw_next_gap(now)

    @property
    def direct(self) -> bool:
        return self.settings.kind == "direct"

    def in_gap(self, now: float) -> bool:
        self._advance(now)
        return self._gap_start <= now < self._gap_end

    def send(self, direction: str, data: bytes, now: float) -> None:
        """Hand ``data`` to the radio at ``now``, going ``to_host`` or ``to_mcu``."""
        self._queues[direction].append((self.schedule(direction, now), data))

    def schedule(self, direction: str, now: float) -> float:
        """When a chunk handed in at ``now`` going ``direction`` arrives (what :meth:`send` queues
        it for; the lockstep runner keeps its own messages in flight by it)."""
        self._advance(now)
        s = self.settings
        at = now + self.rng.uniform(s.latency_min_ms, s.latency_max_ms) / 1000
        self._advance(at)
        if self._gap_start <= at < self._gap_end or self._gap_start <= now < self._gap_end:
            at = max(at, self._gap_end)
        at = max(at, self._last[direction])
        self._last[direction] = at
        self.counters["delayed_chunks"] += 1
        return at

    def due(self, direction: str, now: float) -> bytes:
        """Everything that has arrived by ``now``, in the order it was sent."""
        queue, out = self._queues[direction], []
        while queue and queue[0][0] <= now:
            out.append(queue.popleft()[1])
        return b"".join(out)

    def next_due(self, direction: str) -> float:
        """When the oldest chunk in flight ``direction`` arrives; inf with none in flight."""
        queue = self._queues[direction]
        return queue[0][0] if queue else math.inf

    def clear(self) -> None:
        """The device vanished: what was in flight is lost."""
        for queue in self._queues.values():
            queue.clear()

    def _advance(self, now: float) -> None:
        # Gaps are drawn lazily, in time order, so the schedule depends only on the seed.
        s = self.settings
        while self._next_gap is not None and self._next_gap <= now:
            length = self.rng.uniform(s.gap_min_ms, s.gap_max_ms) / 1000
            self._gap_start, self._gap_end = self._next_gap, self._next_gap + length
            self.counters["gaps"] += 1
            self.counters["gap_ms_total"] += round(length * 1000)
            self._next_gap = self._draw_next_gap(self._gap_end)

    def _draw_next_gap(self, after: float) -> float | None:
        every = self.settings.gap_every_s
        if self.direct or not every:
            return None
        return after + self.rng.expovariate(1 / every)
