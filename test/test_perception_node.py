"""
perception_node over real rclpy/DDS.

its output equals the core pipeline's, bad input is dropped with one log line each, and real sensor
frames of people go through it.

A peer node publishes depth images, camera info and joint states and records mvee/obstacles
and mvee/segment_distances. The reference is an independent core PerceptionPipeline run by the
test on the same frames with the same parameters and camera pose, and
geometry.segments_vs_primitives for the arm at the image time.

The simulated frames come from the paper scenario (METHOD.md section 8) at t = 25 s, when the
person reaches towards the arm; the real ones from test/data/real_depth (see its README).
The frame-drop policy (the newest frame is worked on; every other frame counted as superseded,
lost or dropped, in the statistics line and on /diagnostics) is checked frame by frame.
"""
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry import segments_vs_primitives
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline
from mvee_avoidance.nodes.frame_stats import FrameStats
from mvee_avoidance.ros.qos import IMAGE_QOS, SENSOR_QOS, STATE_QOS
from mvee_avoidance.nodes.perception_node import PerceptionNode
from mvee_avoidance.sim.config import load_sim_config
from mvee_avoidance.sim.kinect import LABEL_PERSON
from mvee_avoidance.sim.world import SimWorld
from mvee_avoidance.testing.recording import RecordingLogger
from mvee_avoidance.testing import default_arm_model
from node_rig import NodeRig

JOINTS = [f'joint{i}' for i in range(1, 8)]
MODEL = default_arm_model()   # built once per test session
START = 25.0                                         # s, the person reaches towards the arm
Q_ARM = np.array([0.0, 0.6, 0.0, 1.0, 0.0, 0.5, 0.0])   # elbow bent, the arm in view
Q_WRONG = Q_ARM + np.array([0.8, -0.4, 0.0, -0.6, 0.0, 0.0, 0.0])   # a pose far from Q_ARM
#: No background model (every valid pixel in the workspace box is foreground), the defaults else.
NODE_PERCEPTION = {'background_frames': 0}
#: perception_node's default camera_frame (the simulator camera's frame_id).
CAMERA_FRAME = 'camera_depth_optical_frame'
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                  reliability=ReliabilityPolicy.RELIABLE)


#: Real sensor frames of people kept with the tests (README and licences there).
REAL_DEPTH = Path(__file__).resolve().parent / 'data' / 'real_depth'


def stamp_key(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def key_of(seconds: float) -> int:
    return stamp_key(conversions.seconds_to_stamp(seconds))


# ------------------------------------------------------------------------------ inputs


@dataclass
class Frame:
    stamp: float
    depth_mm: np.ndarray     # (H, W) uint16, 0 = no reading
    depth_m: np.ndarray      # (H, W) float32, NaN = no reading
    q: np.ndarray            # (7,) the arm at the frame's time


@dataclass
class Scene:
    intrinsics: CameraIntrinsics
    position: list
    quaternion: list         # x, y, z, w
    frame_id: str
    frames: list


@pytest.fixture(scope='module')
def scene() -> Scene:
    """Three consecutive 640x480 Kinect frames (noise on) of the paper scenario from t = 25 s."""
    with SimWorld(load_sim_config(), start_time=START) as world:
        world.set_joint_positions(Q_ARM)
        camera = world.cameras[0]
        steps = int(round(world.rate_hz / camera.rate_hz))
        frames = []
        for _ in range(3):
            frame = world.render(0)
            assert np.count_nonzero(frame.labels == LABEL_PERSON) > 5000, \
                'the person must be in view'
            frames.append(Frame(frame.stamp, frame.depth_mm.copy(), frame.depth_m.copy(),
                                world.joint_positions()))
            world.step(steps)
        k = camera.intrinsics
        return Scene(CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height),
                     [float(v) for v in camera.position], [float(v) for v in camera.quaternion],
                     camera.frame_id, frames)


def image_16uc1(depth_mm, seconds, frame_id=CAMERA_FRAME, padding=0) -> Image:
    """Return a 16UC1 Image; ``padding`` extra bytes at the end of every row (step > width * 2)."""
    height, width = depth_mm.shape
    rows = np.zeros((height, width * 2 + padding), dtype=np.uint8)
    rows[:, :width * 2] = np.ascontiguousarray(depth_mm, dtype='<u2').view(np.uint8).reshape(
        height, width * 2)
    msg = Image(header=conversions.header(seconds, frame_id), height=height, width=width,
                encoding='16UC1', is_bigendian=0, step=width * 2 + padding)
    msg.data = rows.tobytes()
    return msg


def image_32fc1(depth_m, seconds, frame_id=CAMERA_FRAME) -> Image:
    height, width = depth_m.shape
    msg = Image(header=conversions.header(seconds, frame_id), height=height, width=width,
                encoding='32FC1', is_bigendian=0, step=width * 4)
    msg.data = np.ascontiguousarray(depth_m, dtype='<f4').tobytes()
    return msg


