"""
People: the pybullet bodies follow the script, scenario timings, speed limits, purity, dimensions.

Speeds are measured by finite differences of the positions over whole scripts; the body poses
are read back from pybullet and compared with the script's capsules.
"""
import math

import numpy as np
import pybullet as p
import pytest

from mvee_avoidance.sim.config import load_sim_config
from mvee_avoidance.sim.people import (MAX_POINT_SPEED, MAX_WALK_SPEED, PART_NAMES, BodyDimensions,
                                       Person,
                                       ScriptBuilder, parse_paper, parse_reach, people_from_config,
                                       stand_point_for_reach, with_time_shift)
from mvee_avoidance.sim.world import SimWorld

CONFIG = load_sim_config(overrides={'cameras': [{'width': 64, 'height': 48}]})
FLOOR = CONFIG.world.floor_z


def person(name, seed=0):
    return people_from_config(CONFIG.scenario, FLOOR, names=[name], seed=seed)


def horizontal_clearance(capsules, radius_from_axis=0.0):
    """Smallest horizontal distance of any capsule surface from the world z axis (m)."""
    a, b, r = capsules.a[:, :2], capsules.b[:, :2], capsules.radius
    d = b - a
    t = np.clip(-np.einsum('ij,ij->i', a, d) / np.maximum(np.einsum('ij,ij->i', d, d), 1e-12), 0,
                1)
    return float(np.min(np.linalg.norm(a + t[:, None] * d, axis=1) - r)) - radius_from_axis


def test_pybullet_bodies_are_where_the_script_says():
    people = people_from_config(CONFIG.scenario, FLOOR, names=['paper', 'walk'])
    with SimWorld(CONFIG, people=people, start_time=8.0) as world:
        for _ in range(4):
            world.step(97)
            t = world.sim_time
            for index, someone in enumerate(people):
                capsules = someone.capsules_at(t)
                for part, body in enumerate(world.person_bodies(index)):
                    position, orientation = p.getBasePositionAndOrientation(
                        body, physicsClientId=world.client)
                    axis = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)[:, 2]
                    shape = p.getCollisionShapeData(body, -1, physicsClientId=world.client)[0]
                    assert shape[2] == p.GEOM_CAPSULE
                    half = 0.5 * shape[3][0]
                    np.testing.assert_allclose(np.array(position) - half * axis, capsules.a[part],
                                               atol=1e-6)
                    np.testing.assert_allclose(np.array(position) + half * axis, capsules.b[part],
                                               atol=1e-6)
                    assert shape[3][1] == pytest.approx(capsules.radius[part])
        colours = {tuple(
            p.getVisualShapeData(world.person_bodies(k)[0], physicsClientId=world.client)[0][7])
                   for k in range(2)}
        assert len(colours) == 2


def test_paper_scenario_timeline():
    params = parse_paper(CONFIG.scenario.paper)
    someone = person('paper')[0]
    radius = CONFIG.scenario.shared_space_radius
    times = np.arange(0.0, 40.0, 0.01)
    clearance = np.array([horizontal_clearance(someone.capsules_at(t), radius) for t in times])
    inside = clearance < 0
    entered = times[np.argmax(inside)]
    assert abs(entered - params.t_enter) <= 0.5, entered
    assert not np.any(inside[times >= params.t_gone])                     # gone by 30 s
    assert np.all(inside[(times > params.t_enter + 0.5) & (times < params.t_closest)])
    hand = np.array([someone.capsules_at(t).b[PART_NAMES.index('forearm_right')] for t in times])
    gap = np.linalg.norm(hand - params.reach_target, axis=1)
    assert abs(times[np.argmin(gap)] - params.t_closest) < 0.02
    np.testing.assert_allclose(someone.capsules_at(params.t_closest).b[5], params.reach_target,
                               atol=1e-12)
    assert someone.script.events['gone'] <= params.t_gone
    # starts and ends far from the arm
    assert horizontal_clearance(someone.capsules_at(0.0)) > 2.0
    assert horizontal_clearance(someone.capsules_at(45.0)) > 3.0


