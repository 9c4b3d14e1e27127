"""
Tests of core/geometry/kinematics against pybullet and independent references.

core/geometry/kinematics against pybullet's own forward kinematics and Jacobians, finite
differences,
brute-force skeleton construction and the default arm's stated geometry.
"""
import contextlib
import dataclasses
import os
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pybullet
import pybullet_data
import pytest

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.kinematics import ArmModel, ForwardKinematics, RobotSkeleton

N_CONFIGS = 200
# pybullet parses URDF numbers in single precision (~1e-8 m here) and carries ~1e-7 of rounding.
PYBULLET_TOL = 1e-6
KUKA_PATH = os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'model.urdf')
PAPER_GOAL = np.array([0.0, -0.65, 0.45])


# --------------------------------------------------------------------------- pybullet reference
class PyBulletArm:
    """A URDF loaded in its own DIRECT pybullet client, queried by joint and link names."""

    def __init__(self, client, body):
        self.client = client
        self.body = body
        self.joint_index, self.link_index, self.joint_axis = {}, {}, {}
        self.movable = []
        for i in range(pybullet.getNumJoints(body, physicsClientId=client)):
            info = pybullet.getJointInfo(body, i, physicsClientId=client)
            name, link = info[1].decode(), info[12].decode()
            self.joint_index[name] = i
            self.link_index[link] = i
            self.joint_axis[name] = np.array(info[13])
            if info[2] != pybullet.JOINT_FIXED:
                self.movable.append(i)

    def set_q(self, joint_names, q):
        """Set the named joints to q and every other movable joint to 0."""
        values = dict.fromkeys(self.movable, 0.0)
        values.update({self.joint_index[name]: float(v) for name, v in zip(joint_names, q)})
        self._positions = [values[i] for i in self.movable]
        for i, value in values.items():
            pybullet.resetJointState(self.body, i, value, physicsClientId=self.client)

    def link_frame(self, link):
        """World pose of a (non-root) link frame: (4,4)."""
        state = pybullet.getLinkState(self.body, self.link_index[link],
                                      computeForwardKinematics=True, physicsClientId=self.client)
        transform = np.eye(4)
        transform[:3, :3] = np.reshape(pybullet.getMatrixFromQuaternion(state[5]), (3, 3))
        transform[:3, 3] = state[4]
        return transform

    def jacobian(self, link, local_point, joint_names):
        """Linear Jacobian (3,7) of a point in the link frame, columns in joint_names order."""
        zeros = [0.0] * len(self.movable)
        linear, _ = pybullet.calculateJacobian(self.body, self.link_index[link],
                                               list(map(float, local_point)),
                                               self._positions, zeros, zeros,
                                               physicsClientId=self.client)
        linear = np.array(linear)
        columns = [self.movable.index(self.joint_index[name]) for name in joint_names]
        return linear[:, columns]


@contextlib.contextmanager
def pybullet_arm(path):
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        yield PyBulletArm(client, body)
    finally:
        pybullet.disconnect(physicsClientId=client)


# --------------------------------------------------------------------------- random chains
def _origin(rng, zero_translation=False):
    xyz = np.zeros(3) if zero_translation else rng.uniform(-0.15, 0.15, 3)
    rpy = rng.uniform(-np.pi, np.pi, 3)
    return (f'<origin xyz="{float(xyz[0])!r} {float(xyz[1])!r} {float(xyz[2])!r}" '
            f'rpy="{float(rpy[0])!r} {float(rpy[1])!r} {float(rpy[2])!r}"/>')


def _link(name, radius=None):
    inertial = ('<inertial><mass value="0.5"/>'
                '<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>'
                '</inertial>')
    collision = '' if radius is None else (
        f'<collision><geometry><sphere radius="{radius}"/></geometry></collision>'
        f'<collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="{radius}" length="0.1"/>'
        f'</geometry></collision>')
    return f'<link name="{name}">{inertial}{collision}</link>'


