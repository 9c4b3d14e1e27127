"""
perception_node: depth image -> obstacle primitives and per-segment distances.

Subscribes ``camera/depth/image_raw`` (16UC1 mm or 32FC1 m; newest frame only),
``camera/depth/camera_info`` and ``joint_states`` (for the robot self-filter, using the joint
state nearest each image's stamp). For every frame it runs the core pipeline
(core/perception/pipeline.py: segmentation, Zhang-Suen skeleton, capsules and bounding box,
tracking) and publishes, stamped with the image time, in ``world_frame`` (REP 105, default
``base_link``; messages built in perception_output.py): ``mvee/obstacles`` (MarkerArray for
RViz, built only while subscribed: its markers are the node's largest CPU cost after the
pipeline), the same primitives compact in ``mvee/obstacle_primitives`` (PointCloud2, one
float64 record each: what the 500 Hz controller and the lock-step simulator read),
``mvee/segment_distances`` (every arm segment's clearance, the arm as at the image time) and,
with ``publish_debug_image``, ``mvee/debug_image`` (rgb8: obstacle masks and skeletons).

The camera pose (``world_frame`` -> ``camera_frame``) comes from the parameters, by default the
simulator's camera, or from tf (nodes/perception_settings.py). Frames that cannot be used are
dropped, one log line per kind of problem (nodes/perception_input.py): without fresh obstacles
the controller holds the arm. The newest frame is worked on, every frame counted once
(core/perception/frame_sync.py), in a statistics line and ``/diagnostics`` (nodes/frame_report.py).
"""
from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.nodes.camera_tf import CameraPoseSource, tf2_ros_module
from mvee_avoidance.nodes.frame_report import FrameReport
from mvee_avoidance.nodes.frame_stats import FrameStats
from mvee_avoidance.nodes.interface import NodeInterface
from mvee_avoidance.nodes.perception_input import PerceptionInput
from mvee_avoidance.nodes.perception_interface import TOPICS
from mvee_avoidance.nodes.perception_settings import (arm_model, build_settings,
                                                      simulator_camera_defaults)
from mvee_avoidance.nodes.pipeline_cache import warm_up
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.run import run_node
from mvee_avoidance.ros import conversions
from mvee_avoidance.ros.parameters import TypedParameters, parameter_guard
from mvee_avoidance.ros.perception_output import MessageReader, debug_image, frame_messages
from mvee_avoidance.ros.qos import (SENSOR_QOS, STATE_INTAKE_QOS, STATE_QOS, image_intake_qos,
                                    take_waiting)

INTERFACE = NodeInterface(
    name='perception_node', summary=__doc__.strip().split('\n\n')[0], topics=TOPICS,
    schema=(('perception.yaml', 'perception_node'), ('perception.yaml', 'perception')),
    defaults=lambda: simulator_camera_defaults(),
)


