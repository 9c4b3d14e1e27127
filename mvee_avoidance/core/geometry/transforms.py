"""
Rigid transforms and the package's one quaternion convention.

Quaternions are (x, y, z, w), as in ROS messages and pybullet. This module is the only place
that converts between quaternions and rotation matrices; everything else calls it.
"""
from __future__ import annotations

import numpy as np
from mvee_avoidance.core.validation import finite_array

__all__ = ['quaternion_to_matrix', 'quaternions_to_matrices', 'matrix_to_quaternion',
           'pose_to_matrix', 'look_at_rotation', 'rpy_to_matrix', 'matrix_to_rpy',
           'QUATERNION_NORM_TOLERANCE', 'unit_quaternion', 'pose_from_values']


def quaternion_to_matrix(quaternion_xyzw) -> np.ndarray:
    """
    Rotation matrix of a unit quaternion.

    Parameters
    ----------
    quaternion_xyzw : array_like, shape (4,)
        (x, y, z, w). Normalised here; a norm far from 1 (outside [0.9, 1.1]) is rejected as a
        likely swapped or garbled quaternion.

    Returns
    -------
    numpy.ndarray, shape (3, 3)

    """
    x, y, z, w = finite_array(quaternion_xyzw, 'quaternion (x, y, z, w)', (4,))
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if not 0.9 <= norm <= 1.1:
        raise ValueError(f'quaternion (x, y, z, w) must be unit length, got norm {norm:.6g}')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternions_to_matrices(quaternions_xyzw) -> np.ndarray:
    """
    Rotation matrices of N quaternions at once (the vectorised :func:`quaternion_to_matrix`).

    Parameters
    ----------
    quaternions_xyzw : array_like, shape (N, 4)
        (x, y, z, w) rows, each normalised here; a norm outside [0.9, 1.1] is rejected.

    Returns
    -------
    numpy.ndarray, shape (N, 3, 3)

    """
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(q)):
        raise ValueError('quaternions (x, y, z, w) must be finite')
    norm = np.linalg.norm(q, axis=1)
    if np.any((norm < 0.9) | (norm > 1.1)):
        raise ValueError('quaternions (x, y, z, w) must be unit length')
    x, y, z, w = (q / norm[:, None]).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1)],
                    axis=1)


def matrix_to_quaternion(rotation) -> np.ndarray:
    """
    Return unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0.

    Parameters
    ----------
    rotation : array_like, shape (3, 3)
        A proper rotation (orthonormal, determinant +1, to 1e-6).

    """
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ValueError(f'rotation must be a finite (3, 3) matrix, got shape {matrix.shape}')
    if not np.allclose(matrix.T @ matrix, np.eye(3), atol=1e-6) or np.linalg.det(matrix) < 0:
        raise ValueError('rotation must be orthonormal with determinant +1')
    # Shepperd's method: pivot on the largest diagonal combination for numerical stability.
    trace = np.trace(matrix)
    candidates = np.array([trace, matrix[0, 0], matrix[1, 1], matrix[2, 2]])
    pivot = int(np.argmax(candidates))
    if pivot == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0],
                      matrix[1, 0] - matrix[0, 1], 0.25 * s * s]) / s
    else:
        i = pivot - 1
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + matrix[i, i] - matrix[j, j] - matrix[k, k])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (matrix[j, i] + matrix[i, j]) / s
        q[k] = (matrix[k, i] + matrix[i, k]) / s
        q[3] = (matrix[k, j] - matrix[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def pose_to_matrix(position, quaternion_xyzw) -> np.ndarray:
    """Homogeneous transform (4, 4) from a position (3,) in m and a quaternion (x, y, z, w)."""
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_matrix(quaternion_xyzw)
    transform[:3, 3] = finite_array(position, 'position', (3,))
    return transform


def look_at_rotation(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """
    Rotation of a camera optical frame (REP 103: x right, y down, z forward) looking at target.

    Parameters
    ----------
    eye, target : array_like, shape (3,)
        Camera position and the point it looks at, metres, world frame.
    up : array_like, shape (3,)
        World direction that appears "up" in the image; must not be parallel to the view axis.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Columns are the optical frame's x, y, z axes in the world.

    """
    eye = finite_array(eye, 'eye', (3,))
    forward = finite_array(target, 'target', (3,)) - eye
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError('eye and target coincide')
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, finite_array(up, 'up', (3,)))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError('up is parallel to the viewing direction')
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """
    Rotation of fixed-axis roll (about x), then pitch (about y), then yaw (about z), radians.

    R = Rz(yaw) Ry(pitch) Rx(roll): the convention of URDF ``rpy``, tf2's ``setRPY`` and
    ``static_transform_publisher``'s ``--roll --pitch --yaw``.
    """
    roll, pitch, yaw = finite_array([roll, pitch, yaw], 'roll, pitch, yaw', (3,))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(
        yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(rotation) -> np.ndarray:
    """
    (roll, pitch, yaw) radians of a rotation, the inverse of :func:`rpy_to_matrix`.

    Pitch is in [-pi/2, pi/2]; at pitch = +-pi/2 (gimbal lock) roll is taken as 0.
    """
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ValueError(f'rotation must be a finite (3, 3) matrix, got shape {matrix.shape}')
    pitch = np.arcsin(np.clip(-matrix[2, 0], -1.0, 1.0))
    if abs(matrix[2, 0]) < 1.0 - 1e-12:
        roll = np.arctan2(matrix[2, 1], matrix[2, 2])
        yaw = np.arctan2(matrix[1, 0], matrix[0, 0])
    else:
        roll = 0.0
        yaw = np.arctan2(-matrix[0, 1], matrix[1, 1])
    return np.array([roll, pitch, yaw])


#: How far from 1 a quaternion's norm given by a user may be (values rounded to 3 decimals
#: stay inside it; a swapped or garbled quaternion does not).
QUATERNION_NORM_TOLERANCE = 0.01


def unit_quaternion(quaternion_xyzw, tolerance: float = QUATERNION_NORM_TOLERANCE) -> np.ndarray:
    """
    ``quaternion_xyzw`` (x, y, z, w) normalised.

    ValueError when its norm is not 1 +- ``tolerance``.
    """
    q = finite_array(quaternion_xyzw, 'quaternion (x, y, z, w)', (4,))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tolerance:
        raise ValueError(f'quaternion (x, y, z, w) must be unit length to {tolerance:g}, got norm '
                         f'{norm:.6g}')
    return q / norm


def pose_from_values(values, tolerance: float = QUATERNION_NORM_TOLERANCE
                     ) -> tuple[np.ndarray, np.ndarray]:
    """
    (position (3,), unit quaternion (x, y, z, w)) from a pose written in one of the usual forms.

    Parameters
    ----------
    values : sequence of 7 or 6 numbers
        7: x y z qx qy qz qw (``static_transform_publisher``'s order); 6: x y z roll pitch yaw
        (radians, fixed axes, see :func:`rpy_to_matrix`).
    tolerance : float
        See :func:`unit_quaternion`.

    Raises
    ------
    ValueError
        Another number of values, non-finite values, a quaternion that is not unit length.

    """
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.size == 7:
        return finite_array(array[:3], 'position', (3,)), unit_quaternion(array[3:], tolerance)
    if array.size == 6:
        return (finite_array(array[:3], 'position', (3,)),
                matrix_to_quaternion(
                    rpy_to_matrix(*finite_array(array[3:], 'roll, pitch, yaw', (3,)))))
    raise ValueError('a pose is 7 values (x y z qx qy qz qw) or 6 (x y z roll pitch yaw), got '
                     f'{array.size}')
