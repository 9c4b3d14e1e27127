"""
core/geometry/camera and core/geometry/transforms.

decoding, back-projection, the quaternion convention.
"""
import numpy as np
import pybullet
import pytest

from mvee_avoidance.core.geometry.camera import (CameraExtrinsics, CameraIntrinsics, back_project,
                                                 back_project_pixels, decode_depth, encode_depth)
from mvee_avoidance.core.geometry.transforms import (look_at_rotation, matrix_to_quaternion,
                                                     quaternion_to_matrix, quaternions_to_matrices)

KINECT = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


def random_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_to_matrix_matches_pybullet():
    rng = np.random.default_rng(0)
    for q in random_quaternions(rng, 100):
        expected = np.array(pybullet.getMatrixFromQuaternion(q.tolist())).reshape(3, 3)
        np.testing.assert_allclose(quaternion_to_matrix(q), expected, atol=1e-12)


def test_vectorised_quaternions_match_the_scalar_conversion():
    q = random_quaternions(np.random.default_rng(5), 50)
    np.testing.assert_allclose(quaternions_to_matrices(q),
                               [quaternion_to_matrix(row) for row in q], atol=1e-14)
    with pytest.raises(ValueError, match='unit length'):
        quaternions_to_matrices([[0, 0, 0, 2.0]])


def test_matrix_to_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for q in random_quaternions(rng, 200):
        back = matrix_to_quaternion(quaternion_to_matrix(q))
        q_pos = q if q[3] >= 0 else -q
        np.testing.assert_allclose(back, q_pos, atol=1e-10)
    # the pivot branches: rotations by pi about each axis
    for axis in np.eye(3):
        q = np.append(axis, 0.0)
        np.testing.assert_allclose(
            quaternion_to_matrix(matrix_to_quaternion(quaternion_to_matrix(q))),
            quaternion_to_matrix(q), atol=1e-12)


def test_quaternion_rejects_bad_input():
    with pytest.raises(ValueError, match='unit length'):
        quaternion_to_matrix([0, 0, 0, 3.0])
    with pytest.raises(ValueError, match='finite'):
        quaternion_to_matrix([0, 0, np.nan, 1.0])
    with pytest.raises(ValueError, match='shape'):
        quaternion_to_matrix([0, 0, 1.0])
    with pytest.raises(ValueError, match='orthonormal'):
        matrix_to_quaternion(np.diag([1.0, 1.0, -1.0]))


def test_look_at_rotation_points_optical_axis_at_target():
    eye, target = np.array([2.0, -1.5, 1.0]), np.array([0.2, -0.3, 0.3])
    rotation = look_at_rotation(eye, target)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    forward = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(rotation[:, 2], forward, atol=1e-12)
    assert rotation[2, 1] < 0, 'image y (down) must point away from world up'
    with pytest.raises(ValueError, match='parallel'):
        look_at_rotation([0, 0, 1.0], [0, 0, 0.0])


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
@pytest.mark.parametrize('bigendian', [False, True])
@pytest.mark.parametrize('padding', [0, 6])
def test_decode_honours_encoding_step_and_endianness(encoding, bigendian, padding):
    rng = np.random.default_rng(2)
    depth_mm = rng.integers(400, 5000, size=(7, 5)).astype(np.uint16)
    depth_mm[2, 3] = 0
    if encoding == '16UC1':
        pixels = depth_mm.astype('>u2' if bigendian else '<u2')
    else:
        pixels = (depth_mm / 1000.0).astype('>f4' if bigendian else '<f4')
        pixels[2, 3] = np.nan
    rows = pixels.view(np.uint8).reshape(7, -1)
    padded = np.concatenate([rows, np.full((7, padding), 0xAB, np.uint8)], axis=1)
    decoded = decode_depth(padded.tobytes(), 5, 7, rows.shape[1] + padding, encoding, bigendian)
    expected = depth_mm / 1000.0
    valid = depth_mm != 0
    np.testing.assert_allclose(decoded[valid], expected[valid], rtol=1e-6)
    assert np.isnan(decoded[2, 3]) and np.count_nonzero(np.isnan(decoded)) == 1
    assert decoded.dtype == np.float32


def test_decode_applies_range_and_rejects_bad_buffers():
    data, step = encode_depth(np.array([[0.3, 1.0, 5.0]]), '16UC1')
    decoded = decode_depth(data, 3, 1, step, '16UC1', min_depth=0.5, max_depth=4.5)
    assert np.isnan(decoded[0, 0]) and decoded[0, 1] == pytest.approx(1.0) \
        and np.isnan(decoded[0, 2])
    with pytest.raises(ValueError, match='unsupported depth encoding'):
        decode_depth(data, 3, 1, step, 'rgb8')
    with pytest.raises(ValueError, match='shorter than'):
        decode_depth(data, 3, 1, 4, '16UC1')
    with pytest.raises(ValueError, match='expected step\\*height'):
        decode_depth(data[:-2], 3, 1, step, '16UC1')
    with pytest.raises(ValueError, match='positive'):
        decode_depth(b'', 0, 1, 0, '16UC1')


def test_encode_decode_round_trip_quantises_to_millimetres():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 4.5, size=(48, 64))
    depth[5, 5] = np.nan
    data, step = encode_depth(depth, '16UC1')
    back = decode_depth(data, 64, 48, step, '16UC1')
    ok = np.isfinite(depth)
    assert np.max(np.abs(back[ok] - depth[ok])) <= 0.5e-3 + 1e-6
    assert np.isnan(back[5, 5])


def test_back_projection_matches_the_pinhole_formula_and_projects_back():
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.5, 4.5, size=(480, 640)).astype(np.float32)
    extrinsics = CameraExtrinsics(look_at_rotation([2.0, -1.0, 1.0], [0, 0, 0.3]),
                                  np.array([2.0, -1.0, 1.0]))
    world = back_project(depth, KINECT, extrinsics)
    v, u = 123, 456
    d = float(depth[v, u])
    camera_point = np.array([(u - 319.5) * d / 525.0, (v - 239.5) * d / 525.0, d])
    np.testing.assert_allclose(
        world[v, u], extrinsics.rotation @ camera_point + extrinsics.translation, atol=1e-9)
    pixels = KINECT.project(extrinsics.to_camera(world.reshape(-1, 3)))
    vv, uu = np.mgrid[0:480, 0:640]
    np.testing.assert_allclose(pixels, np.column_stack([uu.ravel(), vv.ravel()]), atol=1e-6)
    selected = back_project_pixels([u], [v], [d], KINECT, extrinsics)
    np.testing.assert_allclose(selected[0], world[v, u], atol=1e-9)


def test_intrinsics_validation():
    with pytest.raises(ValueError, match='fx, fy > 0'):
        CameraIntrinsics(0.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ValueError, match='9 values'):
        CameraIntrinsics.from_matrix([1, 2, 3], 10, 10)
    k = CameraIntrinsics.from_matrix(KINECT.matrix.ravel(), 640, 480)
    assert k == KINECT
    with pytest.raises(ValueError, match='expect'):
        back_project(np.zeros((10, 10)), KINECT)
