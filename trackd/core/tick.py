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
    """Where commands go: the MCU link (:class:`trackd.interfaces.Link`), :class:`Channels`
    (tracks and arm from plugins) or a simulated world."""

    def send_motors(self, v_left: float, v_right: float) -> None: ...
    def send_arm(self, primitive_index: int) -> None: ...
    def stop_now(self) -> None: ...
    def release_stop(self) -> None: ...


class Channels:
    """The actuators behind the gate when ``[channels]`` takes tracks or arm from a plugin.

    Motor commands go to whichever provides the tracks, arm commands to whichever provides the
    arm. A stop reaches the tracks first and at once (their ``stop_now``), then holds the arm
    (an arm plugin's ``hold``), and holds the MCU's own safe stop whenever the link provides
    either, so the MCU stays SAFE_STOPPED as without plugins. Each provider is stopped even if
    another raised: what it raised goes to ``on_error(channel, exc)``, and motors 0 is tried on
    tracks whose ``stop_now`` raised; with no ``on_error`` the first exception is raised after.
    """

    def __init__(
        self,
        link: Actuators,
        tracks: Any | None = None,
        arm: Any | None = None,
        on_error: Callable[[str, BaseException], None] | None = None,
    ) -> None:
        self.link = link
        self.tracks = tracks
        self.arm = arm
        self.on_error = on_error

    def send_motors(self, v_left: float, v_right: float) -> None:
        (self.tracks or self.link).send_motors(v_left, v_right)

    def send_arm(self, primitive_index: int) -> None:
        (self.arm or self.link).send_arm(primitive_index)

    def stop_now(self) -> None:
        first: BaseException | None = None

        def attempt(channel: str, call: Callable[[], None], fallback: Callable[[], None] | None = None) -> None:
            nonlocal first
            try:
                call()
            except Exception as exc:
                first = first or exc
                if self.on_error is not None:
                    self.on_error(channel, exc)
                if fallback is not None:
                    try:
                        fallback()
                    except Exception:
                        pass  # counted above; the provider's own timeout is the last line
        if self.tracks is not None:
            tracks = self.tracks
            attempt("tracks", tracks.stop_now, lambda: tracks.send_motors(0.0, 0.0))
        if self.arm is not None:
            attempt("arm", self.arm.hold)
        if self.tracks is None or self.arm is None:
            link = self.link
            attempt("link", link.stop_now, (lambda: link.send_motors(0.0, 0.0)) if self.tracks is None else None)
        if first is not None and self.on_error is None:
            raise first

    def release_stop(self) -> None:
        if self.tracks is None or self.arm is None:
            self.link.release_stop()
        if self.tracks is not None:
            self.tracks.release_stop()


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
