"""One policy tick's two halves that every runner shares: calling the policy, and commanding.

The daemon calls the policy on its worker thread and the lockstep runner calls it inline; both
call :func:`call_policy`, so the error capture and the latency timing are the same code. Both
send what the arbiter decided through a :class:`CommandGate`, the one place commands leave for
the actuators: a tick that drives sends motors and arm; a stop is sent once and then *held*
(the link keeps the MCU safe-stopped) until a tick drives again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import numpy as np

    from trackd.core.actuation import Actuation
    from trackd.interfaces import Policy


@dataclass(frozen=True, slots=True)
class PolicyCall:
    """What one ``policy.step`` gave: its result or the exception it raised, and how long it took."""

    proposed: Any
    error: BaseException | None
    latency_ms: float


def call_policy(policy: Policy, observation: np.ndarray, clock: Callable[[], float] | None) -> PolicyCall:
    """Call ``policy.step(observation)``; never raises an ``Exception`` (a crashing policy is a
    fault, never a crash of the daemon). ``clock`` None: latency 0, for deterministic lockstep."""
    start = clock() if clock is not None else 0.0
    try:
        proposed, error = policy.step(observation), None
    except Exception as exc:
        proposed, error = None, exc
    latency_ms = (clock() - start) * 1000.0 if clock is not None else 0.0
    return PolicyCall(proposed, error, latency_ms)


class Actuators(Protocol):
    """Where commands go: the MCU link (:class:`trackd.interfaces.Link`) or a simulated world."""

    def send_motors(self, v_left: float, v_right: float) -> None: ...
    def send_arm(self, primitive_index: int) -> None: ...
    def stop_now(self) -> None: ...
    def release_stop(self) -> None: ...


class CommandGate:
    def __init__(self, actuators: Actuators) -> None:
        self.actuators = actuators
        self.holding = False

    def hold(self) -> None:
        """Stop now and keep stopping (an e-stop between ticks, a stalled loop, a crash)."""
        self.holding = True
        self.actuators.stop_now()

    def apply(self, act: Actuation) -> None:
        """Send one tick's actuation."""
        if act.stop:
            if not self.holding:
                self.hold()
            return
        if self.holding:
            self.actuators.release_stop()
            self.holding = False
        self.actuators.send_motors(float(act.v_left), float(act.v_right))
        if act.arm is not None:
            self.actuators.send_arm(act.arm)
