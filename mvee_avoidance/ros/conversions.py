"""
ROS 2 messages <-> numpy: the only module that knows both.

Nodes call these functions; the core never sees a message. Every parser raises ValueError with a
message that says what is wrong, so a node can log it once and carry on.

Topic encodings (also documented in the README):

- ``mvee/obstacles`` (visualization_msgs/MarkerArray): a DELETEALL marker, then per obstacle k
  the namespaces ``obstacle_<k>/capsule`` (CYLINDER: pose at the capsule's midpoint, z along
  its axis, scale (2r, 2r, length)), ``obstacle_<k>/cap`` (the two end SPHEREs, display only),
  ``obstacle_<k>/box`` (CUBE: pose and full extents) and ``obstacle_<k>/velocity`` (ARROW from
  the obstacle's centroid to centroid + velocity x 1 s), and ``skeleton`` (LINE_LIST).
- ``mvee/segment_distances`` (sensor_msgs/PointCloud2): one point per robot segment; x, y, z
  the control point on the segment axis, ox, oy, oz the closest obstacle point, ``clearance``
  in metres (+inf with no obstacle), ``segment`` the segment index.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from mvee_avoidance.core.geometry.camera import CameraIntrinsics, decode_depth, encode_depth
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.geometry.transforms import (matrix_to_quaternion, quaternion_to_matrix,
                                                     quaternions_to_matrices)

# ---------------------------------------------------------------------------- stamps


def stamp_to_seconds(stamp) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_stamp(seconds: float) -> Time:
    """Seconds (float, >= 0) -> builtin_interfaces/Time."""
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f'stamp must be finite and >= 0, got {seconds}')
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def header(seconds: float, frame_id: str) -> Header:
    return Header(stamp=seconds_to_stamp(seconds), frame_id=frame_id)

# ---------------------------------------------------------------------------- images


def depth_image_to_array(msg: Image, min_depth: float = 0.0,
                         max_depth: float = math.inf) -> np.ndarray:
    """
    Decode a depth image message.

    sensor_msgs/Image (16UC1 mm or 32FC1 m) -> depth (height, width) float32 metres, NaN = none.
    """
    return decode_depth(bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray, memoryview))
                        else msg.data, msg.width, msg.height, msg.step, msg.encoding,
                        bool(msg.is_bigendian), min_depth, max_depth)


def array_to_depth_image(depth_m, encoding: str, seconds: float, frame_id: str) -> Image:
    """Depth (height, width) metres (NaN = none) -> sensor_msgs/Image in ``encoding``."""
    data, step = encode_depth(depth_m, encoding)
    depth = np.asarray(depth_m)
    msg = Image(header=header(seconds, frame_id), height=int(depth.shape[0]),
                width=int(depth.shape[1]), encoding=encoding, is_bigendian=0, step=step)
    msg.data = data
    return msg


#: The depth encodings a camera may publish already encoded: their little-endian pixel types.
_DEPTH_PIXEL_TYPES = {'16UC1': np.dtype('<u2'), '32FC1': np.dtype('<f4')}


def encoded_depth_image(pixels, encoding: str, seconds: float, frame_id: str) -> Image:
    """
    Depth already in the encoding's units -> sensor_msgs/Image, every pixel written as it is.

    For a camera that quantises itself (the simulated Kinect's ``depth_mm`` and ``depth_m``),
    so nothing is rounded twice; :func:`array_to_depth_image` encodes from metres instead.

    Parameters
    ----------
    pixels : array_like, shape (height, width)
        16UC1: millimetres (0 = no reading), cast to little-endian uint16; 32FC1: metres
        (NaN = no reading), cast to little-endian float32.
    encoding : str
        '16UC1' or '32FC1'.
    seconds : float
        header.stamp, seconds.
    frame_id : str
        The image's frame id.

    """
    dtype = _DEPTH_PIXEL_TYPES.get(encoding)
    if dtype is None:
        raise ValueError(f'unsupported depth encoding {encoding!r} (one of '
                         f'{sorted(_DEPTH_PIXEL_TYPES)})')
    pixels = np.asarray(pixels)
    if pixels.ndim != 2:
        raise ValueError(f'depth image must be 2-D, got shape {pixels.shape}')
    height, width = int(pixels.shape[0]), int(pixels.shape[1])
    msg = Image(header=header(seconds, frame_id), height=height, width=width, encoding=encoding,
                is_bigendian=0, step=width * dtype.itemsize)
    msg.data = np.ascontiguousarray(pixels, dtype=dtype).tobytes()    # no copy before tobytes' own
    return msg


def camera_info_message(intrinsics: CameraIntrinsics, seconds: float, frame_id: str) -> CameraInfo:
    """Convert CameraIntrinsics to a CameraInfo message (no distortion, plumb_bob, P = [K | 0])."""
    k = intrinsics.matrix
    msg = CameraInfo(header=header(seconds, frame_id), width=intrinsics.width,
                     height=intrinsics.height, distortion_model='plumb_bob')
    msg.d = [0.0] * 5
    msg.k = k.ravel().tolist()
    msg.r = np.eye(3).ravel().tolist()
    msg.p = np.hstack([k, np.zeros((3, 1))]).ravel().tolist()
    return msg


def camera_info_to_intrinsics(msg: CameraInfo) -> CameraIntrinsics:
    """sensor_msgs/CameraInfo -> CameraIntrinsics; an unset (all-zero) K is rejected."""
    k = np.asarray(msg.k, dtype=np.float64)
    if k.size != 9 or not np.any(k):
        raise ValueError('camera_info has no intrinsics (K is empty or all zero)')
    return CameraIntrinsics.from_matrix(k, msg.width, msg.height)

# ---------------------------------------------------------------------------- joints


def joint_state_message(names, positions, velocities=None, seconds: float = 0.0) -> JointState:
    msg = JointState(header=header(seconds, ''))
    msg.name = list(names)
    msg.position = np.asarray(positions, dtype=np.float64).tolist()
    if velocities is not None:
        msg.velocity = np.asarray(velocities, dtype=np.float64).tolist()
    return msg


def joint_state_to_arrays(msg: JointState, joint_names) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Reorder a JointState into ``joint_names`` order.

    Returns
    -------
    positions : numpy.ndarray, shape (n,), radians
    velocities : numpy.ndarray, shape (n,), rad/s, or None when the message has none

    """
    names = list(msg.name)
    if len(msg.position) != len(names):
        raise ValueError(f'joint_states has {len(names)} names but {len(msg.position)} positions')
    index = {name: i for i, name in enumerate(names)}
    missing = [name for name in joint_names if name not in index]
    if missing:
        raise ValueError(f'joint_states lacks joints {missing} (has {names})')
    order = [index[name] for name in joint_names]
    positions = np.asarray(msg.position, dtype=np.float64)[order]
    if not np.all(np.isfinite(positions)):
        raise ValueError('joint_states has non-finite positions')
    velocities = None
    if len(msg.velocity) == len(names):
        velocities = np.asarray(msg.velocity, dtype=np.float64)[order]
        if not np.all(np.isfinite(velocities)):
            velocities = None
    return positions, velocities


def joint_command_message(positions) -> Float64MultiArray:
    """Joint position command (forward position controller convention)."""
    positions = np.asarray(positions, dtype=np.float64)
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label='joint', size=int(positions.size), stride=int(positions.size))]
    msg.data = positions.tolist()
    return msg


