"""perception_node: depth image -> obstacle primitives and per-segment distances.

Subscribes ``camera/depth/image_raw`` (16UC1 mm or 32FC1 m; newest frame only),
``camera/depth/camera_info`` and ``joint_states`` (for the robot self-filter, using the joint
state nearest each image's stamp). For every frame it runs the core pipeline
(core/perception/pipeline.py: segmentation, Zhang-Suen skeleton, capsules and bounding box, tracking)
and publishes, stamped with the image time:

- ``mvee/obstacles`` (visualization_msgs/MarkerArray; encoding in ros/conversions.py; shown as is
  in RViz; built and published only while the topic has a subscriber, e.g. RViz: its markers
  are the node's largest CPU cost after the pipeline) and the same primitives compact in
  ``mvee/obstacle_primitives`` (PointCloud2, one float64 record per primitive: what the 500 Hz
  controller and the lock-step simulator read, published for every frame);
- ``mvee/segment_distances`` (sensor_msgs/PointCloud2): every arm segment's clearance to the
  primitives, for the arm as it was at the image time;
- ``mvee/debug_image`` (sensor_msgs/Image rgb8: obstacle masks and skeletons), when
  ``publish_debug_image`` is true.

Frames (REP 105): every output is in ``world_frame`` (default ``base_link``, the robot base)
and stamped with it; the camera pose is the static transform ``world_frame`` -> ``camera_frame``
(the optical frame), given as ``camera_pose`` (x y z qx qy qz qw, or x y z roll pitch yaw) or
``camera_position`` + ``camera_orientation``, by default the simulator's camera (config/sim.yaml
``cameras[0]``), or taken from tf where tf2_ros is importable (``camera_pose_source``,
nodes/camera_tf.py: a full ROS 2 install; tf2_ros is not on PyPI). A depth image stamped in
another frame than ``camera_frame`` gets one warning and is processed with the configured pose.

Frames that cannot be used (no camera info yet, wrong encoding, bad step or size, out of
order, no joint state near the image time) are dropped with one log line per kind of problem
(a frame that comes before the first camera_info waits for it, and is dropped when a newer
frame comes first);
the next good frame is processed. Dropping, not guessing, is the safe choice: without fresh
obstacles the controller holds the arm.

Frame-drop policy: perception always works on the newest frame. The image subscription keeps
up to ``IMAGE_INTAKE_DEPTH`` (10) frames; when a frame's callback runs, every frame already
waiting behind it is taken too and only the newest is worked on, the others are counted as
*superseded* (a frame also supersedes an older one still waiting for its joint state). The
joint states waiting are taken at the same time, so the newest frame finds its pose. Frames
that never reach the node (lost by the middleware, overwritten in a full queue) are counted
from gaps in the stamps against the camera period (``camera_rate``, or estimated from the
stamps). Every frame thus ends up counted exactly once: processed, superseded, dropped (with
its reason), lost, or still waiting (``nodes.frame_stats.FrameStats``).

The counts go into a statistics line (every 10 s while frames come, after 2 s without frames,
and at shutdown, so a short bag gets one too) and into ``/diagnostics``
(diagnostic_msgs/DiagnosticArray, once a second and at shutdown; one status named
``<node name>: depth frames``: OK when every frame of the last second was processed, WARN when
some were not or none came for 5 s, ERROR when frames came and none was processed).
"""
from __future__ import annotations

import sys
import time
from types import SimpleNamespace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.event_handler import SubscriptionEventCallbacks
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from mvee_avoidance import default_urdf_path
from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry.camera import CameraExtrinsics
from mvee_avoidance.core.perception.joint_history import JointHistory
from mvee_avoidance.core.geometry.kinematics import ArmModel, with_segment_radii
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.parameter_schema import ParameterError
from mvee_avoidance.core.perception.parameters import PerceptionParameters, parameter_schema
from mvee_avoidance.core.perception.segmentation import BackgroundModel
from mvee_avoidance.nodes.frame_stats import FrameStats
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.run import run_node
from mvee_avoidance.ros.qos import (SENSOR_QOS, STATE_INTAKE_QOS, STATE_QOS, image_intake_qos, take_waiting)
from mvee_avoidance.nodes.camera_tf import CameraPoseSource, tf2_ros_module
from mvee_avoidance.nodes.interface import NodeInterface, Topic
from mvee_avoidance.ros.parameters import TypedParameters, parameter_guard
from mvee_avoidance.ros.perception_output import depth_from_image, frame_messages


