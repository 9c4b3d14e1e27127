"""
Record, replay and offline re-processing of bags (issue 6 item 3).

Node-level tests run the recorder / player with real rclpy and DDS in one executor with a test
node; the offline processor is checked against PerceptionPipeline run directly on the same
simulated frames, and against geometry.segments_vs_primitives for the distances. A 30 Hz
640x480 bag written with rosbags' own writer is replayed into a live perception_node: with the
player's flow control every frame is processed; at a pace the node cannot keep up with, what
it did not process equals what it counted (statistics line and /diagnostics).
"""
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from mvee_avoidance import default_urdf_path
from mvee_avoidance.ros import conversions
from mvee_avoidance.bag_io import BagWriter, bag_topics, read_bag
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry import segments_vs_primitives
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.ros.qos import IMAGE_QOS, SENSOR_QOS, STATE_QOS
from mvee_avoidance.tools import process_bag as pb
from mvee_avoidance.tools.record import DEFAULT_TOPICS, Recorder
from mvee_avoidance.tools.replay import BagPlayer
from mvee_avoidance.testing.recording import RecordingLogger

IMAGE, INFO, JOINTS = 'camera/depth/image_raw', 'camera/depth/camera_info', 'joint_states'
DEEP_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE)
JOINT_NAMES = [f'joint{i}' for i in range(1, 8)]


# ----------------------------------------------------------------------------- helpers

class Sink(Node):
    """Collects every message of some topics, in arrival order."""

    def __init__(self, topics: dict, context, qos=DEEP_RELIABLE, name='sink', **kwargs):
        super().__init__(name, context=context, **kwargs)
        self.received = {topic: [] for topic in topics}
        self.order = []
        for topic, cls in topics.items():
            self.create_subscription(cls, topic, lambda msg, t=topic: self._on(t, msg), qos)

    def _on(self, topic, msg):
        self.received[topic].append(msg)
        self.order.append(topic)


def _executor(context, *nodes):
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor


def _small_frames(n=6, t0=5.0, dt=0.1, seed=0):
    """(topic, message, log time ns) of a small synthetic recording, in log order."""
    rng = np.random.default_rng(seed)
    intrinsics = CameraIntrinsics(20.0, 20.0, 7.5, 5.5, 16, 12)
    records = []
    for i in range(n):
        t = t0 + i * dt
        q = rng.uniform(-1.0, 1.0, 7)
        records.append(
            (JOINTS, conversions.joint_state_message(JOINT_NAMES, q, rng.normal(size=7), t)))
        records.append((INFO, conversions.camera_info_message(intrinsics, t, 'cam')))
        records.append((IMAGE, conversions.array_to_depth_image(rng.uniform(0.6, 4.0, (12, 16)),
                                                                '16UC1', t, 'cam')))
    return [(topic, msg, int(round(conversions.stamp_to_seconds(msg.header.stamp) * 1e9)))
            for topic, msg in records]


def _write_bag(path, records):
    with BagWriter(path) as writer:
        for topic, msg, stamp in records:
            writer.write(topic, msg, stamp)
    return path


# ----------------------------------------------------------------------------- the simulated bag

@dataclass
class SimRecording:
    """Frames of the paper scenario (person reaching in) with the arm's joint states."""

    intrinsics: CameraIntrinsics
    extrinsics: CameraExtrinsics
    frames: list          # (stamp s, depth_mm (H, W) uint16)
    joints: list          # (stamp s, q (7,), qd (7,))
    joint_names: list
    frame_id: str

    def records(self):
        """
        (topic, kind, stamp s, payload) in log order.

        the joint state at a frame's stamp and the camera info come before the image.
        """
        events = [(t, 0, JOINTS, (q, qd)) for t, q, qd in self.joints]
        events += [(t, 1, INFO, None) for t, _ in self.frames] + [(t, 2, IMAGE, mm)
                                                                  for t, mm in self.frames]
        return [(topic, stamp, payload)
                for stamp, _, topic, payload in sorted(events, key=lambda e: (e[0], e[1]))]


def _simulate(move_arm: bool) -> SimRecording:
    from mvee_avoidance.sim.config import load_sim_config
    from mvee_avoidance.sim.people import people_from_config
    from mvee_avoidance.sim.world import SimWorld
    config = load_sim_config()
    # Background frames of the empty scene first (perception learns its background from the
    # first background_frames = 10 frames), then the paper's person reaching in at t = 24-27 s.
    world = SimWorld(config, people=[], start_time=22.9)
    try:
        camera = world.cameras[0]
        k = camera.intrinsics
        intrinsics = CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        extrinsics = CameraExtrinsics.from_pose(np.asarray(camera.position),
                                                np.asarray(camera.quaternion))
        if move_arm:
            world.command_positions([0.6, 0.5, 0.0, -0.9, 0.3, 0.6, 0.0])
            state = lambda: (world.sim_time, world.joint_positions(),  # noqa: E731
                             world.joint_velocities())
            joints = []
        else:   # the arm holds still: every joint state the same, whichever one is the nearest;
            # a few before the first image so a live subscriber has one when it comes
            q0 = world.joint_positions()
            state = lambda: (world.sim_time, q0.copy(), np.zeros(7))  # noqa: E731
            joints = [(world.sim_time - 0.2 + i / 60.0, q0.copy(), np.zeros(7)) for i in range(12)]
        frames = []
        # physics steps (240 Hz): frames at 22.9-23.8 s every 0.1 s, then 24.0-26.4 s every 0.4 s
        schedule = [24 * i for i in range(10)] + [264 + 96 * j for j in range(7)]
        step = 0
        for target in schedule:
            while step < target:
                world.step(1)
                step += 1
                if step % 4 == 0 and step != target:
                    joints.append(state())
                if step == 240 and not world.people:   # t = 23.9 s
                    world.add_person(people_from_config(config.scenario, config.world.floor_z)[0])
            joints.append(state())
            frames.append((world.sim_time, world.render(0).depth_mm.copy()))
        return SimRecording(intrinsics, extrinsics, frames, joints, list(world.joint_names),
                            camera.frame_id)
    finally:
        world.close()