def joint_trajectory_message(joint_names, positions, time_from_start: float,
                             stamp: float) -> JointTrajectory:
    """
    Return a joint position command as a one-point trajectory_msgs/JointTrajectory.

    Parameters
    ----------
    joint_names : sequence of str
        One per position, in the same order.
    positions : array_like, shape (n,)
        Radians.
    time_from_start : float
        When the point is to be reached, seconds after ``stamp`` (> 0).
    stamp : float
        header.stamp, seconds; 0 = "start on arrival" for a joint_trajectory_controller.

    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1)
    if len(joint_names) != positions.size:
        raise ValueError(f'{len(joint_names)} joint names for {positions.size} positions')
    nanoseconds = int(round(time_from_start * 1e9))
    if not nanoseconds > 0:
        raise ValueError(f'time_from_start must be > 0, got {time_from_start}')
    point = JointTrajectoryPoint(positions=positions.tolist(),
                                 time_from_start=Duration(sec=nanoseconds // 1_000_000_000,
                                                          nanosec=nanoseconds % 1_000_000_000))
    return JointTrajectory(header=header(stamp, ''), joint_names=list(joint_names), points=[point])


def joint_command_to_array(msg: Float64MultiArray, n_joints: int) -> np.ndarray:
    data = np.asarray(msg.data, dtype=np.float64)
    if data.shape != (n_joints,):
        raise ValueError(f'joint command has {data.size} values, expected {n_joints}')
    if not np.all(np.isfinite(data)):
        raise ValueError(f'joint command has non-finite values: {data.tolist()}')
    return data

# ---------------------------------------------------------------------------- goal


def pose_stamped_to_position(msg) -> np.ndarray:
    """geometry_msgs/PoseStamped -> goal position (3,) metres; non-finite rejected."""
    p = msg.pose.position
    position = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(position)):
        raise ValueError(f'goal position must be finite, got {position.tolist()}')
    return position

# ---------------------------------------------------------------------------- obstacles


def _pose(position, rotation) -> Pose:
    q = matrix_to_quaternion(rotation)
    return Pose(position=Point(x=float(position[0]), y=float(position[1]), z=float(position[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _axis_rotation(direction) -> np.ndarray:
    """Return a rotation whose z column is ``direction`` (unit), any x, y."""
    z = np.asarray(direction, dtype=np.float64)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


_CAPSULE_COLOUR = (0.1, 0.6, 1.0, 0.6)
_HIDDEN_COLOUR = (0.6, 0.6, 0.6, 0.25)   # occlusion-shadow capsules: assumed, not seen
_BOX_COLOUR = (1.0, 0.8, 0.1, 0.25)


def _marker(hdr: Header, ns: str, marker_id: int, marker_type: int, colour) -> Marker:
    m = Marker(header=hdr, ns=ns, id=int(marker_id), type=marker_type, action=Marker.ADD)
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in colour)
    m.pose.orientation.w = 1.0
    return m


def primitives_to_marker_array(primitives: PrimitiveSet, seconds: float, frame_id: str,
                               velocities: dict | None = None, centroids: dict | None = None,
                               skeleton_lines=None, not_ready: int = 0) -> MarkerArray:
    """
    Obstacle primitives -> visualization_msgs/MarkerArray (encoding in the module docstring).

    Parameters
    ----------
    primitives : PrimitiveSet
        The obstacle primitives.
    seconds : float
        Stamp (the image time), seconds.
    frame_id : str
        The world (arm base) frame.
    velocities, centroids : dict int -> (3,), optional
        Per obstacle id: velocity (m/s) and centroid (m) for the velocity arrows.
    skeleton_lines : numpy.ndarray, shape (L, 2, 3), optional
        3-D skeleton line segments for display.
    not_ready : int
        A :data:`NOT_READY_REASONS` code when perception cannot vouch for free space (a
        ``perception_status`` TEXT_VIEW_FACING marker says why, id = the code); 0 otherwise.

    """
    hdr = header(seconds, frame_id)
    out = MarkerArray()
    clear = Marker(header=hdr, action=Marker.DELETEALL)
    out.markers.append(clear)
    if not_ready:
        status = _marker(hdr, _STATUS_NS, int(not_ready), Marker.TEXT_VIEW_FACING,
                         (1.0, 0.6, 0.0, 1.0))
        reason = NOT_READY_REASONS.get(int(not_ready), 'unknown reason')
        status.text = f'perception not ready: {reason}'
        status.scale.z = 0.1
        out.markers.append(status)
    n_capsules = primitives.capsule_a.shape[0]
    for i in range(n_capsules):
        k = int(primitives.obstacle_id[i])
        a, b, r = primitives.capsule_a[i], primitives.capsule_b[i], float(
            primitives.capsule_radius[i])
        axis = b - a
        length = float(np.linalg.norm(axis))
        rotation = _axis_rotation(axis / length) if length > 1e-12 else np.eye(3)
        hidden = bool(primitives.capsule_assumed[i])
        kind = 'hidden' if hidden else 'capsule'
        m = _marker(hdr, f'obstacle_{k}/{kind}', i, Marker.CYLINDER,
                    _HIDDEN_COLOUR if hidden else _CAPSULE_COLOUR)
        m.pose = _pose(0.5 * (a + b), rotation)
        m.scale = Vector3(x=2 * r, y=2 * r, z=length)
        out.markers.append(m)
        for j, end in enumerate((a, b)):
            cap = _marker(hdr, f'obstacle_{k}/{"hidden_cap" if hidden else "cap"}', 2 * i + j,
                          Marker.SPHERE, _HIDDEN_COLOUR if hidden else _CAPSULE_COLOUR)
            cap.pose.position = Point(x=float(end[0]), y=float(end[1]), z=float(end[2]))
            cap.scale = Vector3(x=2 * r, y=2 * r, z=2 * r)
            out.markers.append(cap)
    for j in range(primitives.box_center.shape[0]):
        k = int(primitives.obstacle_id[n_capsules + j])
        m = _marker(hdr, f'obstacle_{k}/box', j, Marker.CUBE, _BOX_COLOUR)
        m.pose = _pose(primitives.box_center[j], primitives.box_rotation[j])
        h = primitives.box_half_extents[j]
        m.scale = Vector3(x=2 * float(h[0]), y=2 * float(h[1]), z=2 * float(h[2]))
        if np.isfinite(primitives.box_margin[j]):
            m.text = f'box_margin={float(primitives.box_margin[j]):.6g}'
        out.markers.append(m)
    for k, velocity in (velocities or {}).items():
        if centroids is None or k not in centroids:
            continue
        m = _marker(hdr, f'obstacle_{k}/velocity', 0, Marker.ARROW, (1.0, 0.2, 0.2, 1.0))
        start = np.asarray(centroids[k], dtype=np.float64)
        end = start + np.asarray(velocity, dtype=np.float64)
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in (start, end)]
        m.scale = Vector3(x=0.01, y=0.02, z=0.03)
        out.markers.append(m)
    if skeleton_lines is not None and len(skeleton_lines):
        m = _marker(hdr, 'skeleton', 0, Marker.LINE_LIST, (0.0, 1.0, 0.3, 1.0))
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                    for p in np.asarray(skeleton_lines, dtype=np.float64).reshape(-1, 3)]
        m.scale.x = 0.01
        out.markers.append(m)
    return out


@dataclass(frozen=True)
class ParsedObstacles:
    """
    What ``marker_array_to_primitives`` recovers from an ``mvee/obstacles`` message.

    Attributes
    ----------
    primitives : PrimitiveSet
    velocity : numpy.ndarray, shape (P, 3)
        Each primitive's velocity (its obstacle's), m/s; zero where none was sent.
    stamp : float
        Seconds (the image time); NaN when the message had no markers to stamp it.
    errors : list of str
        One line per marker that was malformed and ignored.
    not_ready : str or None
        Perception's reason for not vouching for free space in this frame (e.g. it is still
        learning its background): the primitives are then no world model and the controller
        holds. None for an ordinary frame.

    """

    primitives: PrimitiveSet
    velocity: np.ndarray
    stamp: float
    errors: list
    not_ready: str | None = None


#: Why perception cannot vouch for free space, by code (the status record / marker).
NOT_READY_REASONS = {1: 'learning the background'}
_STATUS_NS = 'perception_status'


def _obstacle_id(ns: str) -> tuple[int, str] | None:
    if not ns.startswith('obstacle_') or '/' not in ns:
        return None
    head, kind = ns.split('/', 1)
    try:
        return int(head[len('obstacle_'):]), kind
    except ValueError:
        return None


def _marker_pose(m: Marker) -> tuple[np.ndarray, np.ndarray]:
    p, q = m.pose.position, m.pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(position)):
        raise ValueError('non-finite position')
    return position, quaternion_to_matrix([q.x, q.y, q.z, q.w])


def marker_array_to_primitives(msg: MarkerArray) -> ParsedObstacles:
    """``mvee/obstacles`` MarkerArray -> primitives; malformed markers are skipped and reported."""
    capsules, boxes, velocities, errors = [], [], {}, []
    stamp = math.nan
    not_ready = None
    for m in msg.markers:
        if m.action == Marker.DELETEALL:
            stamp = stamp_to_seconds(m.header.stamp) if math.isnan(stamp) else stamp
            continue
        if m.ns == _STATUS_NS and m.action == Marker.ADD:
            not_ready = NOT_READY_REASONS.get(int(m.id), f'reason code {m.id}')
            stamp = stamp_to_seconds(m.header.stamp) if math.isnan(stamp) else stamp
            continue
        parsed = _obstacle_id(m.ns)
        if parsed is None or m.action != Marker.ADD:
            continue
        k, kind = parsed
        stamp = stamp_to_seconds(m.header.stamp) if math.isnan(stamp) else stamp
        scale = np.array([m.scale.x, m.scale.y, m.scale.z], dtype=np.float64)
        try:
            if kind in ('capsule', 'hidden'):
                if m.type != Marker.CYLINDER:
                    raise ValueError(f'capsule marker must be a CYLINDER, got type {m.type}')
                if not np.all(np.isfinite(scale)) or np.any(scale < 0) \
                        or abs(scale[0] - scale[1]) > 1e-9:
                    raise ValueError('capsule scale must be finite (2r, 2r, length >= 0), got '
                                     f'{scale.tolist()}')
                centre, rotation = _marker_pose(m)
                half = 0.5 * scale[2] * rotation[:, 2]
                capsules.append(
                    (k, centre - half, centre + half, 0.5 * scale[0], kind == 'hidden'))
            elif kind == 'box':
                if m.type != Marker.CUBE:
                    raise ValueError(f'box marker must be a CUBE, got type {m.type}')
                if not np.all(np.isfinite(scale)) or np.any(scale < 0):
                    raise ValueError(f'box scale must be finite and >= 0, got {scale.tolist()}')
                centre, rotation = _marker_pose(m)
                margin = math.inf
                if m.text.startswith('box_margin='):
                    margin = float(m.text[len('box_margin='):])
                    if not margin >= 0.0:
                        raise ValueError(f'box margin must be >= 0, got {m.text!r}')
                boxes.append((k, centre, rotation, 0.5 * scale, margin))
            elif kind == 'velocity':
                if m.type != Marker.ARROW or len(m.points) != 2:
                    raise ValueError('velocity marker must be an ARROW with two points')
                ends = np.array([[p.x, p.y, p.z] for p in m.points], dtype=np.float64)
                if not np.all(np.isfinite(ends)):
                    raise ValueError('non-finite velocity arrow')
                velocities[k] = ends[1] - ends[0]
        except ValueError as error:
            errors.append(f'marker {m.ns}#{m.id} ignored: {error}')
    ids = [c[0] for c in capsules] + [b[0] for b in boxes]
    primitives = PrimitiveSet(
        capsule_a=np.array([c[1] for c in capsules]).reshape(-1, 3),
        capsule_b=np.array([c[2] for c in capsules]).reshape(-1, 3),
        capsule_radius=np.array([c[3] for c in capsules], dtype=np.float64).reshape(-1),
        box_center=np.array([b[1] for b in boxes]).reshape(-1, 3),
        box_rotation=np.array([b[2] for b in boxes]).reshape(-1, 3, 3),
        box_half_extents=np.array([b[3] for b in boxes]).reshape(-1, 3),
        obstacle_id=np.array(ids, dtype=np.int64),
        box_margin=np.array([b[4] for b in boxes], dtype=np.float64).reshape(-1),
        capsule_assumed=np.array([c[4] for c in capsules], dtype=bool).reshape(-1),
    )
    velocity = np.array([velocities.get(k, np.zeros(3)) for k in ids]).reshape(-1, 3)
    return ParsedObstacles(primitives, velocity, stamp, errors, not_ready)


# ---------------------------------------------------------------------------- record clouds

_POINT_FIELD_TYPES = {np.dtype('<f4'): PointField.FLOAT32, np.dtype('<f8'): PointField.FLOAT64}


def _records_cloud(records: np.ndarray, seconds: float, frame_id: str) -> PointCloud2:
    """Return a structured array of flat float fields -> an unorganised sensor_msgs/PointCloud2."""
    dtype = records.dtype
    msg = PointCloud2(header=header(seconds, frame_id), height=1, width=int(records.size),
                      is_bigendian=False, point_step=dtype.itemsize,
                      row_step=dtype.itemsize * int(records.size), is_dense=False)
    msg.fields = [PointField(name=name, offset=dtype.fields[name][1],
                             datatype=_POINT_FIELD_TYPES[dtype.fields[name][0]], count=1)
                  for name in dtype.names]
    msg.data = records.tobytes()
    return msg


def _cloud_records(msg: PointCloud2, dtype: np.dtype, what: str) -> np.ndarray:
    """Inverse of :func:`_records_cloud` for the layout ``dtype``; ValueError if it differs."""
    names = [f.name for f in msg.fields]
    if names != list(dtype.names) or msg.point_step != dtype.itemsize:
        raise ValueError(f'not an mvee/{what} cloud (fields {names}, point_step {msg.point_step})')
    count = msg.width * msg.height
    data = bytes(msg.data)
    if len(data) != count * dtype.itemsize:
        raise ValueError(f'{what} cloud has {len(data)} bytes for {count} points')
    return np.frombuffer(data, dtype=dtype, count=count)

# ---------------------------------------------------------------------------- distances


_DISTANCE_FIELDS = ('x', 'y', 'z', 'ox', 'oy', 'oz', 'clearance', 'segment')
_DISTANCE_DTYPE = np.dtype([(name, '<f4') for name in _DISTANCE_FIELDS])


def segment_distances_message(clearance, robot_points, obstacle_points, seconds: float,
                              frame_id: str) -> PointCloud2:
    """
    Per-segment distances -> sensor_msgs/PointCloud2 (one point per robot segment).

    Parameters
    ----------
    clearance : array_like, shape (S,)
        Metres (+inf where no obstacle is known).
    robot_points, obstacle_points : array_like, shape (S, 3)
        Closest points, metres, world frame (NaN where no obstacle).
    seconds : float
        Stamp, seconds.
    frame_id : str
        The cloud's frame id.

    """
    clearance = np.asarray(clearance, dtype=np.float64).reshape(-1)
    n = clearance.size
    cloud = np.zeros(n, dtype=_DISTANCE_DTYPE)
    robot = np.asarray(robot_points, dtype=np.float64).reshape(n, 3)
    obstacle = np.asarray(obstacle_points, dtype=np.float64).reshape(n, 3)
    for i, name in enumerate(('x', 'y', 'z')):
        cloud[name] = robot[:, i]
        cloud['o' + name] = obstacle[:, i]
    cloud['clearance'] = clearance
    cloud['segment'] = np.arange(n)
    return _records_cloud(cloud, seconds, frame_id)


def segment_distances_to_arrays(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of ``segment_distances_message``: (clearance (S,), robot (S,3), obstacle (S,3))."""
    cloud = _cloud_records(msg, _DISTANCE_DTYPE, 'segment_distances')
    robot = np.column_stack([cloud['x'], cloud['y'], cloud['z']]).astype(np.float64)
    obstacle = np.column_stack([cloud['ox'], cloud['oy'], cloud['oz']]).astype(np.float64)
    return cloud['clearance'].astype(np.float64), robot, obstacle


