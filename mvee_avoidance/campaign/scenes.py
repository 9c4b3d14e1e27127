"""
Seeded adversarial scenes: people who would touch the arm if it did not avoid them.

A scene is a pure function of its seed: start pose, goal, and one to three scripted people
(sim/people/). Every person is aimed at the arm's *nominal* motion, the motion it makes with no
avoidance at all (the ``attraction_only`` controller in the same simulator, which does not look
at the people, so it is exactly what the "no avoidance" run of the same scene does):

- ``reach``: a hand arrives on the axis of a link (upper arm, forearm, wrist or the tool) where
  that link will be at the arrival time, from any side of the arm, the side the arm hides from
  the camera included, and stays there for a while;
- ``pedestal``: the person stands beside the pedestal (their body next to the column) and
  reaches for the upper arm or the elbow;
- ``sweep``: the person walks straight across the arm's path just ahead of it, through the
  point a distal link reaches 0.1-0.35 s later;
- ``tool``: after the arm arrived, a hand goes onto the tool at the goal and stays;
- ``multi``: two or three people, each one of the above, at independent times.

Reaching people leave the shared space afterwards and every scene runs on for
``AFTER_PEOPLE`` seconds, so it also shows whether the arm gets to its goal. Hands move at up
to 2 m/s (minimum-jerk reaches whose peak speed is drawn in [0.8, 2.0] m/s),
walks at up to 1.6 m/s. In a fraction of the scenes the people are already in the camera's view
at start-up, while perception learns its background. Targets are where the camera sees them:
the target point and the reaching person's shoulder project into the image. People never stand
inside the pedestal or the column (a person walking into a fixed part of the machine is not a
test of avoidance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mvee_avoidance.demo_scene import PAPER_GOAL
from mvee_avoidance.sim.people import BodyDimensions, Person, PERSON_COLORS, ScriptBuilder, \
    stand_point_for_reach

__all__ = ['KINDS', 'Nominal', 'Scene', 'make_scene', 'random_goal', 'random_start']

KINDS = ('reach', 'pedestal', 'sweep', 'tool', 'multi')
_KIND_WEIGHTS = (0.40, 0.15, 0.15, 0.15, 0.15)
#: Torso axis keeps at least this far from the arm's base axis (m): pedestal corner + torso.
_PEDESTAL_CLEAR = 0.36
#: Scenes go on this long after the last person has left (s): time for the arm to finish its task.
AFTER_PEOPLE = 2.5


@dataclass
class Nominal:
    """
    The arm's motion without avoidance, sampled every ``dt`` seconds from t = 0.

    Attributes
    ----------
    times : numpy.ndarray, shape (T,)
    seg_start, seg_end : numpy.ndarray, shape (T, S, 3)
        The robot skeleton's segments, world frame, metres.
    arrival : float
        First time the tool is within the goal tolerance (NaN: never).

    """

    times: np.ndarray
    seg_start: np.ndarray
    seg_end: np.ndarray
    arrival: float
    radius: np.ndarray = None

    def clearance_to(self, person: Person, t: float) -> float:
        """Clearance (m) between the nominal arm at time t and the person's capsules then."""
        from mvee_avoidance.core.geometry import PrimitiveSet, segments_vs_primitives
        k = int(np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1))
        capsules = person.capsules_at(t)
        found = segments_vs_primitives(self.seg_start[k], self.seg_end[k], self.radius,
                                       PrimitiveSet(capsule_a=capsules.a, capsule_b=capsules.b,
                                                    capsule_radius=capsules.radius))
        return float(found.clearance.min())

    def point(self, t: float, segment: int, s: float) -> np.ndarray:
        """Return the point at fraction ``s`` along ``segment`` at time ``t`` (nearest sample)."""
        k = int(np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1))
        return self.seg_start[k, segment] + s * (self.seg_end[k, segment]
                                                 - self.seg_start[k, segment])

    def swept_distance(self, point) -> float:
        """Smallest distance (m) from a point to any segment axis at any sampled time."""
        p = np.asarray(point, dtype=np.float64)
        a, b = self.seg_start.reshape(-1, 3), self.seg_end.reshape(-1, 3)
        d = b - a
        t = np.clip(
            np.einsum('ij,ij->i', p - a, d) / np.maximum(np.einsum('ij,ij->i', d, d), 1e-12), 0, 1)
        return float(np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1)))


@dataclass
class Scene:
    """One adversarial scene (see the module docstring)."""

    seed: int
    kind: str
    start_q: np.ndarray
    goal: np.ndarray
    duration: float
    people: list
    present_at_start: bool
    description: list = field(default_factory=list)


