"""
sim_node over real rclpy/DDS: streams, stamps, image contents, commands, lock-step, ground truth.

Every test builds the node in its own rclpy context with a small, fast simulation (160x120
camera, 240 Hz physics, camera noise off, from a temporary YAML passed as ``config_file``)
plus a peer node that feeds it and records what it publishes. Contents are checked against an
independent replay: a second SimWorld built from the same config and stepped to the same
physics step renders, measures and places the people exactly as the node's world did (the
simulation is deterministic), so an image or a ground-truth message must equal the replay's.
"""
import math
import time

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry import PrimitiveSet, segments_vs_primitives
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.ros.qos import COMMAND_QOS, STATE_QOS
from mvee_avoidance.ros.parameters import InvalidParameters
from mvee_avoidance.nodes.sim_node import SimNode
from mvee_avoidance.sim.config import load_sim_config
from mvee_avoidance.sim.ground_truth import true_clearance
from mvee_avoidance.sim.kinect import LABEL_ROBOT
from mvee_avoidance.sim.world import SimWorld
from node_rig import NodeRig

RATE = 240.0                     # physics, Hz
CAMERA_RATE = 30.0               # config/sim.yaml default
WIDTH, HEIGHT = 160, 120
FOV_DEG = (58.5, 46.6)           # config/sim.yaml default (Kinect v1)
JOINTS = [f'joint{i}' for i in range(1, 8)]

#: Deep reader queues so that the test never loses a message it checks for contiguity.
DEEP_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE)
DEEP_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture(scope='module')
def sim_config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp('sim_node') / 'sim_small.yaml'
    path.write_text(yaml.safe_dump({
        'physics': {'rate_hz': RATE},
        'cameras': [{'width': WIDTH, 'height': HEIGHT, 'noise': {'enabled': False}}],
    }))
    return str(path)


def to_step(seconds: float) -> int:
    """Physics step of a stamp; asserts that the stamp lies on the physics grid."""
    steps = seconds * RATE
    assert abs(steps - round(steps)) < 1e-6, f'stamp {seconds!r} s is not on the {RATE:g} Hz grid'
    return int(round(steps))


