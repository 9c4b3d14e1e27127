"""
controller_node's pieces without a ROS node.

counters, hold log, latency records, the diagnostics rate gate, the input intake, the outgoing
messages and the typed settings. Expectations are written out by hand (log lines, counts, seconds
held, message fields).
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.control.supervisor import Accepted, Tick
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.controller_interface import SCHEMA
from mvee_avoidance.nodes.controller_intake import ControllerIntake
from mvee_avoidance.nodes.controller_outputs import (LATENCY_LABELS, CommandOutputs, StepOutputs,
                                                     checked_command_topic, loop_status,
                                                     step_messages)
from mvee_avoidance.nodes.controller_settings import build_settings
from mvee_avoidance.nodes.controller_status import HoldLog, LatencyRecords, LoopCounters, RateGate
from mvee_avoidance.ros.parameters import InvalidParameters, schema_specs
from mvee_avoidance.testing.recording import RecordingLogger


def stepped(stop=False, stamp=None):
    return Tick(np.zeros(7), SimpleNamespace(protective_stop=stop), None, obstacle_stamp=stamp)


def held(cause, resumed=None, error=None):
    return Tick(np.zeros(7), None, cause, resumed, error)


# ----------------------------------------------------------------------------- controller_status

def test_counters_count_ticks_steps_stop_onsets_and_ticks_held_per_cause():
    counters = LoopCounters()
    for tick in [held('a'), held('a'), held('b'), stepped(), stepped(stop=True),
                 stepped(stop=True), stepped(), stepped(stop=True), held('a')]:
        counters.count(tick)
    # 9 ticks, 5 steps, two protective stops begun (ticks 5 and 8), 'a' held 3 ticks, 'b' 1
    assert (counters.ticks, counters.steps, counters.protective_stops) == (9, 5, 2)
    assert counters.hold_ticks == {'a': 3, 'b': 1}
    assert counters.values('a', 0.002) == [('ticks', 9), ('steps', 5), ('protective_stops', 2),
                                           ('holding', 'a'), ('held_s:a', 0.006),
                                           ('held_s:b', 0.002)]
    assert counters.values(None, 0.01)[3] == ('holding', '')


def test_hold_log_says_each_hold_once_and_when_it_ends():
    log = RecordingLogger()
    hold_log = HoldLog(ProblemLog(log), log)
    for tick in [held('no goal'), held('no goal'), held('stale'), held('stale'),
                 Tick(np.zeros(7), object(), None, 'stale'),
                 held('non-finite command', error='control step produced a non-finite command'),
                 held('non-finite command', error='control step produced a non-finite command')]:
        hold_log.report(tick)
    assert log.lines == [
        ('warning', 'holding position: no goal'),
        ('warning', 'holding position: stale'),
        ('info', 'hold:no goal: resolved (after 1 occurrence)'),
        ('info', 'resuming: stale no longer holds'),
        ('info', 'hold:stale: resolved (after 1 occurrence)'),   # said once per hold
        ('error', 'control step produced a non-finite command; holding position'),
        ('warning', 'holding position: non-finite command'),
    ]


def test_one_latency_record_per_obstacle_frame():
    records = LatencyRecords()
    assert records.record(None, None, 1.0) is None
    assert records.record(10.0, 10.05, 10.06) == (10.0, 10.05, 10.06)
    assert records.record(10.0, 10.05, 10.08) is None           # the same frame again
    assert records.record(10.1, 10.14, 10.15) == (10.1, 10.14, 10.15)


def test_rate_gate_lets_through_once_per_period():
    gate = RateGate()
    assert [gate.due(t, 0.1) for t in (5.0, 5.05, 5.1 - 1e-10, 5.15, 5.2, 5.3 - 1e-8)] == \
        [True, False, True, False, True, False]


# ----------------------------------------------------------------------------- controller_intake

class FakeSupervisor:
    """Records what it is given; refuses a stamp older than the last (as CommandSupervisor)."""

    def __init__(self):
        self.joint_states, self.obstacles, self.goals = [], [], []

    def take_joint_state(self, stamp, q, qdot, now):
        if self.joint_states and stamp < self.joint_states[-1][0]:
            return Accepted.OUT_OF_ORDER
        self.joint_states.append((stamp, q, qdot, now))
        return Accepted.TAKEN

    def take_obstacles(self, stamp, primitives, velocity, now, not_ready=None):
        if self.obstacles and stamp < self.obstacles[-1][0]:
            return Accepted.OUT_OF_ORDER
        self.obstacles.append((stamp, primitives, velocity, now, not_ready))
        return Accepted.TAKEN

    def set_goal(self, goal):
        self.goals.append(None if goal is None else np.array(goal))


class BallArm:
    """reach_margin of an arm that reaches 1 m from the origin."""

    def reach_margin(self, goal):
        return 1.0 - float(np.linalg.norm(goal))


@pytest.fixture
def intake():
    log = RecordingLogger()
    clock = SimpleNamespace(now=7.5)
    parts = ControllerIntake(FakeSupervisor(), ProblemLog(log), log, BallArm(),
                             'mvee/obstacle_primitives', lambda: clock.now)
    return parts, log, clock


def test_joint_states_out_of_order_are_ignored_with_one_warning(intake):
    parts, log, _ = intake
    q = np.arange(7.0)
    assert parts.joint_state(2.0, q, None, 2.01) is Accepted.TAKEN
    assert parts.joint_state(1.5, q, None, 2.02) is Accepted.OUT_OF_ORDER
    assert parts.joint_state(1.75, q, None, 2.03) is Accepted.OUT_OF_ORDER
    assert parts.joint_state(2.5, q, None, 2.5) is Accepted.TAKEN
    assert [s for s, *_ in parts.supervisor.joint_states] == [2.0, 2.5]
    parts.joint_state_rejected('lacks joints joint1')
    parts.joint_state_rejected('lacks joints joint1')
    parts.joint_state(3.0, q, None, 3.0)
    assert log.lines == [
        ('warning',
         'joint_states out of order (stamp 1.5000 s is older than the last one); ignored'),
        ('info', 'joint_states_order: resolved (after 2 occurrences)'),
        ('error', 'joint_states rejected: lacks joints joint1; holding position'),
        ('info', 'joint_states valid again (after 2 occurrences)'),
    ]


def parsed(stamp, errors=(), not_ready=None, n=1):
    primitives = PrimitiveSet(capsule_a=[[0.0, 0.0, 0.0]] * n, capsule_b=[[0.0, 0.0, 1.0]] * n,
                              capsule_radius=[0.1] * n)
    return SimpleNamespace(primitives=primitives, velocity=np.zeros((n, 3)), stamp=stamp,
                           errors=list(errors), not_ready=not_ready)


def test_obstacles_without_a_stamp_arrive_at_the_clock_time_and_malformed_ones_are_said_once(
        intake):
    parts, log, clock = intake
    assert parts.obstacles(
        parsed(math.nan, errors=['primitive 1: non-finite position'])) is Accepted.TAKEN
    clock.now = 7.6
    assert parts.obstacles(
        parsed(7.55, errors=['primitive 1: non-finite position'])) is Accepted.TAKEN
    assert parts.cloud(parsed(7.56, not_ready='blinded')) is Accepted.TAKEN
    clock.now = 7.7
    assert parts.obstacles(parsed(7.0)) is Accepted.OUT_OF_ORDER
    # (stamp, arrival, not_ready) as handed to the supervisor: nan -> the clock's 7.5
    assert [(s, now, nr) for s, _, _, now, nr in parts.supervisor.obstacles] == \
        [(7.5, 7.5, None), (7.55, 7.6, None), (7.56, 7.6, 'blinded')]
    parts.cloud_rejected('3 bytes is not a whole record')
    parts.cloud(parsed(7.8))
    assert log.lines == [
        ('warning',
         'obstacles: 1 malformed primitive(s) ignored, first: primitive 1: non-finite position'),
        ('info', 'obstacles well-formed again (after 2 occurrences)'),
        ('warning', 'mvee/obstacle_primitives out of order (stamp 7.0000 s is older than the last '
                    'one); ignored'),
        ('error', 'mvee/obstacle_primitives rejected: 3 bytes is not a whole record'),
        ('info', 'mvee/obstacle_primitives valid again (after 1 occurrence)'),
        ('info', 'obstacles_order: resolved (after 1 occurrence)'),
    ]


def test_obstacles_in_another_frame_get_one_warning_and_one_line_when_right_again(intake):
    parts, log, _ = intake
    for frame in ('base_link', '', 'camera', 'camera', 'base_link'):
        parts.obstacle_frame(frame, 'base_link')
    assert log.lines == [
        ('warning', "mvee/obstacle_primitives in frame 'camera', expected world_frame "
                    "'base_link'; used as if "
                    "in 'base_link' (no transform is applied): set world_frame:=camera on both "
                    "nodes or fix the publisher"),
        ('info', "mvee/obstacle_primitives in frame 'base_link' again (after 2 occurrences)"),
    ]


def test_goals_out_of_reach_or_in_another_frame_are_refused_and_clear_the_goal(intake):
    parts, log, _ = intake
    assert parts.set_goal([0.0, 0.6, 0.0], source="parameter 'goal'")
    np.testing.assert_array_equal(parts.goal, [0.0, 0.6, 0.0])
    assert parts.shown_goal == [0.0, 0.6, 0.0]
    # |goal| 1.25 m: 0.25 m too far
    assert not parts.set_goal([0.0, 0.0, -1.25], source='goal_pose')
    assert parts.goal is None and parts.shown_goal is None
    assert not parts.goal_frame('camera', 'base_link') and parts.goal_frame('', 'base_link')
    assert parts.goal_frame('base_link', 'base_link')
    parts.reject_goal('goal_pose rejected: position must be finite')
    assert parts.set_goal([0.3, 0.4, 0.0], source='goal_pose')              # |goal| 0.5 m
    assert [None if g is None else g.tolist() for g in parts.supervisor.goals] == \
        [[0.0, 0.6, 0.0], None, None, None, [0.3, 0.4, 0.0]]
    assert log.lines == [
        ('info', "goal [0.0, 0.6, 0.0] from parameter 'goal'"),
        ('error',
         'goal_pose [0.0, 0.0, -1.25] is out of reach by 0.250 m; holding position until a valid '
         'goal arrives'),
        ('info', 'new goal [0.3, 0.4, 0.0] accepted (after 3 occurrences)'),
        ('info', 'goal [0.3, 0.4, 0.0] from goal_pose'),
    ]


# ----------------------------------------------------------------------------- controller_outputs

def test_command_topics_must_be_valid_and_not_joint_commands():
    def resolve(name):
        if ' ' in name:
            raise RuntimeError(f"topic name '{name}' is invalid")
        return name if name.startswith('/') else '/' + name
    assert checked_command_topic('trajectory_topic', '/jtc/joint_trajectory',
                                 resolve) == '/jtc/joint_trajectory'
    with pytest.raises(InvalidParameters,
                       match="parameter 'forward_command_topic' = '/joint_commands' violates "
                       "a valid topic name other than joint_commands .it resolves to "
                       "/joint_commands"):
        checked_command_topic('forward_command_topic', '/joint_commands', resolve)
    with pytest.raises(InvalidParameters, match="topic name 'a b' is invalid"):
        checked_command_topic('trajectory_topic', 'a b', resolve)


class FakeNode:
    """create_publisher gives a publisher that keeps what it is given, by topic."""

    def __init__(self):
        self.published = {}

    def resolve_topic_name(self, name):
        return name if name.startswith('/') else '/' + name

    def create_publisher(self, msg_type, topic, qos):
        sent = self.published.setdefault(topic, [])
        return SimpleNamespace(publish=lambda message: sent.append(message), msg_type=msg_type)


JOINTS = [f'joint{i}' for i in range(1, 8)]


@pytest.mark.parametrize('stamp, expected', [('now', 12.25), ('zero', 0.0)])
def test_the_command_goes_on_every_topic_that_is_set(stamp, expected):
    node = FakeNode()
    settings = SimpleNamespace(trajectory_topic='/jtc/joint_trajectory',
                               forward_command_topic='/fpc/commands',
                               trajectory_stamp=stamp, law=SimpleNamespace(control_rate=250.0))
    outputs = CommandOutputs(node, settings, JOINTS)
    command = np.array([0.1, -0.2, 0.3, 0.4, 0.0, 0.5, -0.6])
    outputs.publish(command, 12.25, settings)
    (message,), (forward,), (trajectory,) = (node.published[t] for t in
                                             ('joint_commands', '/fpc/commands',
                                              '/jtc/joint_trajectory'))
    assert forward is message and list(message.data) == command.tolist()
    assert trajectory.joint_names == JOINTS \
        and list(trajectory.points[0].positions) == command.tolist()
    assert (trajectory.points[0].time_from_start.sec,
            trajectory.points[0].time_from_start.nanosec) == (0, 4_000_000)
    assert conversions.stamp_to_seconds(trajectory.header.stamp) == expected


def test_only_joint_commands_when_no_ros2_control_topic_is_set():
    node = FakeNode()
    settings = SimpleNamespace(trajectory_topic='', forward_command_topic='',
                               trajectory_stamp='now', law=SimpleNamespace(control_rate=500.0))
    CommandOutputs(node, settings, JOINTS).publish(np.zeros(7), 1.0, settings)
    assert list(node.published) == ['joint_commands']


def diagnostics_of_two_segments(stop=False):
    """Segment 0 sees an obstacle 0.2 m away along +x, segment 1 none (inf, nan point)."""
    return SimpleNamespace(clearance=np.array([0.2, np.inf]),
                           control_point=np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.0]]),
                           obstacle_point=np.array([[0.2, 0.0, 0.5], [np.nan, np.nan, np.nan]]),
                           force=np.array([[-3.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                           weight=np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]), speed_scale=0.5,
                           protective_stop=stop, reaction_force=np.array([-3.0, 0.0, 0.0]))


def test_step_messages_put_the_obstacle_point_at_the_control_point_where_there_is_none():
    distances, control, force = step_messages(diagnostics_of_two_segments(), 3.5, 'base_link')
    clearance, robot, obstacle = conversions.segment_distances_to_arrays(distances)
    np.testing.assert_array_equal(clearance, [np.float32(0.2), np.inf])
    np.testing.assert_array_equal(robot, [[0.0, 0.0, 0.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(obstacle, [[0.2, 0.0, 0.5], [0.0, 0.0, 1.0]], rtol=1e-7)
    decoded = conversions.control_diagnostics_from_message(control)
    np.testing.assert_allclose(decoded.obstacle_point, [[0.2, 0.0, 0.5], [0.0, 0.0, 1.0]],
                               rtol=1e-7)
    np.testing.assert_array_equal(decoded.force, [[-3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(decoded.weight, [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    assert (decoded.speed_scale, decoded.protective_stop, decoded.holding,
            decoded.stamp) == (0.5, False, False, 3.5)
    assert (force.vector.x, force.vector.y, force.vector.z) == (-3.0, 0.0, 0.0)
    assert {m.header.frame_id for m in (distances, control, force)} == {'base_link'}


def test_step_outputs_one_latency_record_per_frame_and_diagnostics_at_their_rate():
    node = FakeNode()
    outputs = StepOutputs(node)
    settings = SimpleNamespace(diagnostics_rate=10.0, world_frame='base_link')
    tick = Tick(np.zeros(7), diagnostics_of_two_segments(), None, obstacle_stamp=1.0)
    for now in (1.02, 1.04, 1.12):              # diagnostics at 1.02 and 1.12 (0.1 s apart)
        outputs.publish(tick, 1.01, now, settings)
    outputs.publish(Tick(np.zeros(7), diagnostics_of_two_segments(), None, obstacle_stamp=1.1),
                    1.13, 1.14, settings)
    latency = node.published['mvee/latency']
    assert [list(m.data) for m in latency] == [[1.0, 1.01, 1.02], [1.1, 1.13, 1.14]]
    assert latency[0].layout.dim[1].label == ','.join(LATENCY_LABELS) \
        == 'image_stamp,obstacles_received,first_command'
    stamps = [conversions.stamp_to_seconds(m.header.stamp)
              for m in node.published['mvee/reaction_force']]
    assert stamps == [1.02, 1.12]
    assert len(node.published['mvee/segment_distances']) == len(
        node.published['mvee/control_points']) == 2


def test_loop_status_warns_while_holding():
    values = [('ticks', 3), ('holding', 'no valid goal'), ('held_s:no valid goal', 0.006)]
    status = loop_status('controller_node', 'no valid goal', values)
    assert (status.level, status.name, status.hardware_id, status.message) == \
        (b'\x01', 'controller_node: control loop', 'mvee_avoidance', 'holding: no valid goal')
    assert [(kv.key, kv.value) for kv in status.values] == \
        [('ticks', '3'), ('holding', 'no valid goal'), ('held_s:no valid goal', '0.006')]
    ok = loop_status('ctl', None, [])
    assert (ok.level, ok.message) == (b'\x00', 'controlling')


# ----------------------------------------------------------------------------- controller_settings

def schema_defaults():
    return {spec.name: spec.default for spec in schema_specs(*SCHEMA)}


def test_settings_hold_the_law_and_the_node_values():
    values = schema_defaults()
    values.update(safety_index=0.3, goal=(0.1, -0.5, 0.4), world_frame='world')
    settings = build_settings(values)
    assert isinstance(settings.law, ControllerParameters)
    assert settings.law.safety_index == settings.safety_index == 0.3
    assert settings.goal.dtype == np.float64 and settings.goal.tolist() == [0.1, -0.5, 0.4]
    assert settings.world_frame == 'world'


def test_settings_refuse_law_values_that_do_not_fit_together():
    values = schema_defaults()
    values.update(ssm_slow_distance=0.01)           # below the stop distance
    with pytest.raises(ValueError, match='ssm_stop_distance'):
        build_settings(values)
