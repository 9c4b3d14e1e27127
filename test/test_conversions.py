"""conversions: every message encoding round-trips, and malformed messages give clear errors."""
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

from mvee_avoidance.testing.geometry import random_rotation
from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry.camera import CameraIntrinsics
from mvee_avoidance.core.geometry import PrimitiveSet

JOINTS = [f'joint{i}' for i in range(1, 8)]


def test_stamps_round_trip_and_reject_negative():
    for seconds in (0.0, 1.5, 12345.678901234):
        assert conversions.stamp_to_seconds(conversions.seconds_to_stamp(seconds)) \
            == pytest.approx(seconds, abs=1e-9)
    with pytest.raises(ValueError, match='>= 0'):
        conversions.seconds_to_stamp(-1.0)


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_depth_image_round_trip(encoding):
    depth = np.random.default_rng(0).uniform(0.5, 4.5, size=(30, 40))
    depth[3, 4] = np.nan
    msg = conversions.array_to_depth_image(depth, encoding, 2.5, 'camera_depth_optical_frame')
    assert (msg.width, msg.height, msg.encoding) == (40, 30, encoding)
    assert msg.header.frame_id == 'camera_depth_optical_frame'
    back = conversions.depth_image_to_array(msg)
    ok = np.isfinite(depth)
    tolerance = 0.5e-3 + 1e-6 if encoding == '16UC1' else 1e-6
    np.testing.assert_allclose(back[ok], depth[ok], atol=tolerance)
    assert np.isnan(back[3, 4])


def sim_node_image_before(pixels, encoding, seconds, frame_id):
    """Return the Image sim_node built by hand before encoded_depth_image (the reference)."""
    from sensor_msgs.msg import Image
    image = Image()
    image.header = conversions.header(seconds, frame_id)
    image.height, image.width = int(pixels.shape[0]), int(pixels.shape[1])
    image.encoding = encoding
    image.is_bigendian = 0
    if encoding == '16UC1':
        image.step = image.width * 2
        image.data = pixels.astype('<u2').tobytes()
    else:
        image.step = image.width * 4
        image.data = pixels.astype('<f4').tobytes()
    return image


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_encoded_depth_image_writes_the_pixels_as_they_are(encoding):
    rng = np.random.default_rng(1)
    depth_mm = rng.integers(0, 6000, size=(30, 40)).astype(np.uint16)     # 0 = no reading
    depth_m = np.where(depth_mm > 0, rng.uniform(0.4, 6.0, depth_mm.shape),
                       np.nan).astype(np.float32)
    pixels = depth_mm if encoding == '16UC1' else depth_m
    # as they are, not C-contiguous, and in another type (float64 metres; big-endian millimetres)
    other = pixels.astype(np.float64) if encoding == '32FC1' else pixels.astype('>u2')
    for given in (pixels, pixels[:, ::-1], other):
        msg = conversions.encoded_depth_image(given, encoding, 12.345,
                                              'camera_depth_optical_frame')
        assert msg == sim_node_image_before(np.asarray(given), encoding, 12.345,
                                            'camera_depth_optical_frame')
    msg = conversions.encoded_depth_image(pixels, encoding, 12.345, 'cam')
    assert (msg.width, msg.height, msg.step,
            msg.is_bigendian) == (40, 30, 40 * (2 if encoding == '16UC1' else 4), 0)
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 345_000_000
    dtype = '<u2' if encoding == '16UC1' else '<f4'
    np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), dtype=dtype).reshape(30, 40),
                                  pixels)
    decoded = conversions.depth_image_to_array(msg)
    expected = np.where(depth_mm > 0, depth_mm * np.float32(1e-3), np.nan) if encoding == '16UC1' \
        else depth_m
    np.testing.assert_array_equal(decoded, expected)


def test_encoded_depth_image_rejects_other_encodings_and_shapes():
    with pytest.raises(ValueError, match="unsupported depth encoding 'mono8'"):
        conversions.encoded_depth_image(np.zeros((2, 2), np.uint16), 'mono8', 0.0, 'cam')
    with pytest.raises(ValueError, match='2-D'):
        conversions.encoded_depth_image(np.zeros(4, np.uint16), '16UC1', 0.0, 'cam')