def reference_depth(frame: Frame, encoding: str, params: PerceptionParameters) -> np.ndarray:
    """
    Return what the core gets from a frame sent in ``encoding`` (REP 118).

    What the core gets from a frame sent in ``encoding`` (REP 118), written out
    independently.
    """
    if encoding == '16UC1':
        depth = frame.depth_mm.astype(np.float32) * np.float32(1e-3)
        depth[frame.depth_mm == 0] = np.nan
    else:
        depth = frame.depth_m.astype(np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    with np.errstate(invalid='ignore'):
        depth[(depth < params.min_depth) | (depth > params.max_depth)] = np.nan
    return depth


# ------------------------------------------------------------------------------ the rig


class Rig(NodeRig):
    """PerceptionNode plus a peer that feeds it and records its outputs by stamp."""

    def __init__(self, context, image_qos=IMAGE_QOS, **params):
        super().__init__(context, 'perception_test_peer')
        self.image_pub = self.peer.create_publisher(Image, 'camera/depth/image_raw', image_qos)
        self.info_pub = self.peer.create_publisher(CameraInfo, 'camera/depth/camera_info',
                                                   SENSOR_QOS)
        self.joint_pub = self.peer.create_publisher(JointState, 'joint_states', STATE_QOS)
        self.obstacles, self.distances = {}, {}
        self.peer.create_subscription(MarkerArray, 'mvee/obstacles', self._on_obstacles, DEEP)
        self.peer.create_subscription(PointCloud2, 'mvee/segment_distances', self._on_distances,
                                      DEEP)
        self.attach(PerceptionNode(context=context, problem_logger=self.log,
                                   parameter_overrides=[Parameter(k, value=v)
                                                        for k, v in params.items()]))
        if params.get('image_reliability') != 'reliable' \
                or image_qos.reliability == ReliabilityPolicy.RELIABLE:
            pubs = [self.image_pub, self.info_pub, self.joint_pub, self.node._obstacle_pub,
                    self.node._distance_pub]
            assert self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs),
                                   10.0), \
                'the peer and perception_node did not match'

    def _on_obstacles(self, msg):
        self.obstacles[stamp_key(msg.markers[0].header.stamp)] = msg

    def _on_distances(self, msg):
        self.distances[stamp_key(msg.header.stamp)] = msg

    def camera_info(self, intrinsics: CameraIntrinsics, seconds=0.0):
        self.info_pub.publish(conversions.camera_info_message(intrinsics, seconds, CAMERA_FRAME))
        assert self.spin_until(lambda: self.node._intrinsics == intrinsics, 5.0), \
            'camera_info not taken'

    def joint_states(self, *stamped):
        """Publish (stamp, q) joint states and wait until the node holds them all."""
        held = len(self.node._history)
        for seconds, q in stamped:
            self.joint_pub.publish(
                conversions.joint_state_message(JOINTS, q, np.zeros(7), seconds))
        assert self.spin_until(lambda: len(self.node._history) == held + len(stamped), 5.0)

    def image(self, msg: Image):
        """Publish an image and spin until the node's callback has run on it."""
        received = self.node.frames_received
        self.image_pub.publish(msg)
        assert self.spin_until(lambda: self.node.frames_received > received, 5.0), \
            'image not received'

    def processed(self, seconds: float) -> MarkerArray:
        """Return the obstacles published for the frame stamped ``seconds`` (waits for them)."""
        key = key_of(seconds)
        assert self.spin_until(lambda: key in self.obstacles, 10.0), \
            f'no mvee/obstacles for {seconds} s; problems: {self.log.problems()}'
        return self.obstacles[key]


@pytest.fixture
def make_rig(ros_context):
    rigs = []

    def make(**params):
        rigs.append(Rig(ros_context, **params))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()


def scene_rig(make_rig, scene, **params):
    values = dict(NODE_PERCEPTION, camera_position=scene.position,
                  camera_orientation=scene.quaternion, image_reliability='reliable')
    values.update(params)
    return make_rig(**values)


# ------------------------------------------------------------------------------ checks


def assert_same_obstacles(msg: MarkerArray, result, seconds: float):
    parsed = conversions.marker_array_to_primitives(msg)
    assert parsed.errors == []
    assert key_of(parsed.stamp) == key_of(seconds) \
        and msg.markers[0].header.frame_id == 'base_link'
    got, expected = parsed.primitives, result.primitives
    np.testing.assert_array_equal(got.obstacle_id, expected.obstacle_id)
    for name in ('capsule_a', 'capsule_b', 'capsule_radius', 'box_center', 'box_half_extents',
                 'box_rotation'):
        np.testing.assert_allclose(getattr(got, name), getattr(expected, name), atol=1e-9,
                                   err_msg=name)
    velocity = {int(k): v for k, v in zip(result.obstacle_ids, result.velocities)}
    np.testing.assert_allclose(parsed.velocity, [velocity[int(k)] for k in expected.obstacle_id],
                               atol=1e-9)


def expected_distances(q, primitives):
    skeleton = MODEL.skeleton(q)
    found = segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius, primitives)
    clearance, index = found.minimum()
    rows = np.arange(len(clearance))
    return clearance, found.robot_point[rows, index], found.obstacle_point[rows, index]


