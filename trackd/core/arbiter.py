"""Who drives this tick: e-stop > safe stop > teleop (dead-man held) > trackctl override > policy.

The operator mode narrows that: ``hold`` stands still below the e-stop (nothing drives);
``teleop`` lets only the operator's device drive (the policy still proposes, for the record).

The arbiter only chooses; it never drops the policy's proposal, which the tick records beside the
applied action (corrections are training data). An e-stop latches until :meth:`Arbiter.resume`;
an override lasts until its expiry time.
"""

from __future__ import annotations

from dataclasses import dataclass

from trackd.core.operator_modes import OPERATOR_AUTO, OPERATOR_HOLD, OPERATOR_TELEOP
from trackd.interfaces import TeleopCommand
from trackd.model.actions import IDLE_ID
from trackd.model.records import SOURCE_ESTOP, SOURCE_OVERRIDE, SOURCE_POLICY, SOURCE_SAFE_STOP, SOURCE_TELEOP


@dataclass(frozen=True, slots=True)
class Decision:
    applied: int
    source: str

    @property
    def stopped(self) -> bool:
        return self.source in (SOURCE_ESTOP, SOURCE_SAFE_STOP)


@dataclass(slots=True)
class Override:
    action: int
    until: float


class Arbiter:
    def __init__(self) -> None:
        self.estop_reason: str | None = None
        self.override: Override | None = None
        self.operator_mode = OPERATOR_AUTO

    @property
    def estopped(self) -> bool:
        return self.estop_reason is not None

    def estop(self, reason: str) -> bool:
        """Latch the e-stop; True when it was not latched already."""
        first = self.estop_reason is None
        if first:
            self.estop_reason = reason or "e-stop"
        return first

    def resume(self) -> bool:
        """Release the e-stop (the only way it releases); True when one was latched."""
        was = self.estop_reason is not None
        self.estop_reason = None
        return was

    def set_override(self, action: int, until: float) -> None:
        self.override = Override(action, until)

    def clear_override(self) -> None:
        self.override = None

    def decide(self, now: float, proposed: int | None, teleop: TeleopCommand | None, safe_stop: bool) -> Decision:
        if self.estop_reason is not None:
            return Decision(IDLE_ID, SOURCE_ESTOP)
        if safe_stop or self.operator_mode == OPERATOR_HOLD:
            return Decision(IDLE_ID, SOURCE_SAFE_STOP)
        if teleop is not None and teleop.deadman:
            return Decision(teleop.action, SOURCE_TELEOP)
        if self.operator_mode == OPERATOR_TELEOP:
            return Decision(IDLE_ID, SOURCE_SAFE_STOP)
        if self.override is not None:
            if now < self.override.until:
                return Decision(self.override.action, SOURCE_OVERRIDE)
            self.override = None
        return Decision(IDLE_ID if proposed is None else proposed, SOURCE_POLICY)