SCRIPTS = ['paper', 'reach', 'walk', 'random-0', 'random-1']


def scripts_to_check(name):
    """(person, how long to sample) for one scenario; random ones give two people each."""
    if name.startswith('random'):
        return [(someone, someone.script.end_time + 1.0)
                for someone in person('random', int(name[-1]))]
    return [(person(name)[0], {'paper': 45.0, 'reach': 20.0, 'walk': 12.0}[name])]


@pytest.mark.parametrize('name', SCRIPTS)
def test_speeds_stay_within_what_people_do_near_robots(name):
    dt = 1.0 / 120.0
    for someone, duration in scripts_to_check(name):
        times = np.arange(0.0, duration, dt)
        points = np.array([np.concatenate([c.a, c.b]) for c in map(someone.capsules_at, times)])
        pelvis = np.array([someone.pelvis_at(t) for t in times])
        point_speed = np.linalg.norm(np.diff(points, axis=0), axis=2) / dt
        walk_speed = np.linalg.norm(np.diff(pelvis, axis=0), axis=1) / dt
        # a point inside a capsule moves at a blend of its two endpoints' velocities: no faster
        assert point_speed.max() <= MAX_POINT_SPEED, (name, point_speed.max())
        assert walk_speed.max() <= MAX_WALK_SPEED + 1e-9, (name, walk_speed.max())
        assert point_speed.max() > 0.3                                     # they do move


def test_reported_velocities_match_finite_differences():
    rng = np.random.default_rng(2)
    for someone in person('paper') + person('random', 3):
        for t in rng.uniform(0.0, 40.0, 25):
            va, vb = someone.capsule_velocities_at(t)
            h = 1e-3
            after, before = someone.capsules_at(t + h), someone.capsules_at(t - h)
            np.testing.assert_allclose(va, (after.a - before.a) / (2 * h), atol=5e-3)
            np.testing.assert_allclose(vb, (after.b - before.b) / (2 * h), atol=5e-3)


def test_motions_are_pure_functions_of_time_and_seed():
    a, b = person('random', 7), person('random', 7)
    c = person('random', 8)
    times = np.random.default_rng(0).uniform(0, 100, 30)
    forward = [a[0].capsules_at(t).a for t in times]
    backward = [a[0].capsules_at(t).a for t in times[::-1]][::-1]
    np.testing.assert_array_equal(forward, backward)
    np.testing.assert_array_equal(forward, [b[0].capsules_at(t).a for t in times])
    assert not np.allclose(forward, [c[0].capsules_at(t).a for t in times])
    shifted = with_time_shift(a[0], 5.0)
    np.testing.assert_allclose(shifted.capsules_at(17.0).b, a[0].capsules_at(12.0).b, atol=1e-12)


def test_body_is_an_adult_of_rigid_capsules():
    body = BodyDimensions.adult()
    someone = person('random', 4)[0]
    rng = np.random.default_rng(5)
    for t in rng.uniform(0, 100, 40):
        capsules = someone.capsules_at(t)
        np.testing.assert_allclose(np.linalg.norm(capsules.b - capsules.a, axis=1), body.lengths,
                                   atol=1e-9)
        np.testing.assert_array_equal(capsules.radius, body.radii)
        top = capsules.b[1, 2] + capsules.radius[1] - FLOOR
        assert abs(top - 1.75) < 0.02                                   # stature
        # nobody sinks into the floor
        assert np.all(capsules.a[:, 2] - capsules.radius > FLOOR - 1e-9)
    assert 0.13 <= body.torso_radius <= 0.2 and 0.03 <= body.forearm_radius <= 0.06
    assert 0.6 <= body.arm_length <= 0.7 and 0.8 <= body.leg_length <= 0.95
    short = BodyDimensions.adult(1.6)
    assert short.arm_length == pytest.approx(body.arm_length * 1.6 / 1.75)
    with pytest.raises(ValueError, match='body height'):
        BodyDimensions.adult(2.5)