def random_chain_urdf(rng):
    """
    Return a random 7-joint serial URDF exercising everything the parser folds and ignores.

    A fixed world -> base joint, fixed links between some revolute joints, coincident joint
    origins, random (unit) axes and rpy, one continuous joint, fixed flange and tool after the
    last joint, and an off-chain branch (a fixed sensor and a revolute finger) on link3.
    """
    links = [_link('world'), _link('base')]
    joints = ['<joint name="world_to_base" type="fixed"><parent link="world"/><child link="base"/>'
              f'{_origin(rng)}</joint>']
    parent = 'base'
    continuous = rng.integers(1, 8)
    for k in range(1, 8):
        if rng.random() < 0.4:
            links.append(_link(f'mid{k}'))
            joints.append(f'<joint name="fixed_mid{k}" type="fixed"><parent link="{parent}"/>'
                          f'<child link="mid{k}"/>{_origin(rng)}</joint>')
            parent = f'mid{k}'
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        kind = 'continuous' if k == continuous else 'revolute'
        limit = ('<limit effort="10" velocity="2"/>' if kind == 'continuous'
                 else f'<limit lower="{float(-rng.uniform(1, 3))!r}" '
                      f'upper="{float(rng.uniform(1, 3))!r}" effort="10" velocity="2"/>')
        links.append(_link(f'link{k}', radius=0.03 + 0.01 * k))
        joints.append(f'<joint name="j{k}" type="{kind}"><parent link="{parent}"/><child '
                      f'link="link{k}"/>{_origin(rng, zero_translation=rng.random() < 0.3)}'
                      f'<axis xyz="{float(axis[0])!r} {float(axis[1])!r} '
                      f'{float(axis[2])!r}"/>{limit}</joint>')
        parent = f'link{k}'
    for name, parent_name in (('flange', 'link7'), ('tool', 'flange'), ('sensor', 'link3'),
                              ('finger', 'link3')):
        links.append(_link(name))
        kind = 'revolute' if name == 'finger' else 'fixed'
        extra = '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>' \
            if kind == 'revolute' else ''
        joints.append(f'<joint name="{name}_joint" type="{kind}"><parent link="{parent_name}"/>'
                      f'<child link="{name}"/>{_origin(rng)}{extra}</joint>')
    return '<?xml version="1.0"?><robot name="random_chain">' + ''.join(links
                                                                        + joints) + '</robot>'


@pytest.fixture(scope='module')
def arm():
    return ArmModel.from_urdf(default_urdf_path())


@pytest.fixture(scope='module')
def kuka():
    return ArmModel.from_urdf(KUKA_PATH)


@pytest.fixture(scope='module')
def random_chain_paths(tmp_path_factory):
    rng = np.random.default_rng(7)
    paths = []
    for i in range(3):
        path = tmp_path_factory.mktemp('chains') / f'random_chain_{i}.urdf'
        path.write_text(random_chain_urdf(rng))
        paths.append(path)
    return paths


def _models_to_check(random_chain_paths):
    """
    Return (URDF path, model) pairs to check.

    (URDF path, model) pairs covering the default arm, kuka (with a tool offset) and random
    chains.
    """
    cases = [(default_urdf_path(), ArmModel.from_urdf(default_urdf_path())),
             (KUKA_PATH, ArmModel.from_urdf(KUKA_PATH)),
             (KUKA_PATH, ArmModel.from_urdf(KUKA_PATH, tool_offset=[0.01, -0.02, 0.126]))]
    cases += [(path, ArmModel.from_urdf(path)) for path in random_chain_paths]
    return cases


# --------------------------------------------------------------------------- against pybullet
@pytest.mark.parametrize('case',
                         ['default', 'kuka', 'kuka_tool_offset', 'random0', 'random1', 'random2'])
