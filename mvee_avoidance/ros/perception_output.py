"""
One depth frame in, perception's messages out.

the part perception_node and the offline ``mvee_process_bag`` share, so that a bag re-processed
offline gives exactly what the node publishes live.

- :func:`depth_from_image`: a depth Image checked against the camera's size and decoded;
- :func:`frame_messages`: a :class:`~mvee_avoidance.core.perception.PerceptionResult` (and the
  arm's skeleton at the image time) -> the ``mvee/obstacles`` MarkerArray (optional: building its
  dozens of markers costs more than the rest together), the compact ``mvee/obstacle_primitives``
  and the ``mvee/segment_distances`` PointCloud2, all stamped with the image time;
- :func:`debug_image`: the ``mvee/debug_image`` of a processed frame (perception_node only);
- :class:`MessageReader`: what perception_node's ROS-free input handling
  (nodes/perception_input.py) reads from its messages.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry.camera import CameraIntrinsics
from mvee_avoidance.core.geometry import segments_vs_primitives

__all__ = ['FrameMessages', 'MessageReader', 'debug_image', 'depth_from_image', 'frame_messages',
           'segment_clearances']


def depth_from_image(msg: Image, intrinsics: CameraIntrinsics, min_depth: float,
                     max_depth: float) -> np.ndarray:
    """
    Return a depth image of the camera described by ``intrinsics`` -> depth (H, W) float32 metres.

    Readings outside [min_depth, max_depth] metres become NaN (no reading).

    Raises
    ------
    ValueError
        The image's size differs from the camera's, it cannot be decoded (encoding, step), or
        it has no valid reading at all.

    """
    if (msg.width, msg.height) != (intrinsics.width, intrinsics.height):
        raise ValueError(f'image is {msg.width}x{msg.height} but camera_info says '
                         f'{intrinsics.width}x{intrinsics.height}')
    depth = conversions.depth_image_to_array(msg, min_depth, max_depth)
    if not np.isfinite(depth).any():
        # A blinded or covered sensor shows no obstacle but proves no free space either: the
        # frame is dropped (the controller holds on stale obstacles), never published as "none".
        raise ValueError(f'no valid depth reading (every pixel is NaN, 0 or outside '
                         f'[{min_depth:g}, {max_depth:g}] m)')
    return depth


def segment_clearances(skeleton, primitives) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Every arm segment's clearance to the nearest primitive.

    Parameters
    ----------
    skeleton : kinematics.RobotSkeleton
        The arm's segments (start, end (S, 3) m; radius (S,) m) at the image time.
    primitives : PrimitiveSet
        The obstacle primitives.

    Returns
    -------
    clearance : numpy.ndarray, shape (S,)
        Metres; +inf for every segment when there is no primitive.
    robot_points, obstacle_points : numpy.ndarray, shape (S, 3)
        The closest points, metres; with no primitive both are the segment midpoints.

    """
    n = len(skeleton.radius)
    robot = 0.5 * (skeleton.start + skeleton.end)
    if not len(primitives):
        return np.full(n, np.inf), robot, robot.copy()
    found = segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius, primitives)
    clearance, index = found.minimum()
    rows = np.arange(n)
    return clearance, found.robot_point[rows, index], found.obstacle_point[rows, index]


@dataclass(frozen=True)
class FrameMessages:
    """
    What perception publishes for one frame.

    Attributes
    ----------
    obstacles : visualization_msgs.msg.MarkerArray or None
        ``mvee/obstacles``; None when it was not asked for (``markers=False``).
    primitives : sensor_msgs.msg.PointCloud2
        ``mvee/obstacle_primitives``: the same primitives and velocities, compact (what the
        controller reads).
    distances : sensor_msgs.msg.PointCloud2 or None
        ``mvee/segment_distances``; None without the arm's skeleton (self-filter off).
    clearance : numpy.ndarray, shape (S,), or None
        The clearances in ``distances``, metres (float64, before the float32 encoding).

    """

    obstacles: MarkerArray | None
    distances: PointCloud2 | None
    clearance: np.ndarray | None
    primitives: PointCloud2 | None = None


def frame_messages(result, skeleton, world_frame: str, markers: bool = True) -> FrameMessages:
    """
    Return the messages of one processed frame, stamped with the image time ``result.stamp``.

    Parameters
    ----------
    result : core.perception.PerceptionResult
        The frame's perception result.
    skeleton : kinematics.RobotSkeleton or None
        The arm at the image time (what the self-filter used); None: no distances.
    world_frame : str
        frame_id of the messages (the arm base frame).
    markers : bool
        Build the ``mvee/obstacles`` MarkerArray (False: ``obstacles`` is None; perception_node
        skips it while nobody subscribes to that topic).

    """
    ids = [int(i) for i in result.obstacle_ids]
    velocities = {k: v for k, v in zip(ids, result.velocities)}
    centroids = {k: c for k, c in zip(ids, result.centroids)}
    # While the background is learned perception says so instead of sending an empty world.
    not_ready = 0 if result.background_ready else 1
    obstacles = None
    if markers:
        obstacles = conversions.primitives_to_marker_array(result.primitives, result.stamp,
                                                           world_frame,
                                                           velocities, centroids,
                                                           result.skeleton_segments, not_ready)
    per_primitive = np.array(
        [velocities.get(int(k), np.zeros(3)) for k in result.primitives.obstacle_id])
    compact = conversions.primitives_cloud_message(result.primitives, per_primitive.reshape(-1, 3),
                                                   result.stamp, world_frame, not_ready)
    if skeleton is None:
        return FrameMessages(obstacles, None, None, compact)
    clearance, robot, obstacle = segment_clearances(skeleton, result.primitives)
    distances = conversions.segment_distances_message(clearance, robot, obstacle, result.stamp,
                                                      world_frame)
    return FrameMessages(obstacles, distances, clearance, compact)


def debug_image(result, camera_frame: str) -> Image:
    """
    ``mvee/debug_image`` of one processed frame.

    rgb8 (H, W), obstacle pixels blue, skeleton pixels green, stamped with the image time in
    ``camera_frame``.
    """
    labels = result.segmentation.obstacle_labels() \
        if hasattr(result.segmentation, 'obstacle_labels') \
        else (result.segmentation.labels > 0).astype(np.int32)
    rgb = np.zeros(labels.shape + (3,), dtype=np.uint8)
    rgb[labels > 0] = (60, 110, 200)
    rgb[result.skeleton_image()] = (0, 255, 80)
    msg = Image(header=conversions.header(result.stamp, camera_frame), height=rgb.shape[0],
                width=rgb.shape[1], encoding='rgb8', is_bigendian=0, step=rgb.shape[1] * 3)
    msg.data = rgb.tobytes()
    return msg


class MessageReader:
    """
    What perception reads from its ROS messages (nodes.perception_input.PerceptionInput's reader).

    each raises ValueError on a message it cannot use.
    """

    @staticmethod
    def stamp(msg) -> float:
        """header.stamp, seconds."""
        return conversions.stamp_to_seconds(msg.header.stamp)

    @staticmethod
    def frame_id(msg) -> str:
        return msg.header.frame_id

    @staticmethod
    def intrinsics(msg) -> CameraIntrinsics:
        """sensor_msgs/CameraInfo -> CameraIntrinsics."""
        return conversions.camera_info_to_intrinsics(msg)

    @staticmethod
    def joint_positions(msg, names) -> np.ndarray:
        """sensor_msgs/JointState -> positions (len(names),) radians, in the order of ``names``."""
        return conversions.joint_state_to_arrays(msg, names)[0]

    depth = staticmethod(depth_from_image)
