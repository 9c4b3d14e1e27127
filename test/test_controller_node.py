"""
controller_node over real rclpy/DDS.

Commands and their contents, holds, bad goals and markers.
"""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.ros.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from mvee_avoidance.nodes.controller_node import ControllerNode
from mvee_avoidance.ros.parameters import InvalidParameters
from mvee_avoidance.testing import default_arm_model
from node_rig import NodeRig

JOINTS = [f'joint{i}' for i in range(1, 8)]
MODEL = default_arm_model()   # built once per test session
Q0 = np.array([0.1, 0.3, 0.0, 0.8, 0.0, 0.4, 0.0])
OBSTACLE = PrimitiveSet(capsule_a=[[0.35, -0.2, 0.2]], capsule_b=[[0.35, -0.2, 0.8]],
                        capsule_radius=[0.1])


class Rig(NodeRig):
    """The node under test plus a test node that feeds it and records what it publishes."""

    def __init__(self, context, **overrides):
        super().__init__(context, 'controller_test_peer')
        params = {'control_rate': 100.0, 'diagnostics_rate': 100.0}
        params.update(overrides)
        node = ControllerNode(MODEL, context=context, problem_logger=self.log,
                              parameter_overrides=[Parameter(k, value=v)
                                                   for k, v in params.items()])
        self.joint_pub = self.peer.create_publisher(conversions.JointState, 'joint_states',
                                                    STATE_QOS)
        self.obstacle_pub = self.peer.create_publisher(MarkerArray, 'mvee/obstacles', STATE_QOS)
        self.cloud_pub = self.peer.create_publisher(PointCloud2, 'mvee/obstacle_primitives',
                                                    STATE_QOS)
        self.goal_pub = self.peer.create_publisher(PoseStamped, 'goal_pose', LATCHED_QOS)
        self.commands = []
        self.controls = []
        self.peer.create_subscription(Float64MultiArray, 'joint_commands',
                                      lambda m: self.commands.append(
                                          (time.monotonic(), np.array(m.data))),
                                      COMMAND_QOS)
        self.peer.create_subscription(PointCloud2, 'mvee/control_points',
                                      lambda m: self.controls.append(
                                          conversions.control_diagnostics_from_message(m)),
                                      STATE_QOS)
        self.attach(node)
        self.q = Q0.copy()
        self.feed_joints = True
        self.feed_obstacles = True
        self.obstacles = OBSTACLE
        self.obstacle_frame = 'base_link'
        self.peer.create_timer(0.005, self._feed_joints)
        self.peer.create_timer(0.03, self._feed_obstacles)

    def _now(self):
        return self.peer.get_clock().now().nanoseconds * 1e-9

    def _feed_joints(self):
        if self.feed_joints:
            self.joint_pub.publish(
                conversions.joint_state_message(JOINTS, self.q, np.zeros(7), self._now()))

    def _feed_obstacles(self):
        if self.feed_obstacles:  # both encodings: the node reads the one its obstacle_source names
            now = self._now()
            frame = self.obstacle_frame
            self.obstacle_pub.publish(
                conversions.primitives_to_marker_array(self.obstacles, now, frame))
            self.cloud_pub.publish(conversions.primitives_cloud_message(
                self.obstacles, np.zeros((len(self.obstacles), 3)), now, frame))

    def goal(self, xyz, frame='base_link'):
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in xyz)
        msg.pose.orientation.w = 1.0
        self.goal_pub.publish(msg)


@pytest.fixture
def rig(ros_context):
    rig = Rig(ros_context)
    yield rig
    rig.close()


@pytest.fixture
def marker_rig(ros_context):
    rig = Rig(ros_context, obstacle_source='markers')
    yield rig
    rig.close()


def moving(rig):
    """Return the latest command differs from the measured joints (the controller is driving)."""
    return bool(rig.commands) and np.max(np.abs(rig.commands[-1][1] - rig.q)) > 1e-9


