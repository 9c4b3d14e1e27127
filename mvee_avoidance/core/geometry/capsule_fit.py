"""
Capsules that enclose point sets (the vertices of a link's collision mesh).

Pure numpy; lengths in metres. Two fits:

- :func:`segment_radius`: the axis is given (a robot skeleton segment between joint origins,
  fixed by the kinematics), so the smallest enclosing capsule on it has the radius of the
  farthest point from the segment: exact.
- :func:`fit_capsule`: the axis is free (links that never move, such as a mesh base). For each
  candidate direction the capsule is the tightest one about that direction: its axis passes
  through the centre of the smallest circle enclosing the points projected onto the plane
  normal to the direction (that circle's radius is the capsule's radius, the least any capsule
  of that direction can have), and the axis ends are pulled in as far as the end spheres allow.
  The candidate of least volume wins.

A capsule holding every vertex of a mesh holds the mesh's convex hull (a capsule is convex),
hence the mesh itself and what pybullet collides with (the hull of a mesh link).
"""
from __future__ import annotations

import numpy as np

from mvee_avoidance.core.validation import finite_array

__all__ = ['point_segment_distances', 'segment_radius', 'smallest_enclosing_circle', 'fit_capsule',
           'capsule_volume']


def _points(points, name='points') -> np.ndarray:
    array = finite_array(points, name, (None, 3))
    if array.shape[0] == 0:
        raise ValueError(f'{name} must have shape (N, 3) with N >= 1, got {array.shape}')
    return array


def point_segment_distances(points, a, b) -> np.ndarray:
    """Distance of each point (N, 3) to the segment [a, b] (3,), shape (N,), metres."""
    points = _points(points)
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != (3,) or b.shape != (3,):
        raise ValueError(f'a and b must have shape (3,), got {a.shape} and {b.shape}')
    d = b - a
    length2 = float(d @ d)
    t = np.zeros(len(points)) if length2 < 1e-24 else np.clip((points - a) @ d / length2, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def segment_radius(points, a, b) -> float:
    """Radius of the smallest capsule on the segment [a, b] that encloses the points (N, 3)."""
    return float(point_segment_distances(points, a, b).max())


def _circle_two(p, q):
    centre = 0.5 * (p + q)
    return centre, float(np.linalg.norm(p - centre))


def _circle_three(p, q, r):
    """Circumcircle of three points (the two-point circle of the farthest pair when collinear)."""
    b, c = q - p, r - p
    det = 2.0 * (b[0] * c[1] - b[1] * c[0])
    if abs(det) < 1e-18:
        pairs = [(p, q), (p, r), (q, r)]
        return max((_circle_two(*pair) for pair in pairs), key=lambda circle: circle[1])
    bb, cc = b @ b, c @ c
    centre = p + np.array([c[1] * bb - b[1] * cc, b[0] * cc - c[0] * bb]) / det
    return centre, float(np.linalg.norm(p - centre))


def smallest_enclosing_circle(points2d, rng=None) -> tuple[np.ndarray, float]:
    """
    Return the smallest circle holding every point (N, 2): (centre (2,), radius).

    Welzl's randomised incremental algorithm (expected linear time); the shuffle is seeded, so
    the result is reproducible. A relative tolerance of 1e-12 counts points on the circle as in.
    """
    pts = np.asarray(points2d, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f'points2d must have shape (N, 2) with N >= 1, got {pts.shape}')
    rng = np.random.default_rng(0) if rng is None else rng
    pts = pts[rng.permutation(len(pts))]
    scale = max(float(np.abs(pts).max()), 1e-12)
    tol = 1e-12 * scale

    def next_outside(circle, start, stop):
        """Index of the first point in [start, stop) outside the circle, or None."""
        if start >= stop:
            return None
        outside = np.flatnonzero(np.linalg.norm(pts[start:stop] - circle[0], axis=1) > circle[1]
                                 + tol)
        return None if outside.size == 0 else start + int(outside[0])

    # Welzl's three nested loops, each scan for the next point outside done on arrays
    circle = (pts[0].copy(), 0.0)
    i = next_outside(circle, 1, len(pts))
    while i is not None:
        circle = (pts[i].copy(), 0.0)
        j = next_outside(circle, 0, i)
        while j is not None:
            circle = _circle_two(pts[i], pts[j])
            k = next_outside(circle, 0, j)
            while k is not None:
                circle = _circle_three(pts[i], pts[j], pts[k])
                k = next_outside(circle, k + 1, j)
            j = next_outside(circle, j + 1, i)
        i = next_outside(circle, i + 1, len(pts))
    return circle[0], float(circle[1])


def _orthonormal_basis(u):
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def _capsule_along(points, u):
    """Return the tightest capsule (a, b, r) of axis direction u (unit) enclosing the points."""
    e1, e2 = _orthonormal_basis(u)
    planar = np.column_stack([points @ e1, points @ e2])
    centre2, radius = smallest_enclosing_circle(planar)
    t = points @ u
    rho = np.linalg.norm(planar - centre2, axis=1)
    # a point at axial t and radial rho is inside when the axis reaches within sqrt(r^2 - rho^2) of
    # t
    half = np.sqrt(np.maximum(radius * radius - rho * rho, 0.0))
    t0, t1 = float(np.min(t + half)), float(np.max(t - half))
    if t0 > t1:     # a flat set: a sphere anywhere in [t1, t0] along the axis holds it
        t0 = t1 = 0.5 * (t0 + t1)
    base = centre2[0] * e1 + centre2[1] * e2
    return base + t0 * u, base + t1 * u, radius


def capsule_volume(a, b, radius) -> float:
    """Volume of the capsule [a, b] of radius r, cubic metres."""
    length = float(np.linalg.norm(np.asarray(b, float) - np.asarray(a, float)))
    return float(np.pi * radius ** 2 * length + 4.0 / 3.0 * np.pi * radius ** 3)


def fit_capsule(points, directions=None) -> tuple[np.ndarray, np.ndarray, float]:
    """
    Return a small capsule enclosing the points (N, 3): (a (3,), b (3,), radius).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        The points to enclose, metres.
    directions : array_like, shape (D, 3), optional
        Candidate axis directions (need not be unit). Default: the points' three principal axes
        and the three coordinate axes of their frame.

    Returns the least-volume capsule over the candidates; every point lies within ``radius``
    of the segment [a, b] (up to rounding).

    """
    points = _points(points)
    if directions is None:
        centred = points - points.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        directions = np.vstack([vt, np.eye(3)])
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    best, best_volume = None, np.inf
    for direction in directions:
        norm = np.linalg.norm(direction)
        if not np.isfinite(norm) or norm < 1e-12:
            raise ValueError(f'axis directions must be non-zero and finite, got {direction}')
        a, b, radius = _capsule_along(points, direction / norm)
        volume = capsule_volume(a, b, radius)
        if volume < best_volume:
            best, best_volume = (a, b, radius), volume
    a, b, radius = best
    # the circle's tolerance may leave a point a hair outside: grow the radius to hold them all
    return a, b, max(radius, segment_radius(points, a, b))
