"""
What an obstacle may hide behind itself: capsules standing for its occlusion shadow.

A depth camera sees the front of an obstacle; what lies behind it along the camera's rays is
unknown. For a person that is not empty space: facing away from the camera, their hands, and
whatever of the arm they are reaching for, are behind their own body. Flacco et al.'s
depth-space distance treats the space behind every obstacle pixel as occupied; here
(**choice**) each obstacle capsule (a, b, r) seen at distance d from the camera centre c is
extruded away from the camera by at most ``depth`` metres (how far a person can reach in front
of their own body), its radius growing with the shadow cone:

    rung k, s_k = k depth / n:   a + s_k unit(a - c),  b + s_k unit(b - c),  r (1 + s_k / d)

with n = ceil(depth / max(r, depth / max_rungs)) rungs, so consecutive rungs overlap on
thick parts (the torso, whose shadow matters most) and thin limbs get at most ``max_rungs``.
The rungs are ordinary capsules of the same obstacle: the distance queries, the controller
and the messages need nothing new.

Where an obstacle stands between the camera and the arm, the arm behind it is not seen and
neither is what may be next to it (another person): nothing bounds what is there. The shadow of
every capsule that hides part of the arm (:func:`robot_occlusion_depth`) therefore reaches past
the hidden part of the arm, which then lies inside it: speed and separation monitoring stops
the task, and the repulsion, pointing out of the shadow sideways, takes the arm back to where
the camera sees it.
"""
from __future__ import annotations

import numpy as np

__all__ = ['robot_occlusion_depth', 'robot_samples', 'shadow_capsules']


def robot_samples(start, end, radius, spacing: float = 0.03):
    """
    Points along the robot's segment axes (every ``spacing`` m, ends included) and their radii.

    Returns points (M, 3) and radius (M,), metres.
    """
    start = np.asarray(start, dtype=np.float64).reshape(-1, 3)
    end = np.asarray(end, dtype=np.float64).reshape(-1, 3)
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    points, radii = [], []
    for a, b, r in zip(start, end, radius):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        points.append(a + t * (b - a))
        radii.append(np.full(n, r))
    if not points:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(points), np.concatenate(radii)


