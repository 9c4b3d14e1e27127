"""
demo_monitor: records an episode from the running system (for the demo and full-stack tests).

Subscribes ``joint_states``, ``mvee/control_points`` with ``mvee/reaction_force`` (paired by
stamp), ``mvee/segment_distances`` and the simulator's ``sim/ground_truth/clearance``, and fills an
:class:`~mvee_avoidance.analysis.episode.EpisodeRecord`. Optionally writes the depth image,
camera info and joint states to a rosbag2 (mcap) as they arrive, for replay. It also keeps the
run's timing: camera frames (counted by their camera_info) against perception's outputs, the
controller's ``mvee/latency`` records and its ``/diagnostics`` hold counters
(:meth:`DemoMonitor.timing`).
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray

from mvee_avoidance import default_urdf_path
from mvee_avoidance.ros import conversions
from mvee_avoidance.analysis.episode import EpisodeRecord
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.ros.qos import SENSOR_QOS, STATE_QOS
from mvee_avoidance.tools.record import RELIABLE_IMAGE_QOS

RECORDED_TOPICS = ('camera/depth/image_raw', 'camera/depth/camera_info', 'joint_states')


class DemoMonitor(Node):
    """
    Watches the system and records it.

    Parameters
    ----------
    goal : (3,) metres
    bag_path : path, optional
        Where to write the bag (must not exist); None: no recording.

    """

    def __init__(self, goal, bag_path=None, urdf_path=None, *, node_name: str = 'demo_monitor',
                 **kwargs):
        super().__init__(node_name, **kwargs)
        # the protective distance the figures mark: the controller's default ssm_stop_distance
        self.record = EpisodeRecord(goal, urdf_path=urdf_path or default_urdf_path(),
                                    protective_distance=ControllerParameters().ssm_stop_distance)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.sim_time = 0.0
        self.true_clearance = math.inf
        self.perceived_clearance = math.inf
        self._last_q = None
        self.stops = 0
        self.truth_min = math.inf
        self._stopped = False
        self._pending_control = {}
        self._pending_force = {}
        self._bag = None
        if bag_path is not None:
            from mvee_avoidance.bag_io import BagWriter
            self._bag = BagWriter(bag_path)
            # reliable, so that no frame of the (reliable) simulator is lost in the recording
            self.create_subscription(Image, 'camera/depth/image_raw',
                                     self._recorder('camera/depth/image_raw'), RELIABLE_IMAGE_QOS)
            self.create_subscription(CameraInfo, 'camera/depth/camera_info',
                                     self._recorder('camera/depth/camera_info'),
                                     RELIABLE_IMAGE_QOS)
        # joint_states come at the physics rate (500 Hz): their stamps are the simulated time
        # (no /clock subscription besides), and their callback does no kinematics
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, STATE_QOS)
        self.create_subscription(PointCloud2, 'mvee/control_points', self._on_control, STATE_QOS)
        self.create_subscription(Vector3Stamped, 'mvee/reaction_force', self._on_force, STATE_QOS)
        self.create_subscription(PointCloud2, 'sim/ground_truth/clearance', self._on_truth,
                                 STATE_QOS)
        self.camera_frames = 0
        self.perception_outputs = 0
        self.latency = []                 # (image stamp, obstacles received, first command), s
        self.controller_status = {}
        self.create_subscription(CameraInfo, 'camera/depth/camera_info', self._on_camera_info,
                                 SENSOR_QOS)
        self.create_subscription(PointCloud2, 'mvee/obstacle_primitives', self._on_obstacles,
                                 STATE_QOS)
        self.create_subscription(Float64MultiArray, 'mvee/latency', self._on_latency, STATE_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, STATE_QOS)

    def _on_camera_info(self, msg):
        self.camera_frames += 1

    def _on_obstacles(self, msg):
        self.perception_outputs += 1

    def _on_latency(self, msg: Float64MultiArray):
        if len(msg.data) == 3:
            self.latency.append(tuple(float(v) for v in msg.data))

    def _on_diagnostics(self, msg: DiagnosticArray):
        for status in msg.status:
            if status.name.endswith('control loop'):
                self.controller_status = {kv.key: kv.value for kv in status.values}

    def timing(self) -> dict:
        """Return frame counts, latency percentiles (ms) and hold seconds per cause (JSON)."""
        latency = np.array(self.latency).reshape(-1, 3)
        end_to_end = (latency[:, 2] - latency[:, 0]) * 1e3
        perception = (latency[:, 1] - latency[:, 0]) * 1e3

        def stats(values):
            return ({'median_ms': round(float(np.median(values)), 2),
                     'p99_ms': round(float(np.percentile(values, 99)), 2),
                     'samples': int(values.size)}
                    if values.size else None)
        holds = {key[len('held_s:'):]: float(value)
                 for key, value in self.controller_status.items() if key.startswith('held_s:')}
        return {'camera_frames': self.camera_frames, 'perception_outputs': self.perception_outputs,
                'frames_processed_fraction': (round(self.perception_outputs / self.camera_frames,
                                                    4)
                                              if self.camera_frames else None),
                'latency_image_to_first_command': stats(end_to_end),
                'latency_image_to_obstacles_received': stats(perception),
                'controller_hold_seconds': holds}

    def _recorder(self, topic):
        def write(msg):
            self._bag.write(topic, msg,
                            int(round(conversions.stamp_to_seconds(msg.header.stamp) * 1e9)))
        return write

    @property
    def goal_distance(self):
        """Distance of the tool from the goal at the latest joint state, m (None before one)."""
        if self._last_q is None:
            return None
        return float(np.linalg.norm(self.record.model.tool_point(self._last_q) - self.goal))

    def _on_joint_state(self, msg: JointState):
        t = conversions.stamp_to_seconds(msg.header.stamp)
        self.sim_time = max(self.sim_time, t)
        if self._bag is not None:
            self._bag.write('joint_states', msg, int(round(t * 1e9)))
        if len(self.record.t_joint) and t <= self.record.t_joint[-1]:
            return
        q = np.asarray(msg.position, dtype=np.float64)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return
        self.record.append_joint(t, q)
        self._last_q = q

    def _on_control(self, msg: PointCloud2):
        diagnostics = conversions.control_diagnostics_from_message(msg)
        self.perceived_clearance = float(np.min(diagnostics.clearance)) \
            if diagnostics.clearance.size else math.inf
        if diagnostics.protective_stop and not self._stopped:
            self.stops += 1
        self._stopped = diagnostics.protective_stop
        key = round(diagnostics.stamp, 6)
        force = self._pending_force.pop(key, None)
        if force is None:
            self._pending_control[key] = diagnostics
            self._trim(self._pending_control)
        else:
            self._append_control(diagnostics, force)

    def _on_force(self, msg: Vector3Stamped):
        key = round(conversions.stamp_to_seconds(msg.header.stamp), 6)
        force = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        diagnostics = self._pending_control.pop(key, None)
        if diagnostics is None:
            self._pending_force[key] = force
            self._trim(self._pending_force)
        else:
            self._append_control(diagnostics, force)

    @staticmethod
    def _trim(pending: dict, keep: int = 50):
        while len(pending) > keep:
            pending.pop(next(iter(pending)))

    def _append_control(self, d, force):
        if len(self.record.t_ctrl) and d.stamp <= self.record.t_ctrl[-1]:
            return
        self.record.append_control(d.stamp, d.clearance, d.control_point, d.force, d.weight, force,
                                   d.protective_stop, d.speed_scale)

    def _on_truth(self, msg: PointCloud2):
        clearance, _, _ = conversions.segment_distances_to_arrays(msg)
        t = conversions.stamp_to_seconds(msg.header.stamp)
        self.true_clearance = float(np.min(clearance)) if clearance.size else math.inf
        self.truth_min = min(self.truth_min, self.true_clearance)
        if len(self.record.t_truth) and t <= self.record.t_truth[-1]:
            return
        self.record.append_truth(t, clearance)

    def close(self):
        if self._bag is not None:
            self._bag.close()
            self._bag = None