def random_start(model, rng) -> np.ndarray:
    """
    Return a start pose.

    the vertical arm (as in the paper) or a random one with the tool above z = 0.2 m.
    """
    if rng.random() < 0.3:
        return np.zeros(7)
    limits = model.joint_limits
    for _ in range(200):
        q = rng.uniform(np.asarray(limits.lower) * 0.6, np.asarray(limits.upper) * 0.6)
        skeleton = model.skeleton(q)
        if skeleton.end[1:, 2].min() > 0.15 and model.tool_point(q)[2] > 0.2:
            return q
    return np.zeros(7)


def random_goal(model, rng, start_tool) -> np.ndarray:
    """
    Return a random reachable tool goal away from the base axis and the start.

    A reachable tool goal 0.3-0.75 m from the base axis, z in [0.15, 0.8], >= 0.3 m from the
    start.
    """
    limits = model.joint_limits
    for _ in range(500):
        q = rng.uniform(np.asarray(limits.lower) * 0.8, np.asarray(limits.upper) * 0.8)
        goal = model.tool_point(q)
        radial = math.hypot(goal[0], goal[1])
        if 0.3 <= radial <= 0.75 and 0.15 <= goal[2] <= 0.8 \
                and np.linalg.norm(goal - start_tool) >= 0.3 \
                and model.reach_margin(goal) > 0.03:
            return goal
    return np.array(PAPER_GOAL)


