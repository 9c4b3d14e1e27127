"""People made of capsules, posed kinematically by scripted motions.

A `Person` is ten capsules (torso, head, upper arms, forearms with the hand, thighs, shanks) whose
pose is a pure function of time: `Person.capsules_at(t)` -> world segments (a, b) and radii.
Motions are built from a timeline of root segments (stand, turn on the spot, walk along a
straight line, forwards or backwards) plus hand reaches; every transition follows a
minimum-jerk profile, so positions and velocities are continuous.

Body frame: x forward, y left, z up, origin on the floor under the pelvis. World frame: the
arm's base frame (z up); the person stands on the floor at z = floor_z.

Speeds stay within what people do near robots (the figures ISO/TS 15066 and ISO 13855 work
with): the body walks at no more than 1.6 m/s and no body point, hands and feet included, moves
faster than 2 m/s. Gait swing shrinks at fast walking speeds to respect the second bound.

Scenarios (`people_from_config`): ``paper`` (METHOD.md section 8: enters the shared space at
about 10 s, reaches toward the arm's elbow, hand closest at about 28 s, gone by 30 s),
``reach`` (repeated reaches into the workspace), ``walk`` (a walk across it) and ``random``
(seeded random walks and reaches for benchmark campaigns).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from mvee_avoidance.sim.config import _Section, _vector

PART_NAMES = ('torso', 'head', 'upper_arm_left', 'forearm_left', 'upper_arm_right', 'forearm_right',
              'thigh_left', 'shank_left', 'thigh_right', 'shank_right')
ARMS = ('left', 'right')
#: Speed limits the scripts are built to respect (m/s).
MAX_WALK_SPEED = 1.6
MAX_POINT_SPEED = 2.0
#: Distinct person colours (RGBA), none of them the arm's grey or orange.
PERSON_COLORS = ((0.25, 0.45, 0.85, 1.0), (0.2, 0.7, 0.35, 1.0), (0.75, 0.3, 0.7, 1.0),
                 (0.85, 0.75, 0.2, 1.0), (0.3, 0.75, 0.8, 1.0))


@dataclass(frozen=True)
class BodyDimensions:
    """Segment lengths and capsule radii of an adult, metres (default: 1.75 m stature).

    Proportions follow common anthropometric tables (hip height ~0.53, shoulder height ~0.82,
    upper arm ~0.17, forearm + hand to the palm ~0.19 of stature); radii are those of capsules
    that enclose the limbs of a medium build.
    """

    hip_height: float = 0.94
    hip_half_width: float = 0.09
    thigh_length: float = 0.44
    shank_length: float = 0.43
    torso_bottom: float = 0.98
    torso_top: float = 1.36
    shoulder_height: float = 1.42
    shoulder_half_width: float = 0.19
    upper_arm_length: float = 0.30
    forearm_length: float = 0.34       # elbow to the centre of the palm
    head_bottom: float = 1.52
    head_top: float = 1.66
    torso_radius: float = 0.16
    head_radius: float = 0.095
    upper_arm_radius: float = 0.05
    forearm_radius: float = 0.04
    thigh_radius: float = 0.075
    shank_radius: float = 0.055
    stride_length: float = 1.3         # one full gait cycle (two steps) at normal speed

    @classmethod
    def adult(cls, height: float = 1.75) -> 'BodyDimensions':
        """Dimensions scaled uniformly to a stature `height` (m, 1.2 .. 2.2)."""
        if not 1.2 <= height <= 2.2:
            raise ValueError(f'body height must be in [1.2, 2.2] m, got {height}')
        scale = height / 1.75
        base = cls()
        return cls(**{name: getattr(base, name) * scale for name in base.__dataclass_fields__})

    @property
    def radii(self) -> np.ndarray:
        """Capsule radius of each part in PART_NAMES order, shape (10,), metres."""
        return np.array([self.torso_radius, self.head_radius,
                         self.upper_arm_radius, self.forearm_radius,
                         self.upper_arm_radius, self.forearm_radius,
                         self.thigh_radius, self.shank_radius, self.thigh_radius, self.shank_radius])

    @property
    def lengths(self) -> np.ndarray:
        """Segment length of each part in PART_NAMES order, shape (10,), metres."""
        return np.array([self.torso_top - self.torso_bottom, self.head_top - self.head_bottom,
                         self.upper_arm_length, self.forearm_length,
                         self.upper_arm_length, self.forearm_length,
                         self.thigh_length, self.shank_length, self.thigh_length, self.shank_length])

    @property
    def arm_length(self) -> float:
        """Shoulder to palm, fully stretched (m)."""
        return self.upper_arm_length + self.forearm_length

    @property
    def leg_length(self) -> float:
        return self.thigh_length + self.shank_length


def _norm(v) -> float:
    """Euclidean norm of a 3-tuple, as numpy.linalg.norm computes it (sqrt of numpy's dot)."""
    v = np.array(v)
    return math.sqrt(v.dot(v))


class Capsules(NamedTuple):
    """World capsules: axis endpoints a, b (N, 3) and radius (N,), metres."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray


def min_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk progress s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and ds/dtau, tau clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    tau2 = tau * tau
    return tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2), 30.0 * tau2 * (1.0 - tau) ** 2


def _inverse_min_jerk(s: float) -> float:
    """tau in [0, 1] with min_jerk(tau) = s (bisection; s is monotone in tau)."""
    low, high = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (low + high)
        if min_jerk(mid)[0] < s:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Motion scripts
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _RootSegment:
    """The pelvis ground point and heading over [t0, t1]: a stand, a turn or a straight walk."""

    t0: float
    t1: float
    p0: tuple
    p1: tuple
    yaw0: float
    yaw1: float
    distance0: float     # path length walked before this segment (drives the gait phase)
    peak_speed: float = 0.0


@dataclass(frozen=True)
class Reach:
    """One hand reach: rest -> target over [t_start, t_arrive], held until t_leave, back by t_back."""

    arm: str
    target: tuple        # world point the palm centre goes to, metres
    t_start: float
    t_arrive: float
    t_leave: float
    t_back: float

    def weight(self, t: float) -> float:
        """0 at rest, 1 at the target, minimum-jerk in between."""
        if t <= self.t_start or t >= self.t_back:
            return 0.0
        if t < self.t_arrive:
            return min_jerk((t - self.t_start) / (self.t_arrive - self.t_start))[0]
        if t <= self.t_leave:
            return 1.0
        return 1.0 - min_jerk((t - self.t_leave) / (self.t_back - self.t_leave))[0]


@dataclass(frozen=True)
class MotionScript:
    """A person's whole motion: root segments (sorted, contiguous) and reaches.

    `events` names instants of the scenario (for instance 'enter', 'closest', 'gone').
    """

    start: tuple
    start_yaw: float
    segments: tuple
    reaches: tuple
    events: dict = field(default_factory=dict)
    _starts: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, '_starts', tuple(s.t0 for s in self.segments))

    @property
    def end_time(self) -> float:
        """When the last scripted movement ends (the person stands still afterwards)."""
        times = [s.t1 for s in self.segments] + [r.t_back for r in self.reaches]
        return max(times) if times else 0.0

    def root(self, t: float) -> tuple:
        """Root state at time t.

        Returns
        -------
        x, y : float
            Pelvis ground point, metres.
        yaw : float
            Heading, radians.
        distance : float
            Total path length walked so far (m); drives the gait phase.
        along, length, peak_speed : float
            Distance walked in the current walk (m), that walk's length (m) and peak speed
            (m/s); zeros when standing or turning.
        """
        index = bisect.bisect_right(self._starts, t) - 1
        if index < 0:
            return self.start[0], self.start[1], self.start_yaw, 0.0, 0.0, 0.0, 0.0
        seg = self.segments[index]
        duration = seg.t1 - seg.t0
        s = min_jerk((t - seg.t0) / duration)[0] if duration > 0 and t < seg.t1 else 1.0
        dx, dy = seg.p1[0] - seg.p0[0], seg.p1[1] - seg.p0[1]
        length = math.hypot(dx, dy)
        x, y = seg.p0[0] + s * dx, seg.p0[1] + s * dy
        yaw = seg.yaw0 + s * _wrap(seg.yaw1 - seg.yaw0)
        walking = length > 0 and s < 1.0
        return (x, y, yaw, seg.distance0 + s * length, s * length if walking else 0.0,
                length if walking else 0.0, seg.peak_speed if walking else 0.0)


class ScriptBuilder:
    """Builds a MotionScript step by step, keeping every transition within the speed limits.

    Parameters
    ----------
    start : array_like, shape (2,)
        Pelvis ground point (x, y) at time 0, metres.
    yaw : float
        Heading at time 0 (rad; 0 = facing world +x).
    max_turn_rate : float
        Peak yaw rate of on-the-spot turns (rad/s).
    """

    def __init__(self, start, yaw: float = 0.0, max_turn_rate: float = 2.0):
        self._start = tuple(_vector(list(np.asarray(start, dtype=float)), 2, 'start'))
        self._xy = self._start
        self._start_yaw = float(yaw)
        self._yaw = float(yaw)
        self._t = 0.0
        self._distance = 0.0
        self._segments = []
        self._reaches = []
        self._events = {}
        self._turn_rate = float(max_turn_rate)

    @property
    def time(self) -> float:
        return self._t

    @property
    def position(self) -> tuple:
        return self._xy

    @property
    def yaw(self) -> float:
        return self._yaw

    def hold_until(self, t: float) -> 'ScriptBuilder':
        """Stand still until time t (no-op when t is not later than now)."""
        self._t = max(self._t, float(t))
        return self

    def hold(self, duration: float) -> 'ScriptBuilder':
        return self.hold_until(self._t + max(0.0, float(duration)))

    def turn_to(self, yaw: float) -> 'ScriptBuilder':
        """Turn on the spot to heading `yaw` at no more than the peak turn rate."""
        delta = _wrap(float(yaw) - self._yaw)
        if abs(delta) < 1e-9:
            return self
        duration = max(0.4, 1.875 * abs(delta) / self._turn_rate)
        self._segments.append(_RootSegment(self._t, self._t + duration, self._xy, self._xy,
                                           self._yaw, self._yaw + delta, self._distance))
        self._t += duration
        self._yaw = self._yaw + delta
        return self

    def face(self, point) -> 'ScriptBuilder':
        """Turn on the spot to face a world point (x, y[, z])."""
        dx, dy = float(point[0]) - self._xy[0], float(point[1]) - self._xy[1]
        if math.hypot(dx, dy) < 1e-9:
            return self
        return self.turn_to(math.atan2(dy, dx))

    def walk_to(self, xy, peak_speed: float, backwards: bool = False) -> 'ScriptBuilder':
        """Turn to the path (facing along it, or away from it when walking backwards), then walk.

        The walk follows a minimum-jerk profile: its duration is 1.875 * length / peak_speed.
        """
        xy = tuple(float(v) for v in xy)
        if not 0.0 < peak_speed <= MAX_WALK_SPEED:
            raise ValueError(f'walking speed must be in (0, {MAX_WALK_SPEED}] m/s, got {peak_speed}')
        dx, dy = xy[0] - self._xy[0], xy[1] - self._xy[1]
        length = math.hypot(dx, dy)
        if length < 1e-9:
            return self
        heading = math.atan2(dy, dx) + (math.pi if backwards else 0.0)
        self.turn_to(heading)
        duration = 1.875 * length / peak_speed
        self._segments.append(_RootSegment(self._t, self._t + duration, self._xy, xy,
                                           self._yaw, self._yaw, self._distance, float(peak_speed)))
        self._t += duration
        self._distance += length
        self._xy = xy
        return self

    def walk_segment(self, xy, t_start: float, duration: float) -> 'ScriptBuilder':
        """A walk with given timing, keeping the current heading (the caller checks the speed)."""
        self.hold_until(t_start)
        xy = tuple(float(v) for v in xy)
        length = math.hypot(xy[0] - self._xy[0], xy[1] - self._xy[1])
        peak_speed = 1.875 * length / duration
        if peak_speed > MAX_WALK_SPEED + 1e-9:
            raise ValueError(f'walk of {length:.3f} m in {duration:.3f} s exceeds {MAX_WALK_SPEED} m/s')
        self._segments.append(_RootSegment(self._t, self._t + duration, self._xy, xy,
                                           self._yaw, self._yaw, self._distance, peak_speed))
        self._t += duration
        self._distance += length
        self._xy = xy
        return self

    def reach(self, arm: str, target, t_start: float, t_arrive: float, t_leave: float,
              t_back: float) -> 'ScriptBuilder':
        """Add a hand reach (times absolute; the body should stand still meanwhile)."""
        if arm not in ARMS:
            raise ValueError(f'reach arm must be one of {ARMS}, got {arm!r}')
        if not t_start < t_arrive <= t_leave < t_back:
            raise ValueError(f'reach times must satisfy t_start < t_arrive <= t_leave < t_back, got '
                             f'{(t_start, t_arrive, t_leave, t_back)}')
        target = tuple(_vector(list(np.asarray(target, dtype=float)), 3, 'reach target'))
        for other in self._reaches:
            if other.arm == arm and t_start < other.t_back and other.t_start < t_back:
                raise ValueError('reaches of one arm must not overlap in time')
        self._reaches.append(Reach(arm, target, float(t_start), float(t_arrive), float(t_leave),
                                   float(t_back)))
        return self

    def event(self, name: str, t: float) -> 'ScriptBuilder':
        self._events[name] = float(t)
        return self

    def build(self) -> MotionScript:
        return MotionScript(self._start, self._start_yaw, tuple(self._segments),
                            tuple(sorted(self._reaches, key=lambda r: r.t_start)), dict(self._events))


# --------------------------------------------------------------------------------------------
# The person
# --------------------------------------------------------------------------------------------

class Person:
    """A kinematic person: body dimensions + motion script, posed as a pure function of time.

    Parameters
    ----------
    script : MotionScript
    body : BodyDimensions, optional
    floor_z : float
        Height of the floor the person stands on (world frame, m).
    name : str
    color : tuple of 4 floats
        RGBA used when the person is drawn.
    """

    def __init__(self, script: MotionScript, body: BodyDimensions | None = None,
                 floor_z: float = -0.75, name: str = 'person', color=PERSON_COLORS[0]):
        self.script = script
        self.body = body if body is not None else BodyDimensions.adult()
        self.floor_z = float(floor_z)
        self.name = name
        self.color = tuple(float(c) for c in color)
        self._radii = self.body.radii
        self._radii.flags.writeable = False
        self._arm_reaches = {arm: [r for r in script.reaches if r.arm == arm] for arm in ARMS}

    part_names = PART_NAMES

    @property
    def radii(self) -> np.ndarray:
        """(10,) capsule radii, metres, PART_NAMES order."""
        return self._radii

    # -- gait -------------------------------------------------------------------------------
    def _gait_excursion(self, along: float, length: float, peak_speed: float) -> float:
        """Foot excursion amplitude (m) at distance `along` into a walk of `length` metres.

        The feet swing sinusoidally about the hips as a function of the distance walked,
        x_foot = e(s) sin(2 pi s / stride), so a foot moves at v (1 + dx_foot/ds) and its speed
        is bounded by the walk's peak speed v_p times (1 + e (2 pi / stride) + max |de/ds|).
        The envelope e(s) rises and falls smoothly over the first and last `ramp` metres and
        its plateau is the natural stride / 4 unless that bound would exceed 1.8 m/s (from
        about 0.5 m/s on the swing shrinks, so that no body point passes 2 m/s; real swinging
        feet, and hands in fast walking, move faster than that).
        """
        if length <= 0.0 or peak_speed <= 0.0:
            return 0.0
        stride = self.body.stride_length
        ramp = min(0.5, 0.35 * length)
        natural = 0.25 * stride
        capped = (1.8 / peak_speed - 1.0) / (2.0 * math.pi / stride + 1.5 / ramp)
        plateau = max(0.0, min(natural, capped))
        x = min(along, length - along) / ramp
        envelope = 1.0 if x >= 1.0 else x * x * (3.0 - 2.0 * x)
        return plateau * envelope

    # -- pose -------------------------------------------------------------------------------
    def _reach_state(self, arm: str, t: float):
        for reach in self._arm_reaches[arm]:
            if reach.t_start < t < reach.t_back:
                return reach.weight(t), reach.target
        return 0.0, None

    def _arm_points(self, side: float, shoulder: tuple, swing: float, weight: float, target_body) -> tuple:
        """Elbow and palm positions (body frame, 3-tuples) by two-link IK with the elbow back-out-down.

        On Python floats (numpy's per-call overhead dominates on 3-vectors); the dot products
        stay numpy's, so the results are those of the same formulas on arrays, bit for bit.
        """
        body = self.body
        l1, l2 = body.upper_arm_length, body.forearm_length
        scale = body.arm_length / 0.64
        rest_x, rest_y, rest_z = 0.10 * scale, side * 0.03 * scale, -0.61 * scale
        c, s = math.cos(swing), math.sin(swing)
        rest_x, rest_z = c * rest_x - s * rest_z, s * rest_x + c * rest_z
        sx, sy, sz = shoulder
        hand = (sx + rest_x, sy + rest_y, sz + rest_z)
        if weight > 0.0:
            keep = 1.0 - weight
            hand = (keep * hand[0] + weight * target_body[0], keep * hand[1] + weight * target_body[1],
                    keep * hand[2] + weight * target_body[2])
        reach = (hand[0] - sx, hand[1] - sy, hand[2] - sz)
        distance = _norm(reach)
        limit_high = (l1 + l2) * (1.0 - 1e-6)
        limit_low = abs(l1 - l2) + 1e-6
        if distance > limit_high or distance < limit_low:
            clamped = min(max(distance, limit_low), limit_high)
            factor = clamped / max(distance, 1e-12)
            reach = (reach[0] * factor, reach[1] * factor, reach[2] * factor)
            hand = (sx + reach[0], sy + reach[1], sz + reach[2])
            distance = clamped
        ax, ay, az = reach[0] / distance, reach[1] / distance, reach[2] / distance
        pole = (-0.6, side * 0.5, -1.0)
        along = float(np.dot(pole, (ax, ay, az)))
        perpendicular = (pole[0] - along * ax, pole[1] - along * ay, pole[2] - along * az)
        norm = _norm(perpendicular)
        if norm < 1e-9:  # reach along the pole: any perpendicular works
            perpendicular = tuple(np.cross((ax, ay, az), (0.0, 1.0, 0.0)).tolist())
            norm = _norm(perpendicular)
        px, py, pz = perpendicular[0] / norm, perpendicular[1] / norm, perpendicular[2] / norm
        cos_a = (l1 * l1 + distance * distance - l2 * l2) / (2.0 * l1 * distance)
        cos_a = min(1.0, max(-1.0, cos_a))
        sin_a = math.sqrt(1.0 - cos_a * cos_a)
        elbow = (sx + l1 * (cos_a * ax + sin_a * px), sy + l1 * (cos_a * ay + sin_a * py),
                 sz + l1 * (cos_a * az + sin_a * pz))
        return elbow, hand

    def capsules_at(self, t: float) -> Capsules:
        """The ten capsules at time t (s): world endpoints a, b (10, 3) and radii (10,).

        A pure function of t: the same t always gives the same capsules.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f'time must be finite, got {t}')
        body = self.body
        x, y, yaw, distance, along, length, peak_speed = self.script.root(t)
        phase = 2.0 * math.pi * distance / body.stride_length
        excursion = self._gait_excursion(along, length, peak_speed)
        swing_leg = math.asin(min(0.9, excursion / body.leg_length)) * math.sin(phase)
        swing_arm = -0.6 * swing_leg  # arms swing opposite to the leg on their side

        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        a = [(0.0, 0.0, body.torso_bottom), (0.0, 0.0, body.head_bottom)] + [None] * 8
        b = [(0.0, 0.0, body.torso_top), (0.0, 0.0, body.head_top)] + [None] * 8
        for index, (arm, side, leg_sign) in enumerate((('left', 1.0, 1.0), ('right', -1.0, -1.0))):
            shoulder = (0.0, side * body.shoulder_half_width, body.shoulder_height)
            weight, target = self._reach_state(arm, t)
            target_body = None
            if target is not None:
                dx, dy = target[0] - x, target[1] - y
                target_body = (cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy, target[2] - self.floor_z)
            elbow, hand = self._arm_points(side, shoulder, leg_sign * swing_arm, weight, target_body)
            a[2 + 2 * index], b[2 + 2 * index] = shoulder, elbow
            a[3 + 2 * index], b[3 + 2 * index] = elbow, hand
            theta = leg_sign * swing_leg
            leg_x, leg_z = math.sin(theta), -math.cos(theta)      # the leg's direction (x, 0, z)
            thigh, shank = body.thigh_length, body.shank_length
            hip = (0.0, side * body.hip_half_width, body.hip_height)
            knee = (hip[0] + thigh * leg_x, hip[1], hip[2] + thigh * leg_z)
            a[6 + 2 * index], b[6 + 2 * index] = hip, knee
            a[7 + 2 * index] = knee
            b[7 + 2 * index] = (knee[0] + shank * leg_x, knee[1], knee[2] + shank * leg_z)
        rotation = np.array([[cos_yaw, -sin_yaw, 0.0], [sin_yaw, cos_yaw, 0.0], [0.0, 0.0, 1.0]])
        offset = np.array([x, y, self.floor_z])
        return Capsules(np.array(a) @ rotation.T + offset, np.array(b) @ rotation.T + offset, self._radii.copy())

    def capsule_velocities_at(self, t: float, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Velocities of the capsule endpoints (10, 3) each, m/s, by central differences (step h)."""
        after = self.capsules_at(t + h)
        before = self.capsules_at(t - h)
        return (after.a - before.a) / (2.0 * h), (after.b - before.b) / (2.0 * h)

    def pelvis_at(self, t: float) -> np.ndarray:
        """Pelvis ground point (x, y) at time t, metres."""
        x, y = self.script.root(float(t))[:2]
        return np.array([x, y])


# --------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------

def _unit2(value, name: str) -> np.ndarray:
    vector = np.asarray(value, dtype=float)
    norm = float(np.linalg.norm(vector))
    if norm < 1e-9:
        raise ValueError(f'{name} must be a non-zero horizontal direction, got {list(value)}')
    return vector / norm


def stand_point_for_reach(target, approach_direction, arm: str, body: BodyDimensions,
                          floor_z: float, extension: float) -> tuple[np.ndarray, float]:
    """Where to stand (pelvis ground point) and which way to face to put a hand on `target`.

    The person faces the target from `approach_direction` (horizontal, pointing from the target
    toward the person) with the reaching shoulder's distance to the target equal to
    `extension` times the arm length.

    Returns
    -------
    stand : numpy.ndarray, shape (2,)
    yaw : float
    """
    target = np.asarray(target, dtype=float)
    direction = _unit2(approach_direction, 'approach_direction')
    reach = extension * body.arm_length
    height = target[2] - (floor_z + body.shoulder_height)
    if abs(height) >= reach:
        raise ValueError(f'reach target {target.tolist()} is {abs(height):.3f} m above/below the '
                         f'shoulder, beyond a reach of {reach:.3f} m')
    horizontal = math.sqrt(reach * reach - height * height)
    shoulder_xy = target[:2] + horizontal * direction
    yaw = math.atan2(-direction[1], -direction[0])
    side = 1.0 if arm == 'left' else -1.0
    left_axis = np.array([-math.sin(yaw), math.cos(yaw)])
    return shoulder_xy - side * body.shoulder_half_width * left_axis, yaw


def _radial_crossing(point: np.ndarray, direction: np.ndarray, radius: float) -> float:
    """Distance r >= 0 along `direction` from `point` where |point + r direction| = radius."""
    pd = float(point @ direction)
    disc = pd * pd - float(point @ point) + radius * radius
    if disc < 0:
        raise ValueError('the path never reaches the requested radius')
    return -pd + math.sqrt(disc)


#: How far the body reaches horizontally beyond the pelvis axis: toward the front while walking
#: (swinging hand) and in any direction (shoulders, arms at rest), metres at 1.75 m stature.
_FRONT_MARGIN = 0.30
_ANY_MARGIN = 0.36


@dataclass(frozen=True)
class PaperParameters:
    reach_target: tuple
    approach_direction: tuple
    reach_arm: str
    t_enter: float
    t_closest: float
    t_gone: float
    walk_distance: float
    walk_speed: float
    reach_duration: float
    withdraw_duration: float
    leave_speed: float
    reach_extension: float


@dataclass(frozen=True)
class ReachParameters:
    reach_target: tuple
    approach_direction: tuple
    reach_arm: str
    t_start: float
    reach_duration: float
    hold_duration: float
    withdraw_duration: float
    pause_duration: float
    repetitions: int
    reach_extension: float


@dataclass(frozen=True)
class WalkParameters:
    start: tuple
    end: tuple
    t_start: float
    walk_speed: float


@dataclass(frozen=True)
class RandomParameters:
    people: int
    duration: float
    region_radius: tuple
    walk_speed: tuple
    pause_duration: tuple
    reach_probability: float
    reach_box: tuple
    reach_duration: tuple
    hold_duration: tuple


def _interval(s: _Section, key: str, low: float, high: float) -> tuple:
    values = s.vector(key, 2, low, high)
    if values[0] > values[1]:
        raise ValueError(f'sim config: {s.where}.{key} must be [min, max] with min <= max, got {list(values)}')
    return values


def parse_paper(data: dict) -> PaperParameters:
    s = _Section(data, 'scenario.paper')
    p = PaperParameters(
        reach_target=s.vector('reach_target', 3, -10.0, 10.0),
        approach_direction=s.vector('approach_direction', 2, -1e3, 1e3),
        reach_arm=s.text('reach_arm', ARMS),
        t_enter=s.number('t_enter', 0.0, 1e6),
        t_closest=s.number('t_closest', 0.0, 1e6),
        t_gone=s.number('t_gone', 0.0, 1e6),
        walk_distance=s.number('walk_distance', 0.5, 50.0),
        walk_speed=s.number('walk_speed', 0.1, MAX_WALK_SPEED),
        reach_duration=s.number('reach_duration', 0.3, 1e3),
        withdraw_duration=s.number('withdraw_duration', 0.3, 1e3),
        leave_speed=s.number('leave_speed', 0.1, MAX_WALK_SPEED),
        reach_extension=s.number('reach_extension', 0.3, 0.99),
    )
    s.finish()
    _unit2(p.approach_direction, 'scenario.paper.approach_direction')
    if not p.t_enter < p.t_closest - p.reach_duration:
        raise ValueError('sim config: scenario.paper needs t_enter < t_closest - reach_duration')
    if not p.t_gone > p.t_closest:
        raise ValueError('sim config: scenario.paper needs t_gone > t_closest')
    return p


def parse_reach(data: dict) -> ReachParameters:
    s = _Section(data, 'scenario.reach')
    p = ReachParameters(
        reach_target=s.vector('reach_target', 3, -10.0, 10.0),
        approach_direction=s.vector('approach_direction', 2, -1e3, 1e3),
        reach_arm=s.text('reach_arm', ARMS),
        t_start=s.number('t_start', 0.0, 1e6),
        reach_duration=s.number('reach_duration', 0.4, 1e3),
        hold_duration=s.number('hold_duration', 0.0, 1e3),
        withdraw_duration=s.number('withdraw_duration', 0.4, 1e3),
        pause_duration=s.number('pause_duration', 0.0, 1e3),
        repetitions=s.integer('repetitions', 1, 100000),
        reach_extension=s.number('reach_extension', 0.3, 0.99),
    )
    s.finish()
    _unit2(p.approach_direction, 'scenario.reach.approach_direction')
    return p


def parse_walk(data: dict) -> WalkParameters:
    s = _Section(data, 'scenario.walk')
    p = WalkParameters(start=s.vector('start', 2, -100.0, 100.0), end=s.vector('end', 2, -100.0, 100.0),
                       t_start=s.number('t_start', 0.0, 1e6),
                       walk_speed=s.number('walk_speed', 0.1, MAX_WALK_SPEED))
    s.finish()
    if math.dist(p.start, p.end) < 0.1:
        raise ValueError('sim config: scenario.walk start and end must be at least 0.1 m apart')
    return p


def parse_random(data: dict) -> RandomParameters:
    s = _Section(data, 'scenario.random')
    box = s.raw('reach_box')
    if not isinstance(box, list) or len(box) != 2:
        raise ValueError(f'sim config: scenario.random.reach_box must be [[x, y, z], [x, y, z]], got {box!r}')
    low = _vector(box[0], 3, 'scenario.random.reach_box[0]')
    high = _vector(box[1], 3, 'scenario.random.reach_box[1]')
    if any(lo >= hi for lo, hi in zip(low, high)):
        raise ValueError('sim config: scenario.random.reach_box must have min < max on every axis')
    p = RandomParameters(
        people=s.integer('people', 1, 20),
        duration=s.number('duration', 1.0, 1e6),
        region_radius=_interval(s, 'region_radius', 0.3, 50.0),
        walk_speed=_interval(s, 'walk_speed', 0.1, MAX_WALK_SPEED),
        pause_duration=_interval(s, 'pause_duration', 0.0, 1e3),
        reach_probability=s.number('reach_probability', 0.0, 1.0),
        reach_box=(low, high),
        reach_duration=_interval(s, 'reach_duration', 0.5, 1e3),
        hold_duration=_interval(s, 'hold_duration', 0.0, 1e3),
    )
    s.finish()
    return p


def paper_person(params: PaperParameters, floor_z: float, shared_space_radius: float,
                 body: BodyDimensions | None = None, name: str = 'paper', color=PERSON_COLORS[0]) -> Person:
    """METHOD.md section 8: walk in (entering the shared space at t_enter), reach the hand to the
    target (the elbow of the arm's goal posture) arriving at t_closest, withdraw, step back out of
    the shared space by t_gone, turn round and walk away."""
    body = body or BodyDimensions.adult()
    scale = body.shoulder_height / 1.42
    direction = _unit2(params.approach_direction, 'approach_direction')
    stand, yaw = stand_point_for_reach(params.reach_target, direction, params.reach_arm, body,
                                       floor_z, params.reach_extension)
    if np.linalg.norm(stand) - _ANY_MARGIN * scale >= shared_space_radius:
        raise ValueError('paper scenario: the reach stand point lies outside the shared space')
    # Walk in along the approach direction, timed so the body front crosses the boundary at t_enter.
    start = stand + params.walk_distance * direction
    duration = 1.875 * params.walk_distance / params.walk_speed
    remaining = _radial_crossing(stand, direction, shared_space_radius + _FRONT_MARGIN * scale)
    if remaining >= params.walk_distance:
        raise ValueError('paper scenario: walk_distance too short to start outside the shared space')
    tau = _inverse_min_jerk(1.0 - remaining / params.walk_distance)
    t_walk = params.t_enter - tau * duration
    if t_walk < 0.0:
        raise ValueError(f'paper scenario: the walk would have to start at {t_walk:.2f} s; '
                         'raise t_enter or walk_speed, or shorten walk_distance')
    builder = ScriptBuilder(start, yaw)
    builder.walk_segment(stand, t_walk, duration)
    t_reach = params.t_closest - params.reach_duration
    if t_reach < builder.time:
        raise ValueError(f'paper scenario: the reach must start at {t_reach:.2f} s, before the person '
                         f'arrives at {builder.time:.2f} s')
    t_back = params.t_closest + params.withdraw_duration
    builder.reach(params.reach_arm, params.reach_target, t_reach, params.t_closest, params.t_closest, t_back)
    # Step back out once the withdrawing hand has slowed (three quarters of its travel).
    t_leave = params.t_closest + 0.75 * params.withdraw_duration
    needed = _radial_crossing(stand, direction, shared_space_radius + _ANY_MARGIN * scale)
    best = None
    for extra in np.linspace(0.0, 2.0 * needed, 81):
        length = needed + extra
        walk_time = 1.875 * length / params.leave_speed
        crossing = t_leave + walk_time * _inverse_min_jerk(needed / length)
        if best is None or crossing < best[0]:
            best = (crossing, length, walk_time)
    crossing, length, walk_time = best
    if crossing > params.t_gone:
        raise ValueError(f'paper scenario: at leave_speed {params.leave_speed} m/s the person is out '
                         f'of the shared space only at {crossing:.2f} s, after t_gone {params.t_gone} s')
    builder.walk_segment(stand + length * direction, t_leave, walk_time)
    builder.turn_to(yaw + math.pi)
    builder.walk_to(stand + (length + 2.5) * direction, params.walk_speed)
    builder.event('enter', params.t_enter).event('closest', params.t_closest).event('gone', crossing)
    builder.event('walk_start', t_walk).event('arrive', t_walk + duration)
    return Person(builder.build(), body, floor_z, name, color)


def reach_person(params: ReachParameters, floor_z: float, body: BodyDimensions | None = None,
                 name: str = 'reach', color=PERSON_COLORS[1]) -> Person:
    """Stands at the edge of the workspace and reaches to the target `repetitions` times."""
    body = body or BodyDimensions.adult()
    stand, yaw = stand_point_for_reach(params.reach_target, params.approach_direction, params.reach_arm,
                                       body, floor_z, params.reach_extension)
    builder = ScriptBuilder(stand, yaw)
    period = params.reach_duration + params.hold_duration + params.withdraw_duration + params.pause_duration
    for k in range(params.repetitions):
        t0 = params.t_start + k * period
        t1 = t0 + params.reach_duration
        t2 = t1 + params.hold_duration
        builder.reach(params.reach_arm, params.reach_target, t0, t1, t2, t2 + params.withdraw_duration)
    return Person(builder.build(), body, floor_z, name, color)


def walk_person(params: WalkParameters, floor_z: float, body: BodyDimensions | None = None,
                name: str = 'walk', color=PERSON_COLORS[2]) -> Person:
    """Walks in a straight line from start to end, facing the way it goes."""
    body = body or BodyDimensions.adult()
    start, end = np.asarray(params.start), np.asarray(params.end)
    heading = math.atan2(end[1] - start[1], end[0] - start[0])
    builder = ScriptBuilder(start, heading)
    builder.hold_until(params.t_start)
    builder.walk_to(end, params.walk_speed)
    return Person(builder.build(), body, floor_z, name, color)


def _segment_origin_distance(a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    t = 0.0 if d @ d < 1e-12 else min(1.0, max(0.0, -(a @ d) / (d @ d)))
    return float(np.linalg.norm(a + t * d))


def random_people(params: RandomParameters, seed: int, floor_z: float, body: BodyDimensions | None = None,
                  first_color: int = 3) -> list[Person]:
    """`params.people` people wandering and reaching at random; person i is seeded by (seed, i).

    Every path keeps the pelvis at least region_radius[0] from the arm's axis; reaches go to
    points drawn in reach_box that the person can reach from a stand point in the region.
    """
    body = body or BodyDimensions.adult()
    inner, outer = params.region_radius
    people = []
    for index in range(params.people):
        rng = np.random.default_rng([int(seed), index])

        def random_point():
            radius = math.sqrt(rng.uniform(inner * inner, outer * outer))
            angle = rng.uniform(-math.pi, math.pi)
            return np.array([radius * math.cos(angle), radius * math.sin(angle)])

        builder = ScriptBuilder(random_point(), rng.uniform(-math.pi, math.pi))
        builder.hold(rng.uniform(*params.pause_duration))
        failures = 0
        while builder.time < params.duration:
            here = np.asarray(builder.position)
            if failures >= 50:  # nothing feasible drawn lately: pause, then draw again
                builder.hold(rng.uniform(*params.pause_duration) + 0.5)
                failures = 0
                continue
            if rng.random() < params.reach_probability:
                target = rng.uniform(params.reach_box[0], params.reach_box[1])
                angle = rng.uniform(-math.pi, math.pi)
                arm = ARMS[int(rng.integers(2))]
                try:
                    stand, yaw = stand_point_for_reach(target, (math.cos(angle), math.sin(angle)), arm,
                                                       body, floor_z, rng.uniform(0.6, 0.95))
                except ValueError:
                    failures += 1
                    continue
                if not inner <= np.linalg.norm(stand) <= outer or _segment_origin_distance(here, stand) < inner:
                    failures += 1
                    continue
                builder.walk_to(stand, rng.uniform(*params.walk_speed))
                builder.turn_to(yaw)
                t0 = builder.time + 0.2
                t1 = t0 + rng.uniform(*params.reach_duration)
                t2 = t1 + rng.uniform(*params.hold_duration)
                t3 = t2 + rng.uniform(*params.reach_duration)
                builder.reach(arm, target, t0, t1, t2, t3)
                builder.hold_until(t3 + 0.2)
                failures = 0
            else:
                goal = random_point()
                if _segment_origin_distance(here, goal) < inner:
                    failures += 1
                    continue
                builder.walk_to(goal, rng.uniform(*params.walk_speed))
                failures = 0
            builder.hold(rng.uniform(*params.pause_duration))
        color = PERSON_COLORS[(first_color + index) % len(PERSON_COLORS)]
        people.append(Person(builder.build(), body, floor_z, f'random{index}', color))
    return people


def validate_scenario_parameters(scenario) -> None:
    """Parse every scenario section of a ScenarioConfig (ValueError naming the key if bad)."""
    parse_paper(scenario.paper)
    parse_reach(scenario.reach)
    parse_walk(scenario.walk)
    parse_random(scenario.random)


def people_from_config(scenario, floor_z: float, names=None, seed: int | None = None) -> list[Person]:
    """The people of one or several scenarios.

    Parameters
    ----------
    scenario : mvee_avoidance.sim.config.ScenarioConfig
    floor_z : float
        Floor height (m).
    names : str or sequence of str, optional
        Scenario names (default: scenario.names); each adds its people ('random' adds several).
    seed : int, optional
        Seed for the random motions (default: scenario.seed).
    """
    names = scenario.names if names is None else ((names,) if isinstance(names, str) else tuple(names))
    seed = scenario.seed if seed is None else int(seed)
    body = BodyDimensions.adult(scenario.body_height)
    people = []
    for name in names:
        color = PERSON_COLORS[len(people) % len(PERSON_COLORS)]
        if name == 'paper':
            people.append(paper_person(parse_paper(scenario.paper), floor_z, scenario.shared_space_radius,
                                       body, name=f'paper{len(people)}', color=color))
        elif name == 'reach':
            people.append(reach_person(parse_reach(scenario.reach), floor_z, body,
                                       name=f'reach{len(people)}', color=color))
        elif name == 'walk':
            people.append(walk_person(parse_walk(scenario.walk), floor_z, body,
                                      name=f'walk{len(people)}', color=color))
        elif name == 'random':
            people.extend(random_people(parse_random(scenario.random), seed, floor_z, body,
                                        first_color=len(people)))
        else:
            raise ValueError(f'unknown scenario {name!r}; choose from paper, reach, walk, random')
    return people


def with_time_shift(person: Person, shift: float) -> Person:
    """The same person with its whole motion delayed by `shift` seconds."""
    script = person.script
    segments = tuple(replace(s, t0=s.t0 + shift, t1=s.t1 + shift) for s in script.segments)
    reaches = tuple(replace(r, t_start=r.t_start + shift, t_arrive=r.t_arrive + shift,
                            t_leave=r.t_leave + shift, t_back=r.t_back + shift) for r in script.reaches)
    events = {k: v + shift for k, v in script.events.items()}
    return Person(MotionScript(script.start, script.start_yaw, segments, reaches, events),
                  person.body, person.floor_z, person.name, person.color)