@pytest.fixture(scope='module')
def sim_recording():
    return _simulate(move_arm=True)


def _simulate_stream(n_frames: int, start_time: float = 23.0) -> SimRecording:
    """
    Return a camera stream as recorded live.

    640x480 frames at the camera's 30 Hz, joint states at every physics step (240 Hz), the paper's
    person walking in, the arm moving.
    """
    from mvee_avoidance.sim.config import load_sim_config
    from mvee_avoidance.sim.world import SimWorld
    with SimWorld(load_sim_config(), start_time=start_time) as world:
        world.command_positions([0.6, 0.5, 0.0, -0.9, 0.3, 0.6, 0.0])
        camera = world.cameras[0]
        k = camera.intrinsics
        steps = int(round(world.rate_hz / camera.rate_hz))
        joints, frames = [], []
        for i in range(n_frames * steps):
            world.step(1)
            joints.append((world.sim_time, world.joint_positions(), world.joint_velocities()))
            if (i + 1) % steps == 0:
                frames.append((world.sim_time, world.render(0).depth_mm.copy()))
        return SimRecording(CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height),
                            CameraExtrinsics.from_pose(np.asarray(camera.position),
                                                       np.asarray(camera.quaternion)),
                            frames, joints, list(world.joint_names), camera.frame_id)


@pytest.fixture(scope='module')
def stream_bag(tmp_path_factory):
    """60 frames (2 s) of a 30 Hz 640x480 stream, written with rosbags' own writer."""
    rec = _simulate_stream(60)
    return rec, _write_with_rosbags(tmp_path_factory.mktemp('stream') / 'bag', rec)


def _write_sim_bag(path, rec: SimRecording):
    with BagWriter(path) as writer:
        for topic, stamp, payload in rec.records():
            ns = int(round(stamp * 1e9))
            if topic == JOINTS:
                writer.write(topic, conversions.joint_state_message(rec.joint_names, *payload,
                                                                    seconds=stamp), ns)
            elif topic == INFO:
                writer.write(topic, conversions.camera_info_message(rec.intrinsics, stamp,
                                                                    rec.frame_id), ns)
            else:
                image = Image(header=conversions.header(stamp, rec.frame_id),
                              height=payload.shape[0],
                              width=payload.shape[1], encoding='16UC1', is_bigendian=0,
                              step=payload.shape[1] * 2)
                image.data = payload.astype('<u2').tobytes()
                writer.write(topic, image, ns)
    return path


@pytest.fixture(scope='module')
def sim_bag(sim_recording, tmp_path_factory):
    return _write_sim_bag(tmp_path_factory.mktemp('sim') / 'bag', sim_recording)


def _direct(rec: SimRecording, params=None):
    """Run PerceptionPipeline directly on the recording (depth decoded and the arm posed here)."""
    params = params or PerceptionParameters.defaults()
    pipeline = PerceptionPipeline(rec.intrinsics, rec.extrinsics, params)
    model = ArmModel.from_urdf(default_urdf_path())
    pose_at = {round(t, 9): q for t, q, _ in rec.joints}
    results = []
    for stamp, mm in rec.frames:
        depth = mm.astype(np.float32) * np.float32(1e-3)
        depth[mm == 0] = np.nan
        depth[(depth < params.min_depth) | (depth > params.max_depth)] = np.nan
        skeleton = model.skeleton(pose_at[round(stamp, 9)])
        results.append((pipeline.process(depth, stamp, skeleton), skeleton))
    return results


def _outputs(path):
    """
    Read a processed bag.

    {stamp s: (primitives, clearance (S,), robot (S, 3), obstacle (S, 3))}.
    """
    obstacles, distances = {}, {}
    for m in read_bag(path):
        if m.topic.lstrip('/') == 'mvee/obstacles':
            parsed = conversions.marker_array_to_primitives(m.message)
            assert parsed.errors == []
            obstacles[m.timestamp_ns] = parsed
        elif m.topic.lstrip('/') == 'mvee/segment_distances':
            distances[m.timestamp_ns] = conversions.segment_distances_to_arrays(m.message)
    assert obstacles.keys() == distances.keys()
    return {ns * 1e-9: (obstacles[ns], *distances[ns]) for ns in sorted(obstacles)}


def _assert_same_primitives(a, b, atol=1e-9):
    np.testing.assert_array_equal(a.obstacle_id, b.obstacle_id)
    for name in ('capsule_a', 'capsule_b', 'capsule_radius', 'box_center', 'box_rotation',
                 'box_half_extents'):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, rtol=0,
                                   err_msg=name)


def _process(bag, out, **settings):
    summary = pb.process_bag(bag, out, pb.load_settings(**settings))
    return summary, _outputs(out)