def test_commands_match_the_core_step_at_the_set_rate(rig):
    assert rig.spin_until(lambda: moving(rig), 5.0), rig.log.lines
    # the first driving command is one core step from the measured state (resynchronised)
    first = next(c for _, c in rig.commands if np.max(np.abs(c - rig.q)) > 1e-9)
    params = ControllerParameters(control_rate=100.0)
    expected, diagnostics, _ = controller_for(MODEL, params).step(
        Q0, np.zeros(7), [0.0, -0.65, 0.45], OBSTACLE, np.zeros((1, 3)), 0.0)
    np.testing.assert_allclose(first, expected, atol=1e-9)
    # published diagnostics carry the core's clearances for this configuration
    assert rig.spin_until(lambda: len(rig.controls) > 0, 2.0)
    np.testing.assert_allclose(rig.controls[0].clearance, diagnostics.clearance, atol=2e-3)
    # one command per control tick, the node's timer at the set 100 Hz. The rate reached is
    # benchmarks/bench_controller_node.py's figure, not a test's: counted over a second of
    # wall time this failed on a loaded machine (33 commands); here the waits are for events
    assert rig.node._timer.timer_period_ns == 10_000_000
    ticks, start = rig.node.counters.ticks, len(rig.commands)
    assert rig.spin_until(lambda: rig.node.counters.ticks >= ticks + 20, 30.0)
    published = rig.node.counters.ticks - ticks
    assert rig.spin_until(lambda: len(rig.commands) - start >= published, 10.0), \
        (len(rig.commands) - start, published)
    assert len(rig.commands) - start <= rig.node.counters.ticks - ticks
    assert all(np.all(np.isfinite(c)) and c.shape == (7,) for _, c in rig.commands)


def test_stale_joint_states_hold_within_the_timeout_and_resume(rig):
    assert rig.spin_until(lambda: moving(rig), 5.0)
    rig.feed_joints = False
    assert rig.spin_until(lambda: rig.node.holding is not None, 1.0)
    # how soon is core/control/supervisor.py's, tested on its own clock (test_supervisor.py); a
    # wall-clock bound here failed on a loaded machine
    assert rig.node.holding.startswith('joint_states older than 0.1 s'), rig.node.holding
    # while holding, every command is the last measured position
    n = len(rig.commands)
    rig.spin_for(0.2)
    held = [c for _, c in rig.commands[n:]]
    assert held and all(np.array_equal(c, rig.q) for c in held)
    assert any('joint_states older than' in text for _, text in rig.log.lines)
    rig.feed_joints = True
    assert rig.spin_until(lambda: rig.node.holding is None and moving(rig), 2.0)


def test_stale_obstacles_hold(rig):
    assert rig.spin_until(lambda: moving(rig), 5.0)
    rig.feed_obstacles = False
    assert rig.spin_until(lambda: rig.node.holding is not None, 1.0)
    assert 'mvee/obstacle_primitives older than' in rig.node.holding
    rig.feed_obstacles = True
    assert rig.spin_until(lambda: rig.node.holding is None, 2.0)


@pytest.mark.parametrize('goal, reason', [((math.nan, 0.0, 0.5), 'must be finite'),
                                          ((0.0, -2.0, 0.45), 'out of reach'),
                                          ((0.0, -0.5, 0.5, 'camera'), "frame 'camera'")])
def test_bad_goals_are_rejected_and_the_arm_holds(rig, goal, reason):
    assert rig.spin_until(lambda: moving(rig), 5.0)
    if len(goal) == 4:
        rig.goal(goal[:3], frame=goal[3])
    else:
        rig.goal(goal)
    assert rig.spin_until(lambda: rig.node.holding == 'no valid goal', 2.0)
    errors = [text for level, text in rig.log.lines if level == 'error']
    assert any(reason in text for text in errors), errors
    n = len(rig.commands)
    rig.spin_for(0.1)
    assert all(np.array_equal(c, rig.q) for _, c in rig.commands[n:])
    rig.goal((0.2, -0.5, 0.5))
    assert rig.spin_until(lambda: rig.node.holding is None and moving(rig), 2.0)