INTERFACE = NodeInterface(
    name='perception_node',
    summary=__doc__.split('\n\n')[0],
    topics=(
        Topic('in', 'camera/depth/image_raw', 'sensor_msgs/Image', image_intake_qos(False),
              '16UC1 (mm) or 32FC1 (m); reliable with image_reliability:=reliable; newest frame only'),
        Topic('in', 'camera/depth/camera_info', 'sensor_msgs/CameraInfo', SENSOR_QOS, 'K and the image size'),
        Topic('in', 'joint_states', 'sensor_msgs/JointState', STATE_INTAKE_QOS,
              'for the self-filter (the state nearest each image stamp)'),
        Topic('out', 'mvee/obstacles', 'visualization_msgs/MarkerArray', STATE_QOS,
              'capsules, boxes, velocities, skeleton; stamped with the image time; only while subscribed'),
        Topic('out', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS,
              'the same primitives, one record each (what controller_node reads)'),
        Topic('out', 'mvee/segment_distances', 'sensor_msgs/PointCloud2', STATE_QOS,
              'per arm segment at the image time (needs self_filter)'),
        Topic('out', 'mvee/debug_image', 'sensor_msgs/Image', SENSOR_QOS, 'rgb8, publish_debug_image:=true'),
        Topic('out', '/diagnostics', 'diagnostic_msgs/DiagnosticArray', STATE_QOS, 'frame counts, 1 Hz'),
    ),
    schema=(('perception.yaml', 'perception_node'), ('perception.yaml', 'perception')),
    defaults=lambda: simulator_camera_defaults(),
)


def simulator_camera_defaults() -> dict:
    """The camera defaults taken from the simulator's default camera (config/sim.yaml cameras[0]).

    One source for both: a standalone perception_node beside sim_node sees the scene where
    the simulator renders it. Returns ``camera_position``, ``camera_orientation`` (x, y, z, w)
    and ``camera_frame``.
    """
    from mvee_avoidance.sim.config import default_camera
    camera = default_camera()
    return {'camera_position': tuple(round(v, 6) for v in camera.position),
            'camera_orientation': tuple(round(v, 6) for v in camera.quaternion),
            'camera_frame': camera.frame_id}


#: Statistics line: at most this often while frames come (s, steady clock) ...
REPORT_PERIOD = 10.0
#: ... and once this long after the last frame (s), so a short bag or a stopped camera gets one.
QUIET_PERIOD = 2.0
#: No frame for this long (s) after frames came: the diagnostics status turns WARN.
NO_FRAMES_WARNING = 5.0


def _build(values: dict) -> SimpleNamespace:
    """Every value is valid on its own (the schema's rules); this checks how they fit together."""
    perception_names = {spec.name for spec in parameter_schema()}
    perception = PerceptionParameters.from_dict({k: v for k, v in values.items() if k in perception_names})
    node = {k: v for k, v in values.items() if k not in perception_names}
    position, orientation = camera_pose_values(node)
    extrinsics = CameraExtrinsics.from_pose(position, orientation)
    if not node['camera_frame']:
        node['camera_frame'] = simulator_camera_defaults()['camera_frame']
    node['camera_position'], node['camera_orientation'] = tuple(position.tolist()), tuple(orientation.tolist())
    return SimpleNamespace(perception=perception, extrinsics=extrinsics, **node)