def test_forward_kinematics_matches_pybullet(case, random_chain_paths):
    names = ['default', 'kuka', 'kuka_tool_offset', 'random0', 'random1', 'random2']
    path, model = _models_to_check(random_chain_paths)[names.index(case)]
    n_configs = N_CONFIGS if case in ('default', 'kuka') else 50
    rng = np.random.default_rng(100 + names.index(case))
    with pybullet_arm(path) as sim:
        non_root = [name for name in model.chain_link_names if name in sim.link_index]
        assert len(non_root) == len(model.chain_link_names) - (
            model.base_link not in sim.link_index)
        for _ in range(n_configs):
            q = model.random_configuration(rng)
            sim.set_q(model.joint_names, q)
            fk = model.forward(q)
            # Every link rigid in the chain, by name (fixed links included).
            for link in non_root:
                np.testing.assert_allclose(model.link_transform(fk, link), sim.link_frame(link),
                                           atol=PYBULLET_TOL, rtol=0)
            # Link frames 1..7 and the joint frames: URDF child link frame = joint frame.
            for k, joint in enumerate(model.joint_names):
                frame = sim.link_frame(model.link_names[k + 1])
                np.testing.assert_allclose(fk.link_transforms[k + 1], frame, atol=PYBULLET_TOL,
                                           rtol=0)
                np.testing.assert_allclose(fk.joint_positions[k], frame[:3, 3], atol=PYBULLET_TOL,
                                           rtol=0)
                axis = frame[:3, :3] @ sim.joint_axis[joint]
                np.testing.assert_allclose(fk.joint_axes[k], axis / np.linalg.norm(axis),
                                           atol=PYBULLET_TOL, rtol=0)
            tip = sim.link_frame(model.tip_link)
            np.testing.assert_allclose(fk.tool_point, tip[:3, :3] @ model.tool_offset + tip[:3, 3],
                                       atol=PYBULLET_TOL, rtol=0)
            np.testing.assert_allclose(fk.tool_transform[:3, :3], tip[:3, :3], atol=PYBULLET_TOL,
                                       rtol=0)
            np.testing.assert_array_equal(model.tool_point(q), fk.tool_point)
            np.testing.assert_array_equal(model.joint_positions(q), fk.joint_positions)
            np.testing.assert_array_equal(model.joint_axes(q), fk.joint_axes)


@pytest.mark.parametrize('case',
                         ['default', 'kuka', 'kuka_tool_offset', 'random0', 'random1', 'random2'])
def test_point_jacobians_match_pybullet(case, random_chain_paths):
    names = ['default', 'kuka', 'kuka_tool_offset', 'random0', 'random1', 'random2']
    path, model = _models_to_check(random_chain_paths)[names.index(case)]
    n_configs = N_CONFIGS if case in ('default', 'kuka') else 50
    rng = np.random.default_rng(200 + names.index(case))
    with pybullet_arm(path) as sim:
        links = [name for name in model.chain_link_names if name in sim.link_index]
        for _ in range(n_configs):
            q = model.random_configuration(rng)
            sim.set_q(model.joint_names, q)
            fk = model.forward(q)
            local_points = rng.uniform(-0.2, 0.2, (len(links), 3))
            world_points, expected = [], []
            for link, local in zip(links, local_points):
                frame = sim.link_frame(link)
                world = frame[:3, :3] @ local + frame[:3, 3]
                reference = sim.jacobian(link, local, model.joint_names)
                np.testing.assert_allclose(model.point_jacobian(q, link, world), reference,
                                           atol=PYBULLET_TOL, rtol=0)
                world_points.append(world)
                expected.append(reference)
            indices = np.array([model.link_index(link) for link in links])
            np.testing.assert_allclose(model.point_jacobians(fk, indices, np.array(world_points)),
                                       np.array(expected), atol=PYBULLET_TOL, rtol=0)
            np.testing.assert_allclose(model.tool_jacobian(fk),
                                       sim.jacobian(model.tip_link, model.tool_offset,
                                                    model.joint_names),
                                       atol=PYBULLET_TOL, rtol=0)


def test_random_chain_structure_is_detected(random_chain_paths):
    for path in random_chain_paths:
        model = ArmModel.from_urdf(path)
        assert model.base_link == 'world'
        assert model.tip_link == 'tool'
        assert model.joint_names == tuple(f'j{k}' for k in range(1, 8))
        assert model.link_names == ('world',) + tuple(f'link{k}' for k in range(1, 8))
        assert model.link_index('base') == 0 and model.link_index('sensor') == 3
        assert model.link_index('flange') == 7 and model.link_index('tool') == 7
        assert 'finger' not in model.chain_link_names  # behind a joint that is not on the chain
        continuous = [k for k in range(7) if not np.isfinite(model.joint_limits.upper[k])]
        assert len(continuous) == 1 and model.joint_limits.lower[continuous[0]] == -np.inf


