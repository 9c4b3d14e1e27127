"""controller_node: the MVEE reactive controller at a fixed rate (default 500 Hz).

Subscribes ``joint_states`` (sensor_msgs/JointState), ``mvee/obstacle_primitives`` (the compact
PointCloud2 from perception_node; ``obstacle_source:=markers`` reads the ``mvee/obstacles``
MarkerArray instead) and ``goal_pose`` (geometry_msgs/PoseStamped, world frame). Each tick it
recomputes every segment's distance to the latest primitives (predicted to the control time
from their velocity) against the current joint state, runs one torque-iteration step of the
control law (core/mvee.py) and publishes:

- ``joint_commands`` (std_msgs/Float64MultiArray): joint positions, URDF joint order;
- ``mvee/segment_distances`` (sensor_msgs/PointCloud2, see conversions.py);
- ``mvee/control_points`` (PointCloud2: control point, obstacle point, clearance, force F_i,
  weights W_i per segment, speed scale, protective stop, holding) and
  ``mvee/reaction_force`` (geometry_msgs/Vector3Stamped), at ``diagnostics_rate``.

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
from types import SimpleNamespace

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from mvee_avoidance import conversions, default_urdf_path
from mvee_avoidance.core.controller_params import ControllerParameters, load_schema
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.kinematics import ArmModel
from mvee_avoidance.core.mvee import controller_for
from mvee_avoidance.core.safety import RUNNING
from mvee_avoidance.nodes.common import COMMAND_QOS, LATCHED_QOS, STATE_QOS, ProblemLog, run_node
from mvee_avoidance.nodes.parameters import TypedParameters

#: Node-level parameters (the control law's come from config/controller.yaml).
NODE_PARAMETERS = (
    SimpleNamespace(name='urdf_path', type='string', default='', unit='', low=None, high=None,
                    description='URDF of the arm; empty = the package arm (urdf/mvee_arm.urdf)'),
    SimpleNamespace(name='world_frame', type='string', default='world', unit='', low=None, high=None,
                    description='The arm base frame; goals must be given in it'),
    SimpleNamespace(name='goal', type='double_array', default=(0.0, -0.65, 0.45), unit='m', low=-10.0,
                    high=10.0, description='Initial goal of the tool point (x, y, z); goal_pose replaces it'),
    SimpleNamespace(name='diagnostics_rate', type='double', default=100.0, unit='Hz', low=1.0,
                    high=2000.0, description='Rate of mvee/segment_distances, control_points, reaction_force'),
    SimpleNamespace(name='resync_tolerance', type='double', default=0.05, unit='rad', low=0.0, high=3.0,
                    description='Re-synchronise the command to the measured joints beyond this gap'),
    SimpleNamespace(name='obstacle_source', type='string', default='primitives', unit='', low=None, high=None,
                    description='primitives: mvee/obstacle_primitives (compact PointCloud2, cheap at 500 Hz); '
                                'markers: mvee/obstacles (the MarkerArray, for a perception that only publishes it)'),
)

_RULE_BOUNDS = {'gt<>': 'low', 'gt_eq<>': 'low', 'lt_eq<>': 'high', 'lt<>': 'high'}


def controller_parameter_specs() -> list:
    """config/controller.yaml's entries as specs for TypedParameters (ranges from the rules)."""
    specs = []
    for name, entry in load_schema().items():
        low, high = None, None
        for rule, args in (entry.get('validation') or {}).items():
            if rule == 'bounds<>':
                low, high = float(args[0]), float(args[1])
            elif rule in _RULE_BOUNDS and entry['type'] in ('double', 'int'):
                if _RULE_BOUNDS[rule] == 'low':
                    low = float(args[0])
                else:
                    high = float(args[0])
        if low is not None or high is not None:
            low = -math.inf if low is None else low
            high = math.inf if high is None else high
            if math.isinf(low) or math.isinf(high):
                low, high = None, None   # ROS ranges need both ends; the build validates anyway
        default = entry['default_value']
        specs.append(SimpleNamespace(name=name, type=entry['type'],
                                     default=tuple(default) if isinstance(default, list) else default,
                                     unit=entry.get('unit', ''), low=low, high=high,
                                     description=str(entry.get('description', '')).strip()))
    return specs


class _Settings(SimpleNamespace):
    """The node's typed parameters: ``law`` (ControllerParameters) plus node-level values."""