def _brute_clearance(skeleton, primitives, samples=801):
    """
    Per robot segment.

    min over primitives of the surface distance, by sampling the robot axis densely and measuring
    each sample exactly to every capsule axis and box (no kernel). A box with a finite
    ``box_margin`` m counts no nearer than its obstacle's nearest capsule minus m
    (geometry.segments_vs_primitives). Penetrations come out as <= 0 (not their depth).
    """
    out = np.full(len(skeleton.radius), np.inf)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    n_capsules = primitives.capsule_a.shape[0]
    margins = getattr(primitives, 'box_margin', None)
    margins = np.full(primitives.box_center.shape[0], np.inf) if margins is None \
        else np.asarray(margins)
    for i, (a, b, r) in enumerate(zip(skeleton.start, skeleton.end, skeleton.radius)):
        points = a + s * (b - a)
        capsule = np.full(n_capsules, np.inf)
        for k, (ca, cb, cr) in enumerate(
                zip(primitives.capsule_a, primitives.capsule_b, primitives.capsule_radius)):
            axis = cb - ca
            u = np.clip(((points - ca) @ axis) / max(axis @ axis, 1e-300), 0.0, 1.0)[:, None]
            capsule[k] = np.min(np.linalg.norm(points - (ca + u * axis), axis=1)) - cr - r
            out[i] = min(out[i], capsule[k])
        for j, (c, rot, h) in enumerate(zip(primitives.box_center, primitives.box_rotation,
                                            primitives.box_half_extents)):
            local = (points - c) @ rot
            box = np.min(np.linalg.norm(local - np.clip(local, -h, h), axis=1)) - r
            own = capsule[primitives.obstacle_id[:n_capsules] == primitives.obstacle_id[n_capsules
                                                                                        + j]]
            if np.isfinite(margins[j]) and own.size:
                box = max(box, own.min() - margins[j])
            out[i] = min(out[i], box)
    return out


# ----------------------------------------------------------------------------- (a) record

def test_recorder_writes_every_message_with_header_stamps(ros_context, spin, tmp_path):
    records = _small_frames(n=5)
    recorder = Recorder(tmp_path / 'bag', list(DEFAULT_TOPICS) + ['chatter'],
                        reliable_images=True, context=ros_context)
    default_qos = Recorder(tmp_path / 'bag2', context=ros_context)
    assert default_qos.subscriptions_by_topic['/camera/depth/image_raw'].qos_profile.reliability \
        == ReliabilityPolicy.BEST_EFFORT
    default_qos.destroy_node()
    source = Node('source', context=ros_context)
    pubs = {IMAGE: source.create_publisher(Image, IMAGE, IMAGE_QOS),
            INFO: source.create_publisher(CameraInfo, INFO, SENSOR_QOS),
            JOINTS: source.create_publisher(JointState, JOINTS, STATE_QOS),
            'chatter': source.create_publisher(String, 'chatter', STATE_QOS)}
    executor = _executor(ros_context, recorder, source)
    try:
        assert spin(executor, lambda: '/chatter' in recorder.subscriptions_by_topic
                    and all(p.get_subscription_count() >= 1 for p in pubs.values()), 10.0), \
                        'no discovery'
        unstamped = conversions.joint_state_message(JOINT_NAMES, np.arange(7.0), seconds=0.0)
        before = recorder.get_clock().now().nanoseconds
        for topic, msg, _ in records:
            pubs[topic].publish(msg)
            executor.spin_once(timeout_sec=0.0)
        pubs[JOINTS].publish(unstamped)
        pubs['chatter'].publish(String(data='hello'))
        assert spin(executor, lambda: recorder.total == len(records) + 2, 10.0), \
            recorder.count_line()
        after = recorder.get_clock().now().nanoseconds
        line = recorder.count_line()
    finally:
        recorder.destroy_node()
        source.destroy_node()
        executor.shutdown()
    assert line.startswith(f'recorded {len(records) + 2} messages')
    topics = bag_topics(tmp_path / 'bag')
    assert topics == {'/camera/depth/image_raw': ('sensor_msgs/msg/Image', 5),
                      '/camera/depth/camera_info': ('sensor_msgs/msg/CameraInfo', 5),
                      '/joint_states': ('sensor_msgs/msg/JointState', 6),
                      '/chatter': ('std_msgs/msg/String', 1)}
    got = list(read_bag(tmp_path / 'bag'))
    for topic in (IMAGE, INFO, JOINTS):
        sent = [(msg, stamp) for t, msg, stamp in records if t == topic]
        back = [(m.message, m.timestamp_ns) for m in got if m.topic == '/' + topic]
        if topic == JOINTS:
            assert back[-1][0] == unstamped and before <= back[-1][1] <= after   # receive time
            back = back[:-1]
        assert [m for m, _ in back] == [m for m, _ in sent]        # equal contents, in order
        assert [s for _, s in back] == [s for _, s in sent]        # logged at the header stamps
    (chatter,) = [m for m in got if m.topic == '/chatter']
    assert chatter.message.data == 'hello' and before <= chatter.timestamp_ns <= after