# ------------------------------------------------------------------------------ tests


def test_obstacles_and_distances_equal_the_core_on_simulated_frames(make_rig, scene):
    rig = scene_rig(make_rig, scene)
    params = PerceptionParameters.defaults().replace(**NODE_PERCEPTION)
    extrinsics = CameraExtrinsics.from_pose(scene.position, scene.quaternion)
    core = PerceptionPipeline(scene.intrinsics, extrinsics, params)
    rig.camera_info(scene.intrinsics)
    sent = [('16UC1', 0), ('32FC1', 0), ('16UC1', 64)]    # encoding, row padding (bytes)
    for frame, (encoding, padding) in zip(scene.frames, sent):
        t = frame.stamp
        # the arm elsewhere just before and just after: only the state nearest the stamp is right
        rig.joint_states((t - 0.015, Q_WRONG), (t + 0.002, frame.q), (t + 0.012, Q_WRONG))
        msg = (image_16uc1(frame.depth_mm, t, scene.frame_id, padding) if encoding == '16UC1'
               else image_32fc1(frame.depth_m, t, scene.frame_id))
        rig.image(msg)
        obstacles = rig.processed(t)
        result = core.process(reference_depth(frame, encoding, params), t, MODEL.skeleton(frame.q))
        assert len(result.obstacle_ids) >= 1 and result.primitives.n_capsules >= 5, \
            'the person is found'
        assert_same_obstacles(obstacles, result, t)

        key = key_of(t)
        assert rig.spin_until(lambda: key in rig.distances, 5.0)
        clearance, robot, obstacle = conversions.segment_distances_to_arrays(rig.distances[key])
        want_clearance, want_robot, want_obstacle = expected_distances(frame.q, result.primitives)
        np.testing.assert_allclose(clearance, want_clearance, atol=1e-6)
        np.testing.assert_allclose(robot, want_robot, atol=1e-6)
        np.testing.assert_allclose(obstacle, want_obstacle, atol=1e-6)
        assert np.all(np.isfinite(clearance)) and clearance.min() < 0.5, \
            'the person is near the arm'
        # the check tells the poses apart: the arm as it was just before would be elsewhere
        assert np.max(np.abs(expected_distances(Q_WRONG, result.primitives)[0] - clearance)) > 0.01
    assert rig.log.lines == [] and rig.node.frames_processed == 3