class PerceptionNode(Node):
    """
    The perception pipeline as a ROS 2 node (see the module docstring).

    For ``model`` (an ArmModel; default from ``urdf_path``), logging problems to
    ``problem_logger`` (default: its own logger); raises
    :class:`~mvee_avoidance.ros.parameters.InvalidParameters` when a start-up parameter is invalid.
    """

    INTERFACE = INTERFACE

    def __init__(self, model=None, *, node_name: str = 'perception_node', problem_logger=None,
                 **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(problem_logger or self.get_logger())
        # a change: a new pipeline
        self._params = TypedParameters(self, INTERFACE.specs(), build_settings,
                                       on_change=lambda settings: self._input.configure(settings))
        s = self.settings
        self.model = arm_model(s) if model is None else model
        self.joint_names = list(self.model.joint_names)
        with parameter_guard('a camera pose source available here',
                             camera_pose_source=s.camera_pose_source):
            self._camera_source = CameraPoseSource(self, s.camera_pose_source, tf2_ros_module())
        self.last_result = None          # the latest PerceptionResult (tests, monitoring)
        self.stats = FrameStats(1.0 / s.camera_rate if s.camera_rate > 0 else None)
        self._frames = FrameReport(self.stats, time.monotonic())
        self._input = PerceptionInput(s, self.model, self.problems, self.stats, MessageReader,
                                      self._camera_source,
                                      info=lambda text: self.get_logger().info(text))
        self._obstacle_pub = self.create_publisher(MarkerArray, 'mvee/obstacles', STATE_QOS)
        self._distance_pub = self.create_publisher(PointCloud2, 'mvee/segment_distances',
                                                   STATE_QOS)
        self._primitives_pub = self.create_publisher(PointCloud2, 'mvee/obstacle_primitives',
                                                     STATE_QOS)
        self._debug_pub = self.create_publisher(Image, 'mvee/debug_image', SENSOR_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.create_subscription(CameraInfo, 'camera/depth/camera_info',
                                 lambda m: self._publish(self._input.camera_info(m)), SENSOR_QOS)
        self._joint_sub = self.create_subscription(JointState, 'joint_states',
                                                   self._on_joint_state, STATE_INTAKE_QOS)
        self._image_sub = self.create_subscription(
            Image, 'camera/depth/image_raw', self._on_image,
            image_intake_qos(s.image_reliability == 'reliable'),
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos))
        warm_up(s.perception)
        # steady clock: with use_sim_time the ROS clock stops with the bag, the reports must not
        self.create_timer(1.0, self._report, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info('perception_node: waiting for camera_info and depth images; '
                               f'camera pose from {self._camera_source.description}')

    settings = property(lambda self: self._params.value)
    frames_received = property(lambda self: self.stats.received)
    frames_processed = property(lambda self: self.stats.processed)
    frames_superseded = property(lambda self: self.stats.superseded)
    _intrinsics = property(lambda self: self._input.intrinsics)
    _history = property(lambda self: self._input.sync.history)

    def relearn_background(self):
        """Learn the background again from the next frames (keep the scene empty meanwhile)."""
        self._input.pipelines.relearn_background()

    def _on_incompatible_qos(self, event):
        self.problems.report('image_qos',
                             'camera/depth/image_raw: the publisher\'s QoS is incompatible with '
                             f'image_reliability={self.settings.image_reliability!r} (a '
                             'best-effort camera needs best_effort); no images will arrive')

    def _on_joint_state(self, msg: JointState):
        # every joint state waiting too: the executor hands over one per wait
        self._input.joint_states([msg] + take_waiting(self._joint_sub))
        self._publish(self._input.released())

    def _on_image(self, msg: Image):
        started = time.perf_counter()
        # the newest frame: those waiting behind it are taken too and superseded (frame_sync.py),
        # and so are the joint states that came with them, so that it finds its pose
        msg = self._input.take([msg] + take_waiting(self._image_sub))
        self._frames.frame_taken(time.monotonic(), msg.header.frame_id)
        self._input.joint_states(take_waiting(self._joint_sub))
        self._publish(self._input.image(msg, started))

    def _publish(self, processed):
        """Publish the messages of a frame that went through the pipeline (None: nothing)."""
        if processed is None:
            return
        self.last_result = result = processed.result
        for note in result.notes:
            self.get_logger().warn(note)
        # the MarkerArray (RViz's; no node reads it) only while subscribed: markers cost most CPU
        messages = frame_messages(result, processed.skeleton, self.settings.world_frame,
                                  markers=self._obstacle_pub.get_subscription_count() > 0)
        outputs = ((self._obstacle_pub, messages.obstacles),
                   (self._primitives_pub, messages.primitives),
                   (self._distance_pub, messages.distances))
        for publisher, message in outputs:
            if message is not None:
                publisher.publish(message)
        if self.settings.publish_debug_image:
            self._debug_pub.publish(debug_image(result, processed.frame_id))
        self._frames.frame_processed(time.perf_counter() - processed.started)

    def statistics_line(self) -> str:
        """Return the counts since the start and the processing times since the last line."""
        return self._frames.statistics_line(time.monotonic())

    def diagnostic_status(self, now: float | None = None):
        """Return the ``/diagnostics`` status of the frame stream (counts since the start)."""
        status = self._frames.status(time.monotonic() if now is None else now)
        return conversions.diagnostic_status(f'{self.get_name()}: depth frames', *status)

    def _report(self, final: bool = False):
        """Once a second: the diagnostics; the statistics line when due (nodes/frame_report.py)."""
        now = time.monotonic()
        self._input.check_startup(self._frames.since_first_frame(now))
        if (line := self._frames.due_line(now, final)) is not None:
            self.get_logger().info(line)
        msg = DiagnosticArray(status=[self.diagnostic_status(now)])
        msg.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diagnostics_pub.publish(msg)
        except Exception:   # the context is already shut down (destroy_node after Ctrl-C)
            pass

    def destroy_node(self):
        if getattr(self, '_camera_source', None) is not None:
            self._camera_source.close()
        self._report(final=True)
        return super().destroy_node()


def create_node(**kwargs) -> PerceptionNode:
    return PerceptionNode(**kwargs)


def main(args=None) -> int:
    return run_node(PerceptionNode, args)


if __name__ == '__main__':
    sys.exit(main())