class Rig(NodeRig):
    """
    SimNode plus a peer that publishes commands / obstacles and records every output topic.

    The peer subscribes first and the node is spun only once every subscription matched, so the
    first messages the node publishes are not lost to discovery.
    """

    def __init__(self, context, config_file, **params):
        super().__init__(context, 'sim_test_peer')
        self.clock, self.joints, self.images, self.infos = [], [], [], []
        self.truth, self.people = [], []
        self.peer.create_subscription(Clock, '/clock', self._on_clock, DEEP_RELIABLE)
        self.peer.create_subscription(JointState, 'joint_states', self.joints.append,
                                      DEEP_RELIABLE)
        self.peer.create_subscription(Image, 'camera/depth/image_raw', self._on_image,
                                      DEEP_RELIABLE)
        self.peer.create_subscription(CameraInfo, 'camera/depth/camera_info', self.infos.append,
                                      DEEP_BEST_EFFORT)
        self.peer.create_subscription(PointCloud2, 'sim/ground_truth/clearance', self.truth.append,
                                      DEEP_RELIABLE)
        self.peer.create_subscription(MarkerArray, 'sim/ground_truth/people', self.people.append,
                                      DEEP_RELIABLE)
        self.command_pub = self.peer.create_publisher(Float64MultiArray, 'joint_commands',
                                                      COMMAND_QOS)
        self.obstacle_pub = self.peer.create_publisher(PointCloud2, 'mvee/obstacle_primitives',
                                                       STATE_QOS)
        values = {'config_file': config_file}
        values.update(params)
        self.node = SimNode(context=context, problem_logger=self.log,
                            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        publishers = [self.node._clock_pub, self.node._joint_pub, self.node._image_pub,
                      self.node._info_pub]
        if self.node.settings.publish_ground_truth:
            publishers += [self.node._truth_pub, self.node._people_pub]
        ready = lambda: (all(p.get_subscription_count() >= 1 for p in publishers)  # noqa: E731
                         and self.command_pub.get_subscription_count() >= 1)
        assert self.spin_until(ready, 10.0), 'the peer and sim_node did not match'
        if self.node.settings.lock_step:
            assert self.spin_until(lambda: self.obstacle_pub.get_subscription_count() >= 1, 10.0)
        self.attach(self.node)

    def _on_clock(self, msg):
        self.clock.append((time.monotonic(), conversions.stamp_to_seconds(msg.clock)))

    def _on_image(self, msg):
        self.images.append((time.monotonic(), msg))

    @property
    def sim_step(self):
        """The latest /clock, in physics steps (-1 before the first)."""
        return to_step(self.clock[-1][1]) if self.clock else -1

    def image_steps(self):
        return [to_step(conversions.stamp_to_seconds(m.header.stamp)) for _, m in self.images]

    def command(self, positions):
        self.command_pub.publish(conversions.joint_command_message(positions))

    def latest_joints(self):
        msg = self.joints[-1]
        return conversions.joint_state_to_arrays(msg, JOINTS)


@pytest.fixture
def make_rig(ros_context, sim_config_file):
    rigs = []

    def make(**params):
        rigs.append(Rig(ros_context, sim_config_file, **params))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()


def replay_world(config_file, overrides=None) -> SimWorld:
    return SimWorld(load_sim_config(config_file, overrides))


def advance_to(world: SimWorld, step: int):
    assert world.step_count <= step, 'replay frames must be visited in time order'
    if step > world.step_count:
        world.step(step - world.step_count)


# ------------------------------------------------------------------------------ streams


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_streams_have_consistent_stamps_sizes_encodings_and_contents(make_rig, sim_config_file,
                                                                     encoding):
    last = 60    # steps: the run stops at duration = 0.25 s, so the test can drain every message
    rig = make_rig(depth_encoding=encoding, real_time_factor=1.0, publish_ground_truth=False,
                   duration=last / RATE)
    # 1, 8, 16 ... 56
    frames = [max(1, math.ceil(k * RATE / CAMERA_RATE - 1e-9)) for k in range(8)]

    def info_steps():
        return [to_step(conversions.stamp_to_seconds(i.header.stamp)) for i in rig.infos]

    def drained():
        return (rig.sim_step == last and rig.joints and rig.image_steps() == frames
                and to_step(conversions.stamp_to_seconds(rig.joints[-1].header.stamp)) == last
                and len(rig.infos) == len(frames))
    assert rig.spin_until(drained, 20.0), \
        (rig.sim_step, len(rig.joints), rig.image_steps(), info_steps())
    rig.spin_for(0.1)
    assert rig.sim_step == last and rig.node.world.step_count == last, \
        'the run must stop at duration'
    world = rig.node.world
    camera = world.cameras[0]

    # -- stamps: frames on the physics grid at the camera rate, camera_info with each image
    assert rig.image_steps() == frames
    assert info_steps() == frames, 'camera_info must carry its image\'s stamp'
    # /clock ticks every physics step, in order (step 0 is published before the peer matched)
    clock_steps = [to_step(t) for _, t in rig.clock]
    assert clock_steps in (list(range(0, last + 1)), list(range(1, last + 1))), clock_steps
    # joint_state_rate (500 Hz) is above the physics rate: one joint state per clock tick
    joint_steps = [to_step(conversions.stamp_to_seconds(j.header.stamp)) for j in rig.joints]
    assert joint_steps == clock_steps

    # -- joint states: names, sizes, finite
    for msg in rig.joints:
        assert list(msg.name) == JOINTS == list(world.joint_names)
        assert len(msg.position) == 7 and len(msg.velocity) == 7
        assert np.all(np.isfinite(msg.position)) and np.all(np.isfinite(msg.velocity))

    # -- camera_info: K from the field of view in the config (independent of the world's code)
    fx = (WIDTH / 2) / math.tan(math.radians(FOV_DEG[0]) / 2)
    fy = (HEIGHT / 2) / math.tan(math.radians(FOV_DEG[1]) / 2)
    k_expected = np.array([[fx, 0, (WIDTH - 1) / 2], [0, fy, (HEIGHT - 1) / 2], [0, 0, 1]])
    for info in rig.infos:
        assert (info.width, info.height) == (WIDTH, HEIGHT)
        assert info.header.frame_id == camera.frame_id == 'camera_depth_optical_frame'
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), k_expected, rtol=1e-12)
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), camera.K, rtol=1e-12)
        np.testing.assert_allclose(np.reshape(info.p, (3, 4)),
                                   np.hstack([k_expected, np.zeros((3, 1))]), rtol=1e-12)

    # -- images: size, encoding, step, and exactly what the world renders at that step
    pixel_bytes = {'16UC1': 2, '32FC1': 4}[encoding]
    replay = replay_world(sim_config_file)
    try:
        robot_pixels = 0
        for (_, msg), step in zip(rig.images, frames):
            assert (msg.width, msg.height, msg.encoding) == (WIDTH, HEIGHT, encoding)
            assert msg.step == WIDTH * pixel_bytes and len(msg.data) == msg.step * HEIGHT
            assert msg.is_bigendian == 0 and msg.header.frame_id == camera.frame_id
            advance_to(replay, step)
            frame = replay.render(0)
            assert frame.stamp == pytest.approx(conversions.stamp_to_seconds(msg.header.stamp),
                                                abs=1e-9)
            decoded = conversions.depth_image_to_array(msg)
            if encoding == '16UC1':
                raw = np.frombuffer(bytes(msg.data), dtype='<u2').reshape(HEIGHT, WIDTH)
                np.testing.assert_array_equal(raw, frame.depth_mm)
                expected_m = np.where(frame.depth_mm > 0,
                                      frame.depth_mm.astype(np.float32) * np.float32(1e-3), np.nan)
                np.testing.assert_array_equal(decoded, expected_m)
                tolerance = 0.5e-3 + 1e-6        # millimetre rounding, noise off
            else:
                raw = np.frombuffer(bytes(msg.data), dtype='<f4').reshape(HEIGHT, WIDTH)
                np.testing.assert_array_equal(raw, frame.depth_m)
                np.testing.assert_array_equal(decoded, frame.depth_m)
                tolerance = 1e-6
            valid = np.isfinite(decoded)
            assert valid.mean() > 0.2
            assert np.max(np.abs(decoded[valid] - frame.true_depth[valid])) <= tolerance
            robot_pixels += int(np.count_nonzero(valid & (frame.labels == LABEL_ROBOT)))
        assert robot_pixels > 100, 'the arm should be in view'
    finally:
        replay.close()