def test_record_command_line_records_until_its_duration(ros_context, spin, tmp_path):
    bag = tmp_path / 'cli_bag'
    # --duration counts from the recorder's start; discovery alone can take a few seconds on a
    # loaded machine (a missed first announcement is repeated seconds later), so it is generous
    process = subprocess.Popen([sys.executable, '-m', 'mvee_avoidance.tools.record', '-o',
                                str(bag), '--topics', JOINTS, '--duration', '10'],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    source = Node('cli_source', context=ros_context)
    publisher = source.create_publisher(JointState, JOINTS, STATE_QOS)
    executor = _executor(ros_context, source)
    sent = []
    try:
        deadline = time.monotonic() + 60.0
        while process.poll() is None and time.monotonic() < deadline:
            if publisher.get_subscription_count():
                msg = conversions.joint_state_message(JOINT_NAMES, np.full(7, 0.01 * len(sent)),
                                                      seconds=1.0 + 0.01 * len(sent))
                publisher.publish(msg)
                sent.append(msg)
            spin(executor, lambda: False, 0.02)
        output = process.communicate(timeout=10)[0]
    finally:
        if process.poll() is None:
            process.kill()
        source.destroy_node()
        executor.shutdown()
    assert process.returncode == 0, output
    got = [m.message for m in read_bag(bag)]
    assert got, output
    first = sent.index(got[0])
    assert got == sent[first:first + len(got)]        # reliable: nothing lost once matched
    assert f'recorded {len(got)} messages: /joint_states {len(got)}' in output


# ----------------------------------------------------------------------------- (b) replay

def test_replay_publishes_every_message_in_order_with_its_stamp_and_clock(ros_context, spin,
                                                                          tmp_path):
    records = _small_frames(n=6, dt=0.1)
    bag = _write_bag(tmp_path / 'bag', records)
    rate = 2.0
    player = BagPlayer(bag, rate=rate, publish_clock=True, wait_for_subscribers=1, keep_log=True,
                       context=ros_context)
    sink = Sink({IMAGE: Image, INFO: CameraInfo, JOINTS: JointState}, ros_context)
    clocks = []
    sink.create_subscription(ClockMsg, '/clock', lambda m: clocks.append(
        m.clock.sec * 1_000_000_000 + m.clock.nanosec), DEEP_RELIABLE)
    follower = Node('follower', context=ros_context,
                    parameter_overrides=[Parameter('use_sim_time', value=True)])
    executor = _executor(ros_context, player, sink, follower)
    last = records[-1][2]
    try:
        assert spin(executor, lambda: player.done and len(sink.order) == len(records)
                    and clocks and clocks[-1] == last, 20.0), \
            f'{player.published} published, {len(sink.order)} received'
        assert spin(executor, lambda: follower.get_clock().now().nanoseconds == last, 5.0)
    finally:
        for node in (player, sink, follower):
            node.destroy_node()
        executor.shutdown()
    for topic in (IMAGE, INFO, JOINTS):
        # original stamps
        assert sink.received[topic] == [msg for t, msg, _ in records if t == topic]
    assert [(t, s) for t, s, _ in player.log] == [(t, s) for t, _, s in records]   # log order
    span = (records[-1][2] - records[0][2]) * 1e-9
    offsets = np.array([(s - records[0][2]) * 1e-9 / rate for _, s, _ in player.log])
    elapsed = np.array([e for _, _, e in player.log])
    assert np.all(elapsed >= offsets - 1e-6)          # never ahead of the recorded pace
    assert elapsed[-1] < span / rate + 5.0            # and not far behind (loose)
    assert clocks == sorted(clocks) and clocks[0] >= records[0][2]
    assert {s for _, _, s in records} <= set(clocks)   # /clock reached each message's time first


def test_replay_as_fast_as_possible_and_in_a_loop(ros_context, spin, tmp_path):
    records = _small_frames(n=4, dt=2.0)          # 6 s of recording
    bag = _write_bag(tmp_path / 'bag', records)
    player = BagPlayer(bag, rate=0.0, loop=True, wait_for_subscribers=1, keep_log=True,
                       context=ros_context)
    sink = Sink({IMAGE: Image, INFO: CameraInfo, JOINTS: JointState}, ros_context)
    executor = _executor(ros_context, player, sink)
    try:
        assert spin(executor, lambda: len(sink.order) >= 2 * len(records), 20.0), len(sink.order)
    finally:
        player.destroy_node()
        sink.destroy_node()
        executor.shutdown()
    assert player.passes >= 1 and not player.done
    for topic in (IMAGE, INFO, JOINTS):
        once = [msg for t, msg, _ in records if t == topic]
        assert sink.received[topic][:2 * len(once)] == once + once     # the same stamps again
    first_pass = player.log[:len(records)]
    assert first_pass[-1][2] < 3.0        # far faster than the 6 s recorded (loose)


def test_replay_rejects_bad_bags_and_topics(ros_context, tmp_path):
    with pytest.raises(ValueError, match='no bag at'):
        BagPlayer(tmp_path / 'missing', context=ros_context)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ValueError, match='not a readable rosbag2'):
        BagPlayer(tmp_path / 'empty', context=ros_context)
    bag = _write_bag(tmp_path / 'bag', _small_frames(n=2))
    with pytest.raises(ValueError, match=r"\['nope'\] not in the bag"):
        BagPlayer(bag, topics=['nope'], context=ros_context)
    with pytest.raises(ValueError, match='rate must be'):
        BagPlayer(bag, rate=-1.0, context=ros_context)
    # A type rclpy cannot import (written by rosbags with a custom definition).
    from rosbags.typesys import get_types_from_msg
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('float64 value', 'no_such_pkg/msg/Thing'))
    Thing = store.types['no_such_pkg/msg/Thing']
    Str = store.types['std_msgs/msg/String']
    with Writer(tmp_path / 'custom', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        thing = writer.add_connection('thing', Thing.__msgtype__, typestore=store)
        text = writer.add_connection('text', Str.__msgtype__, typestore=store)
        writer.write(thing, 1, store.serialize_cdr(Thing(value=1.0), Thing.__msgtype__))
        writer.write(text, 2, store.serialize_cdr(Str(data='x'), Str.__msgtype__))
    with pytest.raises(ValueError, match="cannot replay thing: message type "
                                         "'no_such_pkg/msg/Thing' is not importable"):
        BagPlayer(tmp_path / 'custom', context=ros_context)
    player = BagPlayer(tmp_path / 'custom', topics=['/text'], context=ros_context)
    assert player.topics == ['text'] and player.total == 1
    player.destroy_node()


def test_replay_command_line_reports_a_missing_bag(tmp_path, capsys):
    from mvee_avoidance.tools.replay import main
    assert main([str(tmp_path / 'missing')]) == 2
    assert 'no bag at' in capsys.readouterr().err


# ----------------------------------------------------------------------------- (c)-(e) offline

@pytest.fixture(scope='module')
def processed(sim_bag, tmp_path_factory):
    return _process(sim_bag, tmp_path_factory.mktemp('processed') / 'out')


def test_process_bag_equals_the_pipeline_run_directly(sim_recording, processed):
    summary, outputs = processed
    direct = _direct(sim_recording)
    assert summary.frames_read == summary.frames_processed == len(sim_recording.frames) == 17
    assert summary.skipped == {}
    np.testing.assert_allclose(sorted(outputs), [t for t, _ in sim_recording.frames], atol=1e-9)
    assert summary.frames_learning == sum(not r.background_ready for r, _ in direct) == 9
    with_person = 0
    for (stamp, (parsed, clearance, robot, obstacle)), (result, skeleton) in zip(outputs.items(),
                                                                                 direct):
        assert parsed.stamp == pytest.approx(result.stamp, abs=1e-9)
        _assert_same_primitives(parsed.primitives, result.primitives)
        if len(result.primitives):
            expected = segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                              result.primitives).minimum()[0]
        else:
            expected = np.full(len(skeleton.radius), np.inf)
        # float32 in the cloud
        np.testing.assert_allclose(clearance, expected, rtol=1e-6, atol=1e-6)
        if len(result.primitives):
            with_person += 1
            brute = _brute_clearance(skeleton, result.primitives)
            clear = brute > 0.005
            np.testing.assert_allclose(clearance[clear], brute[clear], atol=1e-3)
            np.testing.assert_allclose(np.linalg.norm(robot - obstacle, axis=1)[clear],
                                       clearance[clear] + skeleton.radius[clear], atol=1e-5)
    assert with_person == 7          # the person is seen in every frame after the background
    finite = [np.min(c) for _, c, _, _ in outputs.values() if np.isfinite(np.min(c))]
    assert summary.min_clearance == pytest.approx(min(finite), abs=1e-6)
    assert summary.obstacles_per_frame == [len(r.obstacle_ids)
                                           for r, _ in direct if r.background_ready]
    assert summary.written == {'/mvee/obstacles': 17, '/mvee/segment_distances': 17}