def test_camera_info_round_trip_and_empty_k():
    intrinsics = CameraIntrinsics(525.0, 526.0, 319.5, 239.5, 640, 480)
    msg = conversions.camera_info_message(intrinsics, 1.0, 'cam')
    assert list(msg.p) == [525.0, 0.0, 319.5, 0.0, 0.0, 526.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert conversions.camera_info_to_intrinsics(msg) == intrinsics
    with pytest.raises(ValueError, match='no intrinsics'):
        conversions.camera_info_to_intrinsics(CameraInfo())


def test_joint_state_reorders_by_name_and_rejects_missing_joints():
    shuffled = JOINTS[::-1]
    msg = conversions.joint_state_message(shuffled, np.arange(7.0), np.arange(7.0) * 2)
    q, qd = conversions.joint_state_to_arrays(msg, JOINTS)
    np.testing.assert_array_equal(q, np.arange(7.0)[::-1])
    np.testing.assert_array_equal(qd, (np.arange(7.0) * 2)[::-1])
    with pytest.raises(ValueError, match=r"lacks joints \['joint1'\]"):
        conversions.joint_state_to_arrays(conversions.joint_state_message(JOINTS[1:], np.zeros(6)),
                                          JOINTS)
    bad = JointState(name=JOINTS, position=[0.0] * 6)
    with pytest.raises(ValueError, match='7 names but 6 positions'):
        conversions.joint_state_to_arrays(bad, JOINTS)
    nan = conversions.joint_state_message(JOINTS, [np.nan] + [0.0] * 6)
    with pytest.raises(ValueError, match='non-finite'):
        conversions.joint_state_to_arrays(nan, JOINTS)


def test_joint_command_validation():
    msg = conversions.joint_command_message(np.arange(7.0))
    np.testing.assert_array_equal(conversions.joint_command_to_array(msg, 7), np.arange(7.0))
    with pytest.raises(ValueError, match='6 values, expected 7'):
        conversions.joint_command_to_array(Float64MultiArray(data=[0.0] * 6), 7)
    with pytest.raises(ValueError, match='non-finite'):
        conversions.joint_command_to_array(Float64MultiArray(data=[0.0] * 6 + [np.inf]), 7)


def test_obstacle_markers_round_trip():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 3))
    b = a + rng.normal(size=(3, 3))
    b[2] = a[2]   # a sphere
    primitives = PrimitiveSet(capsule_a=a, capsule_b=b, capsule_radius=[0.1, 0.2, 0.05],
                              box_center=rng.normal(size=(2, 3)),
                              box_rotation=np.array([random_rotation(rng) for _ in range(2)]),
                              box_half_extents=rng.uniform(0.1, 0.5, size=(2, 3)),
                              obstacle_id=[0, 0, 1, 0, 1])
    velocities = {0: np.array([0.1, 0.0, 0.0]), 1: np.array([0.0, -0.5, 0.2])}
    centroids = {0: np.zeros(3), 1: np.ones(3)}
    msg = conversions.primitives_to_marker_array(primitives, 3.25, 'world', velocities, centroids,
                                                 skeleton_lines=rng.normal(size=(4, 2, 3)))
    assert msg.markers[0].action == Marker.DELETEALL
    parsed = conversions.marker_array_to_primitives(msg)
    assert parsed.errors == [] and parsed.stamp == pytest.approx(3.25)
    got = parsed.primitives
    np.testing.assert_array_equal(got.obstacle_id, primitives.obstacle_id)
    # a capsule is recovered up to the order of its ends
    for i in range(3):
        same = np.allclose(got.capsule_a[i], a[i], atol=1e-9) \
            and np.allclose(got.capsule_b[i], b[i], atol=1e-9)
        swapped = np.allclose(got.capsule_a[i], b[i], atol=1e-9) \
            and np.allclose(got.capsule_b[i], a[i], atol=1e-9)
        assert same or swapped
    np.testing.assert_allclose(got.capsule_radius, primitives.capsule_radius)
    np.testing.assert_allclose(got.box_center, primitives.box_center, atol=1e-12)
    np.testing.assert_allclose(got.box_half_extents, primitives.box_half_extents, atol=1e-12)
    np.testing.assert_allclose(got.box_rotation, primitives.box_rotation, atol=1e-9)
    np.testing.assert_allclose(parsed.velocity, [velocities[k] for k in primitives.obstacle_id],
                               atol=1e-12)


def test_malformed_markers_are_ignored_with_a_reason():
    primitives = PrimitiveSet(capsule_a=[[0, 0, 0]], capsule_b=[[0, 0, 1.0]], capsule_radius=[0.1],
                              box_center=[[1.0, 0, 0]], box_rotation=[np.eye(3)],
                              box_half_extents=[[0.1, 0.2, 0.3]])
    msg = conversions.primitives_to_marker_array(primitives, 1.0, 'world')
    capsule = next(m for m in msg.markers if m.ns.endswith('/capsule'))
    capsule.scale.x = float('nan')
    box = next(m for m in msg.markers if m.ns.endswith('/box'))
    box.pose.orientation.w = 5.0
    parsed = conversions.marker_array_to_primitives(msg)
    assert len(parsed.primitives) == 0
    assert len(parsed.errors) == 2
    assert 'capsule scale must be finite' in parsed.errors[0]
    assert 'unit length' in parsed.errors[1]