def float_array_message(values, labels) -> Float64MultiArray:
    """Build a 2-D Float64MultiArray (rows x len(labels)), the column labels in layout.dim[1]."""
    values = np.asarray(values, dtype=np.float64).reshape(-1, len(labels))
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label='row', size=values.shape[0], stride=values.size),
        MultiArrayDimension(label=','.join(labels), size=len(labels), stride=len(labels)),
    ]
    msg.data = values.ravel().tolist()
    return msg

# -------------------------------------------------------------------------- controller diagnostics


_CONTROL_FIELDS = ('x', 'y', 'z', 'ox', 'oy', 'oz', 'clearance', 'fx', 'fy', 'fz', 'wx', 'wy',
                   'wz', 'segment', 'speed_scale', 'protective_stop', 'holding')
_CONTROL_DTYPE = np.dtype([(name, '<f4') for name in _CONTROL_FIELDS])


@dataclass(frozen=True)
class ControlDiagnostics:
    """
    One control step as published on ``mvee/control_points`` (S robot segments).

    Attributes
    ----------
    stamp : float
        Control time, seconds.
    control_point, obstacle_point : numpy.ndarray, shape (S, 3)
        x_i on each segment's axis and o_i on the nearest primitive, metres (o_i = x_i when the
        segment has no obstacle).
    clearance : numpy.ndarray, shape (S,)
        Metres, +inf when no obstacle is known.
    force : numpy.ndarray, shape (S, 3)
        F_i, the control point's force (radial + tangential), N.
    weight : numpy.ndarray, shape (S, 3)
        W_i per direction x, y, z.
    speed_scale : float
        Speed-and-separation scale in [0, 1].
    protective_stop : bool
    holding : bool
        The node is holding position (stale input, bad goal, protective stop).

    """

    stamp: float
    control_point: np.ndarray
    obstacle_point: np.ndarray
    clearance: np.ndarray
    force: np.ndarray
    weight: np.ndarray
    speed_scale: float
    protective_stop: bool
    holding: bool


