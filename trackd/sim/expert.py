"""The scripted expert: a teleoperator who sees the world's ground truth and reacts like a human.

It issues the actions of the paper's Table "Definition of The Used Actions" (what a PS4 operator
presses): drive forward, stop, turn in place, arm back for large obstacles and stairs, the
matching recovery after a topple, delivery at the door, then back away. Every change of command
waits a human reaction time (0.2–0.4 s); the operator anticipates what it can see coming (the
heading nearing its target, the door nearing) by judging the state one reaction time ahead, but
reacts late to what comes as a surprise (a topple, a push). Optional mistakes: over-steering
(turning on past the target) and late reactions.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from trackd.config.settings import setting
from trackd.model.actions import IDLE_ID, action_id
from trackd.sim.world import SimWorld


@dataclass
class ExpertOptions:
    #: The operator's own randomness (reaction times, mistakes); -1: the world's seed.
    seed: int = setting(-1, ge=-1)
    reaction_min_s: float = setting(0.2, ge=0.0, le=2.0)
    reaction_max_s: float = setting(0.4, ge=0.0, le=2.0)
    #: Probability that one decision is a mistake (an over-steer, or a late reaction).
    mistakes: float = setting(0.0, ge=0.0, le=1.0)
    #: Skills that can be switched off, to show that a course needs them.
    arm: bool = True
    recovery: bool = True
    steering: bool = True
    #: Heading error that starts a correction, and where the correction aims to stop.
    steer_start_deg: float = setting(12.0, gt=0.0, le=90.0)
    steer_stop_deg: float = setting(2.0, ge=0.0, le=45.0)
    #: Where the operator wants the robot to stop before the door.
    stop_at_cm: float = setting(10.0, gt=2.0, le=14.0)


#: Drift from the corridor's centre line the operator lets pass without aiming back.
LATERAL_FREE_M = 0.08


class ScriptedExpert:
    """Call :meth:`act` once per tick; it returns the action ID the operator holds now."""

    def __init__(self, world: SimWorld, options: ExpertOptions | None = None) -> None:
        self.world = world
        self.options = options or ExpertOptions()
        seed = self.options.seed if self.options.seed >= 0 else world.seed
        self._rng = random.Random(f"expert-{seed}")
        self._current = IDLE_ID
        self._pending: tuple[int, float] | None = None
        self._next_delay = self._sample_delay()
        self._idx = {name: i for i, name in enumerate(world.primitives.names)}
        self._arm_regions = _arm_regions(world)
        self._backing = False
        self._overrun_until: float | None = None
        self._engaged: set[int] = set()
        self._overran = False

    # -- the human part ---------------------------------------------------------------------------

    def _sample_delay(self) -> float:
        o = self.options
        delay = self._rng.uniform(o.reaction_min_s, o.reaction_max_s)
        if o.mistakes and self._rng.random() < o.mistakes:
            delay += self._rng.uniform(0.3, 0.8)  # a late reaction
        return delay

    def act(self, now: float | None = None) -> int:
        now = self.world.time_s if now is None else now
        if self.world.outcome is not None:
            self._current = IDLE_ID
            return IDLE_ID
        if self._overrun_until is not None:
            if now + 1e-9 < self._overrun_until:
                return self._current
            self._overrun_until = None
            self._overran = True
        desired = self.decide(self._next_delay)
        if desired == self._current:
            self._pending = None
            return self._current
        if self._pending is None:
            self._pending = (desired, now + self._next_delay)
        elif self._pending[0] != desired:
            # Changing one's mind mid-reaction does not restart the reaction.
            self._pending = (desired, self._pending[1])
        if now + 1e-9 >= self._pending[1]:
            o = self.options
            if self._is_turn(self._current) and not self._overran and o.mistakes and self._rng.random() < o.mistakes:
                # Over-steering: the thumb stays on the stick a moment too long.
                self._overrun_until = now + self._rng.uniform(0.2, 0.5)
                return self._current
            self._current = self._pending[0]
            self._pending = None
            self._overran = False
            self._next_delay = self._sample_delay()
        return self._current

    @staticmethod
    def _is_turn(ident: int) -> bool:
        rest = ident % 9
        return rest in (1, 7)  # steer left/right, stopped

    # -- the decisions ----------------------------------------------------------------------------

    def _a(self, arm: str, steer: int = 0, move: int = 0) -> int:
        return action_id(self._idx[arm], steer, move)

    def heading_deg(self) -> float:
        """The heading the operator judges: the robot's true yaw, as seen from beside the course."""
        return self.world.robot.yaw_deg

    def heading_target_deg(self) -> float:
        """The heading the operator steers for: the start's (yaw 0), as in the paper's demos,
        unless the robot has drifted towards a side of the corridor; then a little towards the
        middle. (Kept rare: a policy sees the yaw, not where in the corridor it is.)"""
        y = self.world.robot.y
        off = max(0.0, abs(y) - LATERAL_FREE_M) * 120.0
        return -math.copysign(min(20.0, off), y)

    def decide(self, lookahead_s: float) -> int:
        """The action the operator wants, judging the state ``lookahead_s`` ahead."""
        w, o = self.world, self.options
        r = w.robot
        if r.toppled:
            if not o.recovery:
                return IDLE_ID
            return self._a("recover-left" if r.toppled == "left" else "recover-right")
        if w.arm_busy():
            return self._a(w.primitives.names[w.arm_index])  # let a recovery or delivery finish
        distance = w.front_distance_cm()
        if w.delivered or self._backing:
            self._backing = True
            return self._a("middle", move=-1) if distance < w.params.backed_away_cm + 10 else IDLE_ID
        speed = (r.v_left + r.v_right) / 2 * w.params.max_speed_m_s * 100
        yaw_rate = (r.v_right - r.v_left) / 2 * w.params.turn_rate_deg_s
        err = self.heading_deg() - self.heading_target_deg()
        err_ahead = err + yaw_rate * lookahead_s
        region = self._arm_region(speed / 100 * lookahead_s)
        climbing = self._on_obstacle()
        if distance - speed * lookahead_s <= o.stop_at_cm + 1.0 or distance < w.params.deliver_within_cm - 1.0:
            # The door comes first: stop, creep closer if still too far, then deliver.
            if r.v_left or r.v_right:
                return IDLE_ID
            if distance >= w.params.deliver_within_cm - 1.0:
                return self._a("middle", move=1)
            return self._a("deliver")
        if o.steering and not climbing and distance > 5:
            turning = self._current % 9 in (1, 7)
            if turning:
                # Keep turning while the heading, judged ahead, is still short of the target; never
                # reverse straight from one turn into the other.
                direction = 1 if self._current % 9 == 7 else -1
                if err_ahead * direction > o.steer_stop_deg:
                    return self._current
            elif abs(err_ahead) > o.steer_start_deg:
                return self._a("middle", steer=1 if err_ahead > 0 else -1)
        if region is not None and o.arm:
            if not w.arm_at_back():
                return self._a("back")
            return self._a("back", move=1)
        return self._a("middle", move=1)

    def _front_x(self) -> float:
        """The foremost point of the tracks (a corner, when the robot is not square on)."""
        r, p = self.world.robot, self.world.params
        yaw = math.radians(r.yaw_deg)
        return r.x + p.track_length_m / 2 * math.cos(yaw) + p.track_gauge_m / 2 * abs(math.sin(yaw))

    def _arm_region(self, ahead_m: float = 0.0) -> tuple[float, float] | None:
        front = self._front_x()
        rear = self.world.robot.x - self.world.params.track_length_m / 2
        for i, (start, end, until_rear) in enumerate(self._arm_regions):
            done = rear > end + 0.03 if until_rear else front > end + 0.04
            if done:
                self._engaged.discard(i)
                continue
            # The operator drives up until the robot meets the edge (a large obstacle stops it
            # and lifts its nose; a stair's first step tilts it), so the IMU shows why the arm
            # goes back, then braces the arm before the next step would tip it over. Once
            # engaged, an obstacle stays engaged until the robot is over it.
            touch = 0.02 if until_rear else 0.0
            near = front + 0.1 >= start
            if i in self._engaged or front + max(0.0, ahead_m) >= start + touch or (near and self.world.blocked):
                self._engaged.add(i)
                return (start, end)
        return None

    def _on_obstacle(self) -> bool:
        """Some of the robot is over a large obstacle or a stair's ascent: no turning there."""
        front = self._front_x()
        rear = self.world.robot.x - self.world.params.track_length_m / 2
        return any(front > start and rear <= end + 0.03 for start, end, _ in self._arm_regions)


