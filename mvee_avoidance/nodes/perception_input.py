"""
perception_node's inputs without ROS.

camera_info, joint states and depth images checked, synchronised and run through the pipeline;
every problem logged once, every frame counted.

Messages are opaque here: a *reader* passed in reads what is needed from them (stamp, frame
id, intrinsics, joint positions, depth; ``perception_output.MessageReader`` for ROS messages),
so this module imports no rclpy and is driven in tests with plain objects. Which frame is worked
on and when is :class:`~mvee_avoidance.core.perception.frame_sync.FrameSync`'s policy; the
pipeline comes from :class:`~mvee_avoidance.nodes.pipeline_cache.PipelineCache`.

Frames that cannot be used are dropped and the next good frame is processed (dropping, not
guessing, is the safe choice: without fresh obstacles the controller holds the arm); each is
counted by reason, with one log line per kind of problem while it lasts (the ProblemLog passed
in): ``image`` (wrong encoding, bad step or size, no valid reading), ``image_order`` (stamp
not after the last processed), ``self_filter`` (no joint state near the stamp; silently while
none has come yet: a start-up race), ``camera_pose`` (the pose from tf not there yet),
``pipeline`` (perception failed on it), and ``no_camera_info`` (a frame before the first
camera_info replaced by a newer one, silently; :meth:`PerceptionInput.check_startup` warns
once when camera_info or the first joint state is still missing after startup_wait_timeout). A
camera_info
or joint state that is not usable is logged (``camera_info``, ``joint_states``,
``joint_order``) and ignored. A depth image stamped in another frame than ``camera_frame`` gets
one warning and is processed with the configured pose (the pose, not the frame id, places the
points).
"""
from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import numpy as np

from mvee_avoidance.core.perception import (FrameSync, JointHistory, JointStateOutOfOrder,
                                            PerceptionPipeline)
from mvee_avoidance.nodes.pipeline_cache import PipelineCache

__all__ = ['PerceptionInput', 'Processed']


class Processed(NamedTuple):
    """A frame that went through the pipeline, to publish."""

    result: Any          # core.perception.PerceptionResult
    skeleton: Any        # kinematics.RobotSkeleton at the image time, or None (no self-filter)
    frame_id: str        # the image's frame id
    started: float       # perf_counter seconds when the frame's callback started