def robot_occlusion_depth(capsule_a, capsule_b, capsule_radius, camera_center, robot_points,
                          robot_radius, margin: float = 0.1) -> np.ndarray:
    """
    How deep each capsule's shadow must reach to hold the arm points it hides, metres.

    A robot point p (radius r_p) is hidden by capsule j when the line of sight from the camera
    centre c to p passes within r_j + r_p of the capsule's axis at a point nearer to the camera
    than p. The shadow of capsule j must then reach from the capsule's surface to beyond p:
    depth_j = max over its hidden points of |p - c| - |x_j - c| + r_j + r_p + margin, with x_j
    the axis point nearest the line of sight; 0 where the capsule hides nothing.

    Parameters
    ----------
    capsule_a, capsule_b : array_like (N, 3)
        The obstacle's capsules, world frame, metres.
    capsule_radius : array_like (N,)
        Their radii, metres.
    camera_center : array_like (3,)
        Camera centre, world frame, metres.
    robot_points : array_like (M, 3)
        Samples of the arm's axes (:func:`robot_samples`).
    robot_radius : array_like (M,)
        Their radii.
    margin : float
        Extra depth beyond the hidden point, metres.

    Returns
    -------
    numpy.ndarray, shape (N,)

    """
    a = np.asarray(capsule_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(capsule_b, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(capsule_radius, dtype=np.float64).reshape(-1)
    p = np.asarray(robot_points, dtype=np.float64).reshape(-1, 3)
    rp = np.asarray(robot_radius, dtype=np.float64).reshape(-1)
    c = np.asarray(camera_center, dtype=np.float64).reshape(3)
    out = np.zeros(a.shape[0])
    if a.shape[0] == 0 or p.shape[0] == 0:
        return out
    # closest points between every line of sight [c, p_m] and every axis [a_j, b_j]
    d1 = (p - c)[None, :, :]                       # (1, M, 3) sight direction (t in [0, 1])
    d2 = (b - a)[:, None, :]                       # (N, 1, 3) axis
    w = (c - a)[:, None, :]                        # (N, 1, 3)
    aa = np.einsum('ijk,ijk->ij', d1, d1)          # (1, M)
    ee = np.einsum('ijk,ijk->ij', d2, d2)          # (N, 1)
    bb = np.einsum('ijk,ijk->ij', d1, d2)          # (N, M)
    cc = np.einsum('ijk,ijk->ij', d1, w)           # (N, M)
    ff = np.einsum('ijk,ijk->ij', d2, w)           # (N, 1)
    den = aa * ee - bb * bb
    with np.errstate(divide='ignore', invalid='ignore'):
        s = np.where(den > 1e-12, (bb * ff - cc * ee) / den, 0.0)
        s = np.clip(s, 0.0, 1.0)
        t = np.where(ee > 1e-12, (bb * s + ff) / ee, 0.0)
        t = np.clip(t, 0.0, 1.0)
        s = np.clip(np.where(aa > 1e-12, (bb * t - cc) / aa, 0.0), 0.0, 1.0)
    on_sight = c + s[..., None] * d1               # (N, M, 3)
    on_axis = a[:, None, :] + t[..., None] * d2
    gap = np.linalg.norm(on_sight - on_axis, axis=2)
    to_point = np.sqrt(aa)                         # (1, M)
    to_axis = np.linalg.norm(on_axis - c, axis=2)  # (N, M)
    hidden = (gap <= r[:, None] + rp[None, :]) & (to_axis + r[:, None] < to_point)
    needed = np.where(hidden, to_point - to_axis + r[:, None] + rp[None, :] + margin, 0.0)
    return needed.max(axis=1)


def shadow_capsules(capsule_a, capsule_b, capsule_radius, camera_center, depth,
                    max_rungs: int = 4):
    """
    Return the rungs standing for the space each capsule hides from the camera.

    Parameters
    ----------
    capsule_a, capsule_b : array_like, shape (N, 3)
        Capsule axis endpoints, world frame, metres.
    capsule_radius : array_like, shape (N,)
        Radii, metres.
    camera_center : array_like, shape (3,)
        The camera's optical centre in the world frame, metres.
    depth : float or array_like (N,)
        How far behind each capsule the hidden space reaches, metres (0: none).
    max_rungs : int
        Most rungs per capsule for the part of the shadow within the capsule's own radius of
        steps; deeper shadows (past a hidden arm) get one rung per radius of depth.

    Returns
    -------
    a, b : numpy.ndarray, shape (M, 3)
        Rung endpoints, metres.
    radius : numpy.ndarray, shape (M,)
        Rung radii, metres.
    source : numpy.ndarray of int, shape (M,)
        The capsule each rung belongs to.

    """
    a = np.asarray(capsule_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(capsule_b, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(capsule_radius, dtype=np.float64).reshape(-1)
    c = np.asarray(camera_center, dtype=np.float64).reshape(3)
    if a.shape != b.shape or r.shape != (a.shape[0],):
        raise ValueError(f'capsules need a (N, 3), b (N, 3), radius (N,); got {a.shape}, '
                         f'{b.shape}, {r.shape}')
    depth = np.broadcast_to(np.asarray(depth, dtype=np.float64), r.shape).copy()
    if not (np.all(np.isfinite(depth)) and np.all(depth >= 0.0)):
        raise ValueError(f'occlusion depth must be >= 0 m, got {depth}')
    if int(max_rungs) < 1:
        raise ValueError(f'max_rungs must be >= 1, got {max_rungs}')
    keep = depth > 0.0
    if not keep.any() or a.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
    ray_a, ray_b = a - c, b - c
    dist_a = np.linalg.norm(ray_a, axis=1)
    dist_b = np.linalg.norm(ray_b, axis=1)
    unit_a = ray_a / np.maximum(dist_a, 1e-9)[:, None]
    unit_b = ray_b / np.maximum(dist_b, 1e-9)[:, None]
    near = np.maximum(np.minimum(dist_a, dist_b), 1e-3)
    # rungs at most a radius apart on thick parts, at most max_rungs on a shallow shadow
    step = np.maximum(np.maximum(r, 0.05), np.minimum(depth, 0.5) / int(max_rungs))
    rungs = np.where(keep, np.maximum(1, np.ceil(depth / step)), 0).astype(np.int64)
    source = np.repeat(np.arange(a.shape[0]), rungs)
    # k = 1 .. n for every capsule, as fractions of the depth
    starts = np.cumsum(rungs) - rungs
    k = np.arange(source.size) - np.repeat(starts, rungs) + 1
    s = depth[source] * k / rungs[source]
    out_a = a[source] + s[:, None] * unit_a[source]
    out_b = b[source] + s[:, None] * unit_b[source]
    out_r = r[source] * (1.0 + s / near[source])
    return out_a, out_b, out_r, source
