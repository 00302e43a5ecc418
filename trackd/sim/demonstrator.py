"""The demonstrator: a simulated operator who drives on what the robot can sense, teleop source
``demonstrator``.

A simulator user drives demonstrations with it (``trackd sim record`` uses it by default; the
stock :class:`trackd.sim.expert.ScriptedExpert` stays available as ``--driver expert``). It is the
scripted expert with three changes, all because a policy sees only
o_t = [yaw − yaw_ref, pitch, roll, distance] and the simulated sonar sees only the door:

- **Braced cruising.** The stock expert puts the arm at ``back`` just before a large obstacle or a
  stair, which it sees in the world's ground truth; nothing in o_t announces them, so no policy can
  copy that timing (docs/results.md measures a controller trained on its demos). Reacting on
  contact is too late for a stair: its second step comes 7–9 cm (0.4 s) after the first, the arm
  needs 1 s. So this
  operator drives forward with the arm braced at ``back`` (action 14) and brings it to the middle
  only to steer, recover or deliver — the same ten actions of the paper's table. After each of
  those it braces again standing still (action 13) before driving on; at the start it braces on
  the move, as the course keeps the first metre clear.
- **Steering on the heading alone.** The stock expert aims at the corridor's centre line from the
  robot's lateral position, which no sensor gives. This one steers back to the original heading,
  as the paper's operators did, and corrects small errors on the move with one track stopped
  (forward + turn, eq. 2 of the paper): a turn in place moves 4.2° per 0.1 s tick, too coarse to
  hold a 0.9 m corridor for 12 m; the arc's half rate is not (tests/sim/test_demonstrator.py
  checks that the demonstrator delivers on random courses).
- **A steady hand.** Its reaction time is always 0.3 s (:data:`REACTION_S`), and it steers on the
  heading the robot reports (the IMU's yaw, gyro drift included), not on the true one, so each
  label follows from what the policy sees.
- **Idle between manoeuvres.** Between driving and turning it lets go of the sticks for one
  reaction time (action 4, the idle state), as a human does. ``trackd learn edit`` cuts and joins
  demos only at idle states (trackd/learn/edit.py), so every turn, recovery and delivery is
  bracketed by places where a demo can be cut, and an over-steered correction is a span that can.

:class:`DemoTeleop` is the teleop source around it. After every mode switch it holds idle for the
m − 1 ticks the deployed policy needs to fill its window (the controller resets the policy at each
switch), so the demonstration starts each mode the way the learned controller will. It marks its
own over-steers in the log, as an operator would with a pad button or ``trackctl mark``: when the
thumb stays on the stick too long, a mark ``oversteer`` stamped at the correction's last idle tick
before it, and once it drives on, a mark ``ok`` at the last idle tick; so ``trackd learn edit RUN
--cut @oversteer:@ok`` removes the whole correction, idle to idle (``@oversteer#2:@ok#2`` the next).

:class:`CorrectingTeleop` is the operator of a correction run: a learned controller drives, and
the demonstrator takes the sticks where it goes wrong (``trackd sim record --correct``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackd import hookimpl
from trackd.config import MissionSection
from trackd.config.settings import setting
from trackd.errors import TrackdError
from trackd.interfaces import MissionController, PluginContext, TeleopCommand
from trackd.model.actions import IDLE_ID
from trackd.model.records import Event
from trackd.sim.course import START_X_M
from trackd.sim.expert import ExpertOptions, ScriptedExpert
from trackd.sim.mcu.world import WorldPort

TURNS = (1, 7)  # middle, steer left/right, stopped
#: Heading errors up to ARC_MAX_DEG are corrected on the move from ARC_START_DEG down to ARC_STOP_DEG.
ARC_MAX_DEG = 12.0
ARC_START_DEG = 2.0
ARC_STOP_DEG = 0.5
#: Larger errors (pushes, topples) are turned in place, from STEER_START_DEG to STEER_STOP_DEG.
STEER_START_DEG = 12.0
STEER_STOP_DEG = 2.0


#: One operator, one reaction time. The stock expert's 0.2–0.4 s draw makes the tick on which a
#: label changes a coin toss the observations cannot explain (measured: validation accuracy
#: 82% with it, 90% without, same demos otherwise); late reactions stay among the mistakes.
REACTION_S = 0.3


def demonstrator_options(seed: int, mistakes: float) -> ExpertOptions:
    return ExpertOptions(seed=seed, mistakes=mistakes, steer_start_deg=STEER_START_DEG, steer_stop_deg=STEER_STOP_DEG,
                         reaction_min_s=REACTION_S, reaction_max_s=REACTION_S)


def _is_turn(ident: int) -> bool:
    return ident % 9 in TURNS and ident // 9 == 0


class BracedExpert(ScriptedExpert):
    """The scripted expert driving with the arm at ``back`` and pausing at idle around turns."""

    def __init__(self, world: Any, options: ExpertOptions | None = None) -> None:
        super().__init__(world, options)
        self._forward_middle = self._a("middle", move=1)
        self._forward_back = self._a("back", move=1)
        self._stop_back = self._a("back")
        self._arcs = {-1: self._a("back", steer=-1, move=1), 1: self._a("back", steer=1, move=1)}

    def _arc_direction(self, ident: int) -> int:
        return next((d for d, a in self._arcs.items() if a == ident), 0)

    def heading_deg(self) -> float:
        # The heading the robot reports (the IMU's yaw, drift included, without its white noise):
        # what the policy will steer on. Steering on the true yaw instead teaches corrections
        # the observations do not explain, and a policy that holds the reported yaw at zero
        # while the true heading drifts with the gyro's bias.
        return self.world.robot.yaw_deg + self.world.imu.yaw_bias_deg

    def heading_target_deg(self) -> float:
        # The paper's operators steer back to the original heading; the stock expert's aim at the
        # corridor's centre line comes from the robot's lateral position, which no sensor measures.
        return 0.0

    def decide(self, lookahead_s: float) -> int:
        wanted = super().decide(lookahead_s)
        if wanted in (self._forward_middle, self._stop_back, self._forward_back):
            # Brace first (stopped), then drive: a large obstacle met with the arm still on its
            # way back would tip the robot over backwards.
            # Except at the start: nothing lies within the first second's 20 cm (courses keep the
            # start clear), and a policy could not tell how long it has stood bracing, there.
            at_start = self.world.robot.x <= START_X_M + 0.01
            wanted = self._forward_back if self.world.arm_at_back() or at_start else self._stop_back
        if self._arm_region() is None:
            arc = self._arc(wanted, lookahead_s)
            if arc is not None:
                return arc
        current = self._current
        r = self.world.robot
        moving = r.v_left != 0.0 or r.v_right != 0.0
        # From driving into a turn, or out of one into driving: through idle, once stopped.
        if _is_turn(wanted) and not _is_turn(current) and current != IDLE_ID:
            return IDLE_ID
        if _is_turn(current) and not _is_turn(wanted) and wanted != IDLE_ID:
            return IDLE_ID
        if _is_turn(wanted) and moving and current != wanted:
            return IDLE_ID
        return wanted

    def _arc(self, wanted: int, lookahead_s: float) -> int | None:
        """Small heading errors are corrected on the move, one track stopped (the paper's forward +
        turn: half the turn rate, so a tick's residual is half a degree, not two)."""
        w = self.world
        r = w.robot
        err = self.heading_deg() - self.heading_target_deg()
        rate = (r.v_right - r.v_left) / 2 * w.params.turn_rate_deg_s
        err_ahead = err + rate * lookahead_s
        direction = self._arc_direction(self._current)
        if direction:
            if wanted != self._forward_back and not _is_turn(wanted):
                return None  # something else needs the robot (a topple, the door): let it have it
            if err_ahead * direction > ARC_STOP_DEG:
                return self._current
            return self._forward_back
        if (_is_turn(wanted) and abs(err_ahead) <= ARC_MAX_DEG and w.arm_at_back()
                and self._current == self._forward_back) or (
                wanted == self._forward_back and abs(err_ahead) > ARC_START_DEG):
            return self._arcs[1 if err_ahead > 0 else -1]
        return None

    @property
    def oversteering(self) -> bool:
        return self._overrun_until is not None


class _ModeClock:
    """What both teleop sources of the reproduction share: polled in lockstep, never run, and
    counting the ticks since the mission's last mode switch (where the policies restart their
    windows)."""

    _mode: str = ""
    _ticks_in_mode: int = 0

    async def run(self) -> None:  # pragma: no cover - lockstep only polls
        await asyncio.Event().wait()

    def _clock(self, mode: str) -> bool:
        """Count this tick; True on the first tick of a new mode."""
        if mode != self._mode:
            self._mode, self._ticks_in_mode = mode, 0
            return True
        self._ticks_in_mode += 1
        return False


#: The windows of the policies the demonstrations are for (trackd.learn.model.PAPER_WINDOWS).
DEFAULT_WINDOWS = {"mobility": 25, "manipulation": 55}
#: The labels of the marks :class:`DemoTeleop` puts in the log around each over-steer.
MISTAKE_MARK, RECOVERED_MARK = "oversteer", "ok"


@dataclass
class DemoTeleop(_ModeClock):
    """Teleop source ``demonstrator``: warm-up idle after mode switches, its mistakes marked.

    ``windows`` maps a mission mode to the m of its policy; ``mission`` is read for the mode (None:
    always mobility). ``emit``, when given, receives the ``oversteer``/``ok`` marks.
    """

    expert: ScriptedExpert
    mission: Any
    windows: dict[str, int]
    emit: Callable[[Event], None] | None = None
    #: (start, end) times of steering episodes that held an over-steer, from idle to idle.
    mistake_spans: list[tuple[float, float]] = field(default_factory=list)
    _last_idle_t: float = 0.0
    _episode_start: float | None = None
    _episode_bad: bool = False

    def poll(self, now: float) -> TeleopCommand:
        mode = getattr(self.mission, "mode", "mobility")
        self._clock(mode)
        wanted = self.expert.act(now)
        action = IDLE_ID if self._ticks_in_mode < self.windows.get(mode, 1) - 1 else wanted
        self._track(now, action)
        return TeleopCommand(action=action, deadman=True)

    def _mark(self, t: float, label: str, now: float) -> None:
        if self.emit is not None:
            self.emit(Event(t, "mark", label, {"noticed_t": now} if t != now else {}))

    def _track(self, now: float, action: int) -> None:
        if action == IDLE_ID:
            self._last_idle_t = now
            return
        if _is_turn(action):
            if self._episode_start is None:
                self._episode_start, self._episode_bad = self._last_idle_t, False
            if getattr(self.expert, "_overrun_until", None) is not None and not self._episode_bad:
                self._episode_bad = True
                # Stamped where the correction began (its last idle tick), so that the span from
                # this mark to ``ok`` is the whole correction, idle at both ends.
                self._mark(self._episode_start, MISTAKE_MARK, now)
            return
        # Driving again: the steering episode (if any) ended at the last idle tick.
        if self._episode_start is not None:
            if self._episode_bad:
                self._mark(self._last_idle_t, RECOVERED_MARK, now)
                if self._last_idle_t > self._episode_start:
                    self.mistake_spans.append((self._episode_start, self._last_idle_t))
            self._episode_start, self._episode_bad = None, False


#: What the ``deliver`` primitive takes (trackd.model.actions.DELIVER.duration_s).
DELIVER_S = 5.0


def manipulation_timer_s(windows: dict[str, int] | None = None, tick_hz: float = 10.0) -> float:
    """The ``delivery`` mission's manipulation timer a demo (and the controller learned from it)
    needs: the m − 1 idle ticks while the manipulation window fills, the delivery, and one tick.
    The mission's own default (6 s) ends manipulation mid-delivery for m = 55."""
    m = (windows or DEFAULT_WINDOWS)["manipulation"]
    return round((m - 1) / tick_hz + DELIVER_S + 1 / tick_hz, 3)


def delivery_mission(windows: dict[str, int] | None = None, tick_hz: float = 10.0) -> Any:
    """The mission demos are recorded and learned controllers are scored under, unless a config
    names its own (as etc/trackd-sim-learned.toml's ``[mission]``)."""
    return MissionSection("delivery", {"wall_cm": 15.0, "hold_ticks": 3,
                                       "manipulation_s": manipulation_timer_s(windows, tick_hz)})


def short_timer_warning(config: Any, windows: dict[str, int] | None = None) -> str | None:
    """A line saying why demos recorded under ``config`` would teach a cut-short delivery, or None."""
    if config.mission.controller != "delivery":
        return None
    need = manipulation_timer_s(windows, config.tick.rate_hz)
    timer = float(config.mission.options.get("manipulation_s", 6.0))
    if timer + 1e-9 >= need:
        return None
    where = config.source or "the config"
    return (f"{where}: [mission.options] manipulation_s = {timer:g} ends manipulation before the demonstrator "
            f"has delivered (it waits for the m = {(windows or DEFAULT_WINDOWS)['manipulation']} window, then "
            f"delivers for {DELIVER_S:g} s); set it to {need:g}")


@dataclass
class DemonstratorOptions:
    #: The operator's own randomness (mistakes); -1: the world's seed.
    seed: int = setting(-1, ge=-1)
    #: Probability that one decision is a mistake (an over-steer, or a late reaction).
    mistakes: float = setting(0.0, ge=0.0, le=1.0)
    #: m of the mobility and the manipulation policy: the idle ticks held after each mode switch.
    mobility_window: int = setting(DEFAULT_WINDOWS["mobility"], ge=1, le=1000)
    manipulation_window: int = setting(DEFAULT_WINDOWS["manipulation"], ge=1, le=1000)


def make_teleop(options: DemonstratorOptions | None, context: PluginContext) -> DemoTeleop:
    o = options or DemonstratorOptions()
    world = context.capability(WorldPort)
    if world is None:
        raise TrackdError('the demonstrator needs the simulated world: use [link] transport = "sim" or trackd sim record')
    seed = o.seed if o.seed >= 0 else world.seed
    return DemoTeleop(BracedExpert(world, demonstrator_options(seed, o.mistakes)), context.capability(MissionController),
                      {"mobility": o.mobility_window, "manipulation": o.manipulation_window}, emit=context.emit)


@hookimpl
def trackd_register_teleops(register: Callable[..., None]) -> None:
    register("demonstrator", make_teleop, options=DemonstratorOptions,
             description="simulated operator driving on what the robot senses, idle between manoeuvres, "
                         "marking its mistakes (simulator only)")


@dataclass
class CorrectingTeleop(_ModeClock):
    """Teleop source for correction runs: the operator watches a learned controller drive and
    takes the sticks when it goes wrong (the dead-man held: the arbiter applies the operator's
    action, the policy's proposal is still logged).

    The demonstrator drives in its head all along, with its own reaction times, on the world as
    the controller leaves it. At the first tick the controller applied something other than
    what the demonstrator holds, it takes over and drives as in a demo; so its labels have the
    timing of the demos. It hands back once the controller has proposed the operator's own action
    ``agree_ticks`` ticks in a row. Only the mobility mode is corrected, and only actions the
    policy chose (not the idle ticks while its window fills). The ticks the operator drove are
    labelled windows whose earlier observations are the controller's own: states a learned
    controller gets itself into, which no demo visits (the DAgger idea; the paper's transfer
    learning does the retraining).
    """

    expert: ScriptedExpert
    controller: Any
    windows: dict[str, int]
    agree_ticks: int = 3
    mode: str = "mobility"
    takeovers: int = 0
    corrected_ticks: int = 0
    _engaged: bool = False
    _agree: int = 0

    def poll(self, now: float) -> TeleopCommand | None:
        mode = getattr(self.controller.mission, "mode", "mobility")
        if self._clock(mode):
            self._engaged = False
        action = self.expert.act(now)
        last = self.controller.last_tick
        # ``last`` is the previous tick: the policy's own choice from the m-th tick of the mode on.
        if last is None or mode != self.mode or self._ticks_in_mode < self.windows.get(mode, 1):
            return None
        if self._engaged:
            self._agree = self._agree + 1 if last.proposed == action else 0
            if self._agree >= self.agree_ticks:
                self._engaged = False
                return None
        elif action == last.applied:
            return None
        else:
            self._engaged, self._agree = True, 0
            self.takeovers += 1
        self.corrected_ticks += 1
        return TeleopCommand(action=action, deadman=True)