# ------------------------------------------------------------------------------ commands


def settled(rig, target, tolerance=2e-3):
    if not rig.joints:
        return False
    q, qdot = rig.latest_joints()
    return bool(np.max(np.abs(q - target)) <= tolerance and np.max(np.abs(qdot)) < 1e-2)


def test_a_command_moves_the_arm_and_bad_commands_are_rejected_once(make_rig):
    rig = make_rig(real_time_factor=0.0, joint_state_rate=60.0, publish_ground_truth=False)
    first = np.array([0.4, -0.3, 0.2, 0.6, -0.2, 0.3, 0.1])      # inside every joint limit
    rig.command(first)
    assert rig.spin_until(lambda: settled(rig, first), 20.0), rig.latest_joints()
    assert rig.log.lines == []

    # wrong length, three times: rejected, ONE error line, the last good command is kept
    for _ in range(3):
        rig.command(np.zeros(6))
    assert rig.spin_until(lambda: rig.node.problems.count('command') == 3, 5.0)
    assert len(rig.log.lines) == 1
    level, text = rig.log.lines[0]
    assert level == 'error' and 'joint command has 6 values, expected 7' in text
    assert 'keeping the last good command' in text
    np.testing.assert_array_equal(rig.node.world.last_command, first)
    # ... and the node keeps running: one more simulated second, the arm still at the good command
    now = rig.sim_step
    assert rig.spin_until(lambda: rig.sim_step > now + RATE, 10.0)
    assert settled(rig, first)

    # a good command clears the problem (one info line) and moves the arm again
    second = np.array([-0.3, 0.5, -0.1, 1.0, 0.3, -0.4, 0.0])
    rig.command(second)
    assert rig.spin_until(lambda: settled(rig, second), 20.0), rig.latest_joints()
    assert rig.log.lines[1][0] == 'info' and 'joint_commands valid again' in rig.log.lines[1][1]

    # non-finite values, twice: rejected with ONE more error line, the arm holds the good command
    rig.command([0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0])
    rig.command([math.inf] * 7)
    assert rig.spin_until(lambda: rig.node.problems.count('command') == 2, 5.0)
    assert len(rig.log.lines) == 3
    level, text = rig.log.lines[2]
    assert level == 'error' and 'non-finite' in text
    np.testing.assert_array_equal(rig.node.world.last_command, second)
    now = rig.sim_step
    assert rig.spin_until(lambda: rig.sim_step > now + RATE, 10.0)
    assert settled(rig, second)
    assert all(np.all(np.isfinite(j.position)) for j in rig.joints)