def test_segment_distances_round_trip():
    rng = np.random.default_rng(2)
    clearance = np.array([0.3, np.inf, -0.01, 1.2])
    robot, obstacle = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    msg = conversions.segment_distances_message(clearance, robot, obstacle, 4.0, 'world')
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'ox', 'oy', 'oz', 'clearance',
                                            'segment']
    c, r, o = conversions.segment_distances_to_arrays(msg)
    np.testing.assert_allclose(c, clearance, rtol=1e-6)
    np.testing.assert_allclose(r, robot, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(o, obstacle, rtol=1e-6, atol=1e-7)


def test_compact_primitives_round_trip_and_reject_bad_records():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    primitives = PrimitiveSet(capsule_a=a, capsule_b=a + 0.3, capsule_radius=[0.1, 0.2, 0.0],
                              box_center=rng.normal(size=(2, 3)),
                              box_rotation=np.array([random_rotation(rng) for _ in range(2)]),
                              box_half_extents=rng.uniform(0.1, 0.5, size=(2, 3)),
                              obstacle_id=[4, 4, 7, 4, 7])
    velocity = rng.normal(size=(5, 3))
    msg = conversions.primitives_cloud_message(primitives, velocity, 2.5, 'world')
    parsed = conversions.primitives_cloud_to_obstacles(msg)
    assert parsed.errors == [] and parsed.stamp == pytest.approx(2.5)
    got = parsed.primitives
    for name in ('capsule_a', 'capsule_b', 'capsule_radius', 'box_center', 'box_half_extents',
                 'obstacle_id'):
        np.testing.assert_array_equal(getattr(got, name), getattr(primitives, name))
    np.testing.assert_allclose(got.box_rotation, primitives.box_rotation, atol=1e-12)
    np.testing.assert_array_equal(parsed.velocity, velocity)
    # a negative radius and a garbled quaternion are dropped with a reason each; the rest is kept
    cloud = np.frombuffer(bytes(msg.data), dtype='<f8').reshape(5, -1).copy()
    cloud[1, 8] = -1.0
    cloud[3, 9:13] = [0, 0, 0, 3.0]
    msg.data = cloud.tobytes()
    parsed = conversions.primitives_cloud_to_obstacles(msg)
    assert len(parsed.errors) == 2 and len(parsed.primitives) == 3
    with pytest.raises(ValueError, match='not an mvee/obstacle_primitives cloud'):
        conversions.primitives_cloud_to_obstacles(
            conversions.segment_distances_message([1.0], [[0, 0, 0]], [[1, 1, 1]], 0.0, 'w'))


def test_not_ready_and_box_margin_survive_both_obstacle_encodings():
    """
    Check that "not ready" and box margins survive both obstacle encodings.

    Perception's "not ready" status and each box's margin reach the controller through the
    compact cloud and through the MarkerArray alike; an ordinary frame carries neither.
    """
    primitives = PrimitiveSet(capsule_a=[[0.1, 0.2, 0.3]], capsule_b=[[0.1, 0.2, 0.6]],
                              capsule_radius=[0.05],
                              box_center=[[0.0, 0.5, 0.5]], box_rotation=[np.eye(3)],
                              box_half_extents=[[0.2, 0.1, 0.4]], obstacle_id=[3, 3],
                              box_margin=[0.03])
    velocity = np.zeros((2, 3))
    for not_ready in (0, 1):
        cloud = conversions.primitives_cloud_to_obstacles(
            conversions.primitives_cloud_message(primitives, velocity, 2.5, 'base_link',
                                                 not_ready))
        markers = conversions.marker_array_to_primitives(
            conversions.primitives_to_marker_array(primitives, 2.5, 'base_link',
                                                   not_ready=not_ready))
        for parsed in (cloud, markers):
            assert parsed.errors == []
            assert parsed.not_ready == ('learning the background' if not_ready else None)
            assert len(parsed.primitives) == 2 and parsed.stamp == 2.5
            np.testing.assert_allclose(parsed.primitives.box_margin, [0.03])
    uncapped = PrimitiveSet(box_center=[[0.0, 0.0, 0.0]], box_rotation=[np.eye(3)],
                            box_half_extents=[[0.1] * 3])
    parsed = conversions.primitives_cloud_to_obstacles(
        conversions.primitives_cloud_message(uncapped, np.zeros((1, 3)), 1.0, 'base_link'))
    assert np.isinf(parsed.primitives.box_margin).all()
