"""
Depth camera model (METHOD.md section 1): intrinsics, extrinsics, depth decoding, back-projection.

Pixel (u, v) is column u, row v. The camera optical frame follows REP 103 (x right, y down,
z forward); depth d is the z coordinate in that frame, metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mvee_avoidance.core.geometry.transforms import pose_to_matrix

__all__ = ['DEPTH_ENCODINGS', 'CameraIntrinsics', 'CameraExtrinsics', 'decode_depth',
           'encode_depth', 'back_project', 'back_project_pixels']

#: Encodings accepted for depth images (REP 118) and their bytes per pixel.
DEPTH_ENCODINGS = {'16UC1': 2, 'mono16': 2, '32FC1': 4}


@dataclass(frozen=True)
class CameraIntrinsics:
    """
    Pinhole intrinsics of a depth image.

    the package's one intrinsics class (perception, the nodes and the simulated Kinect all use it).
    Build it with keywords: the field order is fx, fy, cx, cy, width, height.

    Attributes
    ----------
    fx, fy : float
        Focal lengths, pixels (> 0).
    cx, cy : float
        Principal point, pixels.
    width, height : int
        Image size, pixels (> 0).

    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    _rays: list = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        values = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.all(np.isfinite(values)) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f'intrinsics need finite fx, fy > 0 and finite cx, cy, got {values}')
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f'image size must be positive, got {self.width}x{self.height}')
        # the ray table (height x width x 3 floats) is made on first use: a render window's
        # intrinsics, built per frame, never needs it
        object.__setattr__(self, '_rays', [])

    @classmethod
    def from_matrix(cls, k, width: int, height: int) -> 'CameraIntrinsics':
        """Build from a 3x3 K (or its 9 row-major values, as in sensor_msgs/CameraInfo.k)."""
        matrix = np.asarray(k, dtype=np.float64).reshape(-1)
        if matrix.size != 9:
            raise ValueError(f'K must have 9 values, got {matrix.size}')
        matrix = matrix.reshape(3, 3)
        if matrix[0, 1] != 0 or np.any(matrix[2] != [0, 0, 1]) or matrix[1, 0] != 0:
            raise ValueError('K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got '
                             f'{matrix.tolist()}')
        return cls(float(matrix[0, 0]), float(matrix[1, 1]), float(matrix[0, 2]),
                   float(matrix[1, 2]), int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        """K, shape (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K(self) -> np.ndarray:
        """K, shape (3, 3) (the same as :attr:`matrix`, under sensor_msgs/CameraInfo's name)."""
        return self.matrix

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view, degrees, for a centred principal point."""
        return (math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx))),
                math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy))))

    def camera_info(self, frame_id: str = '') -> dict:
        """Return this distortion-free camera's sensor_msgs/CameraInfo fields (plain data)."""
        return {
            'frame_id': frame_id, 'width': int(self.width), 'height': int(self.height),
            'distortion_model': 'plumb_bob', 'd': [0.0] * 5,
            'k': [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0],
            'r': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            'p': [self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        }

    @property
    def rays(self) -> np.ndarray:
        """Per-pixel ray ((u - cx)/fx, (v - cy)/fy, 1), shape (height, width, 3); read-only."""
        if not self._rays:
            u = (np.arange(int(self.width), dtype=np.float64) - self.cx) / self.fx
            v = (np.arange(int(self.height), dtype=np.float64) - self.cy) / self.fy
            rays = np.empty((int(self.height), int(self.width), 3))
            rays[..., 0] = u[None, :]
            rays[..., 1] = v[:, None]
            rays[..., 2] = 1.0
            rays.flags.writeable = False
            self._rays.append(rays)
        return self._rays[0]

    def project(self, points_camera) -> np.ndarray:
        """Pixel coordinates (u, v) of points in the camera frame, shape (N, 2); z must be > 0."""
        points = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        if np.any(points[:, 2] <= 0):
            raise ValueError('points behind the camera (z <= 0) cannot be projected')
        return np.column_stack([self.fx * points[:, 0] / points[:, 2] + self.cx,
                                self.fy * points[:, 1] / points[:, 2] + self.cy])


@dataclass(frozen=True)
class CameraExtrinsics:
    """
    Pose of the camera optical frame in the world: Pw = rotation @ Pc + translation.

    Attributes
    ----------
    rotation : numpy.ndarray, shape (3, 3)
    translation : numpy.ndarray, shape (3,), metres

    """

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def from_pose(cls, position, quaternion_xyzw) -> 'CameraExtrinsics':
        """From a position (3,) and quaternion (x, y, z, w), as a static transform takes them."""
        transform = pose_to_matrix(position, quaternion_xyzw)
        return cls(transform[:3, :3].copy(), transform[:3, 3].copy())

    @classmethod
    def identity(cls) -> 'CameraExtrinsics':
        return cls(np.eye(3), np.zeros(3))

    def to_world(self, points_camera) -> np.ndarray:
        """Camera-frame points (..., 3) to world points (..., 3)."""
        return np.asarray(points_camera) @ self.rotation.T + self.translation

    def to_camera(self, points_world) -> np.ndarray:
        """World points (..., 3) to camera-frame points (..., 3)."""
        return (np.asarray(points_world) - self.translation) @ self.rotation


def decode_depth(data, width: int, height: int, step: int, encoding: str,
                 is_bigendian: bool = False, min_depth: float = 0.0,
                 max_depth: float = np.inf) -> np.ndarray:
    """
    Decode a depth image buffer to metres.

    Parameters
    ----------
    data : bytes-like
        The raw buffer (``sensor_msgs/Image.data``), ``height`` rows of ``step`` bytes.
    width, height : int
        Image size, pixels.
    step : int
        Bytes per row, >= width * bytes per pixel (rows may be padded).
    encoding : str
        ``16UC1`` / ``mono16`` (millimetres, 0 = no reading) or ``32FC1`` (metres; NaN, inf,
        0 and negatives = no reading).
    is_bigendian : bool
        Byte order of the pixels.
    min_depth, max_depth : float
        Readings outside [min_depth, max_depth] metres count as no reading.

    Returns
    -------
    numpy.ndarray, shape (height, width), float32
        Depth in metres; NaN where there is no reading.

    """
    if encoding not in DEPTH_ENCODINGS:
        raise ValueError(f'unsupported depth encoding {encoding!r}; expected one of '
                         f'{sorted(DEPTH_ENCODINGS)}')
    width, height, step = int(width), int(height), int(step)
    if width <= 0 or height <= 0:
        raise ValueError(f'image size must be positive, got {width}x{height}')
    pixel_bytes = DEPTH_ENCODINGS[encoding]
    if step < width * pixel_bytes:
        raise ValueError(f'step {step} is shorter than width*{pixel_bytes} = '
                         f'{width * pixel_bytes} bytes')
    buffer = np.frombuffer(memoryview(data), dtype=np.uint8)
    if buffer.size != step * height:
        raise ValueError(f'data has {buffer.size} bytes, expected step*height = {step * height}')
    rows = buffer.reshape(height, step)[:, :width * pixel_bytes]
    order = '>' if is_bigendian else '<'
    if pixel_bytes == 2:
        raw = np.ascontiguousarray(rows).view(order + 'u2').reshape(height, width)
        depth = raw.astype(np.float32) * np.float32(1e-3)
        depth[raw == 0] = np.nan
    else:
        depth = np.ascontiguousarray(rows).view(order + 'f4').reshape(height,
                                                                      width).astype(np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    with np.errstate(invalid='ignore'):
        depth[(depth < min_depth) | (depth > max_depth)] = np.nan
    return depth


def encode_depth(depth_m, encoding: str = '16UC1') -> tuple[bytes, int]:
    """
    Encode a depth image in metres (NaN = no reading) into a little-endian buffer.

    Returns
    -------
    (bytes, int)
        The buffer and its step (bytes per row, unpadded).

    """
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f'depth image must be 2-D, got shape {depth.shape}')
    if encoding in ('16UC1', 'mono16'):
        valid = np.isfinite(depth) & (depth > 0)
        millimetres = np.zeros(depth.shape, dtype='<u2')
        millimetres[valid] = np.clip(np.rint(depth[valid] * 1e3), 1, 65535).astype('<u2')
        return millimetres.tobytes(), depth.shape[1] * 2
    if encoding == '32FC1':
        metres = depth.astype('<f4')
        metres[~np.isfinite(metres) | (metres <= 0)] = np.nan
        return metres.tobytes(), depth.shape[1] * 4
    raise ValueError(f'unsupported depth encoding {encoding!r}')


def back_project(depth_m, intrinsics: CameraIntrinsics,
                 extrinsics: CameraExtrinsics | None = None) -> np.ndarray:
    """
    Back-project a whole depth image (METHOD.md eqs. 1-2) in one vectorised pass.

    Parameters
    ----------
    depth_m : numpy.ndarray, shape (height, width)
        Depth in metres, NaN = no reading.
    intrinsics : CameraIntrinsics
        The camera's intrinsics.
    extrinsics : CameraExtrinsics, optional
        When given, points are returned in the world frame, else in the camera frame.

    Returns
    -------
    numpy.ndarray, shape (height, width, 3)
        Points in metres (NaN where depth is NaN).

    """
    depth = np.asarray(depth_m)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f'depth image is {depth.shape}, intrinsics expect '
                         f'{(intrinsics.height, intrinsics.width)}')
    points = intrinsics.rays * depth[..., None]
    if extrinsics is not None:
        points = extrinsics.to_world(points)
    return points


def back_project_pixels(u, v, depth, intrinsics: CameraIntrinsics,
                        extrinsics: CameraExtrinsics | None = None) -> np.ndarray:
    """Back-project selected pixels: u, v (N,) pixel coordinates, depth (N,) metres -> (N, 3)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    d = np.asarray(depth, dtype=np.float64)
    points = np.column_stack([(u - intrinsics.cx) * d / intrinsics.fx,
                              (v - intrinsics.cy) * d / intrinsics.fy, d])
    if extrinsics is not None:
        points = extrinsics.to_world(points)
    return points
