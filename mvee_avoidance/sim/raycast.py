"""
Analytic depth rendering of spheres, capsules, cylinders and boxes.

Analytic depth rendering of spheres, capsules, cylinders and boxes (an alternative to
TinyRenderer).

TinyRenderer shades every covered pixel (about 0.25 us each on this class of CPU) and draws
tessellated spheres and capsules; for a scene made of these primitives, intersecting each pixel
ray with the exact surfaces is both exact and an order of magnitude cheaper. It is used for the
moving bodies when a camera's `renderer` is 'analytic': the people's capsules always, the arm's
visual shapes when they are all spheres, cylinders, capsules or boxes (the package's arm); an
arm with mesh visuals is still drawn by TinyRenderer in a culled window. Pixel (u, v) samples
the ray K^-1 (u, v, 1) exactly as in the TinyRenderer path, so both give the same image up to
TinyRenderer's tessellation.
"""
from __future__ import annotations

import numpy as np
import pybullet as p

from mvee_avoidance.sim import _raycast_kernels as _kernels

ROW = _kernels.ROW


def _rotation(quaternion) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)


def arm_visuals(client: int, arm: int):
    """
    Visual primitives of an arm in their link frames, or None if any visual is a mesh/plane.

    Returns
    -------
    list of (link, kind, position (3,), rotation (3, 3), dimensions)
        link -1 is the base; kind is one of the kernel's SPHERE / CYLINDER / CAPSULE / BOX.

    """
    visuals = []
    for shape in p.getVisualShapeData(arm, physicsClientId=client):
        link, geometry, dims = shape[1], shape[2], shape[3]
        position, rotation = np.array(shape[5], dtype=np.float64), _rotation(shape[6])
        if geometry == p.GEOM_SPHERE:
            visuals.append((link, _kernels.SPHERE, position, rotation, (dims[0],)))
        elif geometry == p.GEOM_CYLINDER:
            visuals.append((link, _kernels.CYLINDER, position, rotation, (dims[0], dims[1])))
        elif geometry == p.GEOM_CAPSULE:
            visuals.append((link, _kernels.CAPSULE, position, rotation, (dims[0], dims[1])))
        elif geometry == p.GEOM_BOX:
            visuals.append(
                (link, _kernels.BOX, position, rotation, tuple(0.5 * np.asarray(dims[:3]))))
        else:
            return None
    return visuals


def link_frames(client: int, arm: int) -> dict:
    """World pose (position (3,), rotation (3, 3)) of every link's URDF frame, base (-1) too."""
    frames = {}
    base_position, base_orientation = p.getBasePositionAndOrientation(arm, physicsClientId=client)
    # pybullet reports the base at its inertial frame; step back to the URDF base frame
    inertial = p.getDynamicsInfo(arm, -1, physicsClientId=client)
    inv_position, inv_orientation = p.invertTransform(inertial[3], inertial[4])
    position, orientation = p.multiplyTransforms(base_position, base_orientation, inv_position,
                                                 inv_orientation)
    frames[-1] = (np.array(position), _rotation(orientation))
    count = p.getNumJoints(arm, physicsClientId=client)
    if count:
        states = p.getLinkStates(arm, list(range(count)), computeForwardKinematics=True,
                                 physicsClientId=client)
        for link, state in enumerate(states):
            frames[link] = (np.array(state[4]), _rotation(state[5]))
    return frames


def arm_primitives(client: int, arm: int, visuals) -> np.ndarray:
    """World primitive rows (N, ROW) of the arm's visuals at its current pose."""
    frames = link_frames(client, arm)
    rows = np.zeros((len(visuals), ROW))
    for index, (link, kind, position, rotation, dims) in enumerate(visuals):
        frame_position, frame_rotation = frames[link]
        centre = frame_rotation @ position + frame_position
        axes = frame_rotation @ rotation
        row = rows[index]
        row[0], row[1] = kind, arm
        if kind == _kernels.SPHERE:
            row[2:5] = row[5:8] = centre
            row[8] = dims[0]
        elif kind in (_kernels.CYLINDER, _kernels.CAPSULE):
            half = 0.5 * dims[0] * axes[:, 2]
            row[2:5], row[5:8], row[8] = centre - half, centre + half, dims[1]
        else:
            row[2:5] = centre
            row[9:18] = axes.reshape(-1)
            row[18:21] = dims
    return rows


