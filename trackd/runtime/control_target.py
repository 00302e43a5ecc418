"""The daemon's side of the control socket (:class:`trackd.ctl.protocol.ControlTarget`).

Every method runs on the event loop and only records the operator's wish, which the next policy
tick acts on — except ``estop``, which also stops the motors on the wire before it returns. A
request the daemon declines raises ``Refused`` with the reason.
"""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any

from trackd import __version__
from trackd.errors import TrackdError

if TYPE_CHECKING:
    from trackd.runtime.daemon import Daemon

#: Wake-ups the live percentiles cover (~30 s of the 30 Hz task).
LIVE_WINDOW = 1000


def _refused(message: str) -> TrackdError:
    try:
        from trackd.ctl.protocol import Refused

        return Refused(message)
    except ImportError:  # pragma: no cover
        return TrackdError(message)


class DaemonControl:
    def _controller_or_refuse(self: Daemon) -> Any:
        if self.controller is None:
            raise _refused("the daemon is still starting")
        return self.controller

    def estop(self: Daemon, reason: str) -> None:
        """Latched, and the motors stopped on the wire, before this returns."""
        self.estop_now(reason or "trackctl estop")

    def resume(self: Daemon) -> None:
        try:
            self._controller_or_refuse().resume()
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def override(self: Daemon, action_id: int, seconds: float) -> None:
        controller = self._controller_or_refuse()
        try:
            controller.override(action_id, self.clock() + seconds)
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def set_mode(self: Daemon, name: str) -> None:
        try:
            self._controller_or_refuse().set_mode(name)
        except ValueError as exc:
            raise _refused(str(exc)) from None

    def mark(self: Daemon, label: str) -> None:
        self._controller_or_refuse().mark(label)

    def status(self: Daemon) -> dict[str, Any]:
        """The keys ``trackctl status`` renders (see trackd/ctl/render.py)."""
        c = self.controller
        now = self.clock()
        base: dict[str, Any] = {
            "version": __version__,
            "pid": os.getpid(),
            "uptime_s": now - self.result.started if self.result.started else 0.0,
            "ready": self.ready.is_set(),
            "tasks": {name: keeper.stats(recent=LIVE_WINDOW) for name, keeper in self.keepers.items()},
            "task_names": self.tasks.names(),
        }
        if c is None or self.parts is None:
            base["health"] = {"ok": False, "reasons": ["starting"]}
            return base
        cs = c.status()
        reasons = [f"{name}: {why}" for name, why in cs["faults"].items()]
        override = c.arbiter.override
        latencies = sorted(self._latency)
        link = self.parts.link
        try:
            counters = dict(link.counters())
        except Exception:
            counters = {}
        sinks = {}
        for name, sink in self.parts.sinks:
            try:
                sinks[name] = dict(sink.stats())
            except Exception as exc:
                sinks[name] = {"error": str(exc)}
        first = next(iter(sinks.values()), {})
        teleop = self.parts.teleop
        command = c.last_teleop  # never poll here: a poll may advance the source (the expert)
        base.update(
            {
                "mode": c.arbiter.operator_mode,
                "mission_mode": c.mode,
                "health": {"ok": c.healthy, "reasons": reasons + [f"link: {why}" for why in self._link_health()]},
                "estop": {"latched": c.arbiter.estopped, "reason": c.arbiter.estop_reason},
                "link": {"state": c.link_state.value, "reason": c.link_reason, "counters": counters},
                "action": {"applied": cs["applied"], "source": cs["source"], "proposed": cs["proposed"]},
                "override": None
                if override is None
                else {"action_id": override.action, "remaining_s": max(0.0, override.until - now)},
                "teleop": None
                if teleop is None
                else {
                    "source": self.parts.teleop_name,
                    "connected": command is not None,
                    "deadman": bool(command and command.deadman),
                },
                "policy": {
                    "name": self.parts.policy_names.get(c.mode, "none"),
                    "latency_ms": latencies[len(latencies) // 2] if latencies else None,
                    "latency_p99_ms": latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))] if latencies else None,
                },
                "log": {"file": first.get("path"), **{k: v for k, v in first.items() if k in ("written", "dropped_queue_full")}},
                "sinks": sinks,
                "sink_errors": self._sink_errors,
                "plugin_errors": dict(self.plugin_errors.counts),
                "control": dict(getattr(self._control_server, "counters", {}) or {}),
                "obs": cs["obs"],
                "fault_trips": cs["fault_trips"],
                "wall_time": time.time(),
            }
        )
        return base
