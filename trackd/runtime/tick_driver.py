"""The one tick driver: what stands between a run's parts and its controller, daemon and lockstep alike.

Given the controller, the command gate and the ``[channels]`` choice, it

- routes samples: each source (the link, each sensor plugin) gets a sink that passes on only the
  channels config gives it (:class:`~trackd.runtime.assembly.SampleRouter`), and every sample
  reaches the controller the moment its source delivers it — no fixed-rate task batches them, so
  a sample and a tick are ordered by when they happen, whichever clock says when;
- runs a tick at ``now`` — the policy called inline (:meth:`tick`, lockstep) or handed to a
  worker between :meth:`begin` and :meth:`complete` (the daemon's policy thread) — with the
  link's and channels' health as of that tick;
- applies the tick's actuation through the :class:`~trackd.core.tick.CommandGate`, and counts
  the ticks that acted by their source.

The daemon calls it from its asyncio tasks on the wall clock, the lockstep runner on virtual
time; nothing here reads a clock or waits.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from trackd.runtime.assembly import SampleRouter

if TYPE_CHECKING:
    from trackd.core.controller import PolicyRequest
    from trackd.core.tick import CommandGate, PolicyCall
    from trackd.interfaces import SampleSink
    from trackd.model.records import Tick


class TickDriver:
    def __init__(
        self,
        controller: Any,
        gate: CommandGate,
        channels: Mapping[str, str] | None = None,
        *,
        health: Callable[[], list[str]] | None = None,
        acting: Callable[[], bool] | None = None,
    ) -> None:
        """``controller``: a :class:`~trackd.core.controller.Controller` (or anything with its
        sample, tick and actuation surface); ``channels``: ``[channels]``' choice, channel → plugin;
        ``health()``: what the link and the channel plugins say is wrong now (never raises);
        ``acting()``: False once the run is shutting down, when a tick no longer commands."""
        self.controller = controller
        self.gate = gate
        self.router = SampleRouter(controller, dict(channels or {}))
        self._health = health
        self._acting = acting
        #: tick source -> ticks that acted with it
        self.sources: dict[str, int] = {}

    # -- samples -------------------------------------------------------------------------------

    def for_link(self) -> SampleSink:
        """The sink the link (or lockstep's world) delivers into."""
        return self.router.for_link()

    def for_sensor(self, channel: str) -> SampleSink:
        """The sink of the sensor plugin ``[channels]`` chose for ``channel``."""
        return self.router.for_sensor(channel)

    @property
    def dropped(self) -> dict[str, int]:
        """"<source>.<channel>" -> samples dropped because another source provides that channel."""
        return self.router.dropped

    # -- the tick ------------------------------------------------------------------------------

    def tick(self, now: float) -> Tick:
        """One tick with the policy called inline, its actuation applied."""
        self._refresh_health()
        return self.apply(self.controller.tick(now))

    def begin(self, now: float) -> PolicyRequest:
        """The first half of a tick whose policy call runs elsewhere (the daemon's worker)."""
        request: PolicyRequest = self.controller.begin_tick(now)
        return request

    def complete(self, now: float, request: PolicyRequest, call: PolicyCall | None, *,
                 hung_ms: float | None = None) -> Tick:
        """The second half: arbitrate what the call gave (or its hang), apply the actuation."""
        self._refresh_health()
        return self.apply(self.controller.complete_tick(now, request, call, hung_ms=hung_ms))

    def apply(self, tick: Tick) -> Tick:
        """Send ``tick``'s actuation through the gate, unless the run has stopped acting."""
        if self._acting is not None and not self._acting():
            return tick  # shutting down: the safe stop is the last command the actuators get
        self.gate.apply(self.controller.actuation(tick))
        self.sources[tick.source] = self.sources.get(tick.source, 0) + 1
        return tick

    def _refresh_health(self) -> None:
        if self._health is not None:
            self.controller.link_health = self._health()