def test_bad_images_are_dropped_with_one_log_line_each_and_the_next_frame_is_processed(make_rig,
                                                                                       scene):
    rig = scene_rig(make_rig, scene)
    good_frame = scene.frames[0]
    height, width = good_frame.depth_mm.shape
    good_stamps = []

    def good(seconds):
        rig.joint_states((seconds, good_frame.q))
        rig.image(image_16uc1(good_frame.depth_mm, seconds))
        parsed = conversions.marker_array_to_primitives(rig.processed(seconds))
        assert len(parsed.primitives) > 0 and np.all(np.isfinite(parsed.primitives.capsule_a))
        good_stamps.append(key_of(seconds))
        assert rig.spin_until(lambda: good_stamps[-1] in rig.distances, 5.0)

    def bad(msg, level, text, key, joint_state=True):
        if joint_state:     # so that the self-filter has its joint state and only `text` is wrong
            rig.joint_states((conversions.stamp_to_seconds(msg.header.stamp), good_frame.q))
        before = len(rig.log.lines)
        rig.image(msg)
        new = rig.log.lines[before:]
        assert len(new) == 1 and new[0][0] == level and text in new[0][1], new
        assert new[0][1].startswith('depth image dropped: ')
        assert rig.node.problems.active(key)
        assert stamp_key(msg.header.stamp) not in rig.obstacles

    def cleared(text):
        level, line = rig.log.lines[-1]
        assert level == 'info' and text in line, rig.log.lines[-1]

    # no camera_info yet: the newest frame waits for it (a camera's first images can come
    # before its camera_info: an ordinary start-up race, no log line); a newer frame drops the
    # waiting one (counted), and again; the camera_info then releases the newest
    for seconds in (29.95, 30.00, 30.05):
        rig.joint_states((seconds, good_frame.q))
        rig.image(image_16uc1(good_frame.depth_mm, seconds))
        assert rig.node.stats.pending == 1 and key_of(seconds) not in rig.obstacles
    assert rig.log.lines == []
    assert rig.node.stats.dropped == {'no_camera_info': 2}
    rig.camera_info(scene.intrinsics)
    assert len(conversions.marker_array_to_primitives(rig.processed(30.05)).primitives) > 0
    good_stamps.append(key_of(30.05))
    assert rig.log.lines == []
    assert rig.node.stats.pending == 0
    good(30.1)

    # wrong encoding
    rgb = Image(header=conversions.header(30.2, CAMERA_FRAME), height=height, width=width,
                encoding='rgb8', is_bigendian=0, step=width * 3)
    rgb.data = bytes(height * width * 3)
    bad(rgb, 'error', "unsupported depth encoding 'rgb8'", 'image')
    good(30.3)
    cleared('depth images valid again (after 1 occurrence)')

    # step too short for the width
    short = image_16uc1(good_frame.depth_mm[:, :-1], 30.4)
    short.width = width
    bad(short, 'error', f'step {2 * (width - 1)} is shorter than width*2 = {2 * width} bytes',
        'image')
    good(30.5)

    # size differs from camera_info
    bad(image_16uc1(good_frame.depth_mm[::2, ::2], 30.6), 'error',
        f'image is {width // 2}x{height // 2} but camera_info says {width}x{height}', 'image')
    good(30.7)

    # every pixel NaN (32FC1)
    bad(image_32fc1(np.full((height, width), np.nan, dtype=np.float32), 30.8), 'error',
        'no valid depth reading', 'image')
    good(30.9)

    # empty data
    empty = image_16uc1(good_frame.depth_mm, 31.0)
    empty.data = b''
    bad(empty, 'error', f'data has 0 bytes, expected step*height = {2 * width * height}', 'image')
    good(31.1)

    # out-of-order stamp (before the last processed frame)
    bad(image_16uc1(good_frame.depth_mm, 31.05), 'warning',
        'stamp 31.0500 s is not after the last processed '
        '31.1000 s', 'image_order', joint_state=False)
    good(31.2)
    cleared('image_order: resolved (after 1 occurrence)')

    # no joint state near the stamp for the self-filter (the latest is 0.8 s older)
    bad(image_16uc1(good_frame.depth_mm, 32.0), 'error',
        'no joint state for the self-filter near its stamp', 'self_filter', joint_state=False)
    good(32.1)
    cleared('joint states for the self-filter available again')

    assert rig.spin_until(lambda: len(rig.distances) == len(good_stamps), 5.0)
    assert sorted(rig.obstacles) == sorted(good_stamps) == sorted(rig.distances)
    assert rig.node.frames_processed == len(good_stamps) == 9
    errors = rig.log.problems()
    assert len(errors) == 7, errors  # one line per kind of bad image (the start-up race logs none)
    # every frame counted once: 9 processed, 9 dropped with their reason (none lost, none
    # superseded)
    stats = rig.node.stats
    assert stats.dropped == {'no_camera_info': 2, 'image': 5, 'image_order': 1, 'self_filter': 1}
    assert stats.received == stats.processed + stats.dropped_total == 18
    assert stats.superseded == 0 and stats.pending == 0
    for msg in rig.distances.values():
        clearance = conversions.segment_distances_to_arrays(msg)[0]
        assert np.all(np.isfinite(clearance))


def test_an_incompatible_image_qos_is_reported_once(make_rig):
    best_effort = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.BEST_EFFORT)
    rig = make_rig(image_qos=best_effort, image_reliability='reliable')
    assert rig.spin_until(lambda: rig.node.problems.active('image_qos'), 10.0), rig.log.lines
    rig.spin_until(lambda: False, 0.2)
    assert len(rig.log.lines) == 1
    level, text = rig.log.lines[0]
    assert level == 'error' and 'incompatible' in text and "image_reliability='reliable'" in text


# ------------------------------------------------------------------------------ frame-drop policy

def test_frame_stats_counts_lost_frames_from_the_stamps():
    period = 1 / 30
    stats = FrameStats()
    assert stats.camera_period() is None and stats.lost == 0
    # frames 0-9 with 2, 3 and 7 missing: the period comes from the one-frame steps
    for k in (0, 1, 4, 5, 6, 8, 9):
        stats.receive(100.0 + k * period + (0.002 if k == 5 else 0.0))   # some jitter
    assert stats.camera_period() == pytest.approx(period, abs=0.0025)
    assert stats.lost == 3 and stats.sent == 10 and stats.received == 7
    # a late frame fills its gap; a duplicate stamp does not count twice
    stats.receive(100.0 + 7 * period)
    stats.receive(100.0 + 9 * period)
    assert stats.lost == 2 and stats.received == 9
    # a pause (a stopped camera, a bag started again) starts a new run instead of counting frames
    for k in range(3):
        stats.receive(200.0 + k * period)
    stats.receive(100.0 + 20 * period)       # back by more than the pause: a new run again
    assert stats.lost == 2 and stats.sent == 15
    # what became of the frames received
    stats.process()
    stats.supersede(3)
    stats.drop('image')
    stats.drop('image')
    stats.pending = 1
    assert stats.dropped_total == 2 and stats.not_processed == 2 + 3 + 2 + 1
    line = stats.summary()
    assert line.startswith('1 of 15 frames processed; 2 lost (gaps in the stamps at a 33.') and \
        line.endswith('3 superseded by a newer frame, 2 dropped (image 2), 1 waiting')
    values = stats.values()
    assert values['frames lost'] == 2 and values['dropped: image'] == 2 \
        and values['frames waiting'] == 1
    # a known camera rate is used as it is
    known = FrameStats(period=0.1)
    for t in (0.0, 0.3):
        known.receive(t)
    assert known.camera_period() == 0.1 and known.lost == 2


