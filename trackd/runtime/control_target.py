"""The daemon's side of the control socket (:class:`trackd.ctl.protocol.ControlTarget`).

Every method runs on the event loop and only records the operator's wish, which the next policy
tick acts on — except ``estop``, which also stops the motors on the wire before it returns. A
request the daemon declines raises ``Refused`` with the reason.

It works on the daemon through :class:`RunningDaemon`, the daemon's public surface, so it
never reaches into the daemon's own state and does not import it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol

from trackd import __version__
from trackd.errors import TrackdError

if TYPE_CHECKING:
    from trackd.config import Config
    from trackd.core.controller import Controller
    from trackd.core.plugin_errors import PluginErrors
    from trackd.core.ratekeeper import RateKeeper
    from trackd.runtime.assembly import Parts
    from trackd.runtime.summary import RunResult
    from trackd.runtime.tasks import TaskSupervisor

#: Wake-ups the live percentiles cover (~30 s of the 30 Hz task).
LIVE_WINDOW = 1000


class RunningDaemon(Protocol):
    """What the control target reads and calls of the daemon (read-only: it never assigns)."""

    @property
    def config(self) -> Config: ...
    @property
    def clock(self) -> Callable[[], float]: ...
    @property
    def controller(self) -> Controller | None: ...
    @property
    def parts(self) -> Parts | None: ...
    @property
    def keepers(self) -> Mapping[str, RateKeeper]: ...
    @property
    def tasks(self) -> TaskSupervisor: ...
    @property
    def result(self) -> RunResult: ...
    @property
    def plugin_errors(self) -> PluginErrors: ...
    @property
    def policy_latency_ms(self) -> Any: ...  # a sequence of recent policy-call latencies
    @property
    def sink_errors(self) -> int: ...
    @property
    def sinks(self) -> Any: ...
    @property
    def loop_errors(self) -> Any: ...
    @property
    def control_server(self) -> Any: ...
    @property
    def is_ready(self) -> bool: ...
    def estop_now(self, reason: str) -> None: ...
    def link_health(self) -> list[str]: ...


def _refused(message: str) -> TrackdError:
    try:
        from trackd.ctl.protocol import Refused

        return Refused(message)
    except ImportError:  # pragma: no cover
        return TrackdError(message)


class DaemonControl:
    def __init__(self, daemon: RunningDaemon) -> None:
        self.daemon = daemon

    def _controller_or_refuse(self) -> Controller:
        if self.daemon.controller is None:
            raise _refused("the daemon is still starting")
        return self.daemon.controller

    def estop(self, reason: str) -> None:
        """Latched, and the motors stopped on the wire, before this returns."""
        self.daemon.estop_now(reason or "trackctl estop")

    def resume(self) -> None:
        try:
            self._controller_or_refuse().resume()
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def override(self, action_id: int, seconds: float) -> None:
        controller = self._controller_or_refuse()
        try:
            controller.override(action_id, self.daemon.clock() + seconds)
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def set_mode(self, name: str) -> None:
        try:
            self._controller_or_refuse().set_mode(name)
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def mark(self, label: str) -> None:
        self._controller_or_refuse().mark(label)

    def status(self) -> dict[str, Any]:
        """The keys ``trackctl status`` renders (see trackd/ctl/render.py)."""
        d = self.daemon
        c = d.controller
        now = d.clock()
        base: dict[str, Any] = {
            "version": __version__,
            "pid": os.getpid(),
            "uptime_s": now - d.result.started if d.result.started else 0.0,
            "ready": d.is_ready,
            "tasks": {name: keeper.stats(recent=LIVE_WINDOW) for name, keeper in d.keepers.items()},
            "task_names": d.tasks.names(),
        }
        if c is None or d.parts is None:
            base["health"] = {"ok": False, "reasons": ["starting"]}
            return base
        cs = c.status()
        reasons = [f"{name}: {why}" for name, why in cs["faults"].items()]
        override = c.arbiter.override
        latencies = sorted(d.policy_latency_ms)
        parts = d.parts
        try:
            counters = dict(parts.link.counters())
        except Exception:
            counters = {}
        chosen = d.config.channels.chosen()
        sensors: dict[str, Any] = {}
        for channel, sensor in parts.sensors.items():
            try:
                sensors[channel] = {"plugin": chosen.get(channel, "?"), "counters": dict(sensor.counters())}
            except Exception as exc:  # a plugin's status must not cost the daemon's
                sensors[channel] = {"plugin": chosen.get(channel, "?"), "error": f"{type(exc).__name__}: {exc}"}
        sinks = {}
        for name, sink in parts.sinks:
            try:
                sinks[name] = dict(sink.stats())
            except Exception as exc:
                sinks[name] = {"error": str(exc)}
        # The log file is the first sink's that writes one: a web view listed first has none.
        first = next((v for v in sinks.values() if v.get("path")), next(iter(sinks.values()), {}))
        teleop = parts.teleop
        command = c.last_teleop  # never poll here: a poll may advance the source (the expert)
        link_reasons = d.link_health()
        base.update(
            {
                "mode": c.arbiter.operator_mode,
                "mission_mode": c.mode,
                "health": {"ok": c.healthy and not link_reasons, "reasons": reasons + [f"link: {why}" for why in link_reasons],
                           # Not stopping the robot, but losing what it does: a failing log sink.
                           "warnings": [] if d.sinks is None else d.sinks.warnings()},
                "estop": {"latched": c.arbiter.estopped, "reason": c.arbiter.estop_reason},
                "link": {"state": c.link_state.value, "reason": c.link_reason, "counters": counters},
                "action": {"applied": cs["applied"], "source": cs["source"], "proposed": cs["proposed"]},
                "override": None
                if override is None
                else {"action_id": override.action, "remaining_s": max(0.0, override.until - now)},
                "teleop": None
                if teleop is None
                else {
                    "source": parts.teleop_name,
                    "connected": command is not None,
                    "deadman": bool(command and command.deadman),
                },
                "policy": {
                    "name": parts.policy_names.get(c.mode, "none"),
                    "latency_ms": latencies[len(latencies) // 2] if latencies else None,
                    "latency_p99_ms": latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))] if latencies else None,
                },
                "log": {"file": first.get("path"), **{k: v for k, v in first.items() if k in ("written", "dropped_queue_full")}},
                "sinks": sinks,
                "sink_errors": d.sink_errors,
                "plugin_errors": dict(d.plugin_errors.counts),
                "loop_errors": dict(d.loop_errors.counts),
                "sensors": sensors,
                "control": dict(getattr(d.control_server, "counters", {}) or {}),
                "obs": cs["obs"],
                "fault_trips": cs["fault_trips"],
                "wall_time": time.time(),
            }
        )
        return base
