"""The contracts between trackd's core and its plugins.

A plugin registers a *factory* for one of these kinds (see :mod:`trackd.hookspecs`); the
factory is called as ``factory(options, context)`` where ``options`` is the plugin's own config
table, already validated against the dataclass it registered, and ``context`` is a
:class:`PluginContext`. Everything here is structural (``typing.Protocol``): a plugin needs no
base class, only these methods.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Awaitable, Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, cast, runtime_checkable

if TYPE_CHECKING:  # keep imports of this module cheap
    import asyncio

    import numpy as np

    from trackd.config import Config
    from trackd.model.actions import PrimitiveTable
    from trackd.model.records import ImuSample, Record, SonarSample


class LinkState(enum.Enum):
    DOWN = "down"
    CONNECTING = "connecting"
    HANDSHAKING = "handshaking"
    UP = "up"


T = TypeVar("T")


@dataclass
class PluginContext:
    """What a plugin factory may use. The runtime owns every task: spawn through ``spawn``."""

    config: Config
    primitives: PrimitiveTable
    spawn: Callable[[str, Coroutine[Any, Any, Any]], asyncio.Task[Any]] | None = None
    #: Record what happened (an :class:`~trackd.model.records.Event`; the runtime's own records go the same way).
    emit: Callable[[Record], None] | None = None
    #: Latch the daemon's e-stop now, from any task on the loop (a teleop source's e-stop
    #: button calls it as the press arrives, not at the next tick). Never refuses, never raises.
    estop: Callable[[str], None] | None = None
    #: The run's clock, in seconds: stamp samples with it (``time.monotonic`` in the daemon,
    #: virtual time in lockstep, where the running loop's ``time()`` is the same clock).
    clock: Callable[[], float] = time.monotonic
    #: Objects plugins of the same process pass one another by a name they agree on; the
    #: runtime puts nothing here (what it offers, the mission controller among them, goes
    #: through :meth:`provide`).
    shared: dict[str, Any] = field(default_factory=dict)
    #: The daemon's control target, what the control socket drives
    #: (:class:`trackd.runtime.control_target.DaemonControl`: ``status()``, ``resume()``,
    #: ``set_mode(name)``): for a plugin that serves operators (the web view). None outside the daemon.
    control: Any = None
    #: What :meth:`provide` was given, by the class it was offered as.
    capabilities: dict[object, Any] = field(default_factory=dict)

    def provide(self, kind: type, obj: object) -> None:
        """Offer ``obj`` as ``kind`` to the plugins built after this one and to the runtime.

        ``kind`` is a class, usually a ``typing.Protocol``, defined by the party that offers it
        (:class:`CourseOutcome` here; any other beside the code that offers it). An offer
        replaces an earlier one of the same kind. Raises TypeError when ``kind`` is not a class,
        or when ``obj`` is not an instance of it (a runtime-checkable Protocol counts)."""
        if not isinstance(kind, type):
            raise TypeError(f"provide(): a capability is keyed by a class, not {kind!r}")
        checkable = not getattr(kind, "_is_protocol", False) or getattr(kind, "_is_runtime_protocol", False)
        if checkable and not isinstance(obj, kind):
            raise TypeError(f"provide(): a {type(obj).__name__} is not a {kind.__name__}")
        self.capabilities[kind] = obj

    # ``kind`` is typed as what makes a T, not as type[T]: mypy refuses a Protocol class for
    # type[T] ("only concrete class", type-abstract). So ``provide`` checks its ``obj`` at run time.
    def capability(self, kind: Callable[..., T]) -> T | None:
        """What was offered as ``kind`` (the same class object), or None when nothing was."""
        return cast("T | None", self.capabilities.get(kind))


class SampleSink(Protocol):
    """Where a link delivers what the MCU sends, and a :class:`Sensor` what it reads."""

    def on_imu(self, sample: ImuSample) -> None: ...
    def on_sonar(self, sample: SonarSample) -> None: ...
    def on_link_state(self, state: LinkState, reason: str) -> None: ...


@runtime_checkable
class Link(Protocol):
    """The MCU link: provides the IMU and sonar samples and drives tracks and arm — by default
    all four channels; ``[channels]`` may take any of them from a :class:`Sensor`,
    :class:`Tracks` or :class:`Arm` plugin instead.

    ``run`` connects, handshakes, streams samples into the sink and reconnects after a loss,
    until cancelled. Commands never block: they are written, or dropped while the link is down.
    """

    @property
    def state(self) -> LinkState: ...
    def counters(self) -> Mapping[str, int]: ...
    async def run(self, sink: SampleSink) -> None: ...
    def send_motors(self, v_left: float, v_right: float) -> None: ...
    def send_arm(self, primitive_index: int) -> None: ...
    async def safe_stop(self, timeout_s: float) -> bool:
        """Motors 0, arm hold; True once the MCU acknowledged within the timeout (shutdown)."""
        ...
    def stop_now(self) -> None:
        """Motors 0 and the MCU's SafeStop, written before this returns, then *held*: SafeStop
        is re-sent at a bounded rate for as long as the hold lasts (acknowledged or not), and
        motor and arm commands are dropped, so the MCU stays SAFE_STOPPED. Idempotent."""
        ...
    def release_stop(self) -> None:
        """End the hold: the next motor or arm command resumes the MCU. Idempotent."""
        ...
    def health(self) -> list[str]:
        """Why the link is degraded, one short reason each (the MCU reports DEADMAN_STOPPED or
        an active fault, a held SafeStop is unacknowledged); empty when it is fine."""
        ...
    async def close(self) -> None: ...


@runtime_checkable
class CourseOutcome(Protocol):
    """A run that ends on its own: a course driven to an outcome. The plugin that knows it
    offers it (``context.provide(CourseOutcome, obj)``), and ``trackd run --demo`` stops on it.
    A run that nothing offers one for goes on until it is stopped."""

    @property
    def outcome(self) -> str | None:
        """``"delivered"``, ``"toppled"``, …, once the course has ended; None while it goes on."""
        ...


@runtime_checkable
class Sensor(Protocol):
    """A sensor channel outside the MCU link (an IMU on the companion computer's I2C bus).

    ``run`` reads the device until cancelled and delivers each reading into the sink — the same
    :class:`SampleSink` the link feeds — as an :class:`~trackd.model.records.ImuSample` or
    :class:`~trackd.model.records.SonarSample` stamped with the host's ``time.monotonic()``. A failed
    read is counted (``counters()``) and reported (``health()``), never raised: a reading that
    does not come makes the channel stale, and the watchdog stops the motors, exactly as for the
    link's samples. ``on_link_state`` is never called on this sink: the link alone reports it.
    """

    def counters(self) -> Mapping[str, int]: ...
    def health(self) -> list[str]: ...
    async def run(self, sink: SampleSink) -> None: ...
    async def close(self) -> None: ...


@runtime_checkable
class Tracks(Protocol):
    """The track motors, when not driven through the MCU link.

    The stop contract is the link's: ``stop_now`` puts motors 0 on the device before it returns
    and then holds it — ``send_motors`` is dropped until ``release_stop``. Neither raises.
    """

    def send_motors(self, v_left: float, v_right: float) -> None: ...
    def stop_now(self) -> None: ...
    def release_stop(self) -> None: ...
    def health(self) -> list[str]: ...
    async def close(self) -> None: ...


@runtime_checkable
class Arm(Protocol):
    """The arm, when not driven through the MCU link. ``hold`` keeps it where it is now (a
    stop); the next ``send_arm`` moves it again. ``hold`` never raises."""

    def send_arm(self, primitive_index: int) -> None: ...
    def hold(self) -> None: ...
    def health(self) -> list[str]: ...
    async def close(self) -> None: ...


@runtime_checkable
class Policy(Protocol):
    """Maps observations, one per policy tick, to action IDs.

    ``step`` gets o_t = [yaw − yaw_ref, pitch, roll, distance] (see
    :data:`trackd.model.records.OBSERVATION_FEATURES`) as a numpy float32 array of shape (4,), every
    value finite (no policy runs before each feature has been measured; a sonar with no echo
    reads as ``[sonar] max_cm``), and returns an action ID of the primitive table (see
    :func:`trackd.model.actions.action_id`). ``reset`` forgets the history (called when the mission
    switches mode).
    """

    window: int

    def reset(self) -> None: ...
    def step(self, observation: np.ndarray) -> int: ...


@dataclass(frozen=True, slots=True)
class MissionStep:
    mode: str
    changed: bool = False
    reason: str = ""


class MissionController(Protocol):
    """Chooses the mode (hence the policy) each tick from the observation and the applied action.

    ``update`` gets o_t's four values as a list of floats, NaN where a feature was never
    measured: unlike a policy, a controller runs from the first tick on."""

    mode: str

    def update(self, now: float, observation: list[float], applied_action: int) -> MissionStep: ...
    def reset(self, now: float) -> None: ...


@dataclass(frozen=True, slots=True)
class TeleopCommand:
    """What an operator's device says now. ``action`` counts only while ``deadman`` is held."""

    action: int
    deadman: bool
    estop: bool = False


class TeleopSource(Protocol):
    """An operator's input. ``run`` reads the device until cancelled; ``poll`` is called each
    tick and returns None when the device is absent or silent (teleop released)."""

    async def run(self) -> None: ...
    def poll(self, now: float) -> TeleopCommand | None: ...


class FrameSink(Protocol):
    """Receives every record of a run. ``write`` is called on the control loop: it must not block."""

    def open(self, header: Mapping[str, Any]) -> None: ...
    def write(self, record: Record) -> None: ...
    def stats(self) -> Mapping[str, Any]: ...
    async def run(self) -> None: ...
    async def close(self) -> None: ...


Factory = Callable[[Any, PluginContext], Any]
AsyncFactory = Callable[[Any, PluginContext], Awaitable[Any]]
