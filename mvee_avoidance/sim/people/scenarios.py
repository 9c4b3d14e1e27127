"""
Scenarios, from the ``scenario`` section of the sim config (:func:`people_from_config`).

``paper`` (METHOD.md section 8: enters the shared space at about 10 s, reaches toward the arm's
elbow, hand closest at about 28 s, gone by 30 s), ``reach`` (repeated reaches into the workspace),
``walk`` (a walk across it) and ``random`` (seeded random walks and reaches for benchmark
campaigns).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mvee_avoidance.sim.config_reader import ConfigSection, config_vector
from mvee_avoidance.sim.people.body import (ARMS, MAX_WALK_SPEED, PERSON_COLORS, BodyDimensions,
                                            inverse_min_jerk)
from mvee_avoidance.sim.people.person import Person
from mvee_avoidance.sim.people.script import ScriptBuilder, MotionScript

__all__ = ['stand_point_for_reach', 'PaperParameters', 'ReachParameters', 'WalkParameters',
           'RandomParameters', 'parse_paper', 'parse_reach', 'parse_walk', 'parse_random',
           'paper_person', 'reach_person', 'walk_person', 'random_people',
           'validate_scenario_parameters', 'people_from_config', 'with_time_shift']


def _unit2(value, name: str) -> np.ndarray:
    vector = np.asarray(value, dtype=float)
    norm = float(np.linalg.norm(vector))
    if norm < 1e-9:
        raise ValueError(f'{name} must be a non-zero horizontal direction, got {list(value)}')
    return vector / norm


def stand_point_for_reach(target, approach_direction, arm: str, body: BodyDimensions,
                          floor_z: float, extension: float) -> tuple[np.ndarray, float]:
    """
    Where to stand (pelvis ground point) and which way to face to put a hand on `target`.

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


def _interval(s: ConfigSection, key: str, low: float, high: float) -> tuple:
    values = s.vector(key, 2, low, high)
    if values[0] > values[1]:
        raise ValueError(f'sim config: {s.where}.{key} must be [min, max] with min <= max, got '
                         f'{list(values)}')
    return values


def parse_paper(data: dict) -> PaperParameters:
    s = ConfigSection(data, 'scenario.paper')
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
    s = ConfigSection(data, 'scenario.reach')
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
    s = ConfigSection(data, 'scenario.walk')
    p = WalkParameters(start=s.vector('start', 2, -100.0, 100.0),
                       end=s.vector('end', 2, -100.0, 100.0),
                       t_start=s.number('t_start', 0.0, 1e6),
                       walk_speed=s.number('walk_speed', 0.1, MAX_WALK_SPEED))
    s.finish()
    if math.dist(p.start, p.end) < 0.1:
        raise ValueError('sim config: scenario.walk start and end must be at least 0.1 m apart')
    return p


def parse_random(data: dict) -> RandomParameters:
    s = ConfigSection(data, 'scenario.random')
    box = s.raw('reach_box')
    if not isinstance(box, list) or len(box) != 2:
        raise ValueError('sim config: scenario.random.reach_box must be [[x, y, z], [x, y, z]], '
                         f'got {box!r}')
    low = config_vector(box[0], 3, 'scenario.random.reach_box[0]')
    high = config_vector(box[1], 3, 'scenario.random.reach_box[1]')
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
                 body: BodyDimensions | None = None, name: str = 'paper',
                 color=PERSON_COLORS[0]) -> Person:
    """
    METHOD.md section 8.

    walk in (entering the shared space at t_enter), reach the hand to the target (the elbow of the
    arm's goal posture) arriving at t_closest, withdraw, step back out of the shared space by
    t_gone, turn round and walk away.
    """
    body = body or BodyDimensions.adult()
    scale = body.shoulder_height / 1.42
    direction = _unit2(params.approach_direction, 'approach_direction')
    stand, yaw = stand_point_for_reach(params.reach_target, direction, params.reach_arm, body,
                                       floor_z, params.reach_extension)
    if np.linalg.norm(stand) - _ANY_MARGIN * scale >= shared_space_radius:
        raise ValueError('paper scenario: the reach stand point lies outside the shared space')
    # Walk in along the approach direction, timed so the body front crosses the boundary at
    # t_enter.
    start = stand + params.walk_distance * direction
    duration = 1.875 * params.walk_distance / params.walk_speed
    remaining = _radial_crossing(stand, direction, shared_space_radius + _FRONT_MARGIN * scale)
    if remaining >= params.walk_distance:
        raise ValueError('paper scenario: walk_distance too short to start outside the shared '
                         'space')
    tau = inverse_min_jerk(1.0 - remaining / params.walk_distance)
    t_walk = params.t_enter - tau * duration
    if t_walk < 0.0:
        raise ValueError(f'paper scenario: the walk would have to start at {t_walk:.2f} s; '
                         'raise t_enter or walk_speed, or shorten walk_distance')
    builder = ScriptBuilder(start, yaw)
    builder.walk_segment(stand, t_walk, duration)
    t_reach = params.t_closest - params.reach_duration
    if t_reach < builder.time:
        raise ValueError(f'paper scenario: the reach must start at {t_reach:.2f} s, before the '
                         'person '
                         f'arrives at {builder.time:.2f} s')
    t_back = params.t_closest + params.withdraw_duration
    builder.reach(params.reach_arm, params.reach_target, t_reach, params.t_closest,
                  params.t_closest, t_back)
    # Step back out once the withdrawing hand has slowed (three quarters of its travel).
    t_leave = params.t_closest + 0.75 * params.withdraw_duration
    needed = _radial_crossing(stand, direction, shared_space_radius + _ANY_MARGIN * scale)
    best = None
    for extra in np.linspace(0.0, 2.0 * needed, 81):
        length = needed + extra
        walk_time = 1.875 * length / params.leave_speed
        crossing = t_leave + walk_time * inverse_min_jerk(needed / length)
        if best is None or crossing < best[0]:
            best = (crossing, length, walk_time)
    crossing, length, walk_time = best
    if crossing > params.t_gone:
        raise ValueError(f'paper scenario: at leave_speed {params.leave_speed} m/s the person is '
                         'out '
                         f'of the shared space only at {crossing:.2f} s, after t_gone '
                         f'{params.t_gone} s')
    builder.walk_segment(stand + length * direction, t_leave, walk_time)
    builder.turn_to(yaw + math.pi)
    builder.walk_to(stand + (length + 2.5) * direction, params.walk_speed)
    builder.event('enter', params.t_enter).event('closest', params.t_closest).event('gone',
                                                                                    crossing)
    builder.event('walk_start', t_walk).event('arrive', t_walk + duration)
    return Person(builder.build(), body, floor_z, name, color)