def test_processing_a_bag_twice_gives_identical_output(sim_bag, processed, tmp_path):
    summary, outputs = _process(sim_bag, tmp_path / 'again')
    assert summary.lines() == processed[0].lines()
    for (stamp, a), (stamp2, b) in zip(processed[1].items(), outputs.items()):
        assert stamp == stamp2
        _assert_same_primitives(a[0].primitives, b[0].primitives, atol=0.0)
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_array_equal(x, y)


def _write_with_rosbags(path, rec: SimRecording):
    """
    Write the recording with rosbags' own writer and serialiser.

    The recording written with rosbags' own writer and serialiser (not the package's
    BagWriter).
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    Img, Info, Joint = (T['sensor_msgs/msg/Image'], T['sensor_msgs/msg/CameraInfo'],
                        T['sensor_msgs/msg/JointState'])
    Header, Time = T['std_msgs/msg/Header'], T['builtin_interfaces/msg/Time']
    Roi = T['sensor_msgs/msg/RegionOfInterest']

    def header(stamp):
        ns = int(round(stamp * 1e9))
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=rec.frame_id)

    k = rec.intrinsics.matrix
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {topic: writer.add_connection('/' + topic, cls.__msgtype__, typestore=store)
                       for topic, cls in ((IMAGE, Img), (INFO, Info), (JOINTS, Joint))}
        for topic, stamp, payload in rec.records():
            if topic == JOINTS:
                msg = Joint(header=header(stamp), name=list(rec.joint_names),
                            position=np.asarray(payload[0]),
                            velocity=np.asarray(payload[1]), effort=np.zeros(0))
            elif topic == INFO:
                msg = Info(header=header(stamp), height=rec.intrinsics.height,
                           width=rec.intrinsics.width,
                           distortion_model='plumb_bob', d=np.zeros(5), k=k.ravel(),
                           r=np.eye(3).ravel(),
                           p=np.hstack([k, np.zeros((3, 1))]).ravel(), binning_x=0, binning_y=0,
                           roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
            else:
                msg = Img(header=header(stamp), height=payload.shape[0], width=payload.shape[1],
                          encoding='16UC1',
                          is_bigendian=0, step=payload.shape[1] * 2,
                          data=payload.astype('<u2').view(np.uint8).ravel())
            writer.write(connections[topic], int(round(stamp * 1e9)),
                         store.serialize_cdr(msg, msg.__msgtype__))
    return path


def test_a_bag_written_by_rosbags_itself_is_processed_alike(sim_recording, processed, tmp_path):
    summary, outputs = _process(_write_with_rosbags(tmp_path / 'rosbags', sim_recording),
                                tmp_path / 'out')
    assert summary.frames_processed == processed[0].frames_processed == 17
    assert list(outputs) == list(processed[1])
    for a, b in zip(processed[1].values(), outputs.values()):
        _assert_same_primitives(a[0].primitives, b[0].primitives, atol=0.0)
        np.testing.assert_array_equal(a[1], b[1])


def test_command_line_with_a_ros_params_file_and_a_camera_pose(sim_recording, sim_bag, tmp_path,
                                                               capsys):
    position, orientation = pb.simulator_camera_pose()
    params = tmp_path / 'params.yaml'
    params.write_text('sim_node:\n  ros__parameters:\n    real_time_factor: 1.0\n'
                      'perception_node:\n  ros__parameters:\n    use_sim_time: true\n    '
                      'background_frames: 0\n'
                      '    min_component_area: 150\n    camera_position: [9.0, 9.0, 9.0]\n')
    out = tmp_path / 'out'
    assert pb.main([str(sim_bag), str(out), '--params', str(params), '--camera-position',
                    *map(str, position), '--camera-orientation', *map(str, orientation)]) == 0
    printed = capsys.readouterr().out
    assert '17 depth frames read, 17 processed (0 learning the background), 0 skipped' in printed
    direct = _direct(sim_recording, PerceptionParameters.defaults().replace(
        background_frames=0, min_component_area=150))
    outputs = _outputs(out)
    for (parsed, *_), (result, _) in zip(outputs.values(), direct):
        _assert_same_primitives(parsed.primitives, result.primitives)
    assert sum(len(r.primitives) > 0 for r, _ in direct) >= 7
    params.write_text('background_frames: 0\nno_such_parameter: 3\n')
    assert pb.main([str(sim_bag), str(tmp_path / 'out2'), '--params', str(params)]) == 2
    assert 'no_such_parameter' in capsys.readouterr().err


def test_replayed_into_perception_node_gives_the_offline_primitives(ros_context, spin, tmp_path):
    from mvee_avoidance.nodes.perception_node import PerceptionNode
    rec = _simulate(move_arm=False)
    bag = _write_sim_bag(tmp_path / 'bag', rec)
    # The arm holds still, so any joint state poses it alike: with a wide tolerance the live
    # self-filter does not depend on which joint states have arrived before an image (they
    # come on another topic; the node takes all that are waiting with each image, but one
    # published just ahead of an image can still be on its way).
    (tmp_path / 'params.yaml').write_text('joint_state_tolerance: 1.0\n')
    offline = _process(bag, tmp_path / 'offline', params_path=tmp_path / 'params.yaml')[1]
    position, orientation = pb.simulator_camera_pose()
    perception = PerceptionNode(context=ros_context, parameter_overrides=[
        Parameter('camera_position', value=position),
        Parameter('camera_orientation', value=orientation),
        Parameter('image_reliability', value='reliable'),
        Parameter('joint_state_tolerance', value=1.0)])
    player = BagPlayer(bag, rate=1.0, wait_for_subscribers=1, context=ros_context)
    sink = Sink({'mvee/obstacles': MarkerArray, 'mvee/segment_distances': PointCloud2},
                ros_context)
    executor = _executor(ros_context, perception, player, sink)
    try:
        assert spin(executor,
                    lambda: all(p.get_subscription_count() >= 1 for p in player.pubs.values())
                    and sink.count_publishers('mvee/obstacles') >= 1, 30.0), 'no discovery'
        assert spin(executor, lambda: player.done
                    and len(sink.received['mvee/obstacles']) == len(rec.frames), 120.0), \
            f'perception: {perception.statistics_line()}; replay: {player.flow_line()}'
        assert spin(executor,
                    lambda: len(sink.received['mvee/segment_distances']) == len(rec.frames), 30.0)
    finally:
        for node in (perception, player, sink):
            node.destroy_node()
        executor.shutdown()
    live = [conversions.marker_array_to_primitives(m) for m in sink.received['mvee/obstacles']]
    assert [p.stamp for p in live] == pytest.approx(list(offline), abs=1e-9)
    for parsed, (off, clearance, _, _), cloud in zip(live, offline.values(),
                                                     sink.received['mvee/segment_distances']):
        _assert_same_primitives(parsed.primitives, off.primitives, atol=0.0)
        np.testing.assert_array_equal(conversions.segment_distances_to_arrays(cloud)[0], clearance)
    assert sum(len(p.primitives) > 0 for p in live) == 7


def _replay_live(ros_context, spin, bag, n_frames, **player_options):
    """
    Replay ``bag`` into a live perception_node as the README says.

    Replay ``bag`` into a live perception_node as the README says (use_sim_time, /clock, the
    simulator's camera, every other parameter at its default), in one executor with a sink of
    its outputs and of /diagnostics; returns (output stamps, stats, diagnostics values, final
    statistics line, player); the output stamps are in nanoseconds.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from mvee_avoidance.nodes.perception_node import PerceptionNode
    position, orientation = pb.simulator_camera_pose()
    perception = PerceptionNode(context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('camera_position', value=position),
        Parameter('camera_orientation', value=orientation)])
    log = RecordingLogger()
    perception.get_logger = lambda: log
    player = BagPlayer(bag, publish_clock=True, wait_for_subscribers=1, context=ros_context,
                       **player_options)
    sink = Sink({'mvee/obstacle_primitives': PointCloud2, '/diagnostics': DiagnosticArray},
                ros_context)
    executor = _executor(ros_context, perception, player, sink)
    stats = perception.stats
    outputs = lambda: {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731
                       for m in sink.received['mvee/obstacle_primitives']}

    def diagnostics():
        for msg in reversed(sink.received['/diagnostics']):
            for status in msg.status:
                if status.name == 'perception_node: depth frames':
                    return {kv.key: kv.value for kv in status.values}
        return {}
    try:
        assert spin(executor, lambda: player.done, 180.0), \
            f'{player.published} of {player.total} published'
        # settled: every frame the node took is accounted for, its outputs and a status are in
        assert spin(executor, lambda: stats.pending == 0 and len(outputs()) == stats.processed
                    and diagnostics().get('frames received') == str(stats.received)
                    and diagnostics().get('frames processed') == str(stats.processed), 60.0), \
            f'{perception.statistics_line()}; {len(outputs())} outputs; {diagnostics()}'
        values = diagnostics()
        perception.destroy_node()
        final = [text for level, text in log.lines if text.startswith('at shutdown: ')]
    finally:
        for node in (player, sink):
            node.destroy_node()
        executor.shutdown()
    return outputs(), stats, values, final, player