def _in_view(camera, points) -> bool:
    """
    Return whether every point projects inside the camera image, in front of it.

    True when every point projects inside the camera image with a 10-pixel margin, in front of
    it.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    local = (pts - camera.position) @ camera.rotation
    if np.any(local[:, 2] < 0.6):
        return False
    k = camera.intrinsics
    u = k.fx * local[:, 0] / local[:, 2] + k.cx
    v = k.fy * local[:, 1] / local[:, 2] + k.cy
    return bool(np.all((u > 10) & (u < k.width - 10) & (v > 10) & (v < k.height - 10)))


class _Planner:
    """Places people for one scene; every placement is checked, failures raise _Retry."""

    def __init__(self, rng, nominal: Nominal, camera, floor_z: float, present: bool):
        self.rng = rng
        self.nominal = nominal
        self.camera = camera
        self.floor_z = floor_z
        self.present = present
        self.notes = []

    def body(self) -> BodyDimensions:
        return BodyDimensions.adult(float(self.rng.uniform(1.55, 1.95)))

    def _check_stand(self, stand, body: BodyDimensions, allow_close: bool = False):
        radial = float(np.hypot(*stand))
        if radial < _PEDESTAL_CLEAR:
            raise _Retry('inside the pedestal')
        if not allow_close:
            torso = [stand[0], stand[1], self.floor_z + 0.5 * (body.torso_bottom + body.torso_top)]
            if self.nominal.swept_distance(torso) < body.torso_radius + 0.12:
                raise _Retry('stands in the arm path')
        if radial > 2.6:
            raise _Retry('too far')

    def _check_quiet(self, person: Person, until: float, margin: float = 0.15):
        """
        Check that the person keeps ``margin`` from the nominal arm before its threat begins.

        Before its threat begins the person keeps ``margin`` from the nominal arm (twice that at
        t = 0).
        """
        for t in np.arange(0.0, max(until, 0.0) + 1e-9, 0.1):
            if self.nominal.clearance_to(person,
                                         float(t)) < (2.0 * margin if t == 0.0 else margin):
                raise _Retry('touches the arm before the threat')

    def _approach_in(self, builder_start, stand, yaw, arrive_by: float, body):
        """Return a script: walk in to ``stand`` (or stand there from t = 0) by ``arrive_by``."""
        rng = self.rng
        if self.present or arrive_by < 1.0:
            return ScriptBuilder(stand, yaw)
        direction = np.asarray(builder_start) - np.asarray(stand)
        distance = float(np.linalg.norm(direction))
        speed = float(rng.uniform(0.6, 1.4))
        duration = 1.875 * distance / speed
        t_walk = arrive_by - duration
        if t_walk < 0.0:
            return ScriptBuilder(stand, yaw)
        builder = ScriptBuilder(builder_start, math.atan2(-direction[1], -direction[0]))
        builder.walk_segment(stand, t_walk, duration)
        builder.turn_to(yaw)
        return builder

    def reach(self, segments=(1, 2, 3), t_range=(1.2, 6.0), at_tool=False,
              pedestal=False) -> Person:
        rng, nominal = self.rng, self.nominal
        body = self.body()
        if at_tool:
            if not math.isfinite(nominal.arrival):
                raise _Retry('the arm never arrives')
            t_hit = nominal.arrival + float(rng.uniform(0.5, 2.0))
            segment, s = 3, 1.0
        else:
            t_hit = float(rng.uniform(*t_range))
            segment = int(rng.choice(segments))
            s = float(rng.uniform(0.35, 1.0))
        target = nominal.point(t_hit, segment, s)
        arm = 'right' if rng.random() < 0.5 else 'left'
        if pedestal:
            azimuth = float(rng.uniform(-math.pi, math.pi))
            radial = float(rng.uniform(_PEDESTAL_CLEAR + 0.01, 0.5))
            side = 1.0 if arm == 'left' else -1.0
            stand = np.array([radial * math.cos(azimuth), radial * math.sin(azimuth)])
            to_target = target[:2] - stand
            yaw = math.atan2(to_target[1], to_target[0])
            # the reaching shoulder must be within an arm's length of the target
            left_axis = np.array([-math.sin(yaw), math.cos(yaw)])
            shoulder = np.append(stand + side * body.shoulder_half_width * left_axis,
                                 self.floor_z + body.shoulder_height)
            if np.linalg.norm(shoulder - target) > 0.97 * body.arm_length:
                raise _Retry('pedestal reach too far')
            self._check_stand(stand, body, allow_close=True)
        else:
            azimuth = float(rng.uniform(-math.pi, math.pi))
            direction = np.array([math.cos(azimuth), math.sin(azimuth)])
            try:
                stand, yaw = stand_point_for_reach(target, direction, arm, body, self.floor_z,
                                                   float(rng.uniform(0.75, 0.95)))
            except ValueError as error:
                raise _Retry(str(error)) from None
            self._check_stand(stand, body)
        left_axis = np.array([-math.sin(yaw), math.cos(yaw)])
        side = 1.0 if arm == 'left' else -1.0
        shoulder = np.append(stand + side * body.shoulder_half_width * left_axis,
                             self.floor_z + body.shoulder_height)
        if not _in_view(self.camera, [target, shoulder]):
            raise _Retry('not in view')
        speed = float(rng.uniform(0.8, 2.0))
        hanging_hand = shoulder + [0.0, 0.0, -0.95 * body.arm_length]
        travel = float(np.linalg.norm(target - hanging_hand))
        t_reach = max(0.35, 1.875 * travel / speed)
        t_start = t_hit - t_reach
        if t_start < 0.6:
            raise _Retry('reach starts too early')
        hold = float(rng.uniform(0.5, 2.0))
        back = float(rng.uniform(0.6, 1.2))
        away = np.array([math.cos(azimuth), math.sin(azimuth)]) * float(rng.uniform(1.2, 2.2))
        builder = self._approach_in(stand + away, stand, yaw,
                                    t_start - float(rng.uniform(0.2, 0.8)), body)
        builder.hold_until(t_start)
        builder.reach(arm, target, t_start, t_hit, t_hit + hold, t_hit + hold + back)
        builder.hold_until(t_hit + hold + back)
        # then they leave the shared space, so that the episode shows whether the arm goes on
        outward = np.asarray(stand) / max(float(np.hypot(*stand)), 1e-9)
        builder.walk_to(outward * 1.7, float(rng.uniform(1.0, 1.4)))
        person = Person(builder.build(), body, self.floor_z, name=f'person{len(self.notes) + 1}',
                        color=PERSON_COLORS[(len(self.notes) + 1) % len(PERSON_COLORS)])
        # beside the pedestal the body is close to the column and the shoulder by design
        self._check_quiet(person, t_start, 0.04 if pedestal else 0.15)
        what = 'tool at the goal' if at_tool else f'segment {segment} at {s:.2f}'
        self.notes.append(f"{'pedestal ' if pedestal else ''}reach ({arm} hand, {speed:.1f} m/s) "
                          "for "
                          f'{what} at t = {t_hit:.2f} s from azimuth '
                          f'{math.degrees(azimuth):.0f} deg')
        self.end_time = max(getattr(self, 'end_time', 0.0), builder.time)
        return person

    def sweep(self) -> Person:
        """
        Return a walk across the arm's path just ahead of the arm.

        the body crosses the point that a distal link reaches a moment later, so without avoidance
        the arm runs into the person's side; with it the arm slows or waits while they pass.
        """
        rng, nominal = self.rng, self.nominal
        body = self.body()
        lead = float(rng.uniform(0.1, 0.35))
        moving_until = nominal.arrival if math.isfinite(nominal.arrival) else 5.0
        if moving_until - lead < 0.8:
            raise _Retry('the arm arrives too soon')
        t_cross = float(rng.uniform(0.8, moving_until - lead))
        segment = int(rng.choice((2, 3)))
        s = float(rng.uniform(0.5, 1.0))
        target = nominal.point(t_cross + lead, segment, s)
        if np.linalg.norm(nominal.point(t_cross, segment, s) - target) < 0.05:
            raise _Retry('the arm is not moving there')
        if not 0.1 <= target[2] <= 0.75:
            raise _Retry('target outside the torso height')
        if float(np.hypot(*target[:2])) < 0.45:
            raise _Retry('too close to the shoulder')
        # roughly tangential, so that the line keeps clear of the shoulder
        heading = float(math.atan2(target[1], target[0]) + rng.choice((-1.0, 1.0)) * math.pi / 2
                        + rng.uniform(-0.7, 0.7))
        direction = np.array([math.cos(heading), math.sin(heading)])
        normal = np.array([-direction[1], direction[0]])
        if abs(float(target[:2] @ normal)) < 0.45:
            raise _Retry('the walk would pass the shoulder')
        speed = float(rng.uniform(0.6, 1.4))
        half = float(rng.uniform(0.8, 1.6))
        duration = 1.875 * 2.0 * half / speed
        t_walk = t_cross - 0.5 * duration
        if t_walk < 0.0:                         # shorter walk: already walking at the start
            half = speed * t_cross / 1.875
            duration, t_walk = 2.0 * t_cross, 0.0
            if half < 0.5:
                raise _Retry('walk too short')
        start, end = target[:2] - half * direction, target[:2] + half * direction
        for point in (start, end):
            if float(np.hypot(*point)) > 3.0:
                raise _Retry('walk too long')
        torso = np.append(target[:2], self.floor_z + 0.5 * (body.torso_bottom + body.torso_top))
        if not _in_view(self.camera, [target, torso]):
            raise _Retry('not in view')
        builder = ScriptBuilder(start, heading)
        builder.walk_segment(end, t_walk, duration)
        person = Person(builder.build(), body, self.floor_z, name=f'person{len(self.notes) + 1}',
                        color=PERSON_COLORS[(len(self.notes) + 1) % len(PERSON_COLORS)])
        self._check_quiet(person, t_cross - 1.0)
        self.notes.append(f'walk ({speed:.1f} m/s) across the path of segment {segment} at t = '
                          f'{t_cross:.2f} s, {lead:.2f} s ahead of the arm, '
                          f'heading {math.degrees(heading):.0f} deg')
        self.end_time = max(getattr(self, 'end_time', 0.0), t_walk + duration)
        return person

    def person(self, kind: str) -> Person:
        if kind == 'reach':
            return self.reach()
        if kind == 'pedestal':
            return self.reach(segments=(1,), pedestal=True)
        if kind == 'sweep':
            return self.sweep()
        if kind == 'tool':
            return self.reach(at_tool=True)
        raise ValueError(f'unknown person kind {kind!r}')


class _Retry(Exception):
    pass


def make_scene(seed: int, model, nominal_for, camera, floor_z: float, kind: str | None = None,
               max_duration: float = 12.0) -> Scene:
    """
    Return the scene of ``seed`` (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed of the scene's random draws.
    model : ArmModel
        The arm.
    nominal_for : callable (start_q, goal) -> Nominal
        The arm's motion without avoidance (campaign.runner.nominal_motion).
    camera : mvee_avoidance.sim.kinect.DepthCamera
        The camera whose view the people must be in.
    floor_z : float
        Floor height, metres.
    kind : str, optional
        One of KINDS; default drawn from the seed.
    max_duration : float
        Scenes end by then (s).

    """
    rng = np.random.default_rng([20261221, int(seed)])
    if kind is None:
        kind = str(rng.choice(KINDS, p=_KIND_WEIGHTS))
    if kind not in KINDS:
        raise ValueError(f'scene kind must be one of {KINDS}, got {kind!r}')
    present = bool(rng.random() < 0.3)
    parts = [str(k) for k in rng.choice(('reach', 'pedestal', 'sweep', 'tool'),
                                        size=int(rng.integers(2, 4)))] \
        if kind == 'multi' else [kind]
    for _ in range(6):                       # a new start and goal when no placement fits
        start = random_start(model, rng)
        goal = random_goal(model, rng, model.tool_point(start))
        nominal = nominal_for(start, goal)
        for _ in range(150):
            planner = _Planner(rng, nominal, camera, floor_z, present)
            try:
                people = [planner.person(part) for part in parts]
            except _Retry:
                continue
            duration = min(max_duration, planner.end_time + AFTER_PEOPLE)
            return Scene(int(seed), kind, start, goal, duration, people, present, planner.notes)
    raise RuntimeError(f'scene {seed}: no valid placement of {parts}')