def _build_settings(values: dict) -> _Settings:
    law_names = set(ControllerParameters.names())
    law = ControllerParameters.from_dict({k: (tuple(v) if isinstance(v, list) else v)
                                          for k, v in values.items() if k in law_names})
    goal = np.asarray(values.get('goal', NODE_PARAMETERS[2].default), dtype=np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"parameter 'goal' must be 3 finite numbers, got {values.get('goal')!r}")
    diagnostics_rate = float(values.get('diagnostics_rate', 100.0))
    if not 1.0 <= diagnostics_rate <= 2000.0:
        raise ValueError(f"parameter 'diagnostics_rate' = {diagnostics_rate} must be in [1, 2000] Hz")
    resync = float(values.get('resync_tolerance', 0.05))
    if not 0.0 <= resync <= 3.0:
        raise ValueError(f"parameter 'resync_tolerance' = {resync} must be in [0, 3] rad")
    source = str(values.get('obstacle_source', 'primitives'))
    if source not in ('primitives', 'markers'):
        raise ValueError(f"parameter 'obstacle_source' must be primitives or markers, got {source!r}")
    return _Settings(law=law, urdf_path=str(values.get('urdf_path', '')), obstacle_source=source,
                     world_frame=str(values.get('world_frame', 'world')), goal=goal,
                     diagnostics_rate=diagnostics_rate, resync_tolerance=resync,
                     **{k: getattr(law, k) for k in law_names})