# ------------------------------------------------------------------------------ lock-step


def test_lock_step_advances_per_command_waits_for_perception_and_times_out(make_rig):
    """
    Lock-step with a 3-step period, frames every 8 steps (steps 1, 8, 16, 24 ...).

    Expected (module docstring of sim_node): one period per command; the next frame is not
    reached until obstacles stamped with the last frame arrived; each wait ends after
    lock_step_timeout with one warning.
    """
    period, timeout = 3, 2.0
    rig = make_rig(lock_step=True, lock_step_period=period / RATE, lock_step_timeout=timeout,
                   publish_ground_truth=False)
    quiet = 0.3     # well under the timeout: nothing may move meanwhile

    def command_and_wait(expected_step):
        rig.command(np.zeros(7))
        return rig.spin_until(lambda: rig.sim_step == expected_step, 5.0)

    # the first advance needs no command (it starts the run): one period, publishing frame 1
    assert rig.spin_until(lambda: rig.sim_step == period and rig.image_steps() == [1], 5.0), \
        (rig.sim_step, rig.image_steps())
    rig.spin_for(quiet)
    assert rig.sim_step == period, 'advanced without a command'
    assert command_and_wait(2 * period), rig.sim_step
    rig.spin_for(quiet)
    assert rig.sim_step == 2 * period
    # the next command would cross frame 8 while frame 1 has no obstacles yet: stop at step 7
    assert command_and_wait(7), rig.sim_step
    rig.spin_for(quiet)
    assert rig.sim_step == 7 and rig.image_steps() == [1] and rig.log.problems() == []
    # obstacles for frame 1 (an empty obstacle set, stamped with the frame)
    frame_1 = conversions.stamp_to_seconds(rig.images[0][1].header.stamp)
    rig.obstacle_pub.publish(conversions.primitives_cloud_message(PrimitiveSet(), np.zeros((0, 3)),
                                                                  frame_1, 'base_link'))
    # the period finishes
    assert rig.spin_until(lambda: rig.sim_step == 3 * period, 5.0), rig.sim_step
    assert rig.image_steps() == [1, 8]
    assert command_and_wait(4 * period) and command_and_wait(5 * period)
    # step 16 is the next frame and frame 8 has no obstacles: stop at 15, then give up after the
    # timeout
    commanded = time.monotonic()
    rig.command(np.zeros(7))
    assert rig.spin_until(lambda: rig.sim_step == 6 * period, timeout + 5.0), rig.sim_step
    resumed = next(wall for wall, t in rig.clock if to_step(t) == 6 * period)
    assert resumed - commanded >= timeout
    assert rig.image_steps() == [1, 8, 16]
    problems = rig.log.problems()
    assert len(problems) == 1 \
        and 'no mvee/obstacle_primitives for the frame at 0.033 s' in problems[0]
    # no command at all: the run advances one period after the timeout, with one warning
    assert rig.spin_until(lambda: rig.sim_step == 7 * period, timeout + 5.0), rig.sim_step
    resumed = next(wall for wall, t in rig.clock if to_step(t) == 7 * period)
    assert resumed - commanded >= 2 * timeout   # a second full wait, after the one above
    problems = rig.log.problems()
    assert len(problems) == 2 and 'no joint command for 2 s; advancing anyway' in problems[1]
    clock_steps = [to_step(t) for _, t in rig.clock]
    assert clock_steps == list(range(clock_steps[0], clock_steps[-1] + 1))   # every step, in order


# ------------------------------------------------------------------------------ ground truth