# --------------------------------------------------------------------------- default arm geometry
def _urdf_sphere_radii(path, link):
    root = ET.parse(path).getroot()
    element = next(e for e in root.findall('link') if e.get('name') == link)
    return {float(s.get('radius')) for s in element.iter('sphere')}


def test_default_arm_zero_pose_and_skeleton(arm):
    fk = arm.forward(np.zeros(7))
    np.testing.assert_allclose(fk.tool_point, [0.0, 0.0, 0.899], atol=1e-12)
    np.testing.assert_allclose(fk.joint_positions[:, 2], [0.0, 0.10, 0.50, 0.50, 0.80, 0.80, 0.80],
                               atol=1e-12)
    np.testing.assert_allclose(fk.joint_positions[:, :2], 0.0, atol=1e-12)
    skeleton = arm.skeleton(np.zeros(7))
    assert isinstance(skeleton, RobotSkeleton)
    assert arm.n_segments == 4
    np.testing.assert_allclose(skeleton.points,
                               [[0, 0, 0], [0, 0, 0.1], [0, 0, 0.5], [0, 0, 0.8], [0, 0, 0.899]],
                               atol=1e-12)
    np.testing.assert_array_equal(skeleton.start, skeleton.points[:-1])
    np.testing.assert_array_equal(skeleton.end, skeleton.points[1:])
    np.testing.assert_array_equal(skeleton.link_index, [1, 2, 4, 7])
    np.testing.assert_allclose(skeleton.radius, [0.07, 0.06, 0.05, 0.045], atol=0)
    # The radii are the URDF's collision spheres of the segment links, read independently here.
    for radius, link in zip(skeleton.radius, ['link1', 'link2', 'link4', 'link7']):
        assert _urdf_sphere_radii(default_urdf_path(), link) == {radius}
    assert arm.tip_link == 'tool0' and arm.link_index('tool0') == 7


def test_paper_goal_is_within_reach(arm):
    skeleton = arm.skeleton(np.zeros(7))
    shoulder = skeleton.points[1]
    reach = np.linalg.norm(np.diff(skeleton.points[1:], axis=0), axis=1).sum()
    distance = np.linalg.norm(PAPER_GOAL - shoulder)
    assert distance < reach - 0.05
    # And reachable within the joint limits: damped least squares on our model, checked in
    # pybullet.
    limits = arm.joint_limits
    rng = np.random.default_rng(3)
    q = arm.random_configuration(rng) * 0.3
    for _ in range(300):
        error = PAPER_GOAL - arm.tool_point(q)
        jac = arm.tool_jacobian(q)
        q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), error),
                    limits.lower, limits.upper)
    assert np.all((q >= limits.lower) & (q <= limits.upper))
    with pybullet_arm(default_urdf_path()) as sim:
        sim.set_q(arm.joint_names, q)
        np.testing.assert_allclose(sim.link_frame('tool0')[:3, 3], PAPER_GOAL, atol=1e-5)


# --------------------------------------------------------------------------- self-consistency
@pytest.mark.parametrize('which', ['default', 'kuka'])
def test_point_jacobian_matches_central_differences(which, arm, kuka):
    model = arm if which == 'default' else kuka
    rng = np.random.default_rng(11)
    step = 1e-6
    for _ in range(30):
        q = model.random_configuration(rng)
        for link in model.chain_link_names:
            local = np.append(rng.uniform(-0.2, 0.2, 3), 1.0)
            point = model.link_transform(q, link) @ local
            numeric = np.empty((3, 7))
            for k in range(7):
                dq = np.zeros(7)
                dq[k] = step
                numeric[:, k] = ((model.link_transform(q + dq, link) @ local)
                                 - (model.link_transform(q - dq, link) @ local))[:3] / (2 * step)
            np.testing.assert_allclose(model.point_jacobian(q, link, point[:3]), numeric,
                                       atol=1e-8, rtol=0)