def test_reach_scenario_puts_the_hand_on_the_target_each_time():
    params = parse_reach(CONFIG.scenario.reach)
    someone = person('reach')[0]
    period = (params.reach_duration + params.hold_duration + params.withdraw_duration
              + params.pause_duration)
    body = someone.body
    for k in range(params.repetitions):
        t_hold = params.t_start + k * period + params.reach_duration + 0.5 * params.hold_duration
        capsules = someone.capsules_at(t_hold)
        np.testing.assert_allclose(capsules.b[5], params.reach_target, atol=1e-9)
        shoulder = capsules.a[4]
        reach = np.linalg.norm(shoulder - params.reach_target)
        assert reach == pytest.approx(params.reach_extension * body.arm_length)
        between = capsules = someone.capsules_at(params.t_start + (k + 1) * period - 0.1)
        # back at rest between reaches
        assert np.linalg.norm(between.b[5] - params.reach_target) > 0.3
    stand, yaw = stand_point_for_reach(params.reach_target, params.approach_direction, 'right',
                                       body, FLOOR, 0.9)
    np.testing.assert_allclose(someone.pelvis_at(0.0), stand)


def test_walk_scenario_crosses_the_shared_space():
    walk = CONFIG.scenario.walk
    someone = person('walk')[0]
    np.testing.assert_allclose(someone.pelvis_at(0.0), walk['start'])
    np.testing.assert_allclose(someone.pelvis_at(30.0), walk['end'])
    radius = CONFIG.scenario.shared_space_radius
    times = np.arange(0.0, 12.0, 0.05)
    inside = [horizontal_clearance(someone.capsules_at(t), radius) < 0 for t in times]
    assert any(inside) and not inside[0] and not inside[-1]
    capsules = someone.capsules_at(5.0)  # mid-walk: facing the walking direction
    heading = np.subtract(walk['end'], walk['start'])
    left = capsules.a[2, :2] - capsules.a[4, :2]              # left shoulder minus right shoulder
    assert abs(left @ heading) < 1e-9 and heading[0] * left[1] - heading[1] * left[0] > 0


def test_several_people_at_once():
    people = people_from_config(CONFIG.scenario, FLOOR, names=['paper', 'walk', 'random'], seed=1)
    assert len(people) == 4 and len({q.name for q in people}) == 4 \
        and len({q.color for q in people}) == 4
    with SimWorld(CONFIG, people=people, start_time=20.0) as world:
        assert len(world.people) == 4
        bodies = [world.person_bodies(k) for k in range(4)]
        assert all(len(b) == 10 for b in bodies) and len({x for b in bodies for x in b}) == 40
        frame = world.render()
        assert frame.instances.max() <= 4


def test_bad_motions_are_rejected():
    body = BodyDimensions.adult()
    with pytest.raises(ValueError, match='beyond a reach'):
        stand_point_for_reach([0.0, 0.0, 2.5], [1.0, 0.0], 'right', body, FLOOR, 0.9)
    with pytest.raises(ValueError, match='walking speed'):
        ScriptBuilder([0, 0]).walk_to([3, 0], 2.0)
    with pytest.raises(ValueError, match='exceeds'):
        ScriptBuilder([0, 0]).walk_segment([3, 0], 0.0, 1.0)
    with pytest.raises(ValueError, match='overlap'):
        ScriptBuilder([1, 0]).reach('left', [0, 0, 0], 0, 1, 2, 3).reach('left', [0, 0, 0], 2.5, 3,
                                                                         4, 5)
    with pytest.raises(ValueError, match='reach arm'):
        ScriptBuilder([1, 0]).reach('middle', [0, 0, 0], 0, 1, 2, 3)
    with pytest.raises(ValueError, match='finite'):
        Person(ScriptBuilder([1, 0]).build()).capsules_at(math.nan)
    early = load_sim_config(overrides={'scenario': {'paper': {'t_enter': 1.0}}})
    with pytest.raises(ValueError, match='walk would have to start'):
        people_from_config(early.scenario, FLOOR)
    with pytest.raises(ValueError, match='after t_gone'):
        people_from_config(
            load_sim_config(overrides={'scenario': {'paper': {'t_gone': 28.5}}}).scenario, FLOOR)