class ControllerNode(Node):
    """The MVEE controller as a ROS 2 node; see the module docstring.

    Parameters
    ----------
    model : ArmModel, optional
        The arm; default: loaded from the ``urdf_path`` parameter.
    context, parameter_overrides, **kwargs
        Passed to rclpy's Node (tests build the node in their own context).
    """

    def __init__(self, model: ArmModel | None = None, *, node_name: str = 'controller_node', **kwargs):
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(self.get_logger())
        specs = list(NODE_PARAMETERS) + controller_parameter_specs()
        self._params = TypedParameters(self, specs, _build_settings, on_change=self._on_parameters)
        settings = self._params.value
        self.model = model or ArmModel.from_urdf(settings.urdf_path or default_urdf_path())
        self.joint_names = list(self.model.joint_names)
        self._controller = controller_for(self.model, settings.law)
        self._controller.warm_up()
        self._state = RUNNING
        # latest inputs (None until they arrive)
        self._q = self._qdot = None
        self._joint_stamp = None
        self._joint_arrival = None
        self._obstacles = PrimitiveSet.empty()
        self._obstacle_velocity = np.zeros((0, 3))
        self._obstacle_stamp = None
        self._obstacle_arrival = None
        self._goal = None
        self._set_goal(settings.goal, source="parameter 'goal'")
        # command state
        self._q_command = None
        self._hold_q = None
        self._hold_reason = None
        self._last_diagnostics_time = -math.inf
        self.last_step = None       # (q_next, StepDiagnostics) of the latest step, for tests
        self.steps = 0

        self._command_pub = self.create_publisher(Float64MultiArray, 'joint_commands', COMMAND_QOS)
        self._distance_pub = self.create_publisher(PointCloud2, 'mvee/segment_distances', STATE_QOS)
        self._control_pub = self.create_publisher(PointCloud2, 'mvee/control_points', STATE_QOS)
        self._force_pub = self.create_publisher(Vector3Stamped, 'mvee/reaction_force', STATE_QOS)
        # Inputs and the control loop in separate groups: with a multi-threaded executor the loop
        # never waits behind an obstacle message being parsed (the inputs are swapped in whole).
        self._input_group = MutuallyExclusiveCallbackGroup()
        self._loop_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, STATE_QOS,
                                 callback_group=self._input_group)
        self._obstacle_topic = 'mvee/obstacles' if settings.obstacle_source == 'markers' else 'mvee/obstacle_primitives'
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
        # Everything allocated so far (modules, numba, the model) is long-lived: moving it out of
        # the collector's reach keeps full collections (multi-millisecond pauses) off the loop.
        gc.collect()
        gc.freeze()
        self.get_logger().info(
            f'controller_node: {settings.law.method} at {settings.law.control_rate:g} Hz, '
            f'{len(self.model.segment_radii)} segments, goal {np.round(self._goal, 3).tolist() if self._goal is not None else None}')

    # ------------------------------------------------------------------ parameters
    def _on_parameters(self, settings):
        self._controller = controller_for(self.model, settings.law)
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
        if self._joint_stamp is not None and stamp < self._joint_stamp:
            self.problems.report('joint_states_order', f'joint_states out of order (stamp {stamp:.4f} s '
                                 f'after {self._joint_stamp:.4f} s); ignored', warn=True)
            return
        self.problems.clear('joint_states', 'joint_states valid again')
        self.problems.clear('joint_states_order')
        if qdot is None:
            if self._q is not None and self._joint_stamp is not None and stamp > self._joint_stamp:
                qdot = (q - self._q) / (stamp - self._joint_stamp)
            else:
                qdot = np.zeros_like(q)
        self._q, self._qdot = q, np.ascontiguousarray(qdot, dtype=np.float64)
        self._joint_stamp = stamp
        self._joint_arrival = self._now()

    def _on_primitives(self, msg: PointCloud2):
        try:
            parsed = conversions.primitives_cloud_to_obstacles(msg)
        except ValueError as error:
            self.problems.report('obstacle_cloud', f'mvee/obstacle_primitives rejected: {error}')
            return
        self.problems.clear('obstacle_cloud', 'mvee/obstacle_primitives valid again')
        self._take_obstacles(parsed)

    def _on_obstacles(self, msg: MarkerArray):
        self._take_obstacles(conversions.marker_array_to_primitives(msg))

    def _take_obstacles(self, parsed):
        if parsed.errors:
            self.problems.report('obstacle_markers', f'obstacles: {len(parsed.errors)} malformed '
                                 f'primitive(s) ignored, first: {parsed.errors[0]}', warn=True)
        else:
            self.problems.clear('obstacle_markers', 'obstacles well-formed again')
        stamp = parsed.stamp if math.isfinite(parsed.stamp) else self._now()
        if self._obstacle_stamp is not None and stamp < self._obstacle_stamp:
            self.problems.report('obstacles_order', f'mvee/obstacles out of order (stamp {stamp:.4f} s '
                                 f'after {self._obstacle_stamp:.4f} s); ignored', warn=True)
            return
        self.problems.clear('obstacles_order')
        self._obstacles = parsed.primitives
        self._obstacle_velocity = np.array(parsed.velocity, dtype=np.float64, order='C')
        self._obstacle_stamp = stamp
        self._obstacle_arrival = self._now()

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
        self.problems.clear('goal', f'new goal {np.round(self._goal, 3).tolist()} accepted')
        self.get_logger().info(f'goal {np.round(self._goal, 3).tolist()} from {source}')

    def _reject_goal(self, message: str):
        self._goal = None
        self.problems.report('goal', f'{message}; holding position until a valid goal arrives')

    # ------------------------------------------------------------------ control loop
    def _hold_cause(self, now: float) -> str | None:
        timeout = self.settings.law.input_timeout
        if self._q is None:
            return 'no joint_states yet'
        if now - self._joint_arrival > timeout:
            return f'joint_states older than {timeout:g} s'
        if self._goal is None:
            return 'no valid goal'
        if self.settings.law.method != 'attraction_only':
            if self._obstacle_arrival is None:
                return f'no {self._obstacle_topic} yet'
            if now - self._obstacle_arrival > timeout:
                return f'{self._obstacle_topic} older than {timeout:g} s'
        return None

    def _on_timer(self):
        now = self._now()
        cause = self._hold_cause(now)
        if cause is not None:
            self._hold(cause)
            return
        if self._hold_reason is not None:
            self.get_logger().info(f'resuming: {self._hold_reason} no longer holds')
            self._hold_reason = None
            self._hold_q = None
            self._q_command = None
        q_measured = self._q
        q_k = self._q_command
        if q_k is None or np.max(np.abs(q_k - q_measured)) > self.settings.resync_tolerance:
            q_k = q_measured
        age = max(0.0, now - self._obstacle_stamp) if self._obstacle_stamp is not None else 0.0
        velocity = self._obstacle_velocity if len(self._obstacles) else None
        try:
            q_next, diagnostics, self._state = self._controller.step_unchecked(
                np.array(q_k), np.array(self._qdot), np.array(self._goal), self._obstacles,
                velocity, float(age), self._state)
        except ValueError as error:
            self.problems.report('step', f'control step failed: {error}; holding position')
            self._hold('control step failed')
            return
        if not np.all(np.isfinite(q_next)):
            self.problems.report('nan', 'control step produced a non-finite command; holding position')
            self._hold('non-finite command')
            return
        self._q_command = q_next
        self._command_pub.publish(conversions.joint_command_message(q_next))
        self.last_step = (q_next, diagnostics)
        self.steps += 1
        self._publish_diagnostics(now, diagnostics, holding=False)

    def _hold(self, cause: str):
        if self._hold_reason != cause:
            if self._hold_reason is None:
                self._hold_q = None if self._q is None else self._q.copy()
            self.problems.report(f'hold:{cause}', f'holding position: {cause}', warn=True)
            if self._hold_reason is not None:
                self.problems.clear(f'hold:{self._hold_reason}')
            self._hold_reason = cause
        if self._hold_q is None and self._q is not None:
            self._hold_q = self._q.copy()
        if self._hold_q is not None:
            self._command_pub.publish(conversions.joint_command_message(self._hold_q))
        self.last_step = None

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

    @property
    def holding(self) -> str | None:
        """Why the node is holding position, or None while it controls."""
        return self._hold_reason


def create_node(**kwargs) -> ControllerNode:
    return ControllerNode(**kwargs)


def main(args=None):
    run_node(ControllerNode, args)


if __name__ == '__main__':
    main()