def reach_person(params: ReachParameters, floor_z: float, body: BodyDimensions | None = None,
                 name: str = 'reach', color=PERSON_COLORS[1]) -> Person:
    """Stands at the edge of the workspace and reaches to the target `repetitions` times."""
    body = body or BodyDimensions.adult()
    stand, yaw = stand_point_for_reach(params.reach_target, params.approach_direction,
                                       params.reach_arm, body, floor_z, params.reach_extension)
    builder = ScriptBuilder(stand, yaw)
    period = (params.reach_duration + params.hold_duration + params.withdraw_duration
              + params.pause_duration)
    for k in range(params.repetitions):
        t0 = params.t_start + k * period
        t1 = t0 + params.reach_duration
        t2 = t1 + params.hold_duration
        builder.reach(params.reach_arm, params.reach_target, t0, t1, t2,
                      t2 + params.withdraw_duration)
    return Person(builder.build(), body, floor_z, name, color)


def walk_person(params: WalkParameters, floor_z: float, body: BodyDimensions | None = None,
                name: str = 'walk', color=PERSON_COLORS[2]) -> Person:
    """Walk in a straight line from start to end, facing the way it goes."""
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


def random_people(params: RandomParameters, seed: int, floor_z: float,
                  body: BodyDimensions | None = None, first_color: int = 3) -> list[Person]:
    """
    `params.people` people wandering and reaching at random; person i is seeded by (seed, i).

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
                    stand, yaw = stand_point_for_reach(target, (math.cos(angle), math.sin(angle)),
                                                       arm, body, floor_z, rng.uniform(0.6, 0.95))
                except ValueError:
                    failures += 1
                    continue
                if not inner <= np.linalg.norm(stand) <= outer \
                        or _segment_origin_distance(here, stand) < inner:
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


def people_from_config(scenario, floor_z: float, names=None,
                       seed: int | None = None) -> list[Person]:
    """
    Return the people of one or several scenarios.

    Parameters
    ----------
    scenario : mvee_avoidance.sim.config.ScenarioConfig
        The scenario the people are built for.
    floor_z : float
        Floor height (m).
    names : str or sequence of str, optional
        Scenario names (default: scenario.names); each adds its people ('random' adds several).
    seed : int, optional
        Seed for the random motions (default: scenario.seed).

    """
    names = scenario.names if names is None \
        else ((names,) if isinstance(names, str) else tuple(names))
    seed = scenario.seed if seed is None else int(seed)
    body = BodyDimensions.adult(scenario.body_height)
    people = []
    for name in names:
        color = PERSON_COLORS[len(people) % len(PERSON_COLORS)]
        if name == 'paper':
            people.append(paper_person(parse_paper(scenario.paper), floor_z,
                                       scenario.shared_space_radius,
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
    """Return the same person with its whole motion delayed by `shift` seconds."""
    script = person.script
    segments = tuple(replace(s, t0=s.t0 + shift, t1=s.t1 + shift) for s in script.segments)
    reaches = tuple(replace(r, t_start=r.t_start + shift, t_arrive=r.t_arrive + shift,
                            t_leave=r.t_leave + shift, t_back=r.t_back + shift)
                    for r in script.reaches)
    events = {k: v + shift for k, v in script.events.items()}
    return Person(MotionScript(script.start, script.start_yaw, segments, reaches, events),
                  person.body, person.floor_z, person.name, person.color)