def camera_pose_values(node: dict) -> tuple[np.ndarray, np.ndarray]:
    """(position, unit quaternion (x, y, z, w)) of the camera from the node's parameter values.

    ``camera_pose`` (7 values x y z qx qy qz qw, or 6 x y z roll pitch yaw) when not empty,
    else ``camera_position`` and ``camera_orientation`` (each empty = the simulator's camera);
    ``camera_pose`` together with either of the others set (to other than its default) is refused.

    Raises
    ------
    ParameterError
        A wrong number of values or a quaternion whose norm is not 1 within
        :data:`~mvee_avoidance.core.geometry.transforms.QUATERNION_NORM_TOLERANCE`.
    """
    from mvee_avoidance.core.geometry.transforms import QUATERNION_NORM_TOLERANCE, pose_from_values, unit_quaternion
    tolerance = QUATERNION_NORM_TOLERANCE
    pose = node.get('camera_pose') or ()
    if pose:
        defaults = simulator_camera_defaults()
        others = [name for name in ('camera_position', 'camera_orientation')
                  if node.get(name) and (len(node[name]) != len(defaults[name])
                                         or not np.allclose(node[name], defaults[name], rtol=0.0, atol=1e-9))]
        if others:      # two poses given: which one is meant cannot be guessed
            raise ParameterError('camera_pose', pose, 'not together with camera_position or camera_orientation',
                                 f'{" and ".join(others)} given too')
        if len(pose) not in (6, 7):
            raise ParameterError('camera_pose', pose, 'size 7 (x y z qx qy qz qw) or 6 (x y z roll pitch yaw)',
                                 f'has {len(pose)} elements')
        try:
            return pose_from_values(pose, tolerance)
        except ValueError as error:
            raise ParameterError('camera_pose', pose, f'unit quaternion (norm 1 +- {tolerance:g})',
                                 str(error)) from None
    defaults = None
    position, orientation = node['camera_position'], node['camera_orientation']
    if not position or not orientation:
        defaults = simulator_camera_defaults()
    position = position or defaults['camera_position']
    orientation = orientation or defaults['camera_orientation']
    if len(position) != 3:
        raise ParameterError('camera_position', position, 'fixed_size<>: [3]', f'has {len(position)} elements')
    if len(orientation) != 4:
        raise ParameterError('camera_orientation', orientation, 'fixed_size<>: [4]',
                             f'has {len(orientation)} elements')
    try:
        orientation = unit_quaternion(orientation, tolerance)
    except ValueError as error:
        raise ParameterError('camera_orientation', orientation, f'unit quaternion (norm 1 +- {tolerance:g})',
                             str(error)) from None
    return np.asarray(position, dtype=np.float64), orientation


