"""
controller_node's outgoing messages.

the command topics and the diagnostics, built from the control step (core.control.mvee's
StepDiagnostics) and the loop's counters.

- The command, (7,) rad in URDF joint order, as std_msgs/Float64MultiArray on
  ``joint_commands``; when their parameters name topics, the same message on
  ``forward_command_topic`` (ros2_control's forward_position_controller) and the same positions
  as a trajectory_msgs/JointTrajectory on ``trajectory_topic`` (one point at one control period,
  stamped now or zero by ``trajectory_stamp``; a joint_trajectory_controller).
- Per step, at ``diagnostics_rate``, in ``world_frame``: ``mvee/segment_distances``
  (sensor_msgs/PointCloud2, see ros/conversions.py), ``mvee/control_points`` (PointCloud2: control
  point, obstacle point, clearance, force F_i, weights W_i per segment, speed scale, protective
  stop, holding; a segment without an obstacle in range has its obstacle point at its control
  point) and ``mvee/reaction_force`` (geometry_msgs/Vector3Stamped).
- ``mvee/latency`` (std_msgs/Float64MultiArray, labels :data:`LATENCY_LABELS`): one record per
  obstacle frame, when the first command computed from it is sent (controller_status.py).
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz): one DiagnosticStatus, WARN while
  holding, OK while controlling: ticks, steps, protective stops and the seconds held for each
  cause so far (controller_status.LoopCounters).
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from mvee_avoidance.ros import conversions
from mvee_avoidance.ros.qos import COMMAND_QOS, STATE_QOS
from mvee_avoidance.nodes.controller_status import LatencyRecords, RateGate
from mvee_avoidance.ros.parameters import parameter_guard

#: The three times of an ``mvee/latency`` record, seconds on the node's clock.
LATENCY_LABELS = ('image_stamp', 'obstacles_received', 'first_command')


def checked_command_topic(parameter: str, topic: str, resolve) -> str:
    """
    ``topic`` (the value of ``parameter``) when it is valid and not joint_commands.

    ``resolve``: topic name -> fully qualified name (the node's ``resolve_topic_name``).
    Raises InvalidParameters (one line naming the parameter) otherwise.
    """
    with parameter_guard('a valid topic name other than joint_commands', **{parameter: topic}):
        try:
            resolved = resolve(topic)
        except Exception as error:  # rclpy's name validation raises its own exception types
            raise ValueError(str(error)) from None
        if resolved == resolve('joint_commands'):
            raise ValueError(f'it resolves to {resolved}, where joint_commands already goes '
                             '(remap joint_commands instead)')
    return topic


class CommandOutputs:
    """
    The command's publishers on ``node``.

    joint_commands and the ros2_control topics set in ``settings`` (``trajectory_topic``,
    ``forward_command_topic``; empty: off). ``joint_names``: the arm's 7, URDF order (the
    trajectory's).
    """

    def __init__(self, node, settings, joint_names):
        self._joint_names = list(joint_names)
        self._command = node.create_publisher(Float64MultiArray, 'joint_commands', COMMAND_QOS)
        self._trajectory = self._optional(node, JointTrajectory, 'trajectory_topic',
                                          settings.trajectory_topic)
        self._forward = self._optional(node, Float64MultiArray, 'forward_command_topic',
                                       settings.forward_command_topic)

    @staticmethod
    def _optional(node, msg_type, parameter: str, topic: str):
        if not topic:
            return None
        return node.create_publisher(msg_type, checked_command_topic(parameter, topic,
                                                                     node.resolve_topic_name),
                                     COMMAND_QOS)

    def publish(self, command, now: float, settings) -> None:
        """One command, (7,) rad, at ``now`` s; ``settings``: the node's current ones."""
        message = conversions.joint_command_message(command)
        self._command.publish(message)
        if self._forward is not None:
            self._forward.publish(message)
        if self._trajectory is not None:
            stamp = now if settings.trajectory_stamp == 'now' else 0.0
            self._trajectory.publish(conversions.joint_trajectory_message(
                self._joint_names, command, 1.0 / settings.law.control_rate, stamp))


class StepOutputs:
    """
    A step's outputs on ``node``.

    its ``mvee/latency`` record (``latency``, default a new LatencyRecords) and, when ``due``
    (default a new RateGate) at ``diagnostics_rate``, its diagnostics (:func:`step_messages`).
    """

    def __init__(self, node, latency: LatencyRecords | None = None, due: RateGate | None = None):
        self._latency = LatencyRecords() if latency is None else latency
        self._due = RateGate() if due is None else due
        self._latency_pub = node.create_publisher(Float64MultiArray, 'mvee/latency', STATE_QOS)
        self._publishers = (node.create_publisher(PointCloud2, 'mvee/segment_distances',
                                                  STATE_QOS),
                            node.create_publisher(PointCloud2, 'mvee/control_points', STATE_QOS),
                            node.create_publisher(Vector3Stamped, 'mvee/reaction_force',
                                                  STATE_QOS))

    def publish(self, tick, arrival: float | None, now: float, settings) -> None:
        """
        Return a stepping Tick's outputs at ``now`` s; ``arrival``.

        when its obstacle frame came, s.
        """
        record = self._latency.record(tick.obstacle_stamp, arrival, now)
        if record is not None:
            self._latency_pub.publish(conversions.float_array_message(record, LATENCY_LABELS))
        if self._due.due(now, 1.0 / settings.diagnostics_rate):
            for publisher, message in zip(self._publishers,
                                          step_messages(tick.diagnostics, now,
                                                        settings.world_frame)):
                publisher.publish(message)


def step_messages(diagnostics, now: float, frame: str, holding: bool = False) -> tuple:
    """
    Build the diagnostic messages of one controller step.

    (segment_distances PointCloud2, control_points PointCloud2, reaction_force Vector3Stamped)
    of one step's StepDiagnostics (S segments: clearance (S,) m, inf without an obstacle;
    control_point, obstacle_point, force (S, 3); weight; speed_scale; protective_stop;
    reaction_force (3,)), stamped ``now`` s in ``frame``.
    """
    clearance = np.asarray(diagnostics.clearance, dtype=np.float64)
    control_point = np.asarray(diagnostics.control_point, dtype=np.float64)
    obstacle_point = np.where(np.isfinite(clearance)[:, None],
                              np.asarray(diagnostics.obstacle_point, dtype=np.float64),
                              control_point)
    distances = conversions.segment_distances_message(clearance, control_point, obstacle_point,
                                                      now, frame)
    control = conversions.control_diagnostics_message(conversions.ControlDiagnostics(
        stamp=now, control_point=control_point, obstacle_point=obstacle_point, clearance=clearance,
        force=np.asarray(diagnostics.force), weight=np.asarray(diagnostics.weight),
        speed_scale=float(diagnostics.speed_scale),
        protective_stop=bool(diagnostics.protective_stop), holding=holding), frame)
    return distances, control, conversions.vector3_stamped(diagnostics.reaction_force, now, frame)


def loop_status(name: str, hold_cause: str | None, values) -> DiagnosticStatus:
    """
    Return the control loop's DiagnosticStatus.

    ``values`` [(key, value)] as strings, WARN and 'holding: <cause>' while ``hold_cause`` is set,
    else OK and 'controlling'.
    """
    return DiagnosticStatus(level=DiagnosticStatus.WARN if hold_cause else DiagnosticStatus.OK,
                            name=f'{name}: control loop', hardware_id='mvee_avoidance',
                            message=f'holding: {hold_cause}' if hold_cause else 'controlling',
                            values=[KeyValue(key=k, value=str(v)) for k, v in values])