def test_link_by_name_equals_link_by_index(arm, kuka):
    rng = np.random.default_rng(5)
    for model in (arm, kuka):
        q = model.random_configuration(rng)
        point = rng.normal(size=3)
        for index, name in enumerate(model.link_names):
            assert model.link_index(name) == index
            assert model.link_index(np.int64(index)) == index
            np.testing.assert_array_equal(model.link_transform(q, name),
                                          model.link_transform(q, index))
            np.testing.assert_array_equal(model.point_jacobian(q, name, point),
                                          model.point_jacobian(q, index, point))
        np.testing.assert_array_equal(model.link_transform(q, 0), np.eye(4))
    q = arm.random_configuration(rng)
    np.testing.assert_array_equal(arm.point_jacobian(q, 'tool0', point),
                                  arm.point_jacobian(q, 7, point))


def test_jacobian_columns_vanish_beyond_the_link(arm):
    rng = np.random.default_rng(9)
    q = arm.random_configuration(rng)
    fk = arm.forward(q)
    indices = rng.integers(0, 8, 40)
    points = rng.normal(size=(40, 3))
    batch = arm.point_jacobians(fk, indices, points)
    assert batch.shape == (40, 3, 7)
    for jac, index, point in zip(batch, indices, points):
        np.testing.assert_array_equal(jac[:, index:], 0.0)
        np.testing.assert_allclose(jac, arm.point_jacobian(q, int(index), point), atol=1e-15,
                                   rtol=0)
        # Brute force: the rigid-body velocity of the point for each unit joint rate.
        for k in range(index):
            expected = np.cross(fk.joint_axes[k], point - fk.joint_positions[k])
            np.testing.assert_allclose(jac[:, k], expected, atol=1e-14, rtol=0)
    assert arm.point_jacobians(fk, np.zeros(0, int), np.zeros((0, 3))).shape == (0, 3, 7)


def _brute_force_skeleton(model, fk):
    points, link_index = [fk.joint_positions[0]], []
    for k in range(1, 7):
        if np.linalg.norm(fk.joint_positions[k] - points[-1]) > 1e-9:
            link_index.append(k)   # the previous group ended with joint k (1-based)
            points.append(fk.joint_positions[k])
    link_index.append(7)
    points.append(fk.tool_point)
    return np.array(points), np.array(link_index)


def test_skeleton_matches_brute_force_and_is_rigid_in_its_links(arm, kuka, random_chain_paths):
    rng = np.random.default_rng(13)
    models = [arm, kuka] + [ArmModel.from_urdf(p) for p in random_chain_paths]
    for model in models:
        q0 = model.random_configuration(rng)
        fk0 = model.forward(q0)
        skeleton0 = model.skeleton(fk0)
        points, link_index = _brute_force_skeleton(model, fk0)
        np.testing.assert_allclose(skeleton0.points, points, atol=1e-12)
        np.testing.assert_array_equal(skeleton0.link_index, link_index)
        inverse0 = [np.linalg.inv(fk0.link_transforms[i]) for i in skeleton0.link_index]
        for _ in range(20):
            fk = model.forward(model.random_configuration(rng))
            skeleton = model.skeleton(fk)
            for s, index in enumerate(skeleton.link_index):
                # Both endpoints keep their coordinates in the segment's link frame.
                relative = np.linalg.inv(fk.link_transforms[index])
                for now, before in ((skeleton.start[s], skeleton0.start[s]),
                                    (skeleton.end[s], skeleton0.end[s])):
                    np.testing.assert_allclose((relative @ np.append(now, 1))[:3],
                                               (inverse0[s] @ np.append(before, 1))[:3],
                                               atol=1e-12)
    # kuka: distinct joints, the tool point (link 7 origin) on joint 7, mesh collision -> radii
    # fitted to the meshes (checked against the meshes in test_capsule_fit.py).
    skeleton = kuka.skeleton(np.zeros(7))
    assert kuka.n_segments == 7
    assert kuka.radius_sources == ('mesh',) * 7
    np.testing.assert_array_equal(skeleton.radius, kuka.segment_radii)
    np.testing.assert_allclose(skeleton.end[-1], skeleton.start[-1], atol=1e-12)
    # random chains: radii from their collision spheres/cylinders (0.03 + 0.01 k for link k).
    for path in random_chain_paths:
        model = ArmModel.from_urdf(path)
        np.testing.assert_allclose(model.segment_radii, 0.03 + 0.01 * model.segment_link_indices,
                                   atol=1e-12)


