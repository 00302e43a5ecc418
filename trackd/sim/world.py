"""The simulated world: a tracked robot with an arm on a course, stepped on virtual time.

The physics is kinematic with rules where a rigid-body engine would be slow and no more true to
a toy robot's tracks: skid-steer differential drive; each track's front and rear rest on the
highest terrain under them (pitch and roll come from that); a rise higher than the climb limit
blocks the robot (the limit is higher with the arm braced at ``back``), and a pitch steeper than
the tip limit tips it over backwards (again higher with the arm at ``back``). Topples lay the robot
on its side until the matching recovery primitive has run its whole duration. The run ends with
an :attr:`SimWorld.outcome`: ``"delivered"`` or one of :data:`FAILURES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trackd.model.actions import PrimitiveTable
from trackd.sim.course import START_X_M, Block, Course, Feature
from trackd.sim.sensors import ImuModel, SonarModel

DELIVERED = "delivered"
STALLED = "stalled"
TOPPLED = "toppled"
TIPPED_BACKWARDS = "tipped-backwards"
HIT_WALL = "hit-wall"
LEFT_CORRIDOR = "left-corridor"
TIMEOUT = "timeout"
FAILURES = (STALLED, TOPPLED, TIPPED_BACKWARDS, HIT_WALL, LEFT_CORRIDOR, TIMEOUT)

#: Physics sub-step: 3.3 mm of travel at full speed, fine against 1 cm obstacle features.
MAX_STEP_S = 1.0 / 60.0


@dataclass(frozen=True, slots=True)
class RobotParams:
    track_length_m: float = 0.30
    #: Distance between the tracks' centre lines.
    track_gauge_m: float = 0.18
    half_width_m: float = 0.10
    max_speed_m_s: float = 0.20
    #: Turning in place at full track speed: ~42 deg/s, so 20–90° take 0.5–2.1 s as in the paper.
    turn_rate_deg_s: float = 42.0
    climb_limit_cm: float = 6.5
    climb_limit_arm_back_cm: float = 12.0
    #: Stairs pitch the robot 18–32°; small obstacles (≤ 3.5 cm) no more than 7°.
    tip_limit_deg: float = 16.0
    tip_limit_arm_back_deg: float = 50.0
    #: Pushing against an obstacle this long is a stall.
    stall_s: float = 2.5
    #: Lying on its side this long without a recovery is a failure.
    topple_timeout_s: float = 10.0
    topple_roll_deg: float = 85.0
    #: Delivery counts only this close to the wall; then the robot must back this far away.
    deliver_within_cm: float = 15.0
    backed_away_cm: float = 30.0

    @property
    def turn_gauge_m(self) -> float:
        """Effective gauge of the skid-steer model, from the turn rate in place."""
        return 2 * self.max_speed_m_s / math.radians(self.turn_rate_deg_s)


@dataclass(slots=True)
class RobotState:
    """Privileged ground truth (the scripted expert and the pictures read it; policies don't)."""

    x: float = START_X_M
    y: float = 0.0
    yaw_deg: float = 0.0
    z: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    v_left: float = 0.0
    v_right: float = 0.0
    toppled: str | None = None


class SimWorld:
    """Implements :class:`trackd.sim.mcu.world.WorldPort`, plus outcome and privileged state."""

    def __init__(self, course: Course, seed: int = 0, *, primitives: PrimitiveTable | None = None,
                 params: RobotParams | None = None, imu: ImuModel | None = None,
                 sonar: SonarModel | None = None) -> None:
        self.course = course
        self.seed = seed
        self.params = params or RobotParams()
        self.primitives = primitives or PrimitiveTable.default()
        self.imu = imu or ImuModel(seed=seed)
        self.sonar = sonar or SonarModel(seed=seed)
        self.robot = RobotState()
        self.outcome: str | None = None
        self.outcome_time_s: float | None = None
        self.outcome_reason = ""
        self.delivered_at_s: float | None = None
        self._time = 0.0
        self._names = self.primitives.names
        self._arm = 0
        self._arm_label = self._names[0]
        self._arm_since = 0.0
        self._arm_done = False  # the commanded timed primitive has completed
        self._deliver_ok = False
        self._toppled_since = 0.0
        self._topple_turn = 0.0
        self._turn_pending = 0.0  # radians of a push still to apply
        self._blocked_s = 0.0
        self.blocked = False
        self._triggers = sorted(_triggers(course), key=lambda f: f.x_m)
        self._slips = [f for f in course.features if f.kind == "slip"]
        self._cache_x = math.inf
        self._near: list[Block] = []
        self._mids = (0.0, 0.0)  # terrain under the middle of the left and right tracks
        self._corners = self._contact_heights(self.robot.x, self.robot.y, math.radians(self.robot.yaw_deg))
        self._settle()

    # -- WorldPort -------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self._time

    def set_motors(self, v_left: float, v_right: float) -> None:
        self.robot.v_left = max(-1.0, min(1.0, float(v_left)))
        self.robot.v_right = max(-1.0, min(1.0, float(v_right)))

    def set_arm(self, primitive_index: int) -> None:
        # A new primitive overrides a running one (as the arm controller does); the same one again
        # is a held command, not a restart.
        if primitive_index != self._arm:
            self._arm = int(primitive_index)
            self._arm_label = self._names[self._arm] if 0 <= self._arm < len(self._names) else ""
            self._arm_since = self._time
            self._arm_done = False
            self._deliver_ok = self._arm_name() == "deliver" and self.front_distance_cm() < self.params.deliver_within_cm

    def read_imu(self) -> tuple[float, float, float] | None:
        r = self.robot
        return self.imu.read(r.yaw_deg, r.pitch_deg, r.roll_deg)

    def read_sonar(self) -> float:
        r = self.robot
        if r.toppled:
            return self.sonar.read(math.nan)
        heading = (r.yaw_deg + 180.0) % 360.0 - 180.0  # the wall's normal is yaw 0
        incidence = math.hypot(heading, r.pitch_deg)
        return self.sonar.read(self.sonar.true_range_cm(self.front_distance_cm(), incidence))

    def advance(self, dt: float) -> None:
        if dt <= 0:
            return
        n = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
        h = dt / n
        for _ in range(n):
            self._step(h)

    # -- privileged state ------------------------------------------------------------------------

    def front_distance_cm(self) -> float:
        """Distance from the robot's front (where the sonar sits) to the wall."""
        r = self.robot
        front = r.x + self.params.track_length_m / 2 * math.cos(math.radians(r.yaw_deg))
        return (self.course.wall_x - front) * 100.0

    def arm_at_back(self) -> bool:
        return self._arm_name() == "back" and self._time - self._arm_since >= self.primitives[self._arm].moving_time_s

    @property
    def arm_index(self) -> int:
        return self._arm

    def arm_busy(self) -> bool:
        """A timed primitive (recovery, delivery) is still running."""
        name = self._arm_name()
        return name not in ("middle", "back", "") and not self._arm_done

    @property
    def delivered(self) -> bool:
        return self.delivered_at_s is not None

    def height_at(self, px: float, py: float) -> float:
        return self._height(px, py)

    # -- physics ---------------------------------------------------------------------------------

    def _arm_name(self) -> str:
        return self._arm_label

    def _end(self, outcome: str, reason: str) -> None:
        self.outcome, self.outcome_time_s, self.outcome_reason = outcome, self._time, reason
        self.robot.v_left = self.robot.v_right = 0.0

    def _step(self, h: float) -> None:
        self._time += h
        if self.outcome is not None:
            return
        self.imu.advance(h)
        p, r = self.params, self.robot
        self._update_arm()
        moving = r.v_left != 0.0 or r.v_right != 0.0
        if moving and self._arm_name() == "deliver":
            self._deliver_ok = False
        if r.toppled:
            if self._time - self._toppled_since >= p.topple_timeout_s:
                self._end(TOPPLED, f"lay on its {r.toppled} side for {p.topple_timeout_s:g} s")
            return
        if moving or self._turn_pending:
            self._move(h)
        self._fire_triggers()
        self._check(h, moving)

    def _update_arm(self) -> None:
        if self._arm_done:
            return
        name = self._arm_name()
        if name in ("middle", "back", ""):
            return
        if self._time - self._arm_since < self.primitives[self._arm].duration_s:
            return
        self._arm_done = True
        r = self.robot
        if name in ("recover-left", "recover-right") and r.toppled == name.split("-")[1] \
                and self._toppled_since <= self._arm_since:
            turn = self._topple_turn
            r.toppled = None
            r.yaw_deg += turn
            self._settle()
        elif name == "deliver" and self._deliver_ok and self.delivered_at_s is None:
            self.delivered_at_s = self._time

    def _move(self, h: float) -> None:
        p, r = self.params, self.robot
        slip_l = slip_r = 0.0
        for f in self._slips:
            if f.x_m <= r.x <= f.x_m + f.length_m:
                slip_l = min(0.95, f.slip * (1 - f.bias))
                slip_r = min(0.95, f.slip * (1 + f.bias))
        step = p.max_speed_m_s * h
        dl = r.v_left * step * (1 - slip_l)
        dr = r.v_right * step * (1 - slip_r)
        yaw = math.radians(r.yaw_deg)
        dyaw = (dr - dl) / p.turn_gauge_m
        bite = 0.0
        if self._turn_pending:
            # A push turns the robot at 120 deg/s until it has turned its whole angle.
            bite = math.copysign(min(abs(self._turn_pending), math.radians(120.0) * h), self._turn_pending)
            dyaw += bite
        forward = (dl + dr) / 2
        mid = yaw + dyaw / 2
        nx, ny, nyaw = r.x + forward * math.cos(mid), r.y + forward * math.sin(mid), yaw + dyaw
        corners = self._contact_heights(nx, ny, nyaw)
        limit = (p.climb_limit_arm_back_cm if self.arm_at_back() else p.climb_limit_cm) / 100
        # Driving, the leading ends of the tracks meet the edges (the trailing ends are drawn up
        # by the tracks). Turning in place, any end may sweep into an edge, except onto a block
        # its track already rests on (the track's other end is up there too).
        old = self._corners
        if forward > 1e-12:
            rise = max(corners[0] - old[0], corners[2] - old[2])
        elif forward < -1e-12:
            rise = max(corners[1] - old[1], corners[3] - old[3])
        else:
            mids = self._mids
            rise = max(corners[i] - max(old[i], old[i ^ 1], mids[i // 2]) for i in range(4))
        if rise > limit:
            if not self.blocked and forward > 0:
                # Pushing against the face, the tracks ride up it to the climb limit: the nose
                # lifts (what the IMU feels of a stall), and drops again when the push stops.
                r.pitch_deg = max(r.pitch_deg, math.degrees(math.atan2(limit, p.track_length_m)))
            self.blocked = True
            return
        self.blocked = False
        self._turn_pending -= bite
        r.x, r.y, r.yaw_deg = nx, ny, math.degrees(nyaw)
        self._corners = corners
        self._settle()

    def _near_blocks(self, x: float) -> list[Block]:
        if abs(x - self._cache_x) > 0.1:
            self._cache_x = x
            self._near = [b for b in self.course.blocks if b.xmin <= x + 0.5 and b.xmax >= x - 0.5]
        return self._near

    def _height(self, px: float, py: float) -> float:
        return _height_among(self._near_blocks(px), px, py)

    def _contact_heights(self, x: float, y: float, yaw: float) -> list[float]:
        """Terrain under (front-left, rear-left, front-right, rear-right) track ends."""
        near = self._near_blocks(x)
        if not near:
            return [0.0, 0.0, 0.0, 0.0]
        p = self.params
        c, s = math.cos(yaw), math.sin(yaw)
        ax, ay = c * p.track_length_m / 2, s * p.track_length_m / 2
        gx, gy = -s * p.track_gauge_m / 2, c * p.track_gauge_m / 2
        return [_height_among(near, x + ax + gx, y + ay + gy), _height_among(near, x - ax + gx, y - ay + gy),
                _height_among(near, x + ax - gx, y + ay - gy), _height_among(near, x - ax - gx, y - ay - gy)]

    def _settle(self) -> None:
        """Pitch, roll and height from the terrain under the tracks (each rests on its highest points)."""
        p, r = self.params, self.robot
        if r.toppled:
            return
        yaw = math.radians(r.yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = -s * p.track_gauge_m / 2, c * p.track_gauge_m / 2
        near = self._near_blocks(r.x)
        if not near:
            r.pitch_deg = r.roll_deg = r.z = 0.0
            self._mids = (0.0, 0.0)
            return
        mid_l = _height_among(near, r.x + gx, r.y + gy)
        mid_r = _height_among(near, r.x - gx, r.y - gy)
        self._mids = (mid_l, mid_r)
        fl, rl, fr, rr = self._corners
        front = (max(fl, mid_l) + max(fr, mid_r)) / 2
        rear = (max(rl, mid_l) + max(rr, mid_r)) / 2
        left = (max(fl, mid_l) + max(rl, mid_l)) / 2
        right = (max(fr, mid_r) + max(rr, mid_r)) / 2
        r.pitch_deg = math.degrees(math.atan2(front - rear, p.track_length_m))
        r.roll_deg = math.degrees(math.atan2(left - right, p.track_gauge_m))
        r.z = (front + rear) / 2

    def _fire_triggers(self) -> None:
        r = self.robot
        while self._triggers and r.x >= self._triggers[0].x_m:
            f = self._triggers.pop(0)
            if f.kind == "kick":
                # Only if that track is the one up on the obstacle (the robot may have missed it).
                mid_l, mid_r = self._mids
                if f.side == "both" or (mid_l > mid_r if f.side == "left" else mid_r > mid_l):
                    self._turn_pending += math.radians(f.turn_deg)
            elif f.kind == "push":
                self._turn_pending += math.radians(f.turn_deg)
            elif not r.toppled:
                self._topple(f)

    def _topple(self, f: Feature) -> None:
        r = self.robot
        r.toppled = f.side
        r.roll_deg = -self.params.topple_roll_deg if f.side == "left" else self.params.topple_roll_deg
        r.pitch_deg = 0.0
        self._toppled_since = self._time
        self._topple_turn = f.turn_deg
        self._turn_pending = 0.0

    def _check(self, h: float, moving: bool) -> None:
        p, r = self.params, self.robot
        tip = p.tip_limit_arm_back_deg if self.arm_at_back() else p.tip_limit_deg
        if r.pitch_deg > tip:
            self._end(TIPPED_BACKWARDS, f"pitch {r.pitch_deg:.0f} deg beyond {tip:g} deg at x={r.x:.2f} m")
            return
        if abs(r.y) > self.course.corridor_width_m / 2 - p.half_width_m:
            self._end(LEFT_CORRIDOR, f"y={r.y:+.2f} m at x={r.x:.2f} m")
            return
        front = self.front_distance_cm() - abs(math.sin(math.radians(r.yaw_deg))) * p.track_gauge_m / 2 * 100
        if front <= 0.0:
            self._end(HIT_WALL, f"ran into the wall at heading {r.yaw_deg:+.0f} deg")
            return
        if self.blocked and moving:
            self._blocked_s += h
            if self._blocked_s >= p.stall_s:
                self._end(STALLED, f"blocked for {p.stall_s:g} s at x={r.x:.2f} m")
                return
        else:
            self._blocked_s = 0.0
            if not moving and self.blocked:
                self.blocked = False
                self._settle()
        if self.delivered_at_s is not None and self.front_distance_cm() >= p.backed_away_cm:
            self._end(DELIVERED, f"delivered at t={self.delivered_at_s:.1f} s and backed away")
            return
        if self._time >= self.course.time_limit_s:
            self._end(TIMEOUT, f"no delivery within {self.course.time_limit_s:g} s")


def _height_among(blocks: list[Block], px: float, py: float) -> float:
    best = 0.0
    for b in blocks:
        if b.height > best and b.contains(px, py):
            best = b.height
    return best


#: Heading change when one track climbs an obstacle (it loses travel on the edge), per cm of height.
KICK_DEG_PER_CM = 2.5
#: Heading change when an obstacle lies across at a yaw: one track meets its edge first.
KICK_PER_YAW = 0.25


def _triggers(course: Course) -> list[Feature]:
    """One-shot events along the corridor: pushes, topples, and the heading kicks of obstacles."""
    out = [f for f in course.features if f.kind in ("push", "topple")]
    for f in course.features:
        if f.kind not in ("small", "large"):
            continue
        if f.side == "both":
            kick = KICK_PER_YAW * f.yaw_deg
        else:
            kick = KICK_DEG_PER_CM * f.height_cm * (1 if f.side == "left" else -1)
        if kick:
            out.append(Feature("kick", f.x_m + f.length_cm / 200, turn_deg=kick, side=f.side))
    return out
