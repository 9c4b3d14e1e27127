"""
Where perception_node takes the camera pose from: its parameters, or /tf_static through tf2_ros.

``camera_pose_source`` (perception_node parameter):

- ``parameters``: ``camera_pose`` / ``camera_position`` + ``camera_orientation`` (or the
  simulator's camera), never /tf.
- ``tf``: the transform ``world_frame`` -> ``camera_frame`` from tf2_ros (a full ROS install, where
  e.g. robot_state_publisher or static_transform_publisher puts the camera on /tf_static). Until
  it is there, frames are dropped (one log line): processing with a guessed pose would misplace
  every obstacle. Without tf2_ros the node refuses to start (exit code 2).
- ``auto`` (default): ``tf`` where tf2_ros is importable, ``parameters`` where it is not (the
  pip-only install this package is tested with: tf2_ros is not on PyPI).

The pose found is looked up again once a second, so a corrected static transform is taken up;
a change rebuilds the perception pipeline with the new extrinsics.
"""
from __future__ import annotations

import importlib

import numpy as np

__all__ = ['CameraPoseSource', 'tf2_ros_module']

#: How often (s) a pose taken from tf is looked up again.
LOOKUP_PERIOD = 1.0


def tf2_ros_module():
    """Return the tf2_ros module, or None where it is not importable (the pip install)."""
    try:
        return importlib.import_module('tf2_ros')
    except ImportError:
        return None


class CameraPoseSource:
    """
    The camera pose for a node: from tf2_ros (world_frame -> camera_frame) or fixed.

    Parameters
    ----------
    node : rclpy.node.Node
        The node the tf listener subscribes with.
    mode : str
        'auto', 'tf' or 'parameters' (see the module docstring).
    tf2_ros : module or None
        tf2_ros, or None where it is not importable (:func:`tf2_ros_module`).

    Raises
    ------
    ValueError
        ``mode`` 'tf' without tf2_ros.

    """

    def __init__(self, node, mode: str, tf2_ros):
        if mode == 'tf' and tf2_ros is None:
            raise ValueError("camera_pose_source 'tf' needs tf2_ros (a full ROS 2 install); it is "
                             "not importable "
                             "here: give camera_pose instead, or camera_pose_source:=parameters")
        self.uses_tf = mode == 'tf' or (mode == 'auto' and tf2_ros is not None)
        self._tf2_ros = tf2_ros
        self._buffer = self._listener = None
        if self.uses_tf:
            self._buffer = tf2_ros.Buffer()
            self._listener = tf2_ros.TransformListener(self._buffer, node)
        self._pose = None
        self._looked_up = None

    @property
    def description(self) -> str:
        return 'tf (tf2_ros)' if self.uses_tf else 'parameters'

    def pose(self, world_frame: str, camera_frame: str, now: float):
        """
        Return the pose of camera_frame in world_frame from tf, or None while tf has none.

        (position (3,), quaternion (x, y, z, w)) of camera_frame in world_frame from tf, or None
        while tf has no such transform; looked up at most every LOOKUP_PERIOD s once found.
        ``now`` is a monotonic time in seconds. Only for ``uses_tf``.
        """
        if self._pose is not None and now - self._looked_up < LOOKUP_PERIOD:
            return self._pose
        try:
            import rclpy.time
            stamped = self._buffer.lookup_transform(world_frame, camera_frame, rclpy.time.Time())
        except (self._tf2_ros.LookupException, self._tf2_ros.ConnectivityException,
                self._tf2_ros.ExtrapolationException):
            return self._pose
        t, r = stamped.transform.translation, stamped.transform.rotation
        position = np.array([t.x, t.y, t.z], dtype=np.float64)
        quaternion = np.array([r.x, r.y, r.z, r.w], dtype=np.float64)
        norm = float(np.linalg.norm(quaternion))
        if not (np.isfinite(position).all() and np.isfinite(quaternion).all()
                and abs(norm - 1.0) < 0.01):
            return self._pose
        self._pose, self._looked_up = (position, quaternion / norm), now
        return self._pose

    def close(self):
        if self._listener is not None and hasattr(self._listener, 'unregister'):
            self._listener.unregister()
        self._listener = None