def test_a_rosbags_bag_replayed_at_rate_1_into_a_live_node_is_processed_whole(ros_context, spin,
                                                                              stream_bag):
    """
    The README's command on a 30 Hz 640x480 bag written by rosbags itself.

    every frame is processed (>= 99 %), the player holding a frame while perception is still at the
    last one, and the node's log line and /diagnostics say so.
    """
    rec, bag = stream_bag
    n = len(rec.frames)
    outputs, stats, values, final, player = _replay_live(ros_context, spin, bag, n, rate=1.0,
                                                         output_timeout=30.0)
    stamps = {int(round(t * 1e9)) for t, _ in rec.frames}
    assert len(outputs) >= 0.99 * n and outputs <= stamps, f'{len(outputs)} of {n}'
    assert player.images_published == n and player.output_timeouts == 0
    # what was not processed is exactly what the node counted as not processed
    assert n - len(outputs) == stats.not_processed \
        == stats.lost + stats.superseded + stats.dropped_total
    assert stats.sent == stats.received == n and stats.processed == len(outputs)
    assert values['frames sent (received + lost)'] == str(n)
    assert values['frames processed'] == str(len(outputs))
    assert values['camera period (ms)'] == '33.33'
    assert len(final) == 1 \
        and final[0].startswith(f'at shutdown: {len(outputs)} of {n} frames processed; ')


