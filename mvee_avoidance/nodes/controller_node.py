"""
controller_node: the MVEE reactive controller at a fixed rate (default 500 Hz).

Subscribes ``joint_states`` (sensor_msgs/JointState), ``mvee/obstacle_primitives`` (the compact
PointCloud2 from perception_node; ``obstacle_source:=markers`` reads the ``mvee/obstacles``
MarkerArray instead) and ``goal_pose`` (geometry_msgs/PoseStamped, world frame). Each tick it
recomputes every segment's distance to the latest primitives (predicted to the control time
from their velocity) against the current joint state, runs one torque-iteration step of the
control law (core/control/mvee.py) and publishes ``joint_commands`` (std_msgs/Float64MultiArray,
joint positions in URDF joint order; also on ``trajectory_topic`` and ``forward_command_topic``
when set), ``mvee/segment_distances``, ``mvee/control_points`` and ``mvee/reaction_force`` at
``diagnostics_rate``, one ``mvee/latency`` record per obstacle frame and ``/diagnostics`` at
1 Hz (contents: nodes/controller_outputs.py; topics and QoS: nodes/controller_interface.py).

It holds position (commands the last measured joint positions) while the joint state or the
obstacle stream is older than ``input_timeout``, while there is no valid goal, and in a
protective stop; it resumes by itself when the cause goes away. Each cause is logged once.

The command integrates on the previous command (so the motion is not slowed by the servo's
tracking lag), re-synchronised to the measured joint state after a hold or whenever the two
differ by more than ``resync_tolerance`` (core/control/supervisor.py). What becomes of each
input (bad messages, frames, out-of-order stamps, goals out of reach): nodes/controller_intake.py.
"""
from __future__ import annotations

import gc
import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup as ExclusiveGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.core.control import CommandSupervisor, controller_for
from mvee_avoidance.core.geometry import ArmModel
from mvee_avoidance.nodes.controller_interface import SCHEMA, TOPICS
from mvee_avoidance.nodes.controller_intake import ControllerIntake
from mvee_avoidance.nodes.controller_outputs import (LATENCY_LABELS, CommandOutputs, StepOutputs,
                                                     loop_status)
from mvee_avoidance.nodes.controller_settings import arm_model, build_settings, start_controller
from mvee_avoidance.nodes.controller_status import HoldLog, LoopCounters
from mvee_avoidance.nodes.interface import NodeInterface
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.run import run_node
from mvee_avoidance.ros import conversions
from mvee_avoidance.ros.parameters import TypedParameters
from mvee_avoidance.ros.qos import LATCHED_QOS, STATE_QOS

__all__ = ['INTERFACE', 'LATENCY_LABELS', 'ControllerNode', 'create_node', 'main']

INTERFACE = NodeInterface(name='controller_node', summary=__doc__.strip().split('\n\n')[0],
                          topics=TOPICS, schema=SCHEMA)


