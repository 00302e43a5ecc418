"""``DeliveryEnv``: the simulator's course runs as a Gymnasium environment (docs/gym.md).

One step is one policy tick of a mode the environment drives: the action is an action ID of the
primitive table (what a policy returns), the observation is what that policy would be given (o_t,
or the window of the last m o_t since the policy's window last restarted). Everything between two
steps — the IMU and sonar samples, the mission controller, the other mode's policy, ticks that
call no policy — runs as in ``trackd sim eval`` (:mod:`trackd.gym.episode`). The episode ends
with the simulator's outcome, which is the reward.
"""

from __future__ import annotations

import math
import operator
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from trackd.config import Config
from trackd.errors import UsageError
from trackd.gym.configs import episode_config, load_host_and_config
from trackd.gym.episode import GYM_POLICY, Decision, Episode, GymPolicies, Seat
from trackd.model.records import MODE_MOBILITY, MODES
from trackd.sim import build_world
from trackd.sim.course_files import load_course
from trackd.sim.generator import DEFAULT_DIFFICULTY, random_course
from trackd.sim.world import DELIVERED, FAILURES, TIMEOUT

#: Outcome -> reward, unless the environment is given ``rewards``.
DEFAULT_REWARDS: dict[str, float] = {DELIVERED: 1.0, **{f: -1.0 for f in FAILURES}, TIMEOUT: 0.0}
OBSERVATIONS = ("vector", "window")
RESET_OPTIONS = ("course", "difficulty")
#: Where the random courses' seeds come from when ``reset`` is given none.
SEED_RANGE = 2**31 - 1