def control_diagnostics_message(diagnostics: ControlDiagnostics, frame_id: str) -> PointCloud2:
    """Convert ControlDiagnostics to a PointCloud2, one point per segment (fields above)."""
    n = diagnostics.clearance.shape[0]
    cloud = np.zeros(n, dtype=_CONTROL_DTYPE)
    for i, axis in enumerate('xyz'):
        cloud[axis] = diagnostics.control_point[:, i]
        cloud['o' + axis] = diagnostics.obstacle_point[:, i]
        cloud['f' + axis] = diagnostics.force[:, i]
        cloud['w' + axis] = diagnostics.weight[:, i]
    cloud['clearance'] = diagnostics.clearance
    cloud['segment'] = np.arange(n)
    cloud['speed_scale'] = diagnostics.speed_scale
    cloud['protective_stop'] = float(diagnostics.protective_stop)
    cloud['holding'] = float(diagnostics.holding)
    return _records_cloud(cloud, diagnostics.stamp, frame_id)


def control_diagnostics_from_message(msg: PointCloud2) -> ControlDiagnostics:
    """Inverse of :func:`control_diagnostics_message`."""
    cloud = _cloud_records(msg, _CONTROL_DTYPE, 'control_points')

    def stack(prefix):
        return np.column_stack([cloud[prefix + axis] for axis in 'xyz']).astype(np.float64)

    first = cloud[0] if cloud.size else None
    return ControlDiagnostics(
        stamp=stamp_to_seconds(msg.header.stamp),
        control_point=np.column_stack([cloud[a] for a in 'xyz']).astype(np.float64),
        obstacle_point=stack('o'), clearance=cloud['clearance'].astype(np.float64),
        force=stack('f'), weight=stack('w'),
        speed_scale=float(first['speed_scale']) if first is not None else 1.0,
        protective_stop=bool(first['protective_stop']) if first is not None else False,
        holding=bool(first['holding']) if first is not None else False)