def test_the_newest_frame_is_processed_and_every_other_one_counted(make_rig, scene):
    """
    Frames that queued up while the node was busy.

    only the newest is worked on, the others are superseded; frames that never arrived are lost
    (gaps in the stamps); the statistics line comes after a quiet spell and at shutdown, and
    /diagnostics carries the same counts.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                      reliability=ReliabilityPolicy.RELIABLE)
    rig = scene_rig(make_rig, scene, image_qos=deep)
    log = RecordingLogger()
    rig.node.get_logger = lambda: log
    statuses = []
    rig.peer.create_subscription(DiagnosticArray, '/diagnostics', lambda m: statuses.extend(
        st for st in m.status if st.name == 'perception_node: depth frames'), DEEP)
    rig.camera_info(scene.intrinsics)
    frame = scene.frames[0]
    period = 1 / 30
    stamps = [50.0 + k * period for k in range(5)]
    rig.joint_states(*[(t, frame.q) for t in stamps])
    for t in stamps:           # the node does not spin meanwhile: they queue up
        rig.image_pub.publish(image_16uc1(frame.depth_mm, t, scene.frame_id))
    assert rig.image_pub.wait_for_all_acked(Duration(seconds=30))     # all five are in its queue
    rig.processed(stamps[-1])
    assert rig.node.stats.received == 5 and rig.node.stats.processed == 1 \
        and rig.node.stats.superseded == 4
    assert sorted(rig.obstacles) == [key_of(stamps[-1])]
    # two frames never sent (lost on the way, as far as the node can tell), then two more
    for k in (7, 8):
        t = 50.0 + k * period
        rig.joint_states((t, frame.q))
        rig.image(image_16uc1(frame.depth_mm, t, scene.frame_id))
        rig.processed(t)
    stats = rig.node.stats
    assert (stats.processed, stats.superseded, stats.lost, stats.sent) == (3, 4, 2, 9)
    # after a quiet spell: one statistics line and a WARN status with the counts
    expected = ('3 of 9 frames processed; 2 lost (gaps in the stamps at a 33.3 ms camera period), '
                '4 superseded by a newer frame, 0 dropped')
    assert rig.spin_until(lambda: any(text.startswith(expected) for _, text in log.lines), 30.0), \
        log.lines
    assert rig.spin_until(lambda: statuses and dict((kv.key, kv.value)
                                                    for kv in statuses[-1].values)
                          .get('frames processed') == '3', 30.0)
    values = {kv.key: kv.value for kv in statuses[-1].values}
    assert values['frames sent (received + lost)'] == '9' and values['frames lost'] == '2'
    assert values['frames superseded'] == '4' and values['frames dropped'] == '0'
    assert values['last frame stamp (s)'] == f'{50.0 + 8 * period:.6f}'
    assert statuses[-1].hardware_id == scene.frame_id
    assert any(st.level == DiagnosticStatus.WARN
               and 'not processed' in st.message for st in statuses)
    # nothing new: no second line; at shutdown the totals once more
    lines = len(log.lines)
    rig.spin_until(lambda: False, 2.5)
    assert len(log.lines) == lines
    rig.close()
    assert log.lines[-1] == ('info', 'at shutdown: ' + expected)


# ------------------------------------------------------------------------------ real frames

#: Camera frame = world frame (no extrinsics are known); the box keeps what lies in front of the
#: camera within 3.5 m and drops what is more than 0.9 m below its optical axis (the floor).
REAL_PERCEPTION = dict(background_frames=0, workspace_min=[-3.0, -3.0, 0.5],
                       workspace_max=[3.0, 0.9, 3.5], track_max_gap=60.0)
#: pcl_five_people's intrinsics, from the README (fitted from the organised cloud).
PCL_INTRINSICS = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


def real_frames():
    folder = REAL_DEPTH
    tue, pcl = folder / 'tue_people', folder / 'pcl_five_people'
    if not (tue / 'camera_info.json').is_file() \
            or not (pcl / 'five_people_depth_mm.png').is_file():
        pytest.fail(f'the real depth frames are missing: expected {tue}/*.png with '
                    'camera_info.json and '
                    f'{pcl}/five_people_depth_mm.png')
    info = json.loads((tue / 'camera_info.json').read_text())
    tue_intrinsics = CameraIntrinsics.from_matrix(info['K'], info['width'], info['height'])
    frames = [(path, tue_intrinsics) for path in sorted(tue.glob('*_depth_mm.png'))]
    assert len(frames) == 5, frames
    return frames + [(pcl / 'five_people_depth_mm.png', PCL_INTRINSICS)]


def test_real_depth_frames_of_people_go_through_the_node(make_rig):
    frames = real_frames()
    rig = make_rig(camera_position=[0.0, 0.0, 0.0], camera_orientation=[0.0, 0.0, 0.0, 1.0],
                   self_filter=False, **REAL_PERCEPTION)
    params = PerceptionParameters.defaults().replace(**REAL_PERCEPTION)
    core, core_intrinsics = None, None
    for k, (path, intrinsics) in enumerate(frames):
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert raw is not None and raw.dtype == np.uint16 and raw.shape == (480, 640), path
        t = 100.0 + k
        if intrinsics != core_intrinsics:      # a new camera: the node rebuilds its pipeline too
            rig.camera_info(intrinsics, t)
            core, core_intrinsics = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(),
                                                       params), intrinsics
        rig.image(image_16uc1(raw, t))
        obstacles = rig.processed(t)
        frame = Frame(t, raw, None, None)
        result = core.process(reference_depth(frame, '16UC1', params), t)
        assert_same_obstacles(obstacles, result, t)
        boxes = conversions.marker_array_to_primitives(obstacles).primitives
        assert np.all(np.isfinite(boxes.capsule_a)) and np.all(np.isfinite(boxes.box_center))
        assert boxes.box_center.shape[0] == len(result.obstacle_ids) >= 1, path.name
        if 'tue_people' in str(path):
            # the man stands 1.6-2.1 m in front of the sensor, in the middle of the image
            assert any(1.5 <= c[2] <= 2.3 and abs(c[0]) < 0.5 for c in boxes.box_center), \
                boxes.box_center
        else:
            extents = 2 * boxes.box_half_extents.max(axis=1)
            people = np.count_nonzero(
                (extents >= 1.0) & (extents <= 2.2) & (boxes.box_center[:, 2] < 2.9))
            assert people >= 4, 'five people side by side (two touching at one depth may merge)'
    assert rig.log.problems() == [] and rig.node.frames_processed == len(frames)
    assert rig.distances == {}, \
        'no segment distances without the self-filter (no arm in these scenes)'


# ------------------------------------------------------------------------------ start-up races

@pytest.mark.parametrize('self_filter, missing', [(False, 'camera_info'), (True, 'joint_states')])
def test_a_missing_first_camera_info_or_joint_state_is_waited_for_then_warned_once(
        make_rig, self_filter, missing):
    """
    Images before the first camera_info / joint state are an ordinary start-up race.

    no log line, the frames counted; only when the input is still missing after
    startup_wait_timeout one warning says what is missing.
    """
    rig = make_rig(self_filter=self_filter, startup_wait_timeout=0.01, background_frames=0)
    intrinsics = CameraIntrinsics(60.0, 60.0, 39.5, 29.5, 80, 60)
    if missing == 'joint_states':
        rig.camera_info(intrinsics)
    # an object in the middle of the view (the frame's contents do not matter here)
    depth = np.zeros((60, 80), dtype=np.uint16)
    depth[15:45, 25:55] = 2000
    rig.image(image_16uc1(depth, 1.0))
    rig.image(image_16uc1(depth, 1.1))
    text = 'no camera_info on camera/depth/camera_info' if missing == 'camera_info' \
        else 'no joint_states'
    warned = lambda: [line for level, line in rig.log.lines if text in line]  # noqa: E731
    assert rig.spin_until(lambda: warned(), 15.0), rig.log.lines
    rig.image(image_16uc1(depth, 1.2))
    rig.spin_until(lambda: False, 2.5)          # two more report ticks: still one warning
    assert len(warned()) == 1 and rig.log.lines[0][0] == 'warning', rig.log.lines
    assert [line for level, line in rig.log.lines if level == 'error'] == []
    if missing == 'camera_info':
        assert rig.node.stats.dropped == {'no_camera_info': 2}
        rig.camera_info(intrinsics)             # releases the newest frame
        assert rig.spin_until(lambda: rig.node.frames_processed == 1, 10.0)
    else:
        assert rig.node.stats.dropped == {'self_filter': 3}


# -------------------------------------------------------------------------- frames and camera pose

def test_a_standalone_node_defaults_to_the_simulators_camera(make_rig):
    """
    One source: perception_node's default camera is sim_node's.

    perception_node's default camera pose and frame are sim_node's default camera.
    """
    rig = make_rig(self_filter=False)
    camera = load_sim_config().cameras[0]          # what sim_node renders from
    with SimWorld(load_sim_config()) as world:     # and the camera the simulated world places
        np.testing.assert_allclose(world.cameras[0].position, camera.position, atol=1e-12)
        np.testing.assert_allclose(world.cameras[0].quaternion, camera.quaternion, atol=1e-12)
    s = rig.node.settings
    np.testing.assert_allclose(s.camera_position, camera.position, atol=1e-6)
    np.testing.assert_allclose(s.camera_orientation, camera.quaternion, atol=1e-6)
    want = CameraExtrinsics.from_pose(camera.position, camera.quaternion)
    np.testing.assert_allclose(s.extrinsics.rotation, want.rotation, atol=1e-5)
    np.testing.assert_allclose(s.extrinsics.translation, want.translation, atol=1e-6)
    assert s.camera_frame == camera.frame_id and s.world_frame == 'base_link'
    # and what `ros2 param get` shows
    np.testing.assert_allclose(rig.node.get_parameter('camera_position').value, camera.position,
                               atol=1e-6)
    np.testing.assert_allclose(rig.node.get_parameter('camera_orientation').value,
                               camera.quaternion, atol=1e-6)
    assert rig.node.get_parameter('camera_frame').value == camera.frame_id


def test_camera_pose_as_a_static_transform_or_with_roll_pitch_yaw(make_rig):
    from mvee_avoidance.core.geometry.transforms import matrix_to_rpy
    position, quaternion = [0.4, -1.2, 0.9], np.array([0.1, -0.7, 0.6, 0.2])
    quaternion /= np.linalg.norm(quaternion)
    want = CameraExtrinsics.from_pose(position, quaternion)
    rpy = matrix_to_rpy(want.rotation)
    for pose in (position + quaternion.tolist(), position + rpy.tolist()):
        rig = make_rig(self_filter=False, camera_pose=pose, camera_frame='cam_optical',
                       world_frame='arm_base')
        s = rig.node.settings
        np.testing.assert_allclose(s.extrinsics.rotation, want.rotation, atol=1e-9)
        np.testing.assert_allclose(s.extrinsics.translation, position, atol=1e-12)
        np.testing.assert_allclose(s.camera_orientation, quaternion * np.sign(quaternion[3]),
                                   atol=1e-9)
        assert s.camera_frame == 'cam_optical'
        rig.close()


@pytest.mark.parametrize('params, text', [
    ({'camera_pose': [1.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.9]},
     "parameter 'camera_pose' = [1.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.9] violates unit quaternion "
     "(norm 1 +- 0.01)"),
    ({'camera_pose': [1.0, 2.0, 1.0, 0.0]},
     "parameter 'camera_pose' = [1.0, 2.0, 1.0, 0.0] violates size 7"),
    ({'camera_orientation': [0.0, 0.0, 0.0, 0.95]},
     "parameter 'camera_orientation' = [0.0, 0.0, 0.0, 0.95] "
     "violates unit quaternion (norm 1 +- 0.01)"),
    ({'camera_position': [1.0, 2.0]},
     "parameter 'camera_position' = [1.0, 2.0] violates fixed_size<>: [3]"),
    ({'camera_pose': [1.0, 2.0, 1.0, 0.0, 0.0, 0.0], 'camera_position': [1.0, 2.0, 1.5]},
     "parameter 'camera_pose' = [1.0, 2.0, 1.0, 0.0, 0.0, 0.0] violates not together with "
     "camera_position or camera_orientation (camera_position given too)"),
])
def test_a_camera_pose_that_is_not_a_pose_is_refused_at_start_up(ros_context, params, text):
    from mvee_avoidance.ros.parameters import InvalidParameters
    with pytest.raises(InvalidParameters) as raised:
        PerceptionNode(context=ros_context,
                       parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    assert str(raised.value).startswith(text) and '\n' not in str(raised.value), str(raised.value)


def test_images_from_another_frame_get_one_warning_and_are_processed(make_rig, scene):
    rig = scene_rig(make_rig, scene, self_filter=False)
    rig.camera_info(scene.intrinsics)
    for k, frame in enumerate(scene.frames[:2]):
        rig.image(image_16uc1(frame.depth_mm, frame.stamp, 'some_other_camera'))
        rig.processed(frame.stamp)
    warnings = [line for level, line in rig.log.lines if level == 'warning']
    assert len(warnings) == 1 and "'some_other_camera'" in warnings[0] \
        and CAMERA_FRAME in warnings[0], rig.log.lines
    assert rig.node.frames_processed == 2
    rig.image(image_16uc1(scene.frames[2].depth_mm, scene.frames[2].stamp, scene.frame_id))
    rig.processed(scene.frames[2].stamp)
    assert rig.log.lines[-1][0] == 'info' and CAMERA_FRAME in rig.log.lines[-1][1], rig.log.lines


def test_a_fault_inside_the_pipeline_loses_that_frame_not_the_node(make_rig, scene):
    """
    Not only ValueError.

    any exception out of the pipeline (a kernel's IndexError on input nobody foresaw) drops that
    one frame with one error naming it; the next frame is processed.
    """
    rig = scene_rig(make_rig, scene, self_filter=False)
    rig.camera_info(scene.intrinsics)
    rig.image(image_16uc1(scene.frames[0].depth_mm, scene.frames[0].stamp, scene.frame_id))
    rig.processed(scene.frames[0].stamp)
    pipeline = rig.node._input.pipeline()
    real = pipeline.process

    def broken(*args, **kwargs):
        raise IndexError('index 640 is out of bounds for axis 1 with size 640')
    pipeline.process = broken
    rig.image(image_16uc1(scene.frames[1].depth_mm, scene.frames[1].stamp, scene.frame_id))
    assert rig.spin_until(lambda: rig.node.stats.dropped.get('pipeline') == 1, 5.0)
    errors = [line for level, line in rig.log.lines if level == 'error']
    assert len(errors) == 1 and 'IndexError: index 640' in errors[0], rig.log.lines
    pipeline.process = real
    rig.image(image_16uc1(scene.frames[2].depth_mm, scene.frames[2].stamp, scene.frame_id))
    rig.processed(scene.frames[2].stamp)
    assert rig.node.frames_processed == 2


# ----------------------------------------------------------------------------- camera pose from tf

class FakeTf2Ros:
    """
    Fake of what perception_node uses of tf2_ros.

    What perception_node uses of tf2_ros (Buffer, TransformListener, the lookup exceptions),
    for the code path of a full ROS install; tf2_ros itself is not on PyPI.
    """

    class LookupException(Exception):
        pass

    class ConnectivityException(Exception):
        pass

    class ExtrapolationException(Exception):
        pass

    def __init__(self):
        self.transforms = {}                 # (parent, child) -> TransformStamped
        self.lookups = 0
        fake = self

        class Buffer:
            def lookup_transform(self, target, source, time):
                fake.lookups += 1
                if (target, source) not in fake.transforms:
                    raise FakeTf2Ros.LookupException(f'"{target}" -> "{source}" not there')
                return fake.transforms[(target, source)]

        class TransformListener:
            def __init__(self, buffer, node):
                fake.listener_node = node

        self.Buffer, self.TransformListener = Buffer, TransformListener

    def publish_static(self, parent, child, position, quaternion):
        from geometry_msgs.msg import TransformStamped
        msg = TransformStamped()
        msg.header.frame_id, msg.child_frame_id = parent, child
        t, r = msg.transform.translation, msg.transform.rotation
        t.x, t.y, t.z = map(float, position)
        r.x, r.y, r.z, r.w = map(float, quaternion)
        self.transforms[(parent, child)] = msg


def test_where_tf2_ros_is_importable_the_camera_pose_comes_from_tf(make_rig, scene, monkeypatch):
    """
    camera_pose_source auto with tf2_ros there.

    frames wait (dropped, one line) until tf has world_frame -> camera_frame, then the obstacles
    equal those of the same pose given as camera_pose (and not those of the pose in the parameters,
    which is elsewhere).
    """
    fake = FakeTf2Ros()
    monkeypatch.setattr('mvee_avoidance.nodes.camera_tf.tf2_ros_module', lambda: fake)
    monkeypatch.setattr('mvee_avoidance.nodes.perception_node.tf2_ros_module', lambda: fake)
    elsewhere = [scene.position[0] + 0.5, *scene.position[1:]]
    tf_rig = make_rig(**NODE_PERCEPTION, self_filter=False, image_reliability='reliable',
                      camera_pose=[*elsewhere, *scene.quaternion])
    assert tf_rig.node._camera_source.uses_tf
    tf_rig.camera_info(scene.intrinsics)
    first, second = scene.frames[0], scene.frames[1]
    tf_rig.image(image_16uc1(first.depth_mm, first.stamp, scene.frame_id))
    assert tf_rig.spin_until(lambda: tf_rig.node.stats.dropped.get('camera_pose') == 1, 5.0)
    dropped = [line for level, line in tf_rig.log.lines
               if 'no transform base_link -> ' + CAMERA_FRAME in line]
    assert len(dropped) == 1, tf_rig.log.lines
    fake.publish_static('base_link', CAMERA_FRAME, scene.position, scene.quaternion)
    tf_rig.image(image_16uc1(second.depth_mm, second.stamp, scene.frame_id))
    from_tf = conversions.marker_array_to_primitives(tf_rig.processed(second.stamp)).primitives
    np.testing.assert_allclose(tf_rig.node._input.pipeline().extrinsics.translation,
                               scene.position, atol=1e-9)

    monkeypatch.setattr('mvee_avoidance.nodes.perception_node.tf2_ros_module', lambda: None)
    for pose, same in ((scene.position, True), (elsewhere, False)):
        rig = make_rig(**NODE_PERCEPTION, self_filter=False, image_reliability='reliable',
                       camera_pose=[*pose, *scene.quaternion])
        assert not rig.node._camera_source.uses_tf
        rig.camera_info(scene.intrinsics)
        rig.image(image_16uc1(second.depth_mm, second.stamp, scene.frame_id))
        given = conversions.marker_array_to_primitives(rig.processed(second.stamp)).primitives
        assert len(given) > 0
        if same:
            np.testing.assert_allclose(from_tf.capsule_a, given.capsule_a, atol=1e-9)
        else:
            assert len(given) != len(from_tf) \
                or np.abs(given.capsule_a - from_tf.capsule_a).max() > 0.1
        rig.close()


def test_camera_pose_source_tf_without_tf2_ros_is_refused_at_start_up(ros_context):
    from mvee_avoidance.ros.parameters import InvalidParameters
    with pytest.raises(InvalidParameters) as raised:
        PerceptionNode(context=ros_context,
                       parameter_overrides=[Parameter('camera_pose_source', value='tf')])
    text = str(raised.value)
    assert text.startswith("parameter 'camera_pose_source' = 'tf' violates") \
        and 'tf2_ros' in text and '\n' not in text