class PerceptionInput:
    """
    The checks and the bookkeeping between perception_node's subscriptions and the pipeline.

    Parameters
    ----------
    settings : SimpleNamespace
        The node's settings (``nodes.perception_settings.build_settings``); new ones with
        :meth:`configure`.
    model : ArmModel
        The arm (its joint names; its skeleton for the self-filter).
    problems : ProblemLog-like
        ``report(key, message, warn=False)``, ``clear(key, message=None)``,
        ``check_frame(key, frame_id, expected, mismatch, again)``.
    stats : FrameStats
        What became of every frame.
    reader : MessageReader-like
        ``stamp(msg)`` seconds, ``frame_id(msg)``, ``intrinsics(msg)`` CameraIntrinsics,
        ``joint_positions(msg, names)`` (n_joints,) radians, ``depth(msg, intrinsics, min_depth,
        max_depth)`` (H, W) float32 metres; each raises ValueError on a bad message.
    camera_source : CameraPoseSource-like
        ``uses_tf``; ``pose(world_frame, camera_frame, now)`` -> (position (3,) m, quaternion
        (x, y, z, w)) or None while tf has none.
    info : callable
        Logs an informational line (the camera pose found on tf).

    """

    def __init__(self, settings, model, problems, stats, reader, camera_source,
                 info: Callable[[str], None]):
        self.model = model
        self.joint_names = list(model.joint_names)
        self.problems, self.stats, self.reader = problems, stats, reader
        self.camera_source, self.info = camera_source, info
        self.intrinsics = None              # CameraIntrinsics of the last valid camera_info
        self.pipelines = PipelineCache(model, problems)
        self.sync = FrameSync(self._history(settings), stats, settings.self_filter,
                              settings.perception.joint_state_tolerance)
        self.settings = settings

    def _history(self, settings) -> JointHistory:
        return JointHistory(settings.perception.joint_history_size, len(self.joint_names))

    def configure(self, settings) -> None:
        """
        Return new settings.

        the pipeline is built again on the next frame, the joint states forgotten.
        """
        self.pipelines.invalidate()
        self.sync.configure(self._history(settings), settings.self_filter,
                            settings.perception.joint_state_tolerance)
        self.stats.period = 1.0 / settings.camera_rate if settings.camera_rate > 0 else None
        self.settings = settings

    def pipeline(self) -> PerceptionPipeline:
        """Return the pipeline for the current camera and settings (built now if needed)."""
        return self.pipelines.get(self.intrinsics, self.settings, self.camera_source.uses_tf)

    # ------------------------------------------------------------------ inputs
    def camera_info(self, msg) -> Processed | None:
        """
        Return a camera_info.

        the frame that waited for the first one, processed (None: none, or dropped).
        """
        try:
            intrinsics = self.reader.intrinsics(msg)
        except ValueError as error:
            self.problems.report('camera_info', f'camera_info rejected: {error}')
            return None
        self.problems.clear('camera_info', 'camera_info valid again')
        if intrinsics != self.intrinsics:
            self.intrinsics = intrinsics
            self.pipelines.invalidate()
        waiting = self.sync.camera_info_arrived()
        return None if waiting is None else self._check(*waiting)

    def joint_states(self, msgs) -> None:
        """Joint states (oldest first) into the history; one that is not usable is ignored."""
        for msg in msgs:
            try:
                q = self.reader.joint_positions(msg, self.joint_names)
                self.sync.add_joint_state(self.reader.stamp(msg), q)
            except JointStateOutOfOrder as error:
                self.problems.report('joint_order', f'joint_states: {error}; ignored', warn=True)
            except ValueError as error:
                self.problems.report('joint_states', f'joint_states rejected: {error}')
            else:
                self.problems.clear('joint_states', 'joint_states valid again')

    def released(self) -> Processed | None:
        """Return the waiting frame, processed once its joint state has come (else None)."""
        ready = self.sync.release()
        return None if ready is None else self._process(*ready)

    def take(self, msgs: list):
        """
        Take depth images that arrived together (oldest first) and return the newest.

        Every one is counted; the newest is the one worked on (:meth:`image`), the others are
        superseded.
        """
        self.sync.receive([self.reader.stamp(msg) for msg in msgs])
        frame_id, s = self.reader.frame_id(msgs[-1]), self.settings
        self.problems.check_frame(
            'camera_frame', frame_id, s.camera_frame,
            f"depth images in frame '{frame_id}', expected camera_frame '{s.camera_frame}'; "
            "processed with the "
            f"configured camera pose ({s.camera_frame} in {s.world_frame}): check camera_pose or "
            "set "
            f"camera_frame:={frame_id}", f"depth images in frame '{s.camera_frame}' again")
        return msgs[-1]

    def image(self, msg, started: float) -> Processed | None:
        """
        Process the newest depth image now (``started``: perf_counter s of its callback).

        Returns the processed frame, or None (dropped, or waiting for the first camera_info or
        for its joint state).
        """
        if self.intrinsics is None:  # an ordinary start-up race: check_startup warns if it lasts
            self.sync.wait_for_camera_info((msg, started))
            return None
        return self._check(msg, started)

    def check_startup(self, waited: float | None) -> None:
        """
        Warn once when a start-up input has not come after startup_wait_timeout.

        One warning when, ``waited`` s (None: no image yet) after the first depth image, the
        first camera_info or (with the self-filter) joint state has not come after
        startup_wait_timeout.
        """
        s = self.settings
        if waited is None or waited < s.startup_wait_timeout:
            return
        if self.intrinsics is None:
            self.problems.report('no_camera_info',
                                 f'no camera_info on camera/depth/camera_info {waited:.0f} s '
                                 'after the first depth image; the frames wait for it (does the '
                                 'camera '
                                 'driver publish it? is the topic remapped like the image?)',
                                 warn=True)
        elif s.self_filter and not self.sync.has_joint_state:
            self.problems.report('no_joint_state',
                                 f'no joint_states {waited:.0f} s after the first depth '
                                 'image; the self-filter needs them (remap joint_states, or '
                                 'self_filter:=false with no robot in view)', warn=True)

    # ------------------------------------------------------------------ one frame
    def _drop(self, key: str, message: str, warn: bool = False) -> None:
        """Drop a frame for a reason: counted, and logged once per kind of problem."""
        self.stats.drop(key)
        self.problems.report(key, message, warn=warn)

    def _check(self, msg, started: float) -> Processed | None:
        """Check the newest frame, then process it now or once its joint state is there."""
        self.problems.clear('no_camera_info', 'camera_info received')
        stamp = self.reader.stamp(msg)
        if self.sync.stale(stamp):
            self._drop('image_order', f'depth image dropped: stamp {stamp:.4f} s is not after the '
                       f'last processed {self.sync.last_stamp:.4f} s', warn=True)
            return None
        self.problems.clear('image_order')
        p = self.settings.perception
        try:
            depth = self.reader.depth(msg, self.intrinsics, p.min_depth, p.max_depth)
        except ValueError as error:
            self._drop('image', f'depth image dropped: {error}')
            return None
        self.problems.clear('image', 'depth images valid again')
        ready = self.sync.offer((msg, stamp, depth, started), stamp)
        return None if ready is None else self._process(*ready)

    def _process(self, msg, stamp: float, depth, started: float) -> Processed | None:
        s = self.settings
        skeleton = None
        if s.self_filter:
            if not self.sync.has_joint_state:
                # no joint state yet: an ordinary start-up race (the camera came up first), not
                # an error; counted, and check_startup warns if it lasts startup_wait_timeout
                self.stats.drop('self_filter')
                return None
            self.problems.clear('no_joint_state', 'joint_states received')
            try:
                q = self.sync.joint_state_at(stamp)
            except ValueError as error:
                self._drop('self_filter',
                           f'depth image dropped: no joint state for the self-filter '
                           f'near its stamp ({error})')
                return None
            self.problems.clear('self_filter', 'joint states for the self-filter available again')
            skeleton = self.model.skeleton(q)
        if self.camera_source.uses_tf and not self._take_tf_pose():
            self._drop('camera_pose',
                       f'depth image dropped: no transform {s.world_frame} -> {s.camera_frame} '
                       'on tf yet (camera_pose_source: tf); publish it, e.g. with '
                       'static_transform_publisher (mvee_camera_pose prints the numbers), or set '
                       'camera_pose_source:=parameters')
            return None
        pipeline = self.pipeline()
        try:
            result = pipeline.process(depth, stamp, skeleton)
        except ValueError as error:
            self._drop('pipeline', f'depth image dropped: perception failed: {error}')
            return None
        # a fault in the pipeline itself: one frame lost, never the node
        except Exception as error:
            self._drop('pipeline',
                       f'depth image dropped: perception failed: {type(error).__name__}: {error}')
            return None
        self.sync.processed(stamp)
        return Processed(result, skeleton, self.reader.frame_id(msg), started)

    def _take_tf_pose(self) -> bool:
        """
        Return the camera pose from tf.

        False while there is none; a new one rebuilds the pipeline.
        """
        s = self.settings
        pose = self.camera_source.pose(s.world_frame, s.camera_frame, time.monotonic())
        if pose is None:
            return False
        if self.pipelines.use_tf_pose(*pose):
            self.info(f'camera pose from tf: {s.camera_frame} in {s.world_frame} at '
                      f'{np.round(pose[0], 4).tolist()} m, quaternion '
                      f'{np.round(pose[1], 5).tolist()}')
        self.problems.clear('camera_pose', 'camera pose on tf found')
        return True
