"""The core controller, sans-IO: samples in, one decision per policy tick out.

The daemon's runtime feeds it from real tasks on the wall clock and runs the policy in an
executor thread (``begin_tick`` → policy → ``finish_tick``); the simulator's lockstep evaluator
calls ``tick(now)`` on virtual time. Both go through the same code, so a decision seen in the
simulator is the decision the robot makes.

One tick: observation o_t from the filtered samples → the mission controller picks the mode →
that mode's policy proposes an action → the watchdog reports faults → the arbiter picks the
applied action (e-stop > safe stop > teleop > override > policy) → a :class:`Tick` record.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from trackd.config import Config
from trackd.core.actuation import Actuation
from trackd.core.arbiter import Arbiter, Decision
from trackd.core.filters import SonarFilter
from trackd.core.observation import Observation, ObservationBuilder
from trackd.core.operator_modes import OPERATOR_AUTO, OPERATOR_MODES
from trackd.core.plugin_errors import PluginErrors
from trackd.core.tick import PolicyCall, call_policy
from trackd.core.watchdog import (
    PLUGIN_ERROR,
    PLUGIN_HUNG,
    POLICY_ERROR,
    POLICY_INVALID,
    Watchdog,
    WatchdogReport,
)
from trackd.interfaces import LinkState, MissionController, Policy, TeleopCommand, TeleopSource
from trackd.model.actions import PrimitiveTable
from trackd.model.records import (
    MODE_MOBILITY,
    MODES,
    Event,
    ImuSample,
    Record,
    SonarSample,
    Tick,
)


@dataclass(frozen=True, slots=True)
class PolicyRequest:
    """What ``begin_tick`` hands to whoever runs the policy."""

    tick: int
    t: float
    mode: str
    observation: Observation
    policy: Policy | None
    """None when this tick runs no policy (no policy for the mode, or o_t not yet complete)."""

    def array(self) -> Any:
        return self.observation.array()


class Controller:
    def __init__(
        self,
        config: Config,
        primitives: PrimitiveTable,
        mission: MissionController,
        policies: Mapping[str, Policy],
        teleop: TeleopSource | None = None,
        emit: Callable[[Record], None] | None = None,
        *,
        latency_clock: Callable[[], float] | None = None,
        event_clock: Callable[[], float] | None = None,
        names: Mapping[str, str] | None = None,
        plugin_errors: PluginErrors | None = None,
    ) -> None:
        """``latency_clock`` (e.g. ``time.perf_counter``) times the inline policy call of
        :meth:`tick`; left None, inline ticks report 0 ms so lockstep runs stay deterministic.
        ``event_clock`` (the clock ``now`` comes from) stamps events that happen between ticks
        (link state, operator commands); left None, they carry the latest time seen.
        ``names`` maps ``mission``, ``teleop`` and each mode to its plugin's name, for the log
        line of a plugin's first exception (:class:`PluginErrors`)."""
        self.config = config
        self.primitives = primitives
        self.mission = mission
        self.policies = dict(policies)
        self.teleop = teleop
        self._emit = emit
        self.names = dict(names or {})
        self.plugin_errors = plugin_errors or PluginErrors()
        #: What the link says is wrong with it (:meth:`trackd.interfaces.Link.health`), as of the
        #: last tick: shown in health, never a reason to drive.
        self.link_health: list[str] = []
        self._latency_clock = latency_clock
        self._event_clock = event_clock
        self.observations = ObservationBuilder(
            config.imu.rate_hz,
            config.imu.cutoff_hz,
            config.imu.order,
            SonarFilter(config.sonar.min_cm, config.sonar.max_cm, config.sonar.outlier_cm),
            getattr(config.imu, "yaw_ref_deg", None),
        )
        wd = config.watchdog
        self.watchdog = Watchdog(
            1.0 / config.imu.rate_hz,
            1.0 / config.sonar.rate_hz,
            1.0 / config.tick.rate_hz,
            wd.stale_periods,
            wd.tick_budget,
            wd.resume_after_ticks,
            wd.sensor_resume_after_ticks,
        )
        self.arbiter = Arbiter()
        self.link_state = LinkState.DOWN
        self.link_reason = "not started"
        self.tick_count = 0
        self.forced_mode: str | None = None
        self.last_tick: Tick | None = None
        self.last_report: WatchdogReport | None = None
        self._pending_faults: dict[str, str] = {}
        self.last_teleop: TeleopCommand | None = None
        self._now = 0.0
        self.mode = getattr(mission, "mode", MODE_MOBILITY)

    # -- inputs ------------------------------------------------------------------------------

    def _stamp(self) -> float:
        if self._event_clock is not None:
            return self._event_clock()
        return max(self._now, self.observations.imu_t, self.observations.sonar_t)

    def emit(self, record: Record) -> None:
        if self._emit is not None:
            self._emit(record)

    def on_imu(self, sample: ImuSample) -> None:
        self.observations.on_imu(sample)
        self.emit(sample)

    def on_sonar(self, sample: SonarSample) -> None:
        self.observations.on_sonar(sample)
        self.emit(sample)

    def on_link_state(self, state: LinkState, reason: str) -> None:
        if state != self.link_state:
            self.emit(Event(self._stamp(), "link", reason, {"state": state.value}))
        self.link_state = state
        self.link_reason = reason

    # -- operator surface --------------------------------------------------------------------

    def estop(self, reason: str = "operator") -> None:
        if self.arbiter.estop(reason):
            self.emit(Event(self._stamp(), "estop", reason))

    def resume(self) -> None:
        """Release the e-stop and latched faults, and cancel any override: a resume revives
        nothing that was active before the stop. o_t's yaw is measured from here on.

        Raises ValueError (and changes nothing) when neither an e-stop nor a fault is latched."""
        if not self.arbiter.estopped and not self.watchdog.latched():
            raise ValueError("no e-stop is latched (and no fault is latched): nothing to resume")
        was_estopped = self.arbiter.resume()
        dropped = self.watchdog.clear()
        cancelled = self.arbiter.override
        self.arbiter.clear_override()
        self.observations.rebase()
        self.emit(Event(self._stamp(), "resume", "operator resume", {
            "estop": was_estopped, "cleared": dropped,
            "override_cancelled": None if cancelled is None else cancelled.action,
        }))

    def override(self, action_id: int, until: float) -> None:
        self.primitives.decode(action_id)  # ValueError for an ID outside the table
        self.arbiter.set_override(action_id, until)
        self.emit(Event(self._stamp(), "override", self.primitives.describe(action_id), {"action": action_id, "until": until}))

    def clear_override(self) -> None:
        self.arbiter.clear_override()
        self.emit(Event(self._stamp(), "override", "cleared", {}))

    def set_mode(self, name: str) -> None:
        """An operator mode (``auto``, ``teleop``, ``hold``; ``auto`` also hands the mission mode
        back to the mission controller) or a mission mode to force (``mobility``, ``manipulation``)."""
        if name in OPERATOR_MODES:
            self.arbiter.operator_mode = name
            if name == OPERATOR_AUTO:
                self.forced_mode = None
        elif name in MODES:
            self.forced_mode = name
        else:
            raise ValueError(f"unknown mode {name!r}; expected one of: {', '.join(OPERATOR_MODES + MODES)}")
        self.emit(Event(self._stamp(), "mode-set", name, {"mode": name}))

    def mark(self, label: str) -> None:
        self.emit(Event(self._stamp(), "mark", label))

    # -- the tick ----------------------------------------------------------------------------

    def tick(self, now: float) -> Tick:
        """One whole tick with the policy called inline (lockstep simulation, tests)."""
        request = self.begin_tick(now)
        call = None if request.policy is None else call_policy(request.policy, request.array(), self._latency_clock)
        return self.complete_tick(now, request, call)

    def complete_tick(
        self, now: float, request: PolicyRequest, call: PolicyCall | None, *, hung_ms: float | None = None
    ) -> Tick:
        """Finish a tick from what its policy call gave (None: no call this tick), or from a
        call still running after ``hung_ms``."""
        if hung_ms is not None:
            return self.finish_tick(now, request, None, hung_ms, hung=True)
        if call is None:
            return self.finish_tick(now, request, None, 0.0)
        error = None if call.error is None else self.policy_raised(request.mode, call.error)
        return self.finish_tick(now, request, call.proposed, call.latency_ms, error=error)

    def begin_tick(self, now: float) -> PolicyRequest:
        self._now = now
        self.tick_count += 1
        observation = self.observations.observe(now)
        last_applied = self.last_tick.applied if self.last_tick else 4
        try:
            step = self.mission.update(now, observation.values, last_applied)
            mode = step.mode
            reason = step.reason
        except Exception as exc:
            self.plugin_errors.record("mission", self.names.get("mission", "?"), exc)
            self._pending_faults[PLUGIN_ERROR] = f"mission controller raised {type(exc).__name__}: {exc}"
            mode, reason = self.mode, ""
        if mode not in self.policies and mode not in MODES:
            # A mode no policy and no config can name ("hold", a typo): the same fault as a raise,
            # counted under the mission's name; the robot stays in the mode it was in.
            self.plugin_errors.record_bad_value("mission", self.names.get("mission", "?"),
                                                f"mode {mode!r}, not one of: {', '.join(MODES)}")
            self._pending_faults[PLUGIN_ERROR] = f"mission controller returned unknown mode {mode!r}"
            mode, reason = self.mode, ""
        if self.forced_mode is not None:
            mode = self.forced_mode
        if mode != self.mode:
            self._switch_mode(now, mode, reason)
        policy = self.policies.get(self.mode)
        if not observation.complete:
            policy = None
        return PolicyRequest(self.tick_count, now, self.mode, observation, policy)

    def _switch_mode(self, now: float, mode: str, reason: str) -> None:
        previous, self.mode = self.mode, mode
        # Windows reset at every switch: the new policy must not see the other mode's history.
        for policy in {id(p): p for p in self.policies.values()}.values():
            try:
                policy.reset()
            except Exception as exc:
                self.plugin_errors.record("policy", self._policy_name(policy), exc)
                self._pending_faults[POLICY_ERROR] = f"policy reset raised {type(exc).__name__}: {exc}"
        self.emit(Event(now, "mode", reason or f"{previous} -> {mode}", {"from": previous, "to": mode}))

    def policy_raised(self, mode: str, exc: BaseException) -> str:
        """A policy's step raised: counted (logged the first time); returns the fault text."""
        self.plugin_errors.record("policy", self.names.get(mode, mode), exc)
        return f"{type(exc).__name__}: {exc}"

    def _policy_name(self, policy: Policy) -> str:
        for mode, candidate in self.policies.items():
            if candidate is policy:
                return self.names.get(mode, mode)
        return "?"

    def finish_tick(
        self,
        now: float,
        request: PolicyRequest,
        proposed: Any,
        latency_ms: float,
        *,
        error: str | None = None,
        hung: bool = False,
    ) -> Tick:
        """Arbitrate and record. ``error``: the policy raised (its message); ``hung``: the
        policy call has not returned (the runtime stopped waiting for it after ``latency_ms``):
        a tick overrun, and a hung plugin once that reaches ``watchdog.hang_timeout_s``."""
        self._now = now
        faults = self._pending_faults
        self._pending_faults = {}
        checked: int | None = None
        if hung:
            if latency_ms >= self.config.watchdog.hang_timeout_s * 1000.0:
                faults[PLUGIN_HUNG] = f"policy call not returned after {latency_ms:.0f} ms"
        elif error is not None:
            faults[POLICY_ERROR] = f"policy raised {error}"
        elif request.policy is not None:
            checked, problem = self._check_action(proposed)
            if problem:
                faults[POLICY_INVALID] = f"policy returned {problem}"
        link_up = self.link_state == LinkState.UP
        faults.update(
            self.watchdog.conditions(
                now, self.observations.imu_t, self.observations.sonar_t, link_up, latency_ms, self.link_reason
            )
        )
        report = self.watchdog.update(faults)
        self._report_faults(now, report)
        command = self._poll_teleop(now)
        decision: Decision = self.arbiter.decide(now, checked, command, safe_stop=not report.healthy)
        health = list(report.faults)
        if self.arbiter.operator_mode != OPERATOR_AUTO:
            health.insert(0, f"operator-{self.arbiter.operator_mode}")
        health.extend(f"link: {why}" for why in self.link_health)
        if self.arbiter.estopped:
            health.insert(0, "estop")
        tick = Tick(
            t=now,
            tick=request.tick,
            mode=request.mode,
            obs=list(request.observation.values),
            obs_age_s=[min(a, 1e9) for a in request.observation.ages_s],
            proposed=checked,
            applied=decision.applied,
            source=decision.source,
            policy_latency_ms=latency_ms,
            health=health,
        )
        self.last_tick = tick
        self.last_report = report
        self.emit(tick)
        return tick

    def _check_action(self, proposed: Any) -> tuple[int | None, str]:
        if isinstance(proposed, bool) or type(proposed).__name__ == "bool_":
            # True is operator.index()-able as 1: a policy that answers a yes/no has a bug, not action 1.
            return None, f"a bool {proposed!r}, not an action ID"
        if isinstance(proposed, float) or type(proposed).__name__.startswith("float"):
            if not math.isfinite(float(proposed)):
                return None, f"a non-finite action {proposed!r}"
            return None, f"a non-integer action {proposed!r}"
        try:
            ident = operator.index(proposed)
        except TypeError:
            return None, f"{type(proposed).__name__} {proposed!r}, not an action ID"
        if not 0 <= ident < self.primitives.num_classes:
            return None, f"unknown action ID {ident} (table has 0..{self.primitives.num_classes - 1})"
        return ident, ""

    def _poll_teleop(self, now: float) -> TeleopCommand | None:
        if self.teleop is None:
            return None
        try:
            command = self.teleop.poll(now)
        except Exception as exc:
            self.plugin_errors.record("teleop", self.names.get("teleop", "?"), exc)
            self._pending_faults[PLUGIN_ERROR] = f"teleop source raised {type(exc).__name__}: {exc}"
            return None
        self.last_teleop = command
        if command is None:
            return None
        if command.estop:
            self.estop("teleop e-stop button")
        if command.deadman and not 0 <= command.action < self.primitives.num_classes:
            self.emit(Event(now, "teleop-invalid", f"teleop sent unknown action {command.action}"))
            return None
        return command

    def _report_faults(self, now: float, report: WatchdogReport) -> None:
        for name in report.raised:
            self.emit(Event(now, "fault", report.reasons[name], {"fault": name, "active": list(report.faults)}))
        if report.raised and len(report.raised) == len(report.faults):
            self.emit(Event(now, "safe-stop", "; ".join(report.reasons[n] for n in report.faults), {"faults": list(report.faults)}))
        for name in report.cleared:
            self.emit(Event(now, "fault-cleared", name, {"fault": name}))
        if report.cleared and report.healthy:
            self.emit(Event(now, "auto-resume", "all faults cleared", {"cleared": list(report.cleared)}))

    # -- outputs -----------------------------------------------------------------------------

    def actuation(self, tick: Tick) -> Actuation:
        """Motor speeds and the arm command for a tick. The arm primitive is commanded every
        tick, as docs/protocol.md says (the MCU does not restart the one it is running); while
        stopped nothing is commanded: the link holds the MCU's safe stop."""
        if Decision(tick.applied, tick.source).stopped:
            return Actuation(0, 0, None, True)
        action = self.primitives.decode(tick.applied)
        v_left, v_right = action.motors()
        return Actuation(v_left, v_right, action.arm, False)

    @property
    def healthy(self) -> bool:
        return (
            self.last_report is not None
            and self.last_report.healthy
            and not self.arbiter.estopped
            and not self.link_health
        )

    def status(self) -> dict[str, Any]:
        tick = self.last_tick
        override = self.arbiter.override
        return {
            "tick": self.tick_count,
            "operator_mode": self.arbiter.operator_mode,
            "mode": self.mode,
            "forced_mode": self.forced_mode,
            "link": self.link_state.value,
            "estop": self.arbiter.estop_reason,
            "faults": self.watchdog.active,
            "fault_trips": dict(self.watchdog.trips),
            "override": None if override is None else {"action": override.action, "until": override.until},
            "applied": None if tick is None else tick.applied,
            "source": None if tick is None else tick.source,
            "proposed": None if tick is None else tick.proposed,
            "obs": None if tick is None else tick.obs,
            "yaw_ref_deg": self.observations.yaw_ref,
            "sonar": {"accepted": self.observations.sonar.accepted, "rejected": self.observations.sonar.rejected},
        }