class DeliveryEnv(gym.Env[np.ndarray, np.int64]):
    """A trackd course run in lockstep, one step per policy decision (docs/gym.md).

    ``config``: a trackd config file (or :class:`~trackd.config.Config`) whose mission, rates,
    filters and policies run the episode, as ``trackd sim eval --config`` runs them; None: the
    shipped learned controllers (``etc/trackd-sim-learned.toml``). ``modes``: the modes whose
    policy the environment's actions replace. ``course``: ``"random"`` (each episode on
    ``random:SEED:DIFFICULTY``, SEED the episode's), a shipped course name, a course file or
    ``random:N[:D]``. ``observation``: ``"vector"`` (o_t, shape (4,)) or ``"window"`` (the last
    ``window`` o_t, shape (window, 4), zero rows before the window's restart). ``rewards``:
    outcomes' rewards replacing :data:`DEFAULT_REWARDS`'.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 10}

    def __init__(self, config: str | Path | Config | None = None, *, course: str = "random",
                 difficulty: float = DEFAULT_DIFFICULTY, modes: Sequence[str] = (MODE_MOBILITY,),
                 observation: str = "vector", window: int = 25, rewards: Mapping[str, float] | None = None,
                 render_mode: str | None = None) -> None:
        self.modes = _checked_modes(modes)
        if observation not in OBSERVATIONS:
            raise UsageError(f"observation={observation!r}: expected one of {', '.join(OBSERVATIONS)}")
        if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window <= 10_000:
            raise UsageError(f"window={window!r}: expected a whole number of ticks in 1..10000")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UsageError(f"render_mode={render_mode!r}: expected None or one of "
                             f"{', '.join(self.metadata['render_modes'])}")
        self.course = course
        self.difficulty = _checked_difficulty(difficulty)
        if course != "random":
            load_course(course)  # a bad name or file fails here, not at the first reset
        self.rewards = _checked_rewards(rewards)
        self.observation = observation
        self.window = window
        self.render_mode = render_mode
        self._host, self.config = load_host_and_config(config)
        self._episode: Episode | None = None
        # A weak reference: the run's thread holds the host, and must not keep a dropped
        # environment alive (its __del__ ends that thread).
        self._host.register(GymPolicies(weakref.WeakMethod(self._seat)), "trackd-gym")
        self._run_config = episode_config(self.config, self.modes, GYM_POLICY)
        self.primitives = self._host.primitives()
        #: Each action ID's ``primitive/steer/move``, e.g. ``5:middle/none/forward``.
        self.action_names = [self.primitives.describe(i) for i in range(self.primitives.num_classes)]
        self.action_space = gym.spaces.Discrete(self.primitives.num_classes)
        sonar_max = float(self.config.sonar.max_cm)
        low = np.array([-180.0, -180.0, -180.0, 0.0], dtype=np.float32)
        high = np.array([180.0, 180.0, 180.0, sonar_max], dtype=np.float32)
        if observation == "window":
            low, high = np.tile(low, (window, 1)), np.tile(high, (window, 1))
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._decision: Decision | None = None
        self._over = True
        self._seed = 0
        self._last_action: int | None = None

    # -- the Gymnasium API -----------------------------------------------------------------------

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise UsageError(f"reset options {', '.join(map(repr, unknown))}: unknown; expected "
                             f"{', '.join(RESET_OPTIONS)}")
        course = str(options.get("course", self.course))
        difficulty = _checked_difficulty(options.get("difficulty", self.difficulty))
        self._seed = _episode_seed(seed, course, self.np_random)
        built = random_course(self._seed, difficulty) if course == "random" else load_course(course)
        self._end_episode()
        world = build_world(built, self._seed, primitives=self.primitives)
        self._episode = Episode(world, self._run_config, self._host, self.window if self.observation == "window" else 0)
        self._last_action = None
        self._decision = None
        self._over = True  # until the run has got to its first decision
        self._decision = self._episode.start()
        self._over = False
        if self._decision is None:  # the run ended before its first decision: the next step says how
            return np.zeros(self.observation_space.shape, dtype=np.float32), self._info()
        return self._observation(self._decision), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        episode = self._episode
        if episode is None or self._over:
            raise UsageError("step() needs a running episode: call reset() first (and again after an episode ends)")
        try:
            ident = operator.index(action)  # an int or an integer NumPy scalar; never a float
        except TypeError:
            raise UsageError(f"action {action!r} is not an action ID (a whole number)") from None
        if not 0 <= ident < self.primitives.num_classes:
            raise UsageError(f"action {ident} is outside the primitive table's 0..{self.primitives.num_classes - 1}")
        self._last_action = ident
        decision = episode.act(ident) if self._decision is not None else None
        if decision is not None:
            self._decision = decision
            return self._observation(decision), 0.0, False, False, self._info()
        self._over = True
        result = episode.result
        assert result is not None  # the run ended without raising
        obs = self._final_observation()
        truncated = result.outcome == TIMEOUT
        info = self._info()
        info.update(result.summary())
        return obs, float(self.rewards[result.outcome]), not truncated, truncated, info

    def render(self) -> str | None:
        if self.render_mode != "ansi" or self._episode is None:
            return None
        world = self._episode.world
        r = world.robot
        mode = self._decision.mode if self._decision is not None else "-"
        last = "-" if self._last_action is None else self.action_names[self._last_action]
        end = f" {world.outcome}: {world.outcome_reason}" if world.outcome else ""
        return (f"{world.course.name} t={world.time_s:6.1f} s {mode:<12} x={r.x:5.2f} m y={r.y:+.2f} m "
                f"yaw={r.yaw_deg:+5.0f} pitch={r.pitch_deg:+4.0f} roll={r.roll_deg:+4.0f} "
                f"wall={world.front_distance_cm():5.1f} cm last={last}{end}")

    def close(self) -> None:
        self._end_episode()
        self._over = True

    def __del__(self) -> None:
        # An environment dropped without close() must not leave its run's thread waiting.
        episode = getattr(self, "_episode", None)
        if episode is not None:
            episode.abandon()

    # -- beyond the API --------------------------------------------------------------------------

    @property
    def world(self) -> Any:
        """The running episode's :class:`~trackd.sim.world.SimWorld`: ground truth no policy sees
        (for a scripted expert or a picture; reading it changes nothing)."""
        return None if self._episode is None else self._episode.world

    @property
    def context(self) -> Any:
        """The running episode's :class:`~trackd.interfaces.PluginContext`, the one its plugins
        were built with: for building a trackd policy as an agent (:mod:`trackd.gym.agents`)."""
        run = None if self._episode is None else self._episode.run
        return None if run is None else run.context

    def _seat(self, mode: str) -> Seat:
        assert self._episode is not None, "the gym policy is built only inside an episode"
        return self._episode.seat(mode)

    def _end_episode(self) -> None:
        if self._episode is not None:
            self._episode.abandon()

    def _observation(self, decision: Decision) -> np.ndarray:
        return decision.window if self.observation == "window" else decision.observation

    def _final_observation(self) -> np.ndarray:
        """What the driven mode's policy would see at the run's end (its last decision's where
        the end's o_t is incomplete)."""
        episode, last = self._episode, self._decision
        if last is None:
            return np.zeros(self.observation_space.shape, dtype=np.float32)
        assert episode is not None and episode.run is not None and episode.result is not None
        now = episode.run.controller.observations.observe(episode.result.time_s).array()
        if not np.isfinite(now).all():
            now = last.observation
        if self.observation == "vector":
            return now
        window = np.roll(last.window, -1, axis=0)
        window[-1] = now
        filled = min(last.window_filled + 1, self.window)
        window[: self.window - filled] = 0.0
        return window

    def _info(self) -> dict[str, Any]:
        episode, decision = self._episode, self._decision
        assert episode is not None
        info: dict[str, Any] = {"course": episode.world.course.name, "seed": self._seed, "outcome": None}
        if decision is not None:
            info.update(t=round(decision.t, 6), mode=decision.mode, window_restart=decision.window_restart)
            if self.observation == "window":
                info["window_filled"] = decision.window_filled
        last = None if episode.run is None else episode.run.controller.last_tick
        if last is not None:
            info.update(applied=last.applied, source=last.source)
        return info


def _checked_modes(modes: Sequence[str]) -> tuple[str, ...]:
    chosen = (modes,) if isinstance(modes, str) else tuple(modes)
    bad = [m for m in chosen if m not in MODES]
    if not chosen or bad or len(set(chosen)) != len(chosen):
        raise UsageError(f"modes={modes!r}: expected one or both of {', '.join(MODES)}, each once")
    return chosen


def _checked_difficulty(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
        raise UsageError(f"difficulty={value!r}: expected a number in 0..1")
    return float(value)


def _checked_rewards(rewards: Mapping[str, float] | None) -> dict[str, float]:
    table = dict(DEFAULT_REWARDS)
    for outcome, value in (rewards or {}).items():
        if outcome not in table:
            raise UsageError(f"rewards: unknown outcome {outcome!r}; the outcomes are {', '.join(table)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise UsageError(f"rewards[{outcome!r}] = {value!r}: expected a finite number")
        table[outcome] = float(value)
    return table


def _episode_seed(seed: int | None, course: str, rng: np.random.Generator) -> int:
    """The episode's seed: ``reset``'s, else the N of a course ``random:N[:D]`` (as ``trackd sim
    show`` takes it), else one drawn from the environment's generator."""
    if seed is not None:
        return int(seed)
    parts = course.split(":")
    if parts[0] == "random" and len(parts) in (2, 3) and parts[1].strip().isdigit():
        return int(parts[1])
    return int(rng.integers(0, SEED_RANGE))
