"""
SimWorld: the arm and its limits, stepping, determinism, isolation; config validation.

ground truth.

References: joint data parsed from the URDF text here (not through pybullet), and arm-person
clearances recomputed here from the segments (Ericson's closest points of two segments) and
the capsule radii read from the URDF.
"""
import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from mvee_avoidance import default_urdf_path
from mvee_avoidance.sim.config import load_sim_config, node_overrides
from mvee_avoidance.sim.ground_truth import (Clearance, clearance_per_segment, people_primitives,
                                             true_capsules, true_clearance)
from mvee_avoidance.sim.people import PART_NAMES, Person, ScriptBuilder, people_from_config
from mvee_avoidance.sim.world import SimWorld

KUKA = pybullet_data.getDataPath() + '/kuka_iiwa/model.urdf'
SMALL = {'cameras': [{'width': 80, 'height': 60, 'noise': {'enabled': False}}]}


def small_config(extra=None):
    overrides = dict(SMALL)
    overrides.update(extra or {})
    return load_sim_config(overrides=overrides)


def urdf_joints(path):
    """(name, lower, upper, velocity, effort) of the movable joints, in file order."""
    root = ET.parse(path).getroot()
    joints = []
    for joint in root.findall('joint'):
        if joint.get('type') in ('revolute', 'prismatic'):
            limit = joint.find('limit')
            joints.append((joint.get('name'), float(limit.get('lower')), float(limit.get('upper')),
                           float(limit.get('velocity')), float(limit.get('effort'))))
    return joints


def goal_posture():
    """
    Return the elbow-up joint angles putting the tool point on the paper's goal.

    Elbow-up joint angles putting the default arm's tool point on the paper's goal (0, -0.65,
    0.45):
    joint 1 turns the shoulder-elbow plane onto the y-z plane, joints 2 and 4 solve the planar
    two-link problem (upper arm 0.4 m, forearm + hand 0.399 m).
    """
    shoulder, goal = np.array([0.0, 0.0, 0.1]), np.array([0.0, -0.65, 0.45])
    l1, l2 = 0.4, 0.399
    dy, dz = goal[1] - shoulder[1], goal[2] - shoulder[2]
    d = math.hypot(dy, dz)
    theta2 = math.atan2(-dy, dz) - math.acos((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d))
    elbow = shoulder + l1 * np.array([0.0, -math.sin(theta2), math.cos(theta2)])
    theta24 = math.atan2(-(goal[1] - elbow[1]), goal[2] - elbow[2])
    return np.array([-math.pi / 2, theta2, 0.0, theta24 - theta2, 0.0, 0.0, 0.0]), elbow