def test_a_strictly_paced_replay_the_node_cannot_keep_up_with_is_counted_frame_by_frame(
        ros_context, spin, stream_bag):
    """
    Check that every frame a strictly paced replay skips is counted.

    At 4x the recorded speed without flow control (120 frames/s, the player, perception and
    the sink sharing one thread) perception skips frames; every frame it did not process is in
    its counts: superseded by a newer one, lost before it arrived (gaps in the stamps) or
    dropped for a reason, and the log line and /diagnostics give the same numbers.
    """
    rec, bag = stream_bag
    n = len(rec.frames)
    outputs, stats, values, final, player = _replay_live(ros_context, spin, bag, n, rate=4.0,
                                                         output_topic=None)
    assert player.images_published == n and player.holds == 0
    assert len(outputs) < n, 'perception kept up with 120 frames/s: make this test harder'
    # frames lost after the last one that arrived leave no gap in the stamps: only the player
    # knows them (on a loaded machine the last 13 of 60 never arrived)
    tail = sum(1 for stamp, _ in rec.frames if stamp > stats.last_stamp + 1e-6)
    assert stats.sent + tail == n, f'{stats.summary()}'     # every frame seen or counted as lost
    assert n - tail - len(outputs) == stats.not_processed \
        == stats.lost + stats.superseded + stats.dropped_total
    assert stats.received == stats.processed + stats.superseded + stats.dropped_total
    assert values['frames processed'] == str(len(outputs))
    assert values['frames lost'] == str(stats.lost) \
        and values['frames superseded'] == str(stats.superseded)
    assert values['frames dropped'] == str(stats.dropped_total)
    assert len(final) == 1 and final[0].startswith(f'at shutdown: {len(outputs)} of {n - tail} '
                                                   'frames processed; '
                                                   f'{stats.lost} lost ')
    assert (f'{stats.superseded} superseded by a newer frame, {stats.dropped_total} dropped'
            in final[0])


class Responder(Node):
    """
    Stands in for perception.

    records the images it gets, publishes an 'output' stamped like an image when told to.
    """

    def __init__(self, context):
        super().__init__('responder', context=context)
        self.images = []
        self.create_subscription(Image, IMAGE, lambda m: self.images.append(m.header.stamp),
                                 DEEP_RELIABLE)
        self.output = self.create_publisher(PointCloud2, 'mvee/obstacle_primitives', STATE_QOS)

    def answer(self, stamp):
        self.output.publish(PointCloud2(
            header=conversions.header(conversions.stamp_to_seconds(stamp), 'base_link')))