def test_ground_truth_topics_equal_the_true_clearance_per_segment(make_rig, sim_config_file):
    rig = make_rig(scenario='reach', real_time_factor=0.0, ground_truth_rate=30.0,
                   joint_state_rate=30.0)
    assert rig.spin_until(lambda: len(rig.truth) >= 4 and len(rig.people) >= 4, 15.0)
    model = ArmModel.from_urdf(rig.node.world.urdf_path)
    segment_links = [model.link_names[i] for i in model.segment_link_indices]
    replay = replay_world(sim_config_file, {'scenario': {'name': ['reach']}})
    try:
        assert len(replay.people) == 1
        people = {to_step(conversions.stamp_to_seconds(m.markers[0].header.stamp)): m
                  for m in rig.people}
        for msg in rig.truth[:4]:
            assert msg.header.frame_id == 'base_link'
            step = to_step(conversions.stamp_to_seconds(msg.header.stamp))
            clearance, robot, person = conversions.segment_distances_to_arrays(msg)
            advance_to(replay, step)
            truth = true_clearance(replay)
            assert len(clearance) == len(segment_links) == 4
            for segment, link in enumerate(segment_links):
                row = truth.link_names.index(link)
                column = int(np.argmin(truth.distance[row]))
                assert clearance[segment] == pytest.approx(truth.distance[row, column], abs=1e-6)
                np.testing.assert_allclose(robot[segment], truth.arm_points[row, column],
                                           atol=1e-6)
                np.testing.assert_allclose(person[segment], truth.person_points[row, column],
                                           atol=1e-6)
            # independently: the arm's skeleton capsules against the people's capsules (core
            # geometry)
            capsules = replay.people[0].capsules_at(replay.sim_time)
            skeleton = model.skeleton(replay.joint_positions())
            found = segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                           PrimitiveSet(capsule_a=capsules.a, capsule_b=capsules.b,
                                                        capsule_radius=capsules.radius))
            np.testing.assert_allclose(clearance, found.minimum()[0], atol=1e-3)
            assert np.all(np.isfinite(clearance)) and clearance.min() < 1.0   # the person is near
            # the people topic at the same stamp: the person's true capsules
            parsed = conversions.marker_array_to_primitives(people[step])
            assert parsed.errors == []
            np.testing.assert_allclose(parsed.primitives.capsule_a, capsules.a, atol=1e-9)
            np.testing.assert_allclose(parsed.primitives.capsule_b, capsules.b, atol=1e-9)
            np.testing.assert_allclose(parsed.primitives.capsule_radius, capsules.radius,
                                       atol=1e-12)
            assert np.all(parsed.primitives.obstacle_id == 0)
    finally:
        replay.close()


# ------------------------------------------------------------------------------ parameters


def test_parameter_changes_are_validated_and_take_effect(make_rig):
    rig = make_rig(real_time_factor=1.0, publish_ground_truth=False)
    result = rig.node.set_parameters([Parameter('depth_encoding', value='rgb8')])[0]
    assert not result.successful \
        and "'depth_encoding' = 'rgb8' violates one_of<>: [[16UC1, 32FC1]]" in result.reason
    assert rig.node.settings.depth_encoding == '16UC1'
    result = rig.node.set_parameters([Parameter('real_time_factor', value=-1.0)])[0]
    assert not result.successful and rig.node.settings.real_time_factor == 1.0
    # a valid change takes effect on the next frame
    assert rig.node.set_parameters([Parameter('depth_encoding', value='32FC1')])[0].successful
    count = len(rig.images)
    assert rig.spin_until(lambda: len(rig.images) > count + 1, 10.0)
    assert rig.images[-1][1].encoding == '32FC1' and rig.images[-1][1].step == WIDTH * 4


def test_a_bad_depth_encoding_at_start_up_stops_the_node_naming_value_and_rule(ros_context,
                                                                               sim_config_file):
    """
    No fall-back to the defaults.

    the node refuses to start (run_node turns this into exit code 2).
    """
    with pytest.raises(InvalidParameters) as raised:
        SimNode(context=ros_context, parameter_overrides=[
            Parameter('config_file', value=sim_config_file),
            Parameter('depth_encoding', value='rgb8')])
    assert str(raised.value) == ("parameter 'depth_encoding' = 'rgb8' violates one_of<>: [[16UC1, "
                                 "32FC1]] (must be one of ['16UC1', '32FC1'])")
