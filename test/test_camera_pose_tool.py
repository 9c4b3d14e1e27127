"""
mvee_camera_pose.

the optical-frame pose of a camera at a point looking at another, and the pose forms
perception_node accepts (x y z qx qy qz qw, x y z roll pitch yaw).
"""
import numpy as np
import pytest
import yaml

from mvee_avoidance import package_file
from mvee_avoidance.core.geometry.camera import CameraExtrinsics
from mvee_avoidance.core.geometry.transforms import (matrix_to_quaternion, matrix_to_rpy,
                                                     pose_from_values,
                                                     quaternion_to_matrix, rpy_to_matrix)
from mvee_avoidance.sim.config import default_camera, load_sim_config
from mvee_avoidance.tools import camera_pose


def _printed(capsys, argv) -> dict:
    assert camera_pose.main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    return {line.split(':')[0]: [float(v) for v in line.split(':', 1)[1].split()]
            for line in lines if line.startswith('x y z')}


def test_the_simulators_camera_is_reproduced_from_its_eye_and_target(capsys):
    pose = yaml.safe_load(package_file('config', 'sim.yaml').read_text())['cameras'][0]['pose']
    printed = _printed(
        capsys, ['--position', *map(str, pose['eye']), '--look-at', *map(str, pose['target'])])
    seven, six = printed['x y z qx qy qz qw'], printed['x y z roll pitch yaw']
    sim = load_sim_config().cameras[0]           # the pose sim_node renders from
    np.testing.assert_allclose(seven[:3], sim.position, atol=1e-6)
    np.testing.assert_allclose(seven[3:], sim.quaternion, atol=2e-6)
    # as in issue 11
    np.testing.assert_allclose(seven[3:], [-0.294, -0.788, 0.508, 0.189], atol=1e-3)
    np.testing.assert_allclose(rpy_to_matrix(*six[3:]), quaternion_to_matrix(sim.quaternion),
                               atol=1e-5)
    # independently of look_at_rotation: the target lies on the optical z axis in front of the
    # camera, and the world's up points up in the image (-y, REP 103's y is down)
    camera = CameraExtrinsics.from_pose(seven[:3], seven[3:])
    target = camera.to_camera(pose['target'])
    assert target[2] > 1.0 and np.hypot(target[0], target[1]) < 1e-5 * target[2]
    up = camera.rotation.T @ np.array([0.0, 0.0, 1.0])
    assert up[1] < -0.5 and abs(up[0]) < 1e-6
    assert default_camera() == sim


def test_a_camera_looking_straight_along_the_world_x_axis():
    position, q, rpy = camera_pose.look_at_pose([0.0, 0.0, 1.0], [3.0, 0.0, 1.0])
    rotation = quaternion_to_matrix(q)
    # optical z = world x, optical x (right) = world -y, optical y (down) = world -z
    np.testing.assert_allclose(rotation, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(rpy, [-np.pi / 2, 0.0, -np.pi / 2], atol=1e-12)


def test_a_degenerate_look_at_exits_2(capsys):
    assert camera_pose.main(['--position', '0', '0', '1', '--look-at', '0', '0', '0']) == 2
    assert 'parallel' in capsys.readouterr().err


@pytest.mark.parametrize('rpy',
                         [(0.3, -0.4, 2.0), (-2.9, 1.2, -0.1), (0.0, 0.0, 0.0), (1.0, -1.5, 3.0)])
def test_roll_pitch_yaw_round_trips_and_matches_the_seven_value_form(rpy):
    rotation = rpy_to_matrix(*rpy)
    # fixed axes: roll about x first, then pitch about y, then yaw about z
    rx = quaternion_to_matrix([np.sin(rpy[0] / 2), 0, 0, np.cos(rpy[0] / 2)])
    ry = quaternion_to_matrix([0, np.sin(rpy[1] / 2), 0, np.cos(rpy[1] / 2)])
    rz = quaternion_to_matrix([0, 0, np.sin(rpy[2] / 2), np.cos(rpy[2] / 2)])
    np.testing.assert_allclose(rotation, rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(rpy_to_matrix(*matrix_to_rpy(rotation)), rotation, atol=1e-12)
    q = matrix_to_quaternion(rotation)
    _, from_six = pose_from_values([1, 2, 3, *rpy])
    _, from_seven = pose_from_values([1, 2, 3, *q])
    np.testing.assert_allclose(from_six, from_seven, atol=1e-12)


def test_a_pose_is_seven_or_six_values_with_a_unit_quaternion():
    with pytest.raises(ValueError, match='7 values'):
        pose_from_values([1, 2, 3, 0, 0])
    with pytest.raises(ValueError, match='unit length'):
        pose_from_values([1, 2, 3, 0, 0, 0, 0.95])
    _, q = pose_from_values([1, 2, 3, 0, 0, 0, 1.005])      # within the tolerance: normalised
    np.testing.assert_allclose(q, [0, 0, 0, 1], atol=1e-15)