@pytest.mark.parametrize('rate', [0.0, 1.0])
def test_replay_publishes_the_next_image_after_the_output_of_the_last(ros_context, spin, tmp_path,
                                                                      rate):
    records = _small_frames(n=4, dt=0.05)
    bag = _write_bag(tmp_path / 'bag', records)
    player = BagPlayer(bag, rate=rate, wait_for_subscribers=1, output_timeout=0.5,
                       context=ros_context)
    responder = Responder(ros_context)
    sink = Sink({INFO: CameraInfo, JOINTS: JointState}, ros_context)
    executor = _executor(ros_context, player, responder, sink)
    try:
        assert spin(executor,
                    lambda: player.image_topics and player._output_sub.get_publisher_count() == 1,
                    30.0)
        assert spin(executor, lambda: len(responder.images) == 1, 30.0)
        # no output yet: the second image is held, the messages before it are not
        spin(executor, lambda: False, 0.3)
        assert len(responder.images) == 1 and player.images_published == 1
        assert len(sink.received[JOINTS]) == 2 and len(sink.received[INFO]) == 2
        responder.answer(responder.images[0])
        assert spin(executor, lambda: len(responder.images) == 2, 30.0)
        responder.answer(responder.images[1])
        assert spin(executor, lambda: len(responder.images) == 3, 30.0)
        # no answer: the fourth image goes out after the timeout
        assert spin(executor, lambda: player.done and len(responder.images) == 4
                    and len(sink.received[JOINTS]) == 4, 30.0)
    finally:
        for node in (player, responder, sink):
            node.destroy_node()
        executor.shutdown()
    assert player.holds >= 2 and player.output_timeouts == 1 and player.outputs_received == 2
    assert len(responder.images) == 4 and len(sink.received[JOINTS]) == 4
    assert 'held' in player.flow_line() and '1 timeouts' in player.flow_line()


# ----------------------------------------------------------------------------- (f) bad input

def test_process_bag_bad_inputs_are_errors_or_counted_skips(tmp_path):
    settings = pb.load_settings()
    with pytest.raises(ValueError, match='no bag at'):
        pb.process_bag(tmp_path / 'missing', tmp_path / 'o1', settings)
    joints_only = _write_bag(tmp_path / 'joints_only',
                             [r for r in _small_frames(n=2) if r[0] == JOINTS])
    with pytest.raises(ValueError, match='has no camera/depth/image_raw topic'):
        pb.process_bag(joints_only, tmp_path / 'o2', settings)
    records = _small_frames(n=6)
    with pytest.raises(ValueError, match='already exists'):
        pb.process_bag(_write_bag(tmp_path / 'any', records), joints_only, settings)
    # Images before any camera info; one of the wrong size; one out of order; joint states
    # with wrong names for the last frames.
    early = [r for r in records[:9] if r[0] != INFO]                  # 3 frames, no camera info
    late = [r for r in records[9:]]
    bad_size = conversions.array_to_depth_image(np.ones((5, 5)), '16UC1', 5.65, 'cam')
    old = conversions.array_to_depth_image(np.ones((12, 16)), '16UC1', 5.0, 'cam')
    wrong_names = conversions.joint_state_message([f'j{i}' for i in range(7)], np.zeros(7),
                                                  seconds=6.0)
    last = conversions.array_to_depth_image(np.ones((12, 16)), '16UC1', 6.0, 'cam')
    # no reading at all
    blind = conversions.array_to_depth_image(np.zeros((12, 16)), '16UC1', 5.6, 'cam')
    extra = [(IMAGE, bad_size, 5_650_000_000), (IMAGE, old, 5_660_000_000),
             (IMAGE, blind, 5_670_000_000),
             (JOINTS, wrong_names, 6_000_000_000), (IMAGE, last, 6_500_000_000)]
    summary = pb.process_bag(_write_bag(tmp_path / 'bad', early + late + extra), tmp_path / 'o3',
                             settings)
    assert summary.frames_read == 3 + 3 + 4
    assert summary.skipped == {'no_camera_info': 3, 'image': 2, 'image_order': 1,
                               'joint_states': 1, 'self_filter': 1}
    assert summary.frames_processed == 3
    assert 'no camera_info' in summary.problems['no_camera_info']
    assert 'image is 5x5 but camera_info says 16x12' in summary.problems['image']
    assert "lacks joints ['joint1'" in summary.problems['joint_states']
    assert 'stale' in summary.problems['self_filter']
    assert summary.written == {'/mvee/obstacles': 3, '/mvee/segment_distances': 3}
    assert len(list(read_bag(tmp_path / 'o3'))) == 6
    # A bag with images but no camera info at all: every frame skipped, said once.
    no_info = _write_bag(tmp_path / 'no_info', [r for r in records if r[0] != INFO])
    summary = pb.process_bag(no_info, tmp_path / 'o4', settings)
    assert summary.frames_processed == 0 and summary.skipped == {'no_camera_info': 6}
    assert 'the bag has no camera/depth/camera_info' in summary.problems['no_camera_info']
    assert any('no_camera_info x6' in line for line in summary.lines())
