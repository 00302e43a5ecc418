"""One episode of the Gymnasium environment: a lockstep run whose policy decisions come from outside.

The run is the one :func:`trackd.sim.session.assemble` builds for ``trackd sim eval`` — the
daemon's assembly, controller and tick driver on virtual time, driven by
:class:`~trackd.sim.lockstep.LockstepRunner` — with the policy of each mode the environment
drives replaced by the ``gym`` policy plugin (:class:`Seat`). Nothing else differs: the
mission controller, the other mode's policy, the watchdog, the arbiter and the world run as
they do in an evaluation, so a decision the environment is asked for is the policy call the
evaluation would make, at the same instant, on the same observation.

The runner is a loop that calls the policy inline. To hand each call to the environment's
caller, the run goes on a thread of its own, and a seat's ``step`` waits there until the caller
gives the action: exactly one of the two threads runs at any time (a :class:`threading.Condition`
passes the turn), so the run stays a pure function of its course, seed, configuration and the
actions it is given. Abandoning an episode (a new ``reset``, ``close``) raises :class:`Abandoned`
out of the waiting seat — a ``BaseException``, which the controller's policy-error capture does
not turn into a fault — and the run's parts are closed as an evaluation closes them.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.errors import TrackdError
from trackd.model.records import MODES

if TYPE_CHECKING:
    from trackd.config import Config
    from trackd.sim.lockstep import CourseResult
    from trackd.sim.session import SimRun
    from trackd.sim.world import SimWorld

#: The policy plugin name the environment's modes are given.
GYM_POLICY = "gym"


class Abandoned(BaseException):
    """The episode was given up while its run waited for a decision."""


@dataclass(frozen=True, slots=True)
class Decision:
    """A policy call the run waits on: the mode's observation at virtual time ``t``."""

    mode: str
    t: float
    observation: np.ndarray
    window: np.ndarray
    window_filled: int
    window_restart: bool


_NO_WINDOW = np.zeros((0, 0), dtype=np.float32)


class Seat:
    """The ``gym`` policy of one mode: it hands each observation to the episode and answers
    the action the environment's caller gives. ``reset`` (the controller's, at every mode
    switch) restarts its window, as the ``lstm`` policy's. ``window`` 0: no window is kept."""

    def __init__(self, episode: Episode, mode: str, window: int) -> None:
        self.episode = episode
        self.mode = mode
        self.window = window
        self._rows = np.zeros((window, 0), dtype=np.float32)
        self._filled = 0
        self._restart = True

    def reset(self) -> None:
        self._filled = 0
        self._restart = True

    def step(self, observation: Any) -> int:
        obs = np.array(observation, dtype=np.float32)  # a copy: the caller may keep it
        self._filled = min(self._filled + 1, self.window) if self.window else self._filled + 1
        window = _NO_WINDOW
        if self.window:
            if self._rows.shape[1] != obs.shape[0]:
                self._rows = np.zeros((self.window, obs.shape[0]), dtype=np.float32)
            self._rows = np.roll(self._rows, -1, axis=0)
            self._rows[-1] = obs
            window = self._rows.copy()
            window[: self.window - self._filled] = 0.0  # rows from before the restart are not shown
        decision = Decision(self.mode, self.episode.world.time_s, obs, window, self._filled, self._restart)
        self._restart = False
        return self.episode.decide(decision)


@dataclass
class SeatOptions:
    #: The mode this seat decides in (the environment fills it in).
    mode: str = setting(MODES[0], choices=MODES)


class GymPolicies:
    """The plugin that registers ``gym`` on the environment's own plugin host; ``seats(mode)``
    gives the running episode's seat for a mode."""

    def __init__(self, seats: weakref.WeakMethod[Callable[[str], Seat]]) -> None:
        self._seats = seats

    @hookimpl
    def trackd_register_policies(self, register: Callable[..., None]) -> None:
        def make_seat(options: SeatOptions, context: Any) -> Seat:
            seats = self._seats()
            if seats is None:
                raise TrackdError("the Gymnasium environment this run belonged to is gone")
            return seats(options.mode)

        register(GYM_POLICY, make_seat, options=SeatOptions,
                 description="the action a Gymnasium environment's caller gives (trackd.gym only)")


class Episode:
    """One course run on its own thread, paused at each decision the environment is asked for."""

    def __init__(self, world: SimWorld, config: Config, host: Any, window: int) -> None:
        self.world = world
        self.config = config
        self.host = host
        self.window = window
        self.run: SimRun | None = None
        self.result: CourseResult | None = None
        self.error: BaseException | None = None
        self.done = False
        self._pending: Decision | None = None
        self._action: int | None = None
        self._abandoned = False
        self._turn = threading.Condition()
        self._thread = threading.Thread(target=self._main, name=f"trackd-gym:{world.course.name}", daemon=True)

    # -- the caller's side ---------------------------------------------------------------------

    def start(self) -> Decision | None:
        """Run up to the first decision; None when the run ended before it."""
        self._thread.start()
        return self._wait()

    def act(self, action: int) -> Decision | None:
        """Answer the pending decision; run up to the next one (None: the run has ended)."""
        with self._turn:
            self._action = action
            self._turn.notify_all()
        return self._wait()

    def abandon(self) -> None:
        """Give the run up wherever it waits, and wait for its parts to be closed."""
        if not self._thread.is_alive():
            return
        with self._turn:
            self._abandoned = True
            self._turn.notify_all()
        if threading.current_thread() is not self._thread:  # (a collection may run on any thread)
            self._thread.join()

    def _wait(self) -> Decision | None:
        with self._turn:
            while self._pending is None and not self.done:
                self._turn.wait()
            decision, self._pending = self._pending, None
        if decision is None and self.error is not None:
            raise self.error
        return decision

    # -- the run's side ------------------------------------------------------------------------

    def seat(self, mode: str) -> Seat:
        return Seat(self, mode, self.window)

    def decide(self, decision: Decision) -> int:
        with self._turn:
            self._pending = decision
            self._turn.notify_all()
            while self._action is None and not self._abandoned:
                self._turn.wait()
            if self._abandoned:
                raise Abandoned
            action, self._action = self._action, None
        return action

    def _main(self) -> None:
        from trackd.sim.session import assemble

        try:
            run = assemble(self.world, self.config, host=self.host)
            self.run = run
            try:
                self.result = run.run()
            finally:
                run.close()
        except Abandoned:
            pass
        except BaseException as exc:  # handed to the caller's thread, which raises it
            self.error = exc
        finally:
            with self._turn:
                self.done = True
                self._turn.notify_all()