@pytest.mark.parametrize('source', ['primitives', 'markers'])
def test_outputs_are_in_base_link_and_obstacles_from_another_frame_get_one_warning(ros_context,
                                                                                   source):
    rig = Rig(ros_context, obstacle_source=source)
    try:
        frames = []
        rig.peer.create_subscription(PointCloud2, 'mvee/control_points',
                                     lambda m: frames.append(m.header.frame_id), STATE_QOS)
        assert rig.spin_until(lambda: moving(rig) and frames, 5.0), rig.log.lines
        in_frame = lambda: [text for level, text in rig.log.lines  # noqa: E731
                            if "in frame '" in text]
        assert set(frames) == {'base_link'} and in_frame() == []
        rig.obstacle_frame = 'camera_depth_optical_frame'
        assert rig.spin_until(lambda: rig.node.problems.count('obstacle_frame') >= 3, 5.0), \
            rig.log.lines
        warnings = [text
                    for level, text in rig.log.lines if level == 'warning' and text in in_frame()]
        assert len(warnings) == 1 \
            and "frame 'camera_depth_optical_frame', expected world_frame 'base_link'" \
            in warnings[0], rig.log.lines
        assert len(rig.node.supervisor.obstacles) == 1, 'used all the same'
        rig.obstacle_frame = 'base_link'
        assert rig.spin_until(lambda: not rig.node.problems.active('obstacle_frame'), 5.0)
    finally:
        rig.close()


def test_malformed_markers_are_ignored_with_one_log_line(marker_rig):
    rig = marker_rig
    good = OBSTACLE
    rig.feed_obstacles = False
    for _ in range(3):
        msg = conversions.primitives_to_marker_array(
            PrimitiveSet(capsule_a=[[0.35, -0.2, 0.2], [1, 1, 1]],
                         capsule_b=[[0.35, -0.2, 0.8], [1, 1, 2]],
                         capsule_radius=[0.1, 0.1]), rig._now(), 'base_link')
        bad = [m for m in msg.markers if m.ns.endswith('/capsule')][1]
        bad.pose.position.x = float('nan')
        rig.obstacle_pub.publish(msg)
        rig.spin_for(0.05)
    assert len(rig.node.supervisor.obstacles) == 1
    np.testing.assert_allclose(rig.node.supervisor.obstacles.capsule_radius, good.capsule_radius)
    warnings = [text for level, text in rig.log.lines if 'malformed' in text]
    assert len(warnings) == 1 and 'non-finite position' in warnings[0]
    assert rig.node.problems.count('obstacle_markers') == 3


def test_joint_states_with_wrong_names_hold(rig):
    assert rig.spin_until(lambda: moving(rig), 5.0)
    rig.feed_joints = False
    wrong = conversions.joint_state_message([f'j{i}' for i in range(7)], Q0)
    for _ in range(30):
        rig.joint_pub.publish(wrong)
        rig.spin_for(0.01)
    assert rig.node.holding is not None
    errors = [text for level, text in rig.log.lines if 'lacks joints' in text]
    assert len(errors) == 1


def test_parameter_changes_are_validated(rig):
    result = rig.node.set_parameters([Parameter('safety_index', value=-1.0)])[0]
    assert not result.successful and 'safety_index' in result.reason
    result = rig.node.set_parameters([Parameter('ssm_slow_distance', value=0.01)])[0]
    assert not result.successful and 'ssm_stop_distance' in result.reason
    result = rig.node.set_parameters([Parameter('safety_index', value=0.3)])[0]
    assert result.successful and rig.node.settings.law.safety_index == 0.3
    assert rig.node.supervisor.controller.params.safety_index == 0.3