def capsule_primitives(a: np.ndarray, b: np.ndarray, radius: np.ndarray, bodies) -> np.ndarray:
    """
    Return the primitive rows of capsules.

    Primitive rows (N, ROW) of capsules with endpoints a, b (N, 3), radii (N,), body ids
    (N,).
    """
    rows = np.zeros((len(radius), ROW))
    rows[:, 0] = _kernels.CAPSULE
    rows[:, 1] = bodies
    rows[:, 2:5], rows[:, 5:8], rows[:, 8] = a, b, radius
    return rows


def box_primitive(center, rotation, half_extents, body: int) -> np.ndarray:
    """One primitive row (ROW,) of a box."""
    row = np.zeros(ROW)
    row[0], row[1] = _kernels.BOX, body
    row[2:5], row[9:18], row[18:21] = center, np.asarray(rotation).reshape(-1), half_extents
    return row


_NO_LABELS = (np.zeros(0, dtype=np.uint8), np.zeros(0, dtype=np.int16))


def _cast(camera, prims: np.ndarray, luts, out) -> None:
    intrinsics = camera.intrinsics
    prims = np.ascontiguousarray(prims, dtype=np.float64)
    if prims.ndim != 2 or prims.shape[1] != ROW:
        raise ValueError(f'primitives must have shape (N, {ROW}), got {prims.shape}')
    if len(prims):
        _kernels.raycast(prims, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
                         np.ascontiguousarray(camera.rotation),
                         np.ascontiguousarray(camera.position),
                         camera.near, camera.far, *luts, out)


def render_primitives(camera, prims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Depth (H, W) float64 (inf = nothing) and body ids (H, W) int32 of primitive rows, exact.

    Parameters
    ----------
    camera : mvee_avoidance.sim.kinect.DepthCamera
        The camera rendered from.
    prims : numpy.ndarray, shape (N, ROW)
        Primitive rows (capsule_primitives, box_primitive).

    """
    shape = (camera.intrinsics.height, camera.intrinsics.width)
    depth = np.full(shape, np.inf)
    ids = np.full(shape, -1, dtype=np.int32)
    empty = (np.zeros((0, 0), dtype=np.float32), np.zeros((0, 0), dtype=np.uint8),
             np.zeros((0, 0), dtype=np.int16))
    _cast(camera, prims, _NO_LABELS, (depth, ids, np.zeros(shape, dtype=np.bool_), *empty))
    return depth, ids


def render_over_layer(camera, prims: np.ndarray, layer, labels_lut: np.ndarray,
                      instances_lut: np.ndarray):
    """
    Primitive rows drawn over a static layer: what render_primitives and then compose give.

    Parameters
    ----------
    camera : mvee_avoidance.sim.kinect.DepthCamera
        The camera rendered from.
    prims : numpy.ndarray, shape (N, ROW)
        Primitive rows (capsule_primitives, box_primitive).
    layer : tuple of numpy.ndarray, each (H, W)
        The static scenery alone: depth (float64, m, inf = nothing), body ids (int32, -1 =
        none), depth as float32, labels (uint8) and person instances (int16); not modified.
    labels_lut, instances_lut : numpy.ndarray
        Label (uint8) and person instance (int16) of body id b at index b + 1.

    Returns
    -------
    depth, ids, labels, instances, depth32 : numpy.ndarray, each (H, W), new arrays
        The nearer surface per pixel (compose's tie rule), as in `layer`.

    """
    depth, ids, depth32, labels, instances = (a.copy() for a in layer)
    static = np.ones(depth.shape, dtype=np.bool_)
    _cast(camera, prims, (labels_lut, instances_lut),
          (depth, ids, static, depth32, labels, instances))
    return depth, ids, labels, instances, depth32
