"""controller_node: the MVEE reactive controller at a fixed rate (default 500 Hz).

Subscribes ``joint_states`` (sensor_msgs/JointState), ``mvee/obstacle_primitives`` (the compact
PointCloud2 from perception_node; ``obstacle_source:=markers`` reads the ``mvee/obstacles``
MarkerArray instead) and ``goal_pose`` (geometry_msgs/PoseStamped, world frame). Each tick it
recomputes every segment's distance to the latest primitives (predicted to the control time
from their velocity) against the current joint state, runs one torque-iteration step of the
control law (core/control/mvee.py) and publishes:

- ``joint_commands`` (std_msgs/Float64MultiArray): joint positions, URDF joint order; the same
  positions, when their topics are set, as trajectory_msgs/JointTrajectory on
  ``trajectory_topic`` (a joint_trajectory_controller) and as Float64MultiArray on
  ``forward_command_topic`` (ros2_control's forward_position_controller);
- ``mvee/segment_distances`` (sensor_msgs/PointCloud2, see conversions.py);
- ``mvee/control_points`` (PointCloud2: control point, obstacle point, clearance, force F_i,
  weights W_i per segment, speed scale, protective stop, holding) and
  ``mvee/reaction_force`` (geometry_msgs/Vector3Stamped), at ``diagnostics_rate``;
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz): ticks, steps, protective stops and
  the seconds held for each cause so far;
- ``mvee/latency`` (std_msgs/Float64MultiArray, labels image_stamp, obstacles_received,
  first_command): one record per obstacle frame, when the first command computed from it is
  sent: the end-to-end latency is first_command - image_stamp.

It holds position (commands the last measured joint positions) while the joint state or the
obstacle stream is older than ``input_timeout``, while there is no valid goal, and in a
protective stop; it resumes by itself when the cause goes away. Each cause is logged once.

The command integrates on the previous command (so the motion is not slowed by the servo's
tracking lag), re-synchronised to the measured joint state after a hold or whenever the two
differ by more than ``resync_tolerance``.
"""
from __future__ import annotations

import gc
import math
import sys
from types import SimpleNamespace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from mvee_avoidance import conversions, default_urdf_path
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry.kinematics import ArmModel, with_segment_radii
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.core.control.supervisor import Accepted, CommandSupervisor
from mvee_avoidance.nodes.common import COMMAND_QOS, LATCHED_QOS, STATE_QOS, ProblemLog, run_node
from mvee_avoidance.nodes.interface import NodeInterface, Topic
from mvee_avoidance.nodes.parameters import TypedParameters, parameter_guard

#: The three times of an ``mvee/latency`` record, seconds on the node's clock.
LATENCY_LABELS = ('image_stamp', 'obstacles_received', 'first_command')

INTERFACE = NodeInterface(
    name='controller_node',
    summary=__doc__.split('\n\n')[0],
    topics=(
        Topic('in', 'joint_states', 'sensor_msgs/JointState', STATE_QOS, 'matched by joint name'),
        Topic('in', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS,
              'obstacle_source:=primitives (default)'),
        Topic('in', 'mvee/obstacles', 'visualization_msgs/MarkerArray', STATE_QOS, 'obstacle_source:=markers'),
        Topic('in', 'goal_pose', 'geometry_msgs/PoseStamped', LATCHED_QOS, 'tool-point goal in world_frame'),
        Topic('out', 'joint_commands', 'std_msgs/Float64MultiArray', COMMAND_QOS,
              'joint positions, URDF joint order (a forward_position_controller\'s commands topic)'),
        Topic('out', '<trajectory_topic>', 'trajectory_msgs/JointTrajectory', COMMAND_QOS,
              'when trajectory_topic is set: the same positions as one point at one control period, '
              'for a joint_trajectory_controller'),
        Topic('out', '<forward_command_topic>', 'std_msgs/Float64MultiArray', COMMAND_QOS,
              'when forward_command_topic is set: the joint_commands message, for a '
              'forward_position_controller (e.g. /forward_position_controller/commands)'),
        Topic('out', 'mvee/segment_distances', 'sensor_msgs/PointCloud2', STATE_QOS, 'at diagnostics_rate'),
        Topic('out', 'mvee/control_points', 'sensor_msgs/PointCloud2', STATE_QOS, 'at diagnostics_rate'),
        Topic('out', 'mvee/reaction_force', 'geometry_msgs/Vector3Stamped', STATE_QOS, 'at diagnostics_rate'),
        Topic('out', 'mvee/latency', 'std_msgs/Float64MultiArray', STATE_QOS, 'one record per obstacle frame'),
        Topic('out', '/diagnostics', 'diagnostic_msgs/DiagnosticArray', STATE_QOS, '1 Hz'),
    ),
    schema=(('controller.yaml', 'controller_node'), ('controller.yaml', 'mvee_controller')),
)