def test_malformed_primitive_records_are_ignored_with_one_log_line(rig):
    rig.feed_obstacles = False
    two = PrimitiveSet(capsule_a=[[0.35, -0.2, 0.2], [1, 1, 1]],
                       capsule_b=[[0.35, -0.2, 0.8], [1, 1, 2]], capsule_radius=[0.1, 0.1])
    for _ in range(3):
        msg = conversions.primitives_cloud_message(two, np.zeros((2, 3)), rig._now(), 'base_link')
        data = bytearray(msg.data)
        # second record's ax
        data[msg.point_step + 16:msg.point_step + 24] = np.array([np.nan]).tobytes()
        msg.data = bytes(data)
        rig.cloud_pub.publish(msg)
        rig.spin_for(0.05)
    assert len(rig.node.supervisor.obstacles) == 1
    np.testing.assert_allclose(rig.node.supervisor.obstacles.capsule_a, [[0.35, -0.2, 0.2]])
    warnings = [text for level, text in rig.log.lines if 'malformed' in text]
    assert len(warnings) == 1 and 'non-finite' in warnings[0]


# ---------------------------------------------------------------------------- ros2_control outputs

TRAJECTORY_TOPIC = '/joint_trajectory_controller/joint_trajectory'
FORWARD_TOPIC = '/forward_position_controller/commands'
#: Deep enough that no message of a burst is overwritten before the test node takes it.
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                  reliability=ReliabilityPolicy.RELIABLE)


class Ros2ControlRig(Rig):
    """
    A Rig that also records the JointTrajectory and forward-controller topics.

    with ``follow`` the measured joints follow every command (a perfect servo), so that the arm
    travels and every command differs from the one before.
    """

    def __init__(self, context, follow=False, **overrides):
        super().__init__(context, **overrides)
        self.follow = follow
        self.trajectories, self.forwards, self.deep_commands = [], [], []
        self.peer.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, self.trajectories.append,
                                      DEEP)
        self.peer.create_subscription(Float64MultiArray, FORWARD_TOPIC,
                                      lambda m: self.forwards.append(np.array(m.data)), DEEP)
        self.peer.create_subscription(Float64MultiArray, 'joint_commands', self._on_command, DEEP)

    def _on_command(self, msg):
        self.deep_commands.append(np.array(msg.data))
        if self.follow:
            self.q = self.deep_commands[-1].copy()

    def published_topics(self) -> dict:
        return dict(self.node.get_publisher_names_and_types_by_node(self.node.get_name(),
                                                                    self.node.get_namespace()))


@pytest.mark.parametrize('stamp', ['now', 'zero'])
def test_trajectory_and_forward_outputs_carry_exactly_the_joint_commands_positions(ros_context,
                                                                                   stamp):
    rig = Ros2ControlRig(ros_context, follow=True, trajectory_topic=TRAJECTORY_TOPIC,
                         forward_command_topic=FORWARD_TOPIC, trajectory_stamp=stamp)
    distinct = lambda: len({tuple(t.points[0].positions) for t in rig.trajectories})  # noqa: E731
    try:
        assert rig.spin_until(lambda: distinct() >= 30 and len(rig.forwards) >= 30, 30.0), \
            rig.log.lines
        rig.node._timer.cancel()     # no more commands: take in what is still on its way
        assert rig.spin_until(
            lambda: len(rig.trajectories) == len(rig.forwards) == len(rig.deep_commands), 10.0)
        topics = rig.published_topics()
        assert topics[TRAJECTORY_TOPIC] == ['trajectory_msgs/msg/JointTrajectory']
        assert topics[FORWARD_TOPIC] == ['std_msgs/msg/Float64MultiArray']
        positions = [np.array(t.points[0].positions) for t in rig.trajectories]
        # the same commands in the same order on all three topics, bit for bit (the arm travels:
        # they differ from one another)
        for trajectory, forward, command in zip(positions, rig.forwards, rig.deep_commands):
            assert np.array_equal(trajectory, command) and np.array_equal(forward, command)
        for trajectory in rig.trajectories:
            assert trajectory.joint_names == list(MODEL.joint_names) \
                and len(trajectory.points) == 1
            point = trajectory.points[0]
            # 1 / 100 Hz
            assert (point.time_from_start.sec, point.time_from_start.nanosec) == (0, 10_000_000)
            assert len(point.velocities) == 0 and len(point.accelerations) == 0
        stamps = [conversions.stamp_to_seconds(t.header.stamp) for t in rig.trajectories]
        if stamp == 'zero':
            assert set(stamps) == {0.0}
        else:
            assert min(stamps) > 0.0 and stamps == sorted(stamps) \
                and len(set(stamps)) == len(stamps)
    finally:
        rig.close()