def _arm_regions(world: SimWorld) -> list[tuple[float, float, bool]]:
    """Spans the robot needs the arm at back for, and whether the arm must stay back until the
    rear is past (a stair: the pitch stays steep all the way up) or only until the front is over
    (a large obstacle: once the nose is over, the robot tips forwards, not back)."""
    regions = []
    for f in world.course.features:
        if f.kind == "large":
            near = [b for b in world.course.blocks
                    if abs(b.height * 100 - f.height_cm) < 1e-6 and b.xmin <= f.x_m + f.length_cm / 100 + 0.3
                    and b.xmax >= f.x_m - 0.3]
            lo = min((b.xmin for b in near), default=f.x_m)
            hi = max((b.xmax for b in near), default=f.end_m())
            regions.append((lo, hi, False))
        elif f.kind == "stair":
            # Only the ascent needs the arm; the way down does not.
            regions.append((f.x_m, f.end_m() + 0.05, True))
    return regions


def drive_with_expert(world: SimWorld, expert: ScriptedExpert, tick_hz: float = 10.0) -> str:
    """The expert's hands straight on the world, no daemon in between: a quick check that a
    course can be done. Lockstep runs through the controller are :mod:`trackd.sim.lockstep`'s."""
    from trackd.model.actions import Action

    dt = 1.0 / tick_hz
    while world.outcome is None:
        action = Action.from_id(expert.act())
        world.set_motors(*action.motors())
        world.set_arm(action.arm)
        world.advance(dt)
    return world.outcome