class ControllerNode(Node):
    """
    The MVEE controller as a ROS 2 node; see the module docstring.

    Raises :class:`~mvee_avoidance.ros.parameters.InvalidParameters` when a start-up parameter
    is invalid. ``model`` (ArmModel): the arm, default loaded from ``urdf_path``;
    ``problem_logger``: where problems are logged (default: the node's logger); ``context``,
    ``parameter_overrides``, ...: rclpy's Node's (tests build the node in their own context).
    """

    INTERFACE = INTERFACE

    def __init__(self, model: ArmModel | None = None, *, node_name: str = 'controller_node',
                 problem_logger=None, **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(problem_logger or self.get_logger())
        self._params = TypedParameters(self, INTERFACE.specs(), build_settings,
                                       on_change=self._on_parameters)
        settings = self._params.value
        self.model = arm_model(settings) if model is None else model
        self.joint_names = list(self.model.joint_names)
        controller, law = start_controller(self.model, settings.law), settings.law
        markers = settings.obstacle_source == 'markers'
        obstacle_topic = 'mvee/obstacles' if markers else 'mvee/obstacle_primitives'
        self.supervisor = CommandSupervisor(
            controller, law.input_timeout, settings.resync_tolerance,
            needs_obstacles=law.method != 'attraction_only', obstacle_topic=obstacle_topic)
        self.intake = ControllerIntake(self.supervisor, self.problems, self.get_logger(),
                                       self.model, obstacle_topic, self._now)
        self.intake.set_goal(settings.goal, source="parameter 'goal'")
        self.counters, self._hold_log = LoopCounters(), HoldLog(self.problems, self.get_logger())
        self.last_step = None       # (q_next, StepDiagnostics) of the latest step, for tests
        self._commands = CommandOutputs(self, settings, self.joint_names)
        self._step_outputs = StepOutputs(self)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        # Inputs and the control loop in separate groups: with a multi-threaded executor the loop
        # never waits behind an obstacle message being parsed (the inputs are swapped in whole).
        inputs, self._loop_group = ExclusiveGroup(), ExclusiveGroup()
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, STATE_QOS,
                                 callback_group=inputs)
        self.create_subscription(MarkerArray if markers else PointCloud2, obstacle_topic,
                                 self._on_obstacles if markers else self._on_primitives, STATE_QOS,
                                 callback_group=inputs)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, LATCHED_QOS,
                                 callback_group=inputs)
        self._timer = self.create_timer(1.0 / settings.law.control_rate, self._on_timer,
                                        callback_group=self._loop_group)
        self.create_timer(1.0, self._publish_status, callback_group=inputs)
        # Everything allocated so far (modules, numba, the model) is long-lived: moving it out of
        # the collector's reach keeps full collections (multi-millisecond pauses) off the loop.
        gc.collect()
        gc.freeze()
        self.get_logger().info(
            f'controller_node: {settings.law.method} at {settings.law.control_rate:g} Hz, '
            f'{len(self.model.segment_radii)} segments, goal {self.intake.shown_goal}')

    def _on_parameters(self, settings):
        self.supervisor.set_controller(controller_for(self.model, settings.law),
                                       settings.law.input_timeout, settings.resync_tolerance,
                                       settings.law.method != 'attraction_only')
        if abs(self._timer.timer_period_ns - 1e9 / settings.law.control_rate) > 1:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / settings.law.control_rate, self._on_timer,
                                            callback_group=self._loop_group)

    settings = property(lambda self: self._params.value)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joint_state(self, msg: JointState):
        try:
            q, qdot = conversions.joint_state_to_arrays(msg, self.joint_names)
        except ValueError as error:
            self.intake.joint_state_rejected(str(error))
            return
        self.intake.joint_state(conversions.stamp_to_seconds(msg.header.stamp), q, qdot,
                                self._now())

    def _on_primitives(self, msg: PointCloud2):
        self.intake.obstacle_frame(msg.header.frame_id, self.settings.world_frame)
        try:
            parsed = conversions.primitives_cloud_to_obstacles(msg)
        except ValueError as error:
            self.intake.cloud_rejected(str(error))
            return
        self.intake.cloud(parsed)

    def _on_obstacles(self, msg: MarkerArray):
        if msg.markers:
            self.intake.obstacle_frame(msg.markers[0].header.frame_id, self.settings.world_frame)
        self.intake.obstacles(conversions.marker_array_to_primitives(msg))

    def _on_goal(self, msg: PoseStamped):
        if not self.intake.goal_frame(msg.header.frame_id, self.settings.world_frame):
            return
        try:
            goal = conversions.pose_stamped_to_position(msg)
        except ValueError as error:
            self.intake.reject_goal(f'goal_pose rejected: {error}')
            return
        self.intake.set_goal(goal, source='goal_pose')

    def _on_timer(self):
        now = self._now()
        tick = self.supervisor.tick(now)
        self.counters.count(tick)
        self._hold_log.report(tick)
        if tick.command is not None:    # finite: the supervisor holds instead of a non-finite step
            self._commands.publish(tick.command, now, self.settings)
        self.last_step = None if tick.diagnostics is None else (tick.command, tick.diagnostics)
        if tick.diagnostics is not None:
            self._step_outputs.publish(tick, self.supervisor.obstacle_arrival, now, self.settings)

    def status(self):
        """Return the loop's counters as a DiagnosticStatus (also on /diagnostics at 1 Hz)."""
        cause = self.supervisor.hold_cause
        return loop_status(self.get_name(), cause,
                           self.counters.values(cause, 1.0 / self.settings.law.control_rate))

    def _publish_status(self):
        message = DiagnosticArray(status=[self.status()])
        message.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(message)

    steps = property(lambda self: self.counters.steps,
                     doc='Control-law steps so far (ticks that did not hold).')
    holding = property(lambda self: self.supervisor.hold_cause,
                       doc='Why the node is holding position (str), or None while it controls.')


def create_node(**kwargs) -> ControllerNode:
    return ControllerNode(**kwargs)


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