class PerceptionNode(Node):
    """The perception pipeline as a ROS 2 node; see the module docstring.

    Raises :class:`~mvee_avoidance.ros.parameters.InvalidParameters` when a start-up
    parameter is invalid.
    """

    INTERFACE = INTERFACE

    def __init__(self, model: ArmModel | None = None, *, node_name: str = 'perception_node', **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(self.get_logger())
        self._params = TypedParameters(self, INTERFACE.specs(), _build, on_change=self._on_parameters)
        s = self._params.value
        if model is None:
            with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=s.urdf_path):
                model = ArmModel.from_urdf(s.urdf_path or default_urdf_path())
            with parameter_guard('one radius per skeleton segment of this arm (0 = the URDF\'s)',
                                 segment_radii=s.segment_radii):
                model = with_segment_radii(model, s.segment_radii)
        self.model = model
        self.joint_names = list(self.model.joint_names)
        self._history = JointHistory(s.perception.joint_history_size, len(self.joint_names))
        with parameter_guard('a camera pose source available here', camera_pose_source=s.camera_pose_source):
            self._camera_source = CameraPoseSource(self, s.camera_pose_source, tf2_ros_module())
        self._tf_extrinsics = None      # CameraExtrinsics from tf, when the pose comes from there
        self._intrinsics = None
        self._pipeline = None
        self._last_stamp = None
        self.last_result = None          # the latest PerceptionResult (tests, monitoring)
        self.stats = FrameStats(1.0 / s.camera_rate if s.camera_rate > 0 else None)
        self._pending = None            # (msg, stamp, depth, started) waiting for its joint state
        self._waiting_for_info = None   # (msg, started): came before any camera_info
        self._first_image_wall = None   # steady seconds of the first depth image
        self._processing_times = []
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_frame_wall = None    # steady seconds of the last frame taken
        self._last_line_wall = time.monotonic()
        self._line_mark = (0, 0)        # (received, processed) at the last statistics line
        self._status_mark = None        # FrameStats counters at the last diagnostics status
        self._hardware_id = ''
        self._obstacle_pub = self.create_publisher(MarkerArray, 'mvee/obstacles', STATE_QOS)
        self._distance_pub = self.create_publisher(PointCloud2, 'mvee/segment_distances', STATE_QOS)
        self._primitives_pub = self.create_publisher(PointCloud2, 'mvee/obstacle_primitives', STATE_QOS)
        self._debug_pub = self.create_publisher(Image, 'mvee/debug_image', SENSOR_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.create_subscription(CameraInfo, 'camera/depth/camera_info', self._on_camera_info, SENSOR_QOS)
        self._joint_sub = self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                                   STATE_INTAKE_QOS)
        events = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos)
        self._image_sub = self.create_subscription(Image, 'camera/depth/image_raw', self._on_image,
                                                   image_intake_qos(s.image_reliability == 'reliable'),
                                                   event_callbacks=events)
        self._warm_up()
        # steady clock: with use_sim_time the ROS clock stops with the bag, the reports must not
        self.create_timer(1.0, self._report, clock=self._steady)
        self.get_logger().info(f'perception_node: waiting for camera_info and depth images; camera pose from '
                               f'{self._camera_source.description}')

    # ------------------------------------------------------------------ statistics
    @property
    def frames_received(self) -> int:
        return self.stats.received

    @property
    def frames_processed(self) -> int:
        return self.stats.processed

    @property
    def frames_superseded(self) -> int:
        return self.stats.superseded

    def statistics_line(self) -> str:
        """The counts since the start and the processing times since the last line."""
        line = self.stats.summary()
        if self._processing_times:
            ms = np.asarray(self._processing_times) * 1e3
            line += (f'; last {time.monotonic() - self._last_line_wall:.1f} s: {ms.size} frames processed, '
                     f'median {np.median(ms):.1f} ms, max {ms.max():.1f} ms per frame')
        return line

    def _report(self, final: bool = False):
        """Once a second: the diagnostics; the statistics line when due (see the docstring)."""
        now = time.monotonic()
        waited = None if self._first_image_wall is None else now - self._first_image_wall
        if waited is not None and waited >= self.settings.startup_wait_timeout:
            if self._intrinsics is None:
                self.problems.report('no_camera_info', f'no camera_info on camera/depth/camera_info {waited:.0f} s '
                                     'after the first depth image; the frames wait for it (does the camera '
                                     'driver publish it? is the topic remapped like the image?)', warn=True)
            elif self.settings.self_filter and self._history.latest_stamp is None:
                self.problems.report('no_joint_state', f'no joint_states {waited:.0f} s after the first depth '
                                     'image; the self-filter needs them (remap joint_states, or '
                                     'self_filter:=false with no robot in view)', warn=True)
        mark = (self.stats.received, self.stats.processed)
        news = mark != self._line_mark
        quiet = self._last_frame_wall is None or now - self._last_frame_wall >= QUIET_PERIOD
        if final or (news and (quiet or now - self._last_line_wall >= REPORT_PERIOD)):
            self.get_logger().info(('at shutdown: ' if final else '') + self.statistics_line())
            self._processing_times = []
            self._last_line_wall = now
            self._line_mark = mark
        self._publish_diagnostics(now)

    def diagnostic_status(self, now: float | None = None) -> DiagnosticStatus:
        """The ``/diagnostics`` status of the frame stream (counts since the start)."""
        now = time.monotonic() if now is None else now
        stats = self.stats
        counters = (stats.received, stats.processed, stats.not_processed)
        before = self._status_mark or (0, 0, 0)
        received, processed, missed = (a - b for a, b in zip(counters, before))
        self._status_mark = counters
        if received and not processed:
            level, message = DiagnosticStatus.ERROR, f'{received} frames received since the last status, none processed'
        elif self._last_frame_wall is None:
            level, message = DiagnosticStatus.WARN, 'no depth frame received yet'
        elif now - self._last_frame_wall >= NO_FRAMES_WARNING:
            level, message = DiagnosticStatus.WARN, f'no depth frame for {now - self._last_frame_wall:.0f} s'
        elif missed:
            level, message = DiagnosticStatus.WARN, f'{missed} frames not processed since the last status'
        else:
            level, message = DiagnosticStatus.OK, 'every frame processed'
        values = stats.values()
        values['last frame stamp (s)'] = '' if stats.last_stamp is None else f'{stats.last_stamp:.6f}'
        if self._processing_times:
            values['processing median (ms)'] = f'{np.median(self._processing_times) * 1e3:.1f}'
        return DiagnosticStatus(level=level, name=f'{self.get_name()}: depth frames', message=message,
                                hardware_id=self._hardware_id,
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _publish_diagnostics(self, now: float) -> None:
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

    @property
    def settings(self):
        return self._params.value

    def _warm_up(self):
        """Compile (or load from numba's cache) the pipeline's kernels before the first frame."""
        from mvee_avoidance.core.geometry.camera import CameraIntrinsics
        intrinsics = CameraIntrinsics(60.0, 60.0, 40.0, 30.0, 80, 60)
        params = self.settings.perception.replace(background_frames=0, min_component_area=10)
        pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(), params)
        depth = np.full((60, 80), np.nan, dtype=np.float32)
        depth[10:50, 30:45] = 2.0
        pipeline.process(depth, 0.0, None)

    def _on_incompatible_qos(self, event):
        self.problems.report('image_qos', 'camera/depth/image_raw: the publisher\'s QoS is incompatible with '
                             f'image_reliability={self.settings.image_reliability!r} (a best-effort camera '
                             'needs best_effort); no images will arrive')

    def _on_parameters(self, settings):
        self._pipeline = None   # rebuilt with the new parameters on the next frame
        self._history = JointHistory(settings.perception.joint_history_size, len(self.joint_names))
        self.stats.period = 1.0 / settings.camera_rate if settings.camera_rate > 0 else None

    # ------------------------------------------------------------------ inputs
    def _on_camera_info(self, msg: CameraInfo):
        try:
            intrinsics = conversions.camera_info_to_intrinsics(msg)
        except ValueError as error:
            self.problems.report('camera_info', f'camera_info rejected: {error}')
            return
        self.problems.clear('camera_info', 'camera_info valid again')
        if intrinsics != self._intrinsics:
            self._intrinsics = intrinsics
            self._pipeline = None
        if self._waiting_for_info is not None:     # the frame that came before its camera_info
            frame, started = self._waiting_for_info
            self._waiting_for_info = None
            self._count_pending()
            self._handle(frame, started)

    def _on_joint_state(self, msg: JointState):
        self._add_joint_state(msg)
        self._take_joint_states()
        self._process_pending()

    def _take_joint_states(self):
        """Every joint state already waiting (the executor hands over one per wait)."""
        for msg in take_waiting(self._joint_sub):
            self._add_joint_state(msg)

    def _add_joint_state(self, msg: JointState):
        try:
            q, _ = conversions.joint_state_to_arrays(msg, self.joint_names)
            self._history.add(conversions.stamp_to_seconds(msg.header.stamp), q)
        except ValueError as error:
            if 'out of order' in str(error):
                self.problems.report('joint_order', f'joint_states: {error}; ignored', warn=True)
            else:
                self.problems.report('joint_states', f'joint_states rejected: {error}')
            return
        self.problems.clear('joint_states', 'joint_states valid again')

    def _ensure_pipeline(self) -> PerceptionPipeline:
        if self._pipeline is None:
            s = self.settings
            background = None
            if s.background_file:
                try:
                    background = BackgroundModel.load(s.background_file)
                except (OSError, ValueError) as error:
                    self.problems.report('background', f'background_file {s.background_file!r} not usable '
                                         f'({error}); learning one instead')
            # the arm's fixed parts and its keep-out zone come with the self-filter (an arm in view)
            extrinsics = self._tf_extrinsics if self._camera_source.uses_tf else s.extrinsics
            self._pipeline = PerceptionPipeline(self._intrinsics, extrinsics, s.perception, background,
                                                arm=self.model if s.self_filter else None)
        return self._pipeline

    def relearn_background(self):
        """Learn the background again from the next frames (keep the scene empty meanwhile)."""
        if self._pipeline is not None:
            self._pipeline.relearn_background()

    def _drop(self, key: str, message: str, warn: bool = False):
        """A frame not processed for a reason: counted, and logged once per kind of problem."""
        self.stats.drop(key)
        self.problems.report(key, message, warn=warn)

    def _on_image(self, msg: Image):
        started = time.perf_counter()
        # The newest frame: everything that waited behind this one is taken now, the rest
        # superseded (see the module docstring), and so are the joint states that came with them.
        frames = [msg] + take_waiting(self._image_sub)
        for frame in frames:
            self.stats.receive(conversions.stamp_to_seconds(frame.header.stamp))
        self.stats.supersede(len(frames) - 1)
        msg = frames[-1]
        self._last_frame_wall = time.monotonic()
        if self._first_image_wall is None:
            self._first_image_wall = self._last_frame_wall
        self._hardware_id = msg.header.frame_id
        self._check_frame(msg.header.frame_id)
        self._take_joint_states()
        if self._intrinsics is None:
            # A camera's first images can come before its camera_info (an ordinary start-up
            # race, not an error): the newest frame waits for it, an older one waiting is
            # counted as dropped; _report warns once if none has come after startup_wait_timeout.
            if self._waiting_for_info is not None:
                self.stats.drop('no_camera_info')
            self._waiting_for_info = (msg, started)
            self._count_pending()
            return
        self._handle(msg, started)

    def _check_frame(self, frame_id: str):
        """An image from another frame than camera_frame: one warning; it is processed all the same,
        with the configured camera pose (the pose, not the frame id, places the points)."""
        expected = self.settings.camera_frame
        self.problems.check_frame(
            'camera_frame', frame_id, expected,
            f"depth images in frame '{frame_id}', expected camera_frame '{expected}'; processed with the "
            f"configured camera pose ({expected} in {self.settings.world_frame}): check camera_pose or set "
            f"camera_frame:={frame_id}", f"depth images in frame '{expected}' again")

    def _count_pending(self):
        self.stats.pending = int(self._pending is not None) + int(self._waiting_for_info is not None)

    def _handle(self, msg: Image, started: float):
        """Check the newest frame, then process it now or once its joint state is there."""
        self.problems.clear('no_camera_info', 'camera_info received')
        stamp = conversions.stamp_to_seconds(msg.header.stamp)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            self._drop('image_order', f'depth image dropped: stamp {stamp:.4f} s is not after the '
                       f'last processed {self._last_stamp:.4f} s', warn=True)
            return
        self.problems.clear('image_order')
        s = self.settings
        try:
            depth = depth_from_image(msg, self._intrinsics, s.perception.min_depth, s.perception.max_depth)
        except ValueError as error:
            self._drop('image', f'depth image dropped: {error}')
            return
        self.problems.clear('image', 'depth images valid again')
        if self._pending is not None:       # an older frame still waiting for its joint state
            self._pending = None
            self._count_pending()
            self.stats.supersede()
        latest = self._history.latest_stamp
        if s.self_filter and latest is not None and 0.0 < stamp - latest <= s.perception.joint_state_tolerance:
            # The joint state for this image's time has not arrived yet (joint states come at
            # the control rate, images at the camera rate, on separate topics; an older latest
            # one means they stopped, which _process reports): keep the newest such frame and
            # process it when its joint state arrives (message_filters' cache), instead of
            # self-filtering with a pose that is already old.
            self._pending = (msg, stamp, depth, started)
            self._count_pending()
            return
        self._process(msg, stamp, depth, started)

    def _process_pending(self):
        if self._pending is None:
            return
        latest = self._history.latest_stamp
        msg, stamp, depth, started = self._pending
        if latest is not None and latest >= stamp:
            self._pending = None
            self._count_pending()
            self._process(msg, stamp, depth, started)

    def _process(self, msg: Image, stamp: float, depth, started: float):
        s = self.settings
        skeleton = None
        if s.self_filter:
            if self._history.latest_stamp is None:
                # no joint state yet: an ordinary start-up race (the camera came up first), not
                # an error; counted, and _report warns if it lasts startup_wait_timeout
                self.stats.drop('self_filter')
                return
            self.problems.clear('no_joint_state', 'joint_states received')
            try:
                _, q = self._history.nearest(stamp, s.perception.joint_state_tolerance)
            except ValueError as error:
                self._drop('self_filter', f'depth image dropped: no joint state for the self-filter '
                           f'near its stamp ({error})')
                return
            self.problems.clear('self_filter', 'joint states for the self-filter available again')
            skeleton = self.model.skeleton(q)
        if self._camera_source.uses_tf and not self._take_tf_pose():
            self._drop('camera_pose', f'depth image dropped: no transform {s.world_frame} -> {s.camera_frame} '
                       'on tf yet (camera_pose_source: tf); publish it, e.g. with static_transform_publisher '
                       '(mvee_camera_pose prints the numbers), or set camera_pose_source:=parameters')
            return
        pipeline = self._ensure_pipeline()
        try:
            result = pipeline.process(depth, stamp, skeleton)
        except ValueError as error:
            self._drop('pipeline', f'depth image dropped: perception failed: {error}')
            return
        except Exception as error:      # a fault in the pipeline itself: one frame lost, never the node
            self._drop('pipeline', f'depth image dropped: perception failed: {type(error).__name__}: {error}')
            return
        self._last_stamp = stamp
        self.last_result = result
        self.stats.process()
        for note in result.notes:
            self.get_logger().warn(note)
        self._publish(result, skeleton, msg.header.frame_id)
        self._processing_times.append(time.perf_counter() - started)

    # ------------------------------------------------------------------ outputs
    def _take_tf_pose(self) -> bool:
        """The camera pose from tf: False while there is none; a new one rebuilds the pipeline."""
        s = self.settings
        pose = self._camera_source.pose(s.world_frame, s.camera_frame, time.monotonic())
        if pose is None:
            return False
        extrinsics = CameraExtrinsics.from_pose(*pose)
        old = self._tf_extrinsics
        if old is None or not (np.allclose(old.translation, extrinsics.translation, atol=1e-6, rtol=0)
                               and np.allclose(old.rotation, extrinsics.rotation, atol=1e-9, rtol=0)):
            self._tf_extrinsics = extrinsics
            self._pipeline = None           # rebuilt with the new extrinsics (relearns the background)
            self.get_logger().info(f'camera pose from tf: {s.camera_frame} in {s.world_frame} at '
                                   f'{np.round(pose[0], 4).tolist()} m, quaternion {np.round(pose[1], 5).tolist()}')
        self.problems.clear('camera_pose', 'camera pose on tf found')
        return True

    def _publish(self, result, skeleton, camera_frame: str):
        # frame_messages is shared with the offline mvee_process_bag: both give the same output.
        # The MarkerArray (for RViz; no node of the package reads it) is built only while someone
        # subscribes: its ~200 markers per frame cost more CPU than the rest of the node's glue.
        markers = self._obstacle_pub.get_subscription_count() > 0
        messages = frame_messages(result, skeleton, self.settings.world_frame, markers=markers)
        if messages.obstacles is not None:
            self._obstacle_pub.publish(messages.obstacles)
        self._primitives_pub.publish(messages.primitives)
        if messages.distances is not None:
            self._distance_pub.publish(messages.distances)
        if self.settings.publish_debug_image:
            self._debug_pub.publish(self._debug_image(result, camera_frame))

    def _debug_image(self, result, camera_frame: str) -> Image:
        labels = result.segmentation.obstacle_labels() if hasattr(result.segmentation, 'obstacle_labels') \
            else (result.segmentation.labels > 0).astype(np.int32)
        rgb = np.zeros(labels.shape + (3,), dtype=np.uint8)
        rgb[labels > 0] = (60, 110, 200)
        rgb[result.skeleton_image()] = (0, 255, 80)
        msg = Image(header=conversions.header(result.stamp, camera_frame), height=rgb.shape[0],
                    width=rgb.shape[1], encoding='rgb8', is_bigendian=0, step=rgb.shape[1] * 3)
        msg.data = rgb.tobytes()
        return msg


def create_node(**kwargs) -> PerceptionNode:
    return PerceptionNode(**kwargs)


def main(args=None) -> int:
    return run_node(PerceptionNode, args)


if __name__ == '__main__':
    sys.exit(main())