def test_ros2_control_outputs_are_off_by_default(ros_context):
    rig = Ros2ControlRig(ros_context)
    try:
        assert rig.spin_until(lambda: moving(rig) and '/joint_commands' in rig.published_topics()
                              and len(rig.deep_commands) >= 30, 20.0), rig.log.lines
        topics = rig.published_topics()
        assert not any('trajectory_msgs/msg/JointTrajectory' in types
                       for types in topics.values()), topics
        assert sorted(
            t for t, types in topics.items() if 'std_msgs/msg/Float64MultiArray' in types) == \
            ['/joint_commands', '/mvee/latency']
        assert rig.trajectories == [] and rig.forwards == []
        assert (rig.node.settings.trajectory_topic,
                rig.node.settings.forward_command_topic) == ('', '')
    finally:
        rig.close()


def test_a_non_finite_step_sends_the_held_position_on_every_command_topic(ros_context):
    rig = Ros2ControlRig(ros_context, trajectory_topic=TRAJECTORY_TOPIC,
                         forward_command_topic=FORWARD_TOPIC)
    try:
        assert rig.spin_until(lambda: moving(rig), 10.0), rig.log.lines
        step = rig.node.supervisor.controller.step_unchecked

        def broken(*args, **kwargs):
            q_next, diagnostics, state = step(*args, **kwargs)
            return np.full_like(q_next, np.nan), diagnostics, state
        rig.node.supervisor.controller.step_unchecked = broken
        start = (len(rig.deep_commands), len(rig.trajectories), len(rig.forwards))
        # counted from when the hold began (under load it can begin a few commands late)
        assert rig.spin_until(lambda: rig.node.holding == 'non-finite command', 10.0)
        n = (len(rig.deep_commands), len(rig.trajectories), len(rig.forwards))
        assert rig.spin_until(lambda: len(rig.trajectories) > n[1] + 10
                              and len(rig.forwards) > n[2] + 10 and len(
                                  rig.deep_commands) > n[0] + 10, 10.0)
        held = rig.q  # the measured position when the hold began (the rig's joints stand still)
        after = (rig.deep_commands[start[0]:],
                 [np.array(t.points[0].positions) for t in rig.trajectories[start[1]:]],
                 rig.forwards[start[2]:])
        for stream in after:
            assert all(np.all(np.isfinite(c)) for c in stream)
            assert all(np.array_equal(c, held) for c in stream[-10:])
    finally:
        rig.close()


@pytest.mark.parametrize('name, value, reason', [
    ('trajectory_topic', 'joint trajectory',
     'must not contain characters other than alphanumerics'),
    ('forward_command_topic', 'joint_commands',
     'it resolves to /joint_commands, where joint_commands already goes'),
    ('trajectory_stamp', 'later', "violates one_of<>: [[now, zero]]"),
])
def test_a_bad_ros2_control_topic_parameter_stops_the_node_with_one_line(ros_context, name, value,
                                                                         reason):
    with pytest.raises(InvalidParameters) as raised:
        ControllerNode(MODEL, context=ros_context,
                       parameter_overrides=[Parameter(name, value=value)])
    assert f"parameter '{name}' = '{value}'" in str(raised.value) and reason in str(raised.value)
    assert '\n' not in str(raised.value)