def vector3_stamped(vector, seconds: float, frame_id: str):
    """(3,) -> geometry_msgs/Vector3Stamped (e.g. the reaction force, N)."""
    from geometry_msgs.msg import Vector3Stamped
    v = np.asarray(vector, dtype=np.float64)
    return Vector3Stamped(header=header(seconds, frame_id),
                          vector=Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])))


def diagnostic_status(name: str, level: str, message: str, hardware_id: str = '', values=None):
    """
    -> diagnostic_msgs/DiagnosticStatus.

    ``level`` by name ('OK', 'WARN', 'ERROR', 'STALE'), ``values`` a dict whose items become
    KeyValues (each value shown with ``str``), in order.
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    return DiagnosticStatus(level=getattr(DiagnosticStatus, level), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=str(v))
                                    for k, v in (values or {}).items()])

# ---------------------------------------------------------------------------- compact primitives


_PRIMITIVE_FIELDS = ('kind', 'obstacle', 'ax', 'ay', 'az', 'bx', 'by', 'bz', 'radius',
                     'qx', 'qy', 'qz', 'qw', 'vx', 'vy', 'vz')
_PRIMITIVE_DTYPE = np.dtype([(name, '<f8') for name in _PRIMITIVE_FIELDS])
CAPSULE, BOX, NOT_READY, HIDDEN_CAPSULE = 0.0, 1.0, 2.0, 3.0


def primitives_cloud_message(primitives: PrimitiveSet, velocity, seconds: float, frame_id: str,
                             not_ready: int = 0) -> PointCloud2:
    """
    Primitives -> ``mvee/obstacle_primitives``: sensor_msgs/PointCloud2, one point per primitive.

    The same content as ``mvee/obstacles`` in one binary float64 record per primitive, what a
    500 Hz control loop can take in microseconds (a MarkerArray of dozens of markers costs
    milliseconds to deserialise). Fields: ``kind`` (0 capsule, 1 box, 2 status, 3 capsule of an
    occlusion shadow: assumed, not seen), ``obstacle``
    (id); capsules: ``ax ay az`` / ``bx by bz`` the axis ends, ``radius``; boxes: ``ax ay az``
    the centre, ``bx by bz`` the half extents, ``qx qy qz qw`` the orientation, ``radius`` the
    box margin (-1: none, see geometry.PrimitiveSet); ``vx vy vz`` the velocity (m/s). A
    ``kind`` 2 record (``obstacle`` = a :data:`NOT_READY_REASONS` code, every other field 0)
    says that perception cannot vouch for free space in this frame: the controller holds.
    """
    velocity = np.asarray(velocity, dtype=np.float64).reshape(len(primitives), 3)
    cloud = np.zeros(len(primitives) + (1 if not_ready else 0), dtype=_PRIMITIVE_DTYPE)
    if not_ready:
        cloud['kind'][-1] = NOT_READY
        cloud['obstacle'][-1] = int(not_ready)
    nc, n = primitives.n_capsules, len(primitives)
    cloud['kind'][:nc] = np.where(primitives.capsule_assumed, HIDDEN_CAPSULE, CAPSULE)
    cloud['kind'][nc:n] = BOX
    cloud['obstacle'][:n] = primitives.obstacle_id
    for i, axis in enumerate('xyz'):
        cloud['a' + axis][:nc] = primitives.capsule_a[:, i]
        cloud['b' + axis][:nc] = primitives.capsule_b[:, i]
        cloud['a' + axis][nc:n] = primitives.box_center[:, i]
        cloud['b' + axis][nc:n] = primitives.box_half_extents[:, i]
        cloud['v' + axis][:n] = velocity[:, i]
    cloud['radius'][:nc] = primitives.capsule_radius
    cloud['radius'][nc:n] = np.where(np.isfinite(primitives.box_margin), primitives.box_margin,
                                     -1.0)
    cloud['qw'][:nc] = 1.0
    for j in range(primitives.n_boxes):
        q = matrix_to_quaternion(primitives.box_rotation[j])
        cloud['qx'][nc + j], cloud['qy'][nc + j], cloud['qz'][nc + j], cloud['qw'][nc + j] = q
    return _records_cloud(cloud, seconds, frame_id)


def primitives_cloud_to_obstacles(msg: PointCloud2) -> ParsedObstacles:
    """Inverse of :func:`primitives_cloud_message`; malformed records are skipped and reported."""
    cloud = _cloud_records(msg, _PRIMITIVE_DTYPE, 'obstacle_primitives')
    count = cloud.size
    values = cloud.view('<f8').reshape(count, len(_PRIMITIVE_FIELDS))
    errors = []
    finite = np.all(np.isfinite(values), axis=1)
    status = finite & (cloud['kind'] == NOT_READY)
    not_ready = None
    if status.any():
        code = int(cloud['obstacle'][np.flatnonzero(status)[0]])
        not_ready = NOT_READY_REASONS.get(code, f'reason code {code}')
    capsule = finite & ((cloud['kind'] == CAPSULE) | (cloud['kind'] == HIDDEN_CAPSULE)) & (
        cloud['radius'] >= 0)
    quaternion = np.column_stack([cloud['qx'], cloud['qy'], cloud['qz'], cloud['qw']])
    norm = np.linalg.norm(quaternion, axis=1)
    box = finite & (cloud['kind'] == BOX) & (np.abs(norm - 1.0) < 1e-3) & \
        (cloud['bx'] >= 0) & (cloud['by'] >= 0) & (cloud['bz'] >= 0)
    bad = np.flatnonzero(~(capsule | box | status))
    for i in bad:
        why = 'non-finite values' if not finite[i] else 'bad kind, radius, extents or quaternion'
        errors.append(f'primitive #{i} ignored: {why}')
    a = np.column_stack([cloud['ax'], cloud['ay'], cloud['az']])
    b = np.column_stack([cloud['bx'], cloud['by'], cloud['bz']])
    v = np.column_stack([cloud['vx'], cloud['vy'], cloud['vz']])
    rotation = quaternions_to_matrices(quaternion[box])
    primitives = PrimitiveSet(capsule_a=a[capsule], capsule_b=b[capsule],
                              capsule_radius=cloud['radius'][capsule],
                              box_center=a[box], box_rotation=rotation.reshape(-1, 3, 3),
                              box_half_extents=b[box],
                              obstacle_id=np.concatenate(
                                  [cloud['obstacle'][capsule], cloud['obstacle'][box]]
                              ).astype(np.int64),
                              box_margin=np.where(cloud['radius'][box] >= 0, cloud['radius'][box],
                                                  np.inf),
                              capsule_assumed=cloud['kind'][capsule] == HIDDEN_CAPSULE)
    velocity = np.ascontiguousarray(np.vstack([v[capsule], v[box]]))
    return ParsedObstacles(primitives, velocity, stamp_to_seconds(msg.header.stamp), errors,
                           not_ready)
