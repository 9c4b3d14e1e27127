"""
Motion scripts.

a timeline of root segments (stand, turn on the spot, walk along a straight line, forwards or
backwards) plus hand reaches, every transition on a minimum-jerk profile so that positions and
velocities are continuous; `ScriptBuilder` composes them within the speed limits of
sim/people/body.py.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from mvee_avoidance.sim.config_reader import config_vector
from mvee_avoidance.sim.people.body import ARMS, MAX_WALK_SPEED, wrap_angle, min_jerk

__all__ = ['Reach', 'MotionScript', 'ScriptBuilder']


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
    """
    One hand reach.

    Rest -> target over [t_start, t_arrive], held until t_leave, back by t_back.
    """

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
    """
    A person's whole motion: root segments (sorted, contiguous) and reaches.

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
        """
        Root state at time t.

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
        yaw = seg.yaw0 + s * wrap_angle(seg.yaw1 - seg.yaw0)
        walking = length > 0 and s < 1.0
        return (x, y, yaw, seg.distance0 + s * length, s * length if walking else 0.0,
                length if walking else 0.0, seg.peak_speed if walking else 0.0)


class ScriptBuilder:
    """
    Builds a MotionScript step by step, keeping every transition within the speed limits.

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
        self._start = tuple(config_vector(list(np.asarray(start, dtype=float)), 2, 'start'))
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
        delta = wrap_angle(float(yaw) - self._yaw)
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
        """
        Turn to the path (facing along it, or away from it when walking backwards), then walk.

        The walk follows a minimum-jerk profile: its duration is 1.875 * length / peak_speed.
        """
        xy = tuple(float(v) for v in xy)
        if not 0.0 < peak_speed <= MAX_WALK_SPEED:
            raise ValueError(f'walking speed must be in (0, {MAX_WALK_SPEED}] m/s, got '
                             f'{peak_speed}')
        dx, dy = xy[0] - self._xy[0], xy[1] - self._xy[1]
        length = math.hypot(dx, dy)
        if length < 1e-9:
            return self
        heading = math.atan2(dy, dx) + (math.pi if backwards else 0.0)
        self.turn_to(heading)
        duration = 1.875 * length / peak_speed
        self._segments.append(_RootSegment(self._t, self._t + duration, self._xy, xy,
                                           self._yaw, self._yaw, self._distance,
                                           float(peak_speed)))
        self._t += duration
        self._distance += length
        self._xy = xy
        return self

    def walk_segment(self, xy, t_start: float, duration: float) -> 'ScriptBuilder':
        """
        Return a walk with given timing, keeping the current heading.

        The caller checks the speed.
        """
        self.hold_until(t_start)
        xy = tuple(float(v) for v in xy)
        length = math.hypot(xy[0] - self._xy[0], xy[1] - self._xy[1])
        peak_speed = 1.875 * length / duration
        if peak_speed > MAX_WALK_SPEED + 1e-9:
            raise ValueError(f'walk of {length:.3f} m in {duration:.3f} s exceeds '
                             f'{MAX_WALK_SPEED} m/s')
        self._segments.append(_RootSegment(self._t, self._t + duration, self._xy, xy,
                                           self._yaw, self._yaw, self._distance, peak_speed))
        self._t += duration
        self._distance += length
        self._xy = xy
        return self

    def reach(self, arm: str, target, t_start: float, t_arrive: float, t_leave: float,
              t_back: float) -> 'ScriptBuilder':
        """Add a movement of a hand (absolute times; the body should stand still meanwhile)."""
        if arm not in ARMS:
            raise ValueError(f'reach arm must be one of {ARMS}, got {arm!r}')
        if not t_start < t_arrive <= t_leave < t_back:
            raise ValueError('reach times must satisfy t_start < t_arrive <= t_leave < t_back, '
                             'got '
                             f'{(t_start, t_arrive, t_leave, t_back)}')
        target = tuple(config_vector(list(np.asarray(target, dtype=float)), 3, 'reach target'))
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
                            tuple(sorted(self._reaches, key=lambda r: r.t_start)),
                            dict(self._events))