class _Settings(SimpleNamespace):
    """The node's typed parameters: ``law`` (ControllerParameters) plus node-level values."""


def _build_settings(values: dict) -> _Settings:
    """Every value is valid on its own (the schema's rules); this checks the law's relations."""
    law_names = set(ControllerParameters.names())
    law = ControllerParameters.from_dict({k: v for k, v in values.items() if k in law_names})
    node = {k: v for k, v in values.items() if k not in law_names}
    node['goal'] = np.asarray(node['goal'], dtype=np.float64)
    return _Settings(law=law, **node, **{k: getattr(law, k) for k in law_names})


class ControllerNode(Node):
    """The MVEE controller as a ROS 2 node; see the module docstring.

    Raises :class:`~mvee_avoidance.nodes.parameters.InvalidParameters` when a start-up
    parameter is invalid.

    Parameters
    ----------
    model : ArmModel, optional
        The arm; default: loaded from the ``urdf_path`` parameter.
    context, parameter_overrides, **kwargs
        Passed to rclpy's Node (tests build the node in their own context).
    """

    INTERFACE = INTERFACE

    def __init__(self, model: ArmModel | None = None, *, node_name: str = 'controller_node', **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(self.get_logger())
        self._params = TypedParameters(self, INTERFACE.specs(), _build_settings, on_change=self._on_parameters)
        settings = self._params.value
        if model is None:
            with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=settings.urdf_path):
                model = ArmModel.from_urdf(settings.urdf_path or default_urdf_path())
            with parameter_guard('one radius per skeleton segment of this arm (0 = the URDF\'s)',
                                 segment_radii=settings.segment_radii):
                model = with_segment_radii(model, settings.segment_radii)
        self.model = model
        self.joint_names = list(self.model.joint_names)
        with parameter_guard("this arm's joint limits", posture=settings.law.posture,
                             joint_limit_margin=settings.law.joint_limit_margin):
            controller = controller_for(self.model, settings.law)
        controller.warm_up()
        self._obstacle_topic = ('mvee/obstacles' if settings.obstacle_source == 'markers'
                                else 'mvee/obstacle_primitives')
        self.supervisor = CommandSupervisor(controller, settings.law.input_timeout,
                                            settings.resync_tolerance,
                                            needs_obstacles=settings.law.method != 'attraction_only',
                                            obstacle_topic=self._obstacle_topic)
        self._goal = None
        self._set_goal(settings.goal, source="parameter 'goal'")
        self._reported_hold = None
        self._last_diagnostics_time = -math.inf
        self.last_step = None       # (q_next, StepDiagnostics) of the latest step, for tests
        self.steps = 0

        self._command_pub = self.create_publisher(Float64MultiArray, 'joint_commands', COMMAND_QOS)
        self._trajectory_pub = self._optional_command_publisher(JointTrajectory, 'trajectory_topic')
        self._forward_pub = self._optional_command_publisher(Float64MultiArray, 'forward_command_topic')
        self._latency_pub = self.create_publisher(Float64MultiArray, 'mvee/latency', STATE_QOS)
        self._latency_stamp = None
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.ticks = 0
        self.hold_ticks = {}            # hold cause -> control ticks spent holding for it
        self.protective_stops = 0
        self._stopped = False
        self._status_timer_period = 1.0
        self._distance_pub = self.create_publisher(PointCloud2, 'mvee/segment_distances', STATE_QOS)
        self._control_pub = self.create_publisher(PointCloud2, 'mvee/control_points', STATE_QOS)
        self._force_pub = self.create_publisher(Vector3Stamped, 'mvee/reaction_force', STATE_QOS)
        # Inputs and the control loop in separate groups: with a multi-threaded executor the loop
        # never waits behind an obstacle message being parsed (the inputs are swapped in whole).
        self._input_group = MutuallyExclusiveCallbackGroup()
        self._loop_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, STATE_QOS,
                                 callback_group=self._input_group)
        if settings.obstacle_source == 'markers':
            self.create_subscription(MarkerArray, 'mvee/obstacles', self._on_obstacles, STATE_QOS,
                                     callback_group=self._input_group)
        else:
            self.create_subscription(PointCloud2, 'mvee/obstacle_primitives', self._on_primitives, STATE_QOS,
                                     callback_group=self._input_group)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, LATCHED_QOS,
                                 callback_group=self._input_group)
        self._timer = self.create_timer(1.0 / settings.law.control_rate, self._on_timer,
                                        callback_group=self._loop_group)
        self.create_timer(self._status_timer_period, self._publish_status, callback_group=self._input_group)
        # Everything allocated so far (modules, numba, the model) is long-lived: moving it out of
        # the collector's reach keeps full collections (multi-millisecond pauses) off the loop.
        gc.collect()
        gc.freeze()
        self.get_logger().info(
            f'controller_node: {settings.law.method} at {settings.law.control_rate:g} Hz, '
            f'{len(self.model.segment_radii)} segments, goal {np.round(self._goal, 3).tolist() if self._goal is not None else None}')

    def _optional_command_publisher(self, msg_type, parameter: str):
        """A publisher on the topic the parameter names, None when it is empty (off)."""
        topic = getattr(self.settings, parameter)
        if not topic:
            return None
        with parameter_guard('a valid topic name other than joint_commands', **{parameter: topic}):
            try:
                resolved = self.resolve_topic_name(topic)
            except Exception as error:  # rclpy's name validation raises its own exception types
                raise ValueError(str(error)) from None
            if resolved == self.resolve_topic_name('joint_commands'):
                raise ValueError(f'it resolves to {resolved}, where joint_commands already goes (remap '
                                 'joint_commands instead)')
        return self.create_publisher(msg_type, topic, COMMAND_QOS)

    # ------------------------------------------------------------------ parameters
    def _on_parameters(self, settings):
        self.supervisor.set_controller(controller_for(self.model, settings.law), settings.law.input_timeout,
                                       settings.resync_tolerance, settings.law.method != 'attraction_only')
        if abs(self._timer.timer_period_ns - 1e9 / settings.law.control_rate) > 1:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / settings.law.control_rate, self._on_timer,
                                            callback_group=self._loop_group)

    @property
    def settings(self):
        return self._params.value

    # ------------------------------------------------------------------ inputs
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joint_state(self, msg: JointState):
        try:
            q, qdot = conversions.joint_state_to_arrays(msg, self.joint_names)
        except ValueError as error:
            self.problems.report('joint_states', f'joint_states rejected: {error}; holding position')
            return
        stamp = conversions.stamp_to_seconds(msg.header.stamp)
        if self.supervisor.take_joint_state(stamp, q, qdot, self._now()) is Accepted.OUT_OF_ORDER:
            self.problems.report('joint_states_order', f'joint_states out of order (stamp {stamp:.4f} s '
                                 'is older than the last one); ignored', warn=True)
            return
        self.problems.clear('joint_states', 'joint_states valid again')
        self.problems.clear('joint_states_order')

    def _check_frame(self, frame_id: str):
        """Obstacles from another frame than world_frame: one warning; they are used as they are."""
        expected = self.settings.world_frame
        self.problems.check_frame(
            'obstacle_frame', frame_id, expected,
            f"{self._obstacle_topic} in frame '{frame_id}', expected world_frame '{expected}'; used as if "
            f"in '{expected}' (no transform is applied): set world_frame:={frame_id} on both nodes or fix "
            f"the publisher", f"{self._obstacle_topic} in frame '{expected}' again")

    def _on_primitives(self, msg: PointCloud2):
        self._check_frame(msg.header.frame_id)
        try:
            parsed = conversions.primitives_cloud_to_obstacles(msg)
        except ValueError as error:
            self.problems.report('obstacle_cloud', f'mvee/obstacle_primitives rejected: {error}')
            return
        self.problems.clear('obstacle_cloud', 'mvee/obstacle_primitives valid again')
        self._take_obstacles(parsed)

    def _on_obstacles(self, msg: MarkerArray):
        if msg.markers:
            self._check_frame(msg.markers[0].header.frame_id)
        self._take_obstacles(conversions.marker_array_to_primitives(msg))

    def _take_obstacles(self, parsed):
        if parsed.errors:
            self.problems.report('obstacle_markers', f'obstacles: {len(parsed.errors)} malformed '
                                 f'primitive(s) ignored, first: {parsed.errors[0]}', warn=True)
        else:
            self.problems.clear('obstacle_markers', 'obstacles well-formed again')
        now = self._now()
        stamp = parsed.stamp if math.isfinite(parsed.stamp) else now
        taken = self.supervisor.take_obstacles(stamp, parsed.primitives, parsed.velocity, now,
                                               getattr(parsed, 'not_ready', None))
        if taken is Accepted.OUT_OF_ORDER:
            self.problems.report('obstacles_order', f'{self._obstacle_topic} out of order (stamp {stamp:.4f} s '
                                 'is older than the last one); ignored', warn=True)
            return
        self.problems.clear('obstacles_order')

    def _on_goal(self, msg: PoseStamped):
        frame = msg.header.frame_id
        if frame and frame != self.settings.world_frame:
            self._reject_goal(f"goal_pose in frame '{frame}', expected '{self.settings.world_frame}'")
            return
        try:
            goal = conversions.pose_stamped_to_position(msg)
        except ValueError as error:
            self._reject_goal(f'goal_pose rejected: {error}')
            return
        self._set_goal(goal, source='goal_pose')

    def _set_goal(self, goal, source: str):
        margin = self.model.reach_margin(goal)
        if margin < 0:
            self._reject_goal(f'{source} {np.round(goal, 3).tolist()} is out of reach by {-margin:.3f} m')
            return
        self._goal = np.array(goal, dtype=np.float64)
        self.supervisor.set_goal(self._goal)
        self.problems.clear('goal', f'new goal {np.round(self._goal, 3).tolist()} accepted')
        self.get_logger().info(f'goal {np.round(self._goal, 3).tolist()} from {source}')

    def _reject_goal(self, message: str):
        self._goal = None
        self.supervisor.set_goal(None)
        self.problems.report('goal', f'{message}; holding position until a valid goal arrives')

    # ------------------------------------------------------------------ control loop
    def _on_timer(self):
        now = self._now()
        tick = self.supervisor.tick(now)
        self.ticks += 1
        if tick.hold_cause is not None:
            self.hold_ticks[tick.hold_cause] = self.hold_ticks.get(tick.hold_cause, 0) + 1
        stopped = tick.diagnostics is not None and bool(tick.diagnostics.protective_stop)
        self.protective_stops += stopped and not self._stopped
        self._stopped = stopped
        if tick.error is not None:
            self.problems.report('step', f'{tick.error}; holding position')
        if tick.resumed_from is not None:
            self.get_logger().info(f'resuming: {tick.resumed_from} no longer holds')
            self.problems.clear(f'hold:{tick.resumed_from}')
            self._reported_hold = None
        if tick.hold_cause is not None and tick.hold_cause != self._reported_hold:
            self.problems.report(f'hold:{tick.hold_cause}', f'holding position: {tick.hold_cause}', warn=True)
            if self._reported_hold is not None:
                self.problems.clear(f'hold:{self._reported_hold}')
            self._reported_hold = tick.hold_cause
        if tick.command is not None:    # finite: the supervisor holds instead of a non-finite step
            self._publish_command(tick.command, now)
        if tick.diagnostics is None:
            self.last_step = None
            return
        self.last_step = (tick.command, tick.diagnostics)
        self.steps += 1
        if tick.obstacle_stamp is not None and tick.obstacle_stamp != self._latency_stamp:
            # the first command computed from this obstacle frame: end-to-end latency record
            self._latency_stamp = tick.obstacle_stamp
            self._latency_pub.publish(conversions.float_array_message(
                [tick.obstacle_stamp, self.supervisor.obstacle_arrival, now],
                LATENCY_LABELS))
        self._publish_diagnostics(now, tick.diagnostics, holding=False)

    def _publish_command(self, command, now: float):
        """One command, (7,) rad, on joint_commands and the ros2_control topics that are set."""
        message = conversions.joint_command_message(command)
        self._command_pub.publish(message)
        if self._forward_pub is not None:
            self._forward_pub.publish(message)
        if self._trajectory_pub is not None:
            settings = self.settings
            stamp = now if settings.trajectory_stamp == 'now' else 0.0
            self._trajectory_pub.publish(conversions.joint_trajectory_message(
                self.joint_names, command, 1.0 / settings.law.control_rate, stamp))

    def _publish_diagnostics(self, now: float, diagnostics, holding: bool):
        if now - self._last_diagnostics_time < 1.0 / self.settings.diagnostics_rate - 1e-9:
            return
        self._last_diagnostics_time = now
        frame = self.settings.world_frame
        clearance = np.asarray(diagnostics.clearance, dtype=np.float64)
        control_point = np.asarray(diagnostics.control_point, dtype=np.float64)
        obstacle_point = np.where(np.isfinite(clearance)[:, None],
                                  np.asarray(diagnostics.obstacle_point, dtype=np.float64), control_point)
        self._distance_pub.publish(conversions.segment_distances_message(
            clearance, control_point, obstacle_point, now, frame))
        self._control_pub.publish(conversions.control_diagnostics_message(conversions.ControlDiagnostics(
            stamp=now, control_point=control_point, obstacle_point=obstacle_point, clearance=clearance,
            force=np.asarray(diagnostics.force), weight=np.asarray(diagnostics.weight),
            speed_scale=float(diagnostics.speed_scale), protective_stop=bool(diagnostics.protective_stop),
            holding=holding), frame))
        self._force_pub.publish(conversions.vector3_stamped(diagnostics.reaction_force, now, frame))

    def status(self) -> DiagnosticStatus:
        """The control loop's counters as a diagnostic_msgs/DiagnosticStatus (also on /diagnostics at 1 Hz)."""
        cause = self.supervisor.hold_cause
        period = 1.0 / self.settings.law.control_rate
        values = [('ticks', self.ticks), ('steps', self.steps), ('protective_stops', self.protective_stops),
                  ('holding', cause or '')]
        values += [(f'held_s:{c}', round(n * period, 4)) for c, n in sorted(self.hold_ticks.items())]
        return DiagnosticStatus(level=DiagnosticStatus.WARN if cause else DiagnosticStatus.OK,
                                name=f'{self.get_name()}: control loop', hardware_id='mvee_avoidance',
                                message=f'holding: {cause}' if cause else 'controlling',
                                values=[KeyValue(key=k, value=str(v)) for k, v in values])

    def _publish_status(self):
        message = DiagnosticArray(status=[self.status()])
        message.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(message)

    @property
    def holding(self) -> str | None:
        """Why the node is holding position, or None while it controls."""
        return self.supervisor.hold_cause


def create_node(**kwargs) -> ControllerNode:
    return ControllerNode(**kwargs)


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