def segment_distance(p1, q1, p2, q2):
    """
    Return the closest distance of segments [p1, q1] and [p2, q2].

    Closest distance of segments [p1, q1] and [p2, q2] (Ericson, Real-Time Collision Detection
    5.1.9).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    if a < 1e-15 and e < 1e-15:
        return float(np.linalg.norm(r))
    if a < 1e-15:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e < 1e-15:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-15 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return float(np.linalg.norm(p1 + s * d1 - (p2 + t * d2)))


# --- the arm -------------------------------------------------------------------------------------

@pytest.mark.parametrize('path', [str(default_urdf_path()), KUKA])
def test_joints_and_limits_come_from_the_urdf(path):
    expected = urdf_joints(path)
    with SimWorld(small_config(), urdf_path=path, people=[]) as world:
        assert world.joint_names == [j[0] for j in expected]
        np.testing.assert_allclose(world.lower_limits, [j[1] for j in expected])
        np.testing.assert_allclose(world.upper_limits, [j[2] for j in expected])
        np.testing.assert_allclose(world.velocity_limits, [j[3] for j in expected])
        np.testing.assert_allclose(world.effort_limits, [j[4] for j in expected])
        np.testing.assert_array_equal(world.joint_positions(), np.zeros(7))
    if path == str(default_urdf_path()):
        assert [j[0] for j in expected] == [f'joint{i}' for i in range(1, 8)]


def test_a_urdf_without_seven_joints_or_missing_is_rejected(tmp_path):
    two = tmp_path / 'two.urdf'
    inertial = ('<inertial><mass value="1"/>'
                '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>')
    links = ''.join(f'<link name="{name}">{inertial}</link>' for name in 'abc')
    joints = ''.join(f'<joint name="j{k}" type="revolute"><parent link="{parent}"/><child '
                     f'link="{child}"/>'
                     '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" '
                     'effort="1"/></joint>'
                     for k, (parent, child) in enumerate(('ab', 'bc')))
    two.write_text(f'<robot name="two">{links}{joints}</robot>')
    with pytest.raises(ValueError, match='exactly 7 movable joints, found 2'):
        SimWorld(small_config(), urdf_path=two, people=[])
    with pytest.raises(ValueError, match='URDF not found'):
        SimWorld(small_config(), urdf_path=tmp_path / 'missing.urdf', people=[])


@pytest.mark.parametrize('path', [str(default_urdf_path()), KUKA])
def test_commanded_positions_are_reached_within_the_velocity_limits(path):
    rng = np.random.default_rng(11)
    with SimWorld(small_config(), urdf_path=path, people=[]) as world:
        span = world.upper_limits - world.lower_limits
        for _ in range(2):
            target = world.lower_limits + span * rng.uniform(0.2, 0.8, 7)
            applied = world.command_positions(target)
            np.testing.assert_array_equal(applied, target)
            peak = np.zeros(7)
            for _ in range(int(4.0 * world.rate_hz)):
                world.step()
                peak = np.maximum(peak, np.abs(world.joint_velocities()))
            np.testing.assert_allclose(world.joint_positions(), target, atol=2e-3)
            assert np.all(peak <= world.velocity_limits * 1.02 + 1e-6), \
                (peak, world.velocity_limits)
            assert np.all(np.abs(world.joint_velocities()) < 1e-2)


def servo_reference(command, setpoint, velocity, dt, accel, vmax, lower, upper):
    """
    command_positions' servo law written out on arrays.

    the setpoint (7,) and its velocity (7,) one step later.
    """
    error = command - setpoint
    if math.isinf(accel):
        step = np.clip(error, -vmax * dt, vmax * dt)
        return setpoint + step, step / dt
    # can still stop
    wanted = np.sign(error) * np.minimum(vmax, np.sqrt(2.0 * accel * np.abs(error)))
    new_velocity = np.clip(wanted, velocity - accel * dt, velocity + accel * dt)
    step = new_velocity * dt
    arrive = np.abs(error) <= np.maximum(np.abs(step), accel * dt * dt)
    return (np.clip(np.where(arrive, command, setpoint + step), lower, upper),
            np.where(arrive, 0.0, new_velocity))


@pytest.mark.parametrize('accel', [15.0, None])
def test_servo_setpoints_follow_the_velocity_and_acceleration_limits(monkeypatch, accel):
    """The targets handed to pybullet every step are exactly the servo law of command_positions."""
    from mvee_avoidance.sim import world as world_module
    sent = {}
    real = world_module.p.setJointMotorControl2

    def record(body, joint, mode, **kwargs):
        sent[joint] = (kwargs['targetPosition'], kwargs['targetVelocity'], kwargs['maxVelocity'],
                       kwargs['force'])
        return real(body, joint, mode, **kwargs)

    config = small_config({'physics': {'rate_hz': 500.0, 'max_joint_acceleration': accel}})
    rng = np.random.default_rng(5)
    with SimWorld(config, people=[]) as world:
        monkeypatch.setattr(world_module.p, 'setJointMotorControl2', record)
        a = math.inf if accel is None else accel
        setpoint, velocity = np.zeros(7), np.zeros(7)
        world.set_joint_positions(setpoint)
        span = world.upper_limits - world.lower_limits
        for k in range(900):
            if k % 150 == 0:     # big moves, small nudges and repeats of the command
                command = world.command_positions(world.lower_limits
                                                  + span * rng.uniform(0.1, 0.9, 7) if k % 300 == 0
                                                  else world.last_command
                                                  + rng.normal(0.0, 1e-4, 7))
            world.step()
            setpoint, velocity = servo_reference(command, setpoint, velocity, world.dt, a,
                                                 world.velocity_limits,
                                                 world.lower_limits, world.upper_limits)
            got = np.array([sent[j] for j in world.joint_indices])
            np.testing.assert_array_equal(got[:, 0], setpoint)
            np.testing.assert_array_equal(got[:, 1], velocity)
            np.testing.assert_array_equal(got[:, 2], np.minimum(world.velocity_limits, 1e6))
            np.testing.assert_array_equal(got[:, 3], world.effort_limits)
        assert np.any(velocity == 0.0) and np.ptp(world.joint_positions()) > 0.1


def test_commands_are_clamped_into_the_limits_and_validated():
    with SimWorld(small_config(), people=[]) as world:
        wish = np.array([4.0, -3.0, 0.5, 2.5, -0.2, 0.0, 9.0])
        applied = world.command_positions(wish)
        expected = np.clip(wish, world.lower_limits, world.upper_limits)
        np.testing.assert_array_equal(applied, expected)
        np.testing.assert_array_equal(world.last_command, expected)
        world.step(int(4.0 * world.rate_hz))
        np.testing.assert_allclose(world.joint_positions(), expected, atol=2e-3)
        for bad, message in (([0.0] * 6, r'shape \(7,\)'), (np.zeros((7, 1)), r'shape \(7,\)'),
                             ([0.0] * 6 + [np.nan], 'finite'), ([np.inf] + [0.0] * 6, 'finite')):
            with pytest.raises(ValueError, match=message):
                world.command_positions(bad)
        with pytest.raises(ValueError, match='outside the limits'):
            world.set_joint_positions(wish)


def test_teleport_sets_the_state_and_the_arm_holds_it():
    q, _ = goal_posture()
    with SimWorld(small_config(), people=[]) as world:
        world.set_joint_positions(q)
        np.testing.assert_allclose(world.joint_positions(), q, atol=1e-12)
        np.testing.assert_array_equal(world.joint_velocities(), np.zeros(7))
        world.step(int(0.5 * world.rate_hz))
        np.testing.assert_allclose(world.joint_positions(), q, atol=1e-3)
        tool = p.getLinkState(world.arm, 7, computeForwardKinematics=True,
                              physicsClientId=world.client)[4]
        np.testing.assert_allclose(tool, [0.0, -0.65, 0.45], atol=2e-3)


def test_fixed_rate_time_and_step_validation():
    config = load_sim_config(overrides={**SMALL, 'physics': {'rate_hz': 500.0}})
    with SimWorld(config, people=[], start_time=2.0) as world:
        assert world.dt == 1.0 / 500.0
        engine = p.getPhysicsEngineParameters(physicsClientId=world.client)
        assert engine['fixedTimeStep'] == 1.0 / 500.0
        world.step(250)
        assert world.sim_time == 2.5 and world.step_count == 250
        for bad in (0, -1, 1.5, True):
            with pytest.raises(ValueError, match='positive integer'):
                world.step(bad)
    with pytest.raises(ValueError, match='start_time'):
        SimWorld(small_config(), people=[], start_time=float('nan'))


def run_trajectory(seed, steps=600):
    config = small_config({'cameras': [{'width': 80, 'height': 60}]})     # noise on
    with SimWorld(config, seed=seed, start_time=9.0) as world:       # the paper person walking in
        q_log, frames = [], []
        for k in range(steps):
            if k == 0:
                world.command_positions([0.8, 0.6, -0.4, 1.0, 0.3, -0.5, 0.2])
            if k == 300:
                world.command_positions([-1.2, 0.2, 0.5, 0.4, -0.3, 0.6, -0.2])
            world.step()
            q_log.append(np.concatenate([world.joint_positions(), world.joint_velocities()]))
            if k % 100 == 99:
                frames.append(world.render().depth_mm)
        return np.array(q_log), np.array(frames)


def test_same_seed_gives_bit_identical_runs():
    q1, f1 = run_trajectory(3)
    q2, f2 = run_trajectory(3)
    q3, f3 = run_trajectory(4)
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(q1, q3)        # physics does not depend on the seed ...
    assert np.any(f1 != f3)                      # ... the camera noise does
    assert np.ptp(q1[:, 0]) > 1.0                # the arm really moved


def test_worlds_are_independent_clients_and_close_cleanly():
    a = SimWorld(small_config(), people=[])
    b = SimWorld(small_config(), people=[])
    assert a.client != b.client
    a.command_positions([1.0, 0.5, 0, 0, 0, 0, 0])
    a.step(240)
    assert a.joint_positions()[0] > 0.5
    np.testing.assert_array_equal(b.joint_positions(), np.zeros(7))
    client = a.client
    a.close()
    a.close()                                    # idempotent
    assert not p.isConnected(physicsClientId=client)
    b.step(10)                                   # the other world is untouched
    np.testing.assert_array_equal(b.joint_positions(), np.zeros(7))
    with SimWorld(small_config(), people=[]) as c:
        inner = c.client
        assert p.isConnected(physicsClientId=inner)
    assert not p.isConnected(physicsClientId=inner)
    b.close()


# --- configuration ---------------------------------------------------------------------------

def test_config_defaults_and_overrides(tmp_path):
    config = load_sim_config()
    assert config.physics.rate_hz == 240.0 and config.world.floor_z == -0.75
    assert config.scenario.names == ('paper',) and len(config.cameras) == 1
    user = tmp_path / 'mine.yaml'
    user.write_text('physics:\n  rate_hz: 480.0\nscenario:\n  name: [paper, walk]\n  seed: 9\n')
    mine = load_sim_config(user, overrides={'world': {'floor_z': -0.9}})
    assert mine.physics.rate_hz == 480.0 and mine.scenario.names == ('paper', 'walk')
    assert mine.scenario.seed == 9 and mine.world.floor_z == -0.9
    assert mine.cameras == config.cameras \
        and mine.physics.solver_iterations == config.physics.solver_iterations
    pose = load_sim_config(
        overrides={'cameras': [{'pose': {'position': [1, 2, 3], 'quaternion': [0, 0, 0, 1]}}]})
    assert pose.cameras[0].position == (1.0, 2.0, 3.0)


@pytest.mark.parametrize('overrides, message', [
    ({'physics': {'rate_hz': -1.0}}, r'physics\.rate_hz'),
    ({'physics': {'solver_iterations': 2.5}}, r'physics\.solver_iterations'),
    ({'physics': {'warp': 1}}, 'unknown key'),
    ({'world': {'pedestal_top_z': -1.0}}, 'pedestal_top_z'),
    ({'world': {'initial_joint_positions': [0.0] * 6}}, 'initial_joint_positions'),
    ({'world': {
        'static_boxes': [{'center': [0, 0, 0], 'half_extents': [0, 1, 1], 'rpy': [0, 0, 0]}]}},
     'half_extents'),
    ({'cameras': [{'width': 0}]}, r'cameras\[0\]\.width'),
    ({'cameras': [{'range': [0.2, 4.5]}]}, 'inside clip'),
    ({'cameras': [{'noise': {'edge_dropout': 1.5}}]}, 'edge_dropout'),
    ({'cameras': [{'noise': {'enabled': 'yes'}}]}, 'enabled'),
    ({'cameras': [{'pose': {'position': [0, 0, 1], 'quaternion': [0, 0, 0.5, 0.5]}}]},
     'unit length'),
    ({'cameras': [{'pose': {'eye': [0, 0, 1], 'target': [0, 0, 1], 'up': [0, 0, 1]}}]},
     'coincide'),
    ({'cameras': [{}, {'name': 'kinect'}]}, 'unique'),
    ({'scenario': {'name': 'dance'}}, r'scenario\.name'),
    ({'scenario': {'paper': {'t_enter': 30.0}}}, 't_enter'),
    ({'scenario': {'walk': {'walk_speed': 2.5}}}, r'scenario\.walk\.walk_speed'),
    ({'scenario': {'random': {'walk_speed': [1.0, 0.5]}}}, 'min <= max'),
    ({'scenario': {'reach': {'reach_arm': 'middle'}}}, 'reach_arm'),
])
def test_bad_config_values_raise_naming_the_key(overrides, message):
    with pytest.raises(ValueError, match=message):
        load_sim_config(overrides=overrides)


# --- ground truth --------------------------------------------------------------------------------

def arm_capsules_from_urdf(world):
    """
    World capsules of the default arm from pybullet's link frames and the URDF's sphere radii.

    a link's capsule runs from its own frame to the next frame along the chain.
    """
    root = ET.parse(default_urdf_path()).getroot()
    radius = {link.get('name'): float(link.find('collision/geometry/sphere').get('radius'))
              for link in root.findall('link') if link.find(
                  'collision/geometry/sphere') is not None}
    frames = {}
    for index in range(p.getNumJoints(world.arm, physicsClientId=world.client)):
        name = p.getJointInfo(world.arm, index, physicsClientId=world.client)[12].decode()
        frames[name] = np.array(p.getLinkState(world.arm, index, computeForwardKinematics=True,
                                               physicsClientId=world.client)[4])
    ends = {'link1': 'link2', 'link2': 'link3', 'link4': 'link5', 'link7': 'tool0'}
    return {name: (frames[name], frames[ends[name]], radius[name]) for name in ends}


def crowding_person(rng, floor_z):
    """Someone next to the arm, reaching at random points around it (penetrations included)."""
    angle = rng.uniform(-math.pi, math.pi)
    start = 0.42 * np.array([math.cos(angle), math.sin(angle)])
    builder = ScriptBuilder(start, angle + math.pi)
    t = 0.0
    for _ in range(4):
        target = rng.uniform([-0.35, -0.35, 0.0], [0.35, 0.35, 0.8])
        builder.reach('right' if rng.random() < 0.5 else 'left', target, t, t + 1.0, t + 1.2,
                      t + 2.0)
        t += 2.0
    return Person(builder.build(), floor_z=floor_z)


def test_clearance_matches_an_independent_capsule_computation():
    rng = np.random.default_rng(21)
    config = small_config()
    people = [crowding_person(rng, config.world.floor_z),
              crowding_person(rng, config.world.floor_z)]
    people += people_from_config(config.scenario, config.world.floor_z, names=['random'], seed=2)
    with SimWorld(config, people=people) as world:
        checked = negative = 0
        for _ in range(8):
            q = world.lower_limits + (world.upper_limits
                                      - world.lower_limits) * rng.uniform(0.25, 0.75, 7)
            world.set_joint_positions(q)
            world.step(int(rng.integers(60, 240)))
            clearance = true_clearance(world)
            arm = arm_capsules_from_urdf(world)
            capsules = true_capsules(world)
            assert clearance.link_names == tuple(arm)              # link1, link2, link4, link7
            for row, name in enumerate(clearance.link_names):
                a1, b1, r1 = arm[name]
                for column in range(clearance.distance.shape[1]):
                    person, part = clearance.person_index[column], PART_NAMES.index(
                        clearance.part_names[column])
                    c = capsules[person]
                    expected = segment_distance(a1, b1, c.a[part], c.b[part]) - r1 - c.radius[part]
                    assert abs(clearance.distance[row, column] - expected) < 1e-3, \
                        (name, column, expected)
                    checked += 1
                    negative += expected < 0
            assert clearance.minimum == pytest.approx(clearance.distance.min())
            np.testing.assert_allclose(clearance.per_link(), clearance.distance.min(axis=1))
            # the reported closest points are that far apart (sign aside)
            gap = np.linalg.norm(clearance.arm_points - clearance.person_points, axis=2)
            np.testing.assert_allclose(gap, np.abs(clearance.distance), atol=1e-6)
        assert checked == 8 * 4 * 40 and negative > 5


def test_paper_reach_touches_the_elbow_of_the_goal_posture():
    """
    Without avoidance the arm holds the goal posture.

    the reaching hand touches it near the elbow at the closest time, and the person is clear of it
    before and after.
    """
    q, elbow = goal_posture()
    config = small_config()
    with SimWorld(config) as world:                              # the paper person
        world.set_joint_positions(q)
        world.step(1)
        np.testing.assert_allclose(world.arm_capsule_links()[1][1], elbow, atol=1e-6)
    for start, touching in ((12.0, False), (26.0, False), (28.0, True), (28.6, False),
                            (31.0, False)):
        with SimWorld(config, start_time=start) as world:
            world.set_joint_positions(q)
            clearance = true_clearance(world)
            row, column = clearance.argmin
            if touching:
                assert clearance.minimum < -0.01
                assert clearance.link_names[row] in ('link2', 'link4')
                assert clearance.part_names[column] in ('forearm_right', 'upper_arm_right')
                assert np.linalg.norm(clearance.arm_points[row, column] - elbow) < 0.12
            else:
                assert clearance.minimum > 0.05, (start, clearance.minimum)


def test_clearance_for_a_mesh_arm_and_people_capsules_now():
    config = small_config()
    with SimWorld(config, urdf_path=KUKA, start_time=28.0) as world:
        assert world.proxy_body(world.collision_links[0]) is None      # meshes: measured directly
        clearance = true_clearance(world)
        assert clearance.distance.shape == (len(world.collision_links), 10)
        assert np.all(np.isfinite(clearance.distance))
        # a person part pushed into a link reports a negative clearance there
        link = world.collision_links[3]
        centre = np.array(p.getLinkState(world.arm, link, physicsClientId=world.client)[0])
        body = world.person_bodies(0)[0]
        p.resetBasePositionAndOrientation(body, centre.tolist(), [0, 0, 0, 1],
                                          physicsClientId=world.client)
        assert true_clearance(world).distance[3, 0] < -0.05
        caps = true_capsules(world)
        expected = world.people[0].capsules_at(world.sim_time)
        np.testing.assert_array_equal(caps[0].a, expected.a)
    with SimWorld(config, people=[]) as empty:
        assert true_clearance(empty).minimum == math.inf
        with pytest.raises(ValueError, match='max_distance'):
            true_clearance(empty, max_distance=0.0)


def test_clearance_per_segment_takes_each_segments_nearest_pair_and_ignores_other_links():
    """A hand-made Clearance: 3 measured links (one not a segment's), 2 person parts."""
    inf = math.inf
    distance = np.array([[0.30, 0.10],      # link2: nearest part 1
                         [0.05, 0.50],      # link_hand (no segment): ignored
                         [inf, 0.70]])      # link7: part 1
    arm = np.arange(3 * 2 * 3, dtype=float).reshape(3, 2, 3)
    person = -arm
    truth = Clearance(stamp=1.0, link_indices=(2, 5, 7),
                      link_names=('link2', 'link_hand', 'link7'),
                      person_index=np.array([0, 1]), part_names=('head', 'torso'),
                      distance=distance,
                      arm_points=arm, person_points=person, normals=np.full((3, 2, 3), np.nan))
    clearance, robot, closest = clearance_per_segment(truth, ['link1', 'link2', 'link4', 'link7'])
    np.testing.assert_array_equal(clearance, [inf, 0.10, inf, 0.70])
    np.testing.assert_array_equal(robot, [[0, 0, 0], arm[0, 1], [0, 0, 0], arm[2, 1]])
    np.testing.assert_array_equal(closest, [[0, 0, 0], person[0, 1], [0, 0, 0], person[2, 1]])
    # two measured links on one segment: the nearer one wins; no people: all inf
    both, _, _ = clearance_per_segment(truth, ['link2', 'link7', 'link2'])
    np.testing.assert_array_equal(both, [inf, 0.70, 0.10])     # a repeated name: its last segment
    empty = Clearance(1.0, (2,), ('link2',), np.zeros(0, int), (), np.zeros((1, 0)),
                      np.zeros((1, 0, 3)), np.zeros((1, 0, 3)), np.zeros((1, 0, 3)))
    clearance, robot, closest = clearance_per_segment(empty, ['link2'])
    assert clearance.tolist() == [inf] and robot.tolist() == closest.tolist() == [[0.0, 0.0, 0.0]]


def test_people_primitives_stack_every_persons_capsules_with_their_index():
    config = small_config({'scenario': {'name': ['walk', 'reach']}})
    with SimWorld(config) as world:
        world.step(30)
        primitives = people_primitives(world)
        capsules = true_capsules(world)
        assert len(capsules) == 2
        np.testing.assert_array_equal(primitives.capsule_a, np.vstack([c.a for c in capsules]))
        np.testing.assert_array_equal(primitives.capsule_b, np.vstack([c.b for c in capsules]))
        np.testing.assert_array_equal(primitives.capsule_radius,
                                      np.concatenate([c.radius for c in capsules]))
        np.testing.assert_array_equal(primitives.obstacle_id,
                                      [0] * len(capsules[0].radius) + [1] * len(
                                          capsules[1].radius))
        later = people_primitives(world, world.sim_time + 1.0)
        np.testing.assert_array_equal(later.capsule_a[:10],
                                      world.people[0].capsules_at(world.sim_time + 1.0).a)
    with SimWorld(config, people=[]) as empty:
        assert people_primitives(empty) is None


def test_node_overrides_leave_unset_values_to_the_config():
    assert node_overrides() == {} and node_overrides('', -1, '', 0.0) == {}
    assert node_overrides('walk, reach', 7, '/arm.urdf', 500) == {
        'scenario': {'name': ['walk', 'reach'], 'seed': 7}, 'world': {'urdf': '/arm.urdf'},
        'physics': {'rate_hz': 500.0}}
    assert node_overrides(seed=0) == {'scenario': {'seed': 0}}
    config = load_sim_config(overrides=node_overrides('walk', 3, '', 480.0))
    assert config.scenario.names == ('walk',) and config.scenario.seed == 3 \
        and config.physics.rate_hz == 480.0