def test_radius_options(arm):
    # the iiwa's links are meshes only: fitted radii (test_capsule_fit.py), or without fitting
    # the default radius
    kuka = ArmModel.from_urdf(KUKA_PATH, default_radius=0.08, fit_meshes=False)
    np.testing.assert_array_equal(kuka.segment_radii, np.full(7, 0.08))
    assert ArmModel.from_urdf(KUKA_PATH, default_radius=0.08).radius_sources == ('mesh',) * 7
    override = ArmModel.from_urdf(default_urdf_path(), radii=[0.1, 0.09, 0.08, 0.07])
    np.testing.assert_array_equal(override.skeleton(np.zeros(7)).radius, [0.1, 0.09, 0.08, 0.07])
    by_link = ArmModel.from_urdf(default_urdf_path(), radii={'link4': 0.2, 7: 0.3})
    np.testing.assert_array_equal(by_link.segment_radii, [0.07, 0.06, 0.2, 0.3])
    np.testing.assert_array_equal(arm.segment_radii, [0.07, 0.06, 0.05, 0.045])


def test_results_are_frozen_and_copied(arm):
    q = np.zeros(7)
    fk = arm.forward(q)
    assert isinstance(fk, ForwardKinematics)
    q[0] = 1.0
    assert fk.q[0] == 0.0
    with pytest.raises(ValueError, match='read-only'):
        fk.link_transforms[1, 0, 0] = 2.0
    with pytest.raises(ValueError, match='read-only'):
        fk.tool_point[0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        fk.tool_point = np.zeros(3)
    skeleton = arm.skeleton(fk)
    with pytest.raises(ValueError, match='read-only'):
        skeleton.radius[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        skeleton.points = None


def test_urdf_loads_without_mesh_files(tmp_path):
    lonely = tmp_path / 'model.urdf'
    shutil.copy(KUKA_PATH, lonely)   # its meshes/ folder is not copied
    model = ArmModel.from_urdf(lonely)
    reference = ArmModel.from_urdf(KUKA_PATH)
    q = np.linspace(-1, 1, 7)
    np.testing.assert_array_equal(model.forward(q).link_transforms,
                                  reference.forward(q).link_transforms)
    # the meshes it names are missing: default radii, the files listed, the base skipped
    np.testing.assert_array_equal(model.segment_radii, np.full(7, 0.05))
    assert model.radius_sources == ('default',) * 7 \
        and model.base_capsules.skipped == ('lbr_iiwa_link_0',)
    assert model.unread_meshes == tuple(sorted(f'meshes/link_{k}.stl' for k in range(8)))


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize('q, match', [
    (np.zeros(6), r'q must have shape \(7,\)'),
    (np.zeros((7, 1)), r'q must have shape \(7,\)'),
    (np.array([0, 0, np.nan, 0, 0, 0, 0]), 'q must be finite'),
    (np.array([0, 0, 0, np.inf, 0, 0, 0]), 'q must be finite'),
])
def test_bad_q_raises(arm, q, match):
    for call in (arm.forward, arm.joint_positions, arm.tool_point, arm.skeleton, arm.tool_jacobian,
                 lambda q: arm.point_jacobian(q, 3, np.zeros(3)),
                 lambda q: arm.link_transform(q, 'link2')):
        with pytest.raises(ValueError, match=match):
            call(q)


@pytest.mark.parametrize('link, match', [
    ('no_such_link', "unknown link 'no_such_link'"),
    (8, r'link index must be in 0\.\.7, got 8'),
    (-1, r'link index must be in 0\.\.7, got -1'),
    (True, 'link must be a link name or an index'),
    (2.0, 'link must be a link name or an index'),
])
def test_bad_link_raises(arm, link, match):
    with pytest.raises(ValueError, match=match):
        arm.point_jacobian(np.zeros(7), link, np.zeros(3))
    with pytest.raises(ValueError, match=match):
        arm.link_transform(np.zeros(7), link)


def test_bad_points_raise(arm):
    fk = arm.forward(np.zeros(7))
    with pytest.raises(ValueError, match=r'point must have shape \(3,\)'):
        arm.point_jacobian(fk, 2, np.zeros(2))
    with pytest.raises(ValueError, match='point must be finite'):
        arm.point_jacobian(fk, 2, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r'points must have shape \(2, 3\)'):
        arm.point_jacobians(fk, [1, 2], np.zeros((3, 3)))
    with pytest.raises(ValueError, match='points must be finite'):
        arm.point_jacobians(fk, [1, 2], [[0, 0, 0], [np.inf, 0, 0]])
    with pytest.raises(ValueError, match='link_indices must be a 1-D integer array'):
        arm.point_jacobians(fk, [1.0, 2.0], np.zeros((2, 3)))
    with pytest.raises(ValueError, match='link_indices must be a 1-D integer array'):
        arm.point_jacobians(fk, [[1, 2]], np.zeros((2, 3)))
    for bad in ([1, 8], [-1, 2]):
        with pytest.raises(ValueError, match=r'link_indices must be in 0\.\.7'):
            arm.point_jacobians(fk, bad, np.zeros((2, 3)))


def _edited_default_urdf(tmp_path, *replacements):
    text = default_urdf_path().read_text()
    for old, new in replacements:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / 'edited.urdf'
    path.write_text(text)
    return path


def test_bad_urdf_raises(tmp_path):
    with pytest.raises(ValueError, match='URDF file not found'):
        ArmModel.from_urdf(tmp_path / 'missing.urdf')
    broken = tmp_path / 'broken.urdf'
    for text in ('this is not XML', '<robot><link name="a"/></robot>'):
        broken.write_text(text)
        with pytest.raises(ValueError, match='cannot parse URDF'):
            ArmModel.from_urdf(broken)
    dangling = tmp_path / 'dangling.urdf'
    dangling.write_text('<robot name="x"><link name="a"/><joint name="j" type="fixed"><parent '
                        'link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="joint 'j' refers to unknown link 'b'"):
        ArmModel.from_urdf(dangling)
    six = _edited_default_urdf(tmp_path,
                               ('name="joint7" type="revolute"', 'name="joint7" type="fixed"'))
    with pytest.raises(ValueError,
                       match='no serial chain of exactly 7 revolute/continuous joints'):
        ArmModel.from_urdf(six)
    with pytest.raises(ValueError, match='has 6 revolute/continuous joints, expected exactly 7'):
        ArmModel.from_urdf(six, tip_link='tool0')
    eight = _edited_default_urdf(tmp_path, ('name="tool0_joint" type="fixed"',
                                            'name="tool0_joint" type="revolute"'),
                                 ('<origin xyz="0 0 0.099" rpy="0 0 0"/>\n  </joint>',
                                  '<origin xyz="0 0 0.099" rpy="0 0 0"/><axis xyz="0 0 1"/>'
                                  '<limit lower="-1" upper="1" velocity="1" effort="1"/>\n  '
                                  '</joint>'))
    with pytest.raises(ValueError, match='no serial chain of exactly 7'):
        ArmModel.from_urdf(eight)
    assert ArmModel.from_urdf(eight, tip_link='link7').tip_link == 'link7'
    prismatic = _edited_default_urdf(
        tmp_path, ('name="joint3" type="revolute"', 'name="joint3" type="prismatic"'))
    with pytest.raises(ValueError,
                       match="joint 'joint3' on the chain has unsupported type 'prismatic'"):
        ArmModel.from_urdf(prismatic, tip_link='tool0')
    default = default_urdf_path()
    with pytest.raises(ValueError, match="unknown tip_link 'hand'"):
        ArmModel.from_urdf(default, tip_link='hand')
    with pytest.raises(ValueError, match="unknown base_link 'pedestal'"):
        ArmModel.from_urdf(default, base_link='pedestal')
    with pytest.raises(ValueError,
                       match="tip_link 'link1' is not a descendant of base_link 'link3'"):
        ArmModel.from_urdf(default, base_link='link3', tip_link='link1')


def test_two_arms_are_ambiguous(tmp_path):
    rng = np.random.default_rng(17)
    first = ET.fromstring(random_chain_urdf(rng))
    second = ET.fromstring(random_chain_urdf(rng))
    for element in second:   # rename the second arm and hang it on the first one's world link
        for attribute in ('name', 'link'):
            if element.get(attribute):
                element.set(attribute, 'b_' + element.get(attribute))
        for child in element:
            if child.get('link'):
                child.set('link', 'b_' + child.get('link'))
    for element in second:
        if element.tag == 'link' and element.get('name') == 'b_world':
            continue
        if element.tag == 'joint' and element.get('name') == 'b_world_to_base':
            element.find('parent').set('link', 'world')
        first.append(element)
    path = tmp_path / 'two_arms.urdf'
    path.write_text(ET.tostring(first, encoding='unicode'))
    with pytest.raises(ValueError, match='several 7-joint chains'):
        ArmModel.from_urdf(path)
    assert ArmModel.from_urdf(path, tip_link='b_tool').joint_names == tuple(f'b_j{k}'
                                                                            for k in range(1, 8))


def test_bad_radii_and_tool_offset_raise(tmp_path):
    default = default_urdf_path()
    inconsistent = _edited_default_urdf(tmp_path, ('<geometry><sphere '
                                                   'radius="0.05"/></geometry>\n    </collision>',
                                                   '<geometry><sphere radius="0.055"/>'
                                                   '</geometry>\n    </collision>'))
    with pytest.raises(ValueError, match='inconsistent capsule radii for skeleton segment 2'):
        ArmModel.from_urdf(inconsistent)
    assert ArmModel.from_urdf(inconsistent, radii={'link4': 0.05}).segment_radii[2] == 0.05
    with pytest.raises(ValueError, match=r'radii must have shape \(4,\)'):
        ArmModel.from_urdf(default, radii=[0.1, 0.1])
    with pytest.raises(ValueError, match='radii\\[1\\] must be a positive finite number'):
        ArmModel.from_urdf(default, radii=[0.1, -0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match='radii\\[2\\] must be a positive finite number'):
        ArmModel.from_urdf(default, radii=[0.1, 0.1, np.nan, 0.1])
    with pytest.raises(ValueError,
                       match="radii key 'link3' .* is not the link of any skeleton segment"):
        ArmModel.from_urdf(default, radii={'link3': 0.1})
    with pytest.raises(ValueError, match="unknown link 'elbow'"):
        ArmModel.from_urdf(default, radii={'elbow': 0.1})
    with pytest.raises(ValueError, match='default_radius must be a positive finite number'):
        ArmModel.from_urdf(KUKA_PATH, default_radius=0.0)
    with pytest.raises(ValueError, match=r'tool_offset must have shape \(3,\)'):
        ArmModel.from_urdf(default, tool_offset=[0.0, 0.1])
    with pytest.raises(ValueError, match='tool_offset must be finite'):
        ArmModel.from_urdf(default, tool_offset=[0.0, np.nan, 0.1])


def test_reach_margin_is_a_necessary_condition_checked_by_sampling():
    """Every tool point the arm actually reaches has a margin >= 0; points far beyond do not."""
    model = ArmModel.from_urdf(default_urdf_path())
    rng = np.random.default_rng(11)
    margins = [model.reach_margin(model.tool_point(model.random_configuration(rng)))
               for _ in range(300)]
    assert min(margins) >= -1e-9
    # the stretched arm reaches exactly its length from the shoulder (closed form: 0.799 m)
    assert model.reach_margin([0.0, 0.0, 0.899]) == pytest.approx(0.0, abs=1e-9)
    assert model.reach_margin([0.0, -0.799, 0.1]) == pytest.approx(0.0, abs=1e-9)
    assert model.reach_margin([0.0, -0.9, 0.1]) == pytest.approx(-0.101, abs=1e-9)
    assert model.reach_margin([0.0, -0.65, 0.45]) > 0.05
    with pytest.raises(ValueError, match='point'):
        model.reach_margin([0.0, np.nan, 0.0])
