"""
Distance geometry between the robot's segments and the obstacle primitives (METHOD.md 4-6).

Two layers live here:

- readable plain-numpy scalar functions, one pair of shapes each (point / segment against
  segment, cuboid, cylinder, capsule), which validate their input and are the reference;
- the batched query :func:`segments_vs_primitives` (every robot segment against every
  primitive of a :class:`PrimitiveSet`), the controller's hot path. Its numba kernel lives in
  :mod:`mvee_avoidance.core.geometry._distance_kernels`, which is imported (and JIT-compiled, or
  loaded
  from numba's on-disk cache) on the first batched call, not when this module is imported.

Conventions: float64 arrays, metres. A ``rotation`` is a proper rotation matrix (orthonormal to
1e-6, determinant +1) whose *columns* are the primitive's axes in the world frame, so a world
point ``p`` has local coordinates ``rotation.T @ (p - center)``. Signed distances are negative
when the shapes overlap; for a point inside a solid the signed distance is minus its depth (the
distance to the nearest surface point) and the "closest point" is that nearest surface point.
Where the witness points are not unique (parallel segments, a point equally near two faces, a
plateau of deepest points) the first candidate found is kept (see ``TIE_TOLERANCE``), the same
way in the reference functions and in the kernel.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mvee_avoidance.core.validation import finite_array, nonnegative, positive, shape_text

__all__ = ['TINY_LENGTH', 'PARALLEL_SIN_SQUARED', 'TIE_TOLERANCE', 'ROTATION_TOLERANCE',
           'segment_segment', 'point_box', 'segment_box', 'point_capsule', 'segment_capsule',
           'point_cylinder', 'superquadric_inside_outside', 'cuboid_inside_outside',
           'cylinder_inside_outside', 'PrimitiveSet', 'Clearances', 'segments_vs_primitives',
           'cap_boxes', 'warm_up']

# Below this length (metres) a segment counts as a point and a distance as zero (where a
# direction has to be derived from it). Far below any size the perception or the arm produce.
TINY_LENGTH = 1e-12
_TINY_SQUARED = TINY_LENGTH * TINY_LENGTH
# Segments whose direction cross product satisfies a*e - b^2 <= this * a*e (sin^2 of the angle)
# are treated as parallel. At this level a*e - b^2 is still a few hundred rounding units, and
# the parallel branch below is exact for parallel segments, within about 1e-7 * length otherwise.
PARALLEL_SIN_SQUARED = 1e-14
# Where several candidates (faces, edges, endpoints) are equally good, the first one found is
# kept unless a later one is better by more than this (metres). This makes ties (generic: the
# deepest point of a segment in a box is where two faces are equally near) resolve the same
# way in this reference and in the numba kernel despite their different rounding, at a cost
# of at most this much in the reported value.
TIE_TOLERANCE = 1e-12
ROTATION_TOLERANCE = 1e-6
_UP = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------------


def _check_rotations(rotations: np.ndarray, name: str) -> None:
    """Raise unless every (3, 3) matrix in ``rotations`` (..., 3, 3) is a proper rotation."""
    if rotations.size == 0:
        return
    gram = np.einsum('...ji,...jk->...ik', rotations, rotations)
    error = np.abs(gram - np.eye(3)).max(axis=(-2, -1))
    if np.any(error > ROTATION_TOLERANCE):
        worst = float(error.max())
        raise ValueError(f'{name} must be orthonormal (R^T R = I to {ROTATION_TOLERANCE:g}), '
                         f'off by {worst:.3g}')
    if np.any(np.linalg.det(rotations) < 0.0):
        raise ValueError(f'{name} must be a proper rotation (determinant +1), got a reflection')


def _as_rotation(value, name: str = 'rotation') -> np.ndarray:
    rotation = finite_array(value, name, (3, 3))
    _check_rotations(rotation, name)
    return rotation


def _as_half_extents(value, name: str = 'half_extents') -> np.ndarray:
    half_extents = finite_array(value, name, (3,))
    if np.any(half_extents < 0.0):
        raise ValueError(f'{name} must be >= 0, got {half_extents}')
    return half_extents


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------

def _clamp01(x: float) -> float:
    return min(max(x, 0.0), 1.0)


def _unit_perpendicular(v: np.ndarray) -> np.ndarray:
    """Return a unit vector perpendicular to the non-zero ``v``, chosen deterministically."""
    # Cross with the coordinate axis least aligned with v: never (nearly) parallel to it.
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(v)))] = 1.0
    w = np.cross(v, axis)
    return w / np.linalg.norm(w)


def _point_segment_parameter(p: np.ndarray, a: np.ndarray, d: np.ndarray) -> float:
    """Parameter t in [0, 1] of the point of segment a + t d closest to p."""
    dd = d @ d
    if dd <= _TINY_SQUARED:
        return 0.0
    return _clamp01(((p - a) @ d) / dd)


# --------------------------------------------------------------------------------------------
# segment vs segment
# --------------------------------------------------------------------------------------------

def _segment_segment_parameters(p1, d1, p2, d2) -> tuple[float, float]:
    """Parameters (s, t) of a closest pair p1 + s d1, p2 + t d2 (Ericson 5.1.9)."""
    r = p1 - p2
    a = d1 @ d1
    e = d2 @ d2
    f = d2 @ r
    if a <= _TINY_SQUARED and e <= _TINY_SQUARED:
        return 0.0, 0.0
    if a <= _TINY_SQUARED:
        return 0.0, _clamp01(f / e)
    c = d1 @ r
    if e <= _TINY_SQUARED:
        return _clamp01(-c / a), 0.0
    b = d1 @ d2
    denominator = a * e - b * b
    if denominator <= PARALLEL_SIN_SQUARED * a * e:
        return _parallel_segment_parameters(p1, d1, p2, d2)
    s = _clamp01((b * f - c * e) / denominator)
    t = (b * s + f) / e
    if t < 0.0:
        return _clamp01(-c / a), 0.0
    if t > 1.0:
        return _clamp01((b - c) / a), 1.0
    return s, t


def _parallel_segment_parameters(p1, d1, p2, d2) -> tuple[float, float]:
    """
    Closest pair of (near-)parallel segments: the best endpoint-vs-segment pair.

    Parallel segments always have a closest pair with an endpoint in it, so this is exact for
    them; Ericson's own branch (s = 0) can miss the pair at the other end of segment 1 when the
    segments are only nearly parallel.
    """
    candidates = (
        (0.0, _point_segment_parameter(p1, p2, d2)),
        (1.0, _point_segment_parameter(p1 + d1, p2, d2)),
        (_point_segment_parameter(p2, p1, d1), 0.0),
        (_point_segment_parameter(p2 + d2, p1, d1), 1.0),
    )
    best, best_gap = candidates[0], np.inf
    for s, t in candidates:
        gap = np.linalg.norm(p1 + s * d1 - p2 - t * d2)
        if gap < best_gap - TIE_TOLERANCE:
            best, best_gap = (s, t), gap
    return best


def segment_segment(p1, q1, p2, q2):
    """
    Closest points of two segments [p1, q1] and [p2, q2] (Ericson 5.1.9).

    Zero-length segments (points), parallel, collinear and crossing segments are all handled;
    where the closest pair is not unique (parallel overlap) one valid pair is returned.

    Parameters
    ----------
    p1, q1, p2, q2 : array_like, shape (3,)
        Segment endpoints, metres.

    Returns
    -------
    distance : float
        Minimum distance between the segments, metres (>= 0).
    c1, c2 : numpy.ndarray, shape (3,)
        The closest points on segment 1 and segment 2; ``|c1 - c2| == distance``.

    """
    p1 = finite_array(p1, 'p1', (3,))
    q1 = finite_array(q1, 'q1', (3,))
    p2 = finite_array(p2, 'p2', (3,))
    q2 = finite_array(q2, 'q2', (3,))
    return _segment_segment(p1, q1, p2, q2)


def _segment_segment(p1, q1, p2, q2):
    d1 = q1 - p1
    d2 = q2 - p2
    s, t = _segment_segment_parameters(p1, d1, p2, d2)
    c1 = p1 + s * d1
    c2 = p2 + t * d2
    return float(np.linalg.norm(c1 - c2)), c1, c2


# --------------------------------------------------------------------------------------------
# cuboid (box)
# --------------------------------------------------------------------------------------------

def _point_box_local(q: np.ndarray, h: np.ndarray):
    """Signed distance, closest surface point and outward normal, all in the box frame."""
    excess = np.abs(q) - h
    if np.any(excess > 0.0):
        outside = np.maximum(excess, 0.0)
        distance = float(np.linalg.norm(outside))
        closest = np.clip(q, -h, h)
        # q_k != 0 wherever excess_k > 0, so the sign is never 0 where it matters.
        normal = np.sign(q) * outside / distance
        return distance, closest, normal
    # Inside (or on the surface): the nearest face is the one with the smallest h_k - |q_k|.
    k = 0
    for axis in (1, 2):
        if excess[axis] > excess[k] + TIE_TOLERANCE:
            k = axis
    side = 1.0 if q[k] >= -TIE_TOLERANCE else -1.0
    closest = q.copy()
    closest[k] = side * h[k]
    normal = np.zeros(3)
    normal[k] = side
    return float(side * q[k] - h[k]), closest, normal


def point_box(p, center, rotation, half_extents, return_normal: bool = False):
    """
    Signed distance from a point to a solid box (cuboid) and the closest surface point.

    METHOD.md section 6: q = R^T (p - c), delta = max(|q| - h, 0) per axis; d = |delta| outside,
    d = -min(h - |q|) inside.

    Parameters
    ----------
    p : array_like, shape (3,)
        The point, metres.
    center : array_like, shape (3,)
        Box center, metres.
    rotation : array_like, shape (3, 3)
        Proper rotation whose columns are the box axes.
    half_extents : array_like, shape (3,)
        Half side lengths along the box axes, metres (>= 0).
    return_normal : bool
        Also return the outward unit normal.

    Returns
    -------
    signed_distance : float
        Distance to the box outside, minus the depth inside, 0 on the surface (metres).
    closest_on_box : numpy.ndarray, shape (3,)
        Closest box point (outside) or nearest surface point (inside).
    normal : numpy.ndarray, shape (3,)
        Only if ``return_normal``: unit vector from the box to the point outside
        (``(p - closest) / distance``), the nearest face's outward normal inside.

    """
    p = finite_array(p, 'p', (3,))
    center = finite_array(center, 'center', (3,))
    rotation = _as_rotation(rotation)
    half_extents = _as_half_extents(half_extents)
    signed, closest, normal = _point_box_local(rotation.T @ (p - center), half_extents)
    closest = center + rotation @ closest
    if return_normal:
        return signed, closest, rotation @ normal
    return signed, closest


def _box_edges(h: np.ndarray):
    """Return the 12 edges of the box [-h, h] as (start, end) pairs in the box frame."""
    edges = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for si in (-1.0, 1.0):
            for sj in (-1.0, 1.0):
                start = np.empty(3)
                start[k], start[i], start[j] = -h[k], si * h[i], sj * h[j]
                end = start.copy()
                end[k] = h[k]
                edges.append((start, end))
    return edges


def _deepest_point_parameter(p: np.ndarray, d: np.ndarray, h: np.ndarray) -> tuple[float, float]:
    """
    Parameter t in [0, 1] maximising the inside depth of p + t d in the box [-h, h], and it.

    The inside depth min_k (h_k - |q_k|) is the minimum of the six lines h_k -/+ (p_k + t d_k),
    a concave piecewise-linear function of t: its maximum over [0, 1] is at t = 0, t = 1 or
    where two of the lines cross, so evaluating it there is exact.
    """
    intercepts = np.concatenate([h - p, h + p])
    slopes = np.concatenate([-d, d])
    candidates = [0.0, 1.0]
    for i in range(6):
        for j in range(i + 1, 6):
            if slopes[i] != slopes[j]:
                t = (intercepts[j] - intercepts[i]) / (slopes[i] - slopes[j])
                if 0.0 < t < 1.0:
                    candidates.append(t)
    best_t, best_depth = 0.0, -np.inf
    for t in candidates:
        depth = float(np.min(intercepts + t * slopes))
        if depth > best_depth + TIE_TOLERANCE:
            best_t, best_depth = t, depth
    return best_t, best_depth


def _segment_box_local(p: np.ndarray, q: np.ndarray, h: np.ndarray):
    """Signed distance, segment point, box point and normal, all in the box frame."""
    d = q - p
    t, depth = _deepest_point_parameter(p, d, h)
    if depth >= 0.0:
        # The segment meets the box: report its deepest point and that point's nearest face.
        x = p + t * d
        signed, closest, normal = _point_box_local(x, h)
        return signed, x, closest, normal
    # Separated. A closest pair of the segment and the box then has the box point on the
    # surface, and either the segment point is an endpoint (endpoint vs box), or the box point
    # is on an edge or a vertex (segment vs that edge), or the box point is inside a face: then
    # the segment is parallel to that face (else sliding along the segment would get closer),
    # the distance stays the same while sliding until an endpoint or an edge of the face is
    # reached, and that pair is found by one of the other two tests. So the minimum over the
    # two endpoints and the twelve edges is the exact distance.
    best_distance = np.inf
    best_x = best_y = None
    for endpoint in (p, q):
        distance, closest, _ = _point_box_local(endpoint, h)
        if distance < best_distance - TIE_TOLERANCE:
            best_distance, best_x, best_y = distance, endpoint, closest
    for start, end in _box_edges(h):
        distance, x, y = _segment_segment(p, q, start, end)
        if distance < best_distance - TIE_TOLERANCE:
            best_distance, best_x, best_y = distance, x, y
    if best_distance > TINY_LENGTH:
        normal = (best_x - best_y) / best_distance
    else:
        normal = _point_box_local(best_x, h)[2]
    return best_distance, best_x, best_y, normal


def segment_box(p, q, center, rotation, half_extents, return_normal: bool = False):
    """
    Exact signed distance between a segment and a solid box, with the witness points.

    Separated: the minimum over both endpoints against the box and the segment against the 12
    box edges (exact, see ``_segment_box_local``). Overlapping: minus the penetration depth, the
    largest inside depth of any segment point.

    Parameters
    ----------
    p, q : array_like, shape (3,)
        Segment endpoints, metres.
    center, rotation, half_extents
        The box, as in :func:`point_box`.
    return_normal : bool
        Also return the unit normal from the box to the segment.

    Returns
    -------
    signed_distance : float
        > 0 separated, 0 touching, < 0 exactly when the segment enters the box's interior.
    c_segment : numpy.ndarray, shape (3,)
        Closest segment point (separated) or its deepest point in the box (overlapping).
    c_box : numpy.ndarray, shape (3,)
        Closest box point (separated) or the surface point nearest ``c_segment`` (overlapping).
    normal : numpy.ndarray, shape (3,)
        Only if ``return_normal``: ``(c_segment - c_box) / distance`` when separated, the
        outward normal of the face at ``c_box`` when touching or overlapping.

    """
    p = finite_array(p, 'p', (3,))
    q = finite_array(q, 'q', (3,))
    center = finite_array(center, 'center', (3,))
    rotation = _as_rotation(rotation)
    half_extents = _as_half_extents(half_extents)
    signed, x, y, normal = _segment_box_local(
        rotation.T @ (p - center), rotation.T @ (q - center), half_extents)
    result = (signed, center + rotation @ x, center + rotation @ y)
    return result + (rotation @ normal,) if return_normal else result


# --------------------------------------------------------------------------------------------
# capsule (sphere = zero-length capsule)
# --------------------------------------------------------------------------------------------

def _capsule_direction(from_axis: np.ndarray, query_direction, axis_direction) -> np.ndarray:
    """
    Return unit vector from the capsule axis towards the query, with fallbacks when they touch.

    ``from_axis`` is query point minus axis point. When it vanishes (the query point lies on the
    axis) the direction is taken perpendicular to both the query segment and the axis (the way
    out for crossing segments), else perpendicular to whichever of them has a length, else +z.
    """
    length = np.linalg.norm(from_axis)
    if length > TINY_LENGTH:
        return from_axis / length
    if query_direction is not None:
        both = np.cross(query_direction, axis_direction)
        scale = np.linalg.norm(query_direction) * np.linalg.norm(axis_direction)
        if np.linalg.norm(both) > 1e-9 * scale and scale > 0.0:
            return both / np.linalg.norm(both)
    if axis_direction @ axis_direction > _TINY_SQUARED:
        return _unit_perpendicular(axis_direction)
    if query_direction is not None and query_direction @ query_direction > _TINY_SQUARED:
        return _unit_perpendicular(query_direction)
    return _UP.copy()


def point_capsule(p, a, b, radius):
    """
    Signed distance from a point to a capsule {x : dist(x, [a, b]) <= radius}.

    Parameters
    ----------
    p : array_like, shape (3,)
        The point, metres.
    a, b : array_like, shape (3,)
        Capsule axis endpoints, metres (a == b: a sphere).
    radius : float
        Capsule radius, metres (>= 0).

    Returns
    -------
    signed_distance : float
        dist(p, axis) - radius, metres.
    closest_on_surface : numpy.ndarray, shape (3,)
        The surface point nearest p (inside or out).
    outward_normal : numpy.ndarray, shape (3,)
        Unit outward surface normal there (from the axis towards p; when p is on the axis a
        fixed perpendicular to the axis, or +z for a sphere's center).

    """
    p = finite_array(p, 'p', (3,))
    a = finite_array(a, 'a', (3,))
    b = finite_array(b, 'b', (3,))
    radius = nonnegative(radius, 'radius')
    axis = b - a
    on_axis = a + _point_segment_parameter(p, a, axis) * axis
    normal = _capsule_direction(p - on_axis, None, axis)
    return float(np.linalg.norm(p - on_axis)) - radius, on_axis + radius * normal, normal


def segment_capsule(p, q, a, b, radius, return_normal: bool = False):
    """
    Signed distance between a segment [p, q] and a capsule with axis [a, b].

    Parameters
    ----------
    p, q : array_like, shape (3,)
        Segment endpoints, metres.
    a, b, radius
        The capsule, as in :func:`point_capsule`.
    return_normal : bool
        Also return the capsule's outward normal at ``c_capsule_surface``.

    Returns
    -------
    signed_distance : float
        dist(segment, axis) - radius: minus the penetration depth of the segment's deepest
        point when they overlap (negative exactly then).
    c_segment : numpy.ndarray, shape (3,)
        Closest (or deepest) segment point.
    c_capsule_surface : numpy.ndarray, shape (3,)
        The capsule surface point nearest ``c_segment``.
    normal : numpy.ndarray, shape (3,)
        Only if ``return_normal``: unit outward normal at ``c_capsule_surface``, which points
        from the capsule to ``c_segment``; when ``c_segment`` lies on the axis, perpendicular to
        both segment and axis (or another fixed perpendicular if they are parallel).

    """
    p = finite_array(p, 'p', (3,))
    q = finite_array(q, 'q', (3,))
    a = finite_array(a, 'a', (3,))
    b = finite_array(b, 'b', (3,))
    radius = nonnegative(radius, 'radius')
    distance, on_segment, on_axis = _segment_segment(p, q, a, b)
    normal = _capsule_direction(on_segment - on_axis, q - p, b - a)
    result = (distance - radius, on_segment, on_axis + radius * normal)
    return result + (normal,) if return_normal else result


# --------------------------------------------------------------------------------------------
# cylinder
# --------------------------------------------------------------------------------------------

def point_cylinder(p, center, rotation, radius, half_length):
    """
    Signed distance from a point to a solid (capped) cylinder.

    Parameters
    ----------
    p : array_like, shape (3,)
        The point, metres.
    center : array_like, shape (3,)
        Cylinder center, metres.
    rotation : array_like, shape (3, 3)
        Proper rotation; its third column ``rotation[:, 2]`` is the cylinder axis.
    radius, half_length : float
        Radius and half the length along the axis, metres (>= 0).

    Returns
    -------
    signed_distance : float
        Distance outside, minus the depth inside (metres).
    closest_on_surface : numpy.ndarray, shape (3,)
        Closest cylinder point outside, nearest surface point inside.
    outward_normal : numpy.ndarray, shape (3,)
        Unit vector from the cylinder to p outside; the outward normal of the nearest side or
        cap inside (on the axis, the side direction ``rotation[:, 0]``).

    """
    p = finite_array(p, 'p', (3,))
    center = finite_array(center, 'center', (3,))
    rotation = _as_rotation(rotation)
    radius = nonnegative(radius, 'radius')
    half_length = nonnegative(half_length, 'half_length')
    local = rotation.T @ (p - center)
    rho = float(np.hypot(local[0], local[1]))
    radial = local[:2] / rho if rho > TINY_LENGTH else np.array([1.0, 0.0])
    side = 1.0 if local[2] >= 0.0 else -1.0
    radial_excess = rho - radius
    axial_excess = abs(local[2]) - half_length
    if radial_excess > 0.0 and axial_excess > 0.0:       # beyond a rim
        distance = float(np.hypot(radial_excess, axial_excess))
        closest = np.array([radius * radial[0], radius * radial[1], side * half_length])
        normal = np.array([radial_excess * radial[0], radial_excess * radial[1],
                           side * axial_excess]) / distance
        signed = distance
    elif radial_excess > 0.0 or (radial_excess >= axial_excess and axial_excess <= 0.0):
        # Beside the curved side, or inside and nearer to it than to a cap.
        closest = np.array([radius * radial[0], radius * radial[1], local[2]])
        normal = np.array([radial[0], radial[1], 0.0])
        signed = radial_excess
    else:                                                 # beyond a cap, or nearer to it
        closest = np.array([local[0], local[1], side * half_length])
        normal = np.array([0.0, 0.0, side])
        signed = axial_excess
    return float(signed), center + rotation @ closest, rotation @ normal


# --------------------------------------------------------------------------------------------
# superquadric inside-outside function (METHOD.md section 4, paper eqs. 3-4)
# --------------------------------------------------------------------------------------------

def _local_ratios(points, center, rotation, abc):
    points = finite_array(points, 'points', (None, 3))
    center = finite_array(center, 'center', (3,))
    rotation = _as_rotation(rotation)
    abc = finite_array(abc, 'abc', (3,))
    if np.any(abc <= 0.0):
        raise ValueError(f'abc (half-axes a, b, c) must be > 0, got {abc}')
    return np.abs((points - center) @ rotation) / abc


def superquadric_inside_outside(points, center, rotation, abc, e1, e2):
    """
    Barr's superquadric inside-outside function F of each point (< 1 inside, 1 on surface).

    With p' = R^T (p - c) = (x, y, z):
    F = ((|x|/a)^(2/e2) + (|y|/b)^(2/e2))^(e2/e1) + (|z|/c)^(2/e1).
    Evaluated in log space, so small exponents (near-cuboids) neither overflow nor lose the
    inside points to underflow before the true value does.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        World points, metres.
    center : array_like, shape (3,)
        Centre, metres.
    rotation : array_like, shape (3, 3)
        Proper rotation, columns = the superquadric's x', y', z' axes.
    abc : array_like, shape (3,)
        Half-axes a, b, c along x', y', z', metres (> 0).
    e1, e2 : float
        Shape exponents (> 0): e1 along z', e2 in the x'y' plane. e1 = e2 = 1 is an ellipsoid,
        e1, e2 -> 0 a cuboid, e2 = 1 and e1 -> 0 a cylinder.

    Returns
    -------
    numpy.ndarray, shape (N,)
        F at each point (dimensionless, >= 0; may be inf far outside).

    """
    ratios = _local_ratios(points, center, rotation, abc)
    e1 = positive(e1, 'e1')
    e2 = positive(e2, 'e2')
    u, v, w = ratios.T
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        # (u^(2/e2) + v^(2/e2))^(e2/e1) = s^(2/e1) ((u/s)^(2/e2) + (v/s)^(2/e2))^(e2/e1), s = max
        s = np.maximum(u, v)
        safe_s = np.where(s > 0.0, s, 1.0)
        mixed = (u / safe_s) ** (2.0 / e2) + (v / safe_s) ** (2.0 / e2)
        log_xy = np.where(s > 0.0, (2.0 / e1) * np.log(safe_s) + (e2 / e1) * np.log(mixed),
                          -np.inf)
        log_z = (2.0 / e1) * np.log(w)
        return np.exp(np.logaddexp(log_xy, log_z))


def cuboid_inside_outside(points, center, rotation, abc):
    """
    Return the cuboid limit (e1, e2 -> 0) of the superquadric, max(|x|/a, |y|/b, |z|/c).

    It is the limit of F^(e1/2); its level set 1 is the box surface. Arguments and shapes as
    in :func:`superquadric_inside_outside`; returns shape (N,).
    """
    return _local_ratios(points, center, rotation, abc).max(axis=1)


def cylinder_inside_outside(points, center, rotation, abc):
    """
    Return the cylinder limit (e2 = 1, e1 -> 0), max(sqrt((x/a)^2 + (y/b)^2), |z|/c).

    It is the limit of F^(e1/2); its level set 1 is the surface of the (elliptic) cylinder
    about z'. Arguments and shapes as in :func:`superquadric_inside_outside`; returns (N,).
    """
    ratios = _local_ratios(points, center, rotation, abc)
    return np.maximum(np.hypot(ratios[:, 0], ratios[:, 1]), ratios[:, 2])


# --------------------------------------------------------------------------------------------
# primitive container and the batched query
# --------------------------------------------------------------------------------------------

def _frozen_array(value, name, shape, dtype=np.float64) -> np.ndarray:
    array = np.array(finite_array(value, name, shape), dtype=dtype, order='C')
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class PrimitiveSet:
    """
    The obstacle primitives: capsules (spheres are zero-length capsules) and boxes.

    Primitive j of the set is capsule j for j < Nc and box j - Nc after that. Arrays are
    validated, copied to C-contiguous float64 and made read-only on construction.

    Attributes
    ----------
    capsule_a, capsule_b : numpy.ndarray, shape (Nc, 3)
        Capsule axis endpoints, metres.
    capsule_radius : numpy.ndarray, shape (Nc,)
        Capsule radii, metres (>= 0).
    box_center : numpy.ndarray, shape (Nb, 3)
        Box centers, metres.
    box_rotation : numpy.ndarray, shape (Nb, 3, 3)
        Proper rotations whose columns are the box axes.
    box_half_extents : numpy.ndarray, shape (Nb, 3)
        Box half side lengths, metres (>= 0).
    obstacle_id : numpy.ndarray of int64, shape (Nc + Nb,)
        Which obstacle each primitive belongs to (capsules first, then boxes). Default: one
        obstacle per primitive (0, 1, 2, ...).
    box_margin : numpy.ndarray, shape (Nb,)
        How much nearer than its own obstacle's capsules a box may count, metres (>= 0, +inf
        by default: the box as it is). See :func:`segments_vs_primitives`.
    capsule_assumed : numpy.ndarray of bool, shape (Nc,)
        True for capsules perception assumes rather than sees (the occlusion shadows of
        core/perception/occlusion.py); they count as obstacles like any other, and the messages
        mark them
        (conversions: hidden capsules). Default: all False.

    """

    capsule_a: np.ndarray = None
    capsule_b: np.ndarray = None
    capsule_radius: np.ndarray = None
    box_center: np.ndarray = None
    box_rotation: np.ndarray = None
    box_half_extents: np.ndarray = None
    obstacle_id: np.ndarray = None
    box_margin: np.ndarray = None
    capsule_assumed: np.ndarray = None

    def __post_init__(self):
        def field(name, shape, default_shape):
            value = getattr(self, name)
            array = _frozen_array(np.zeros(default_shape) if value is None else value,
                                  name, shape)
            object.__setattr__(self, name, array)
            return array

        capsule_a = field('capsule_a', (None, 3), (0, 3))
        n_capsules = capsule_a.shape[0]
        field('capsule_b', (n_capsules, 3), (0, 3))
        radius = field('capsule_radius', (n_capsules,), (0,))
        if np.any(radius < 0.0):
            raise ValueError(f'capsule_radius must be >= 0, got {radius[radius < 0.0]}')
        center = field('box_center', (None, 3), (0, 3))
        n_boxes = center.shape[0]
        _check_rotations(field('box_rotation', (n_boxes, 3, 3), (0, 3, 3)), 'box_rotation')
        half_extents = field('box_half_extents', (n_boxes, 3), (0, 3))
        if np.any(half_extents < 0.0):
            raise ValueError('box_half_extents must be >= 0')
        margin = np.full(n_boxes, np.inf) if self.box_margin is None else np.array(
            self.box_margin, dtype=np.float64).reshape(-1)
        if margin.shape != (n_boxes,) or np.any(np.isnan(margin)) or np.any(margin < 0.0):
            raise ValueError(f'box_margin must be {n_boxes} values >= 0 (inf allowed), got '
                             f'{self.box_margin!r}')
        margin.flags.writeable = False
        object.__setattr__(self, 'box_margin', margin)
        assumed = np.zeros(n_capsules, dtype=bool) if self.capsule_assumed is None else np.array(
            self.capsule_assumed, dtype=bool).reshape(-1)
        if assumed.shape != (n_capsules,):
            raise ValueError(f'capsule_assumed must have {n_capsules} flags, got '
                             f'{np.shape(self.capsule_assumed)}')
        assumed.flags.writeable = False
        object.__setattr__(self, 'capsule_assumed', assumed)
        n_primitives = n_capsules + n_boxes
        ids = np.arange(n_primitives) if self.obstacle_id is None else np.asarray(
            self.obstacle_id)
        if ids.shape != (n_primitives,):
            raise ValueError(f'obstacle_id must have shape ({n_primitives},) (one per capsule '
                             f'then per box), got {ids.shape}')
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            if not (np.issubdtype(ids.dtype, np.floating) and np.all(np.isfinite(ids))
                    and np.all(ids == np.round(ids))):
                raise ValueError('obstacle_id must hold integers')
        ids = np.array(ids, dtype=np.int64)
        ids.flags.writeable = False
        object.__setattr__(self, 'obstacle_id', ids)

    @classmethod
    def empty(cls) -> 'PrimitiveSet':
        """Return a set with no primitives."""
        return cls()

    @property
    def n_capsules(self) -> int:
        return self.capsule_a.shape[0]

    @property
    def n_boxes(self) -> int:
        return self.box_center.shape[0]

    def __len__(self) -> int:
        return self.n_capsules + self.n_boxes


@dataclass(frozen=True, eq=False)
class Clearances:
    """
    Every robot segment against every primitive (result of :func:`segments_vs_primitives`).

    Attributes
    ----------
    clearance : numpy.ndarray, shape (S, P)
        Signed distance from segment i's capsule to primitive j, metres: the signed distance
        from the segment's axis to the primitive minus the segment's radius (negative when they
        overlap).
    robot_point : numpy.ndarray, shape (S, P, 3)
        The point on segment i's axis that realises it (closest, or deepest when the axis
        enters the primitive).
    obstacle_point : numpy.ndarray, shape (S, P, 3)
        The point on primitive j's surface nearest ``robot_point``.
    normal : numpy.ndarray, shape (S, P, 3)
        Unit vector from the obstacle towards the robot: ``robot_point - obstacle_point``
        normalised when the axis is outside the primitive, the primitive's outward normal at
        ``obstacle_point`` when it is on or inside it.
    obstacle_id : numpy.ndarray of int64, shape (P,)
        The obstacle each primitive belongs to (from the :class:`PrimitiveSet`).

    """

    clearance: np.ndarray
    robot_point: np.ndarray
    obstacle_point: np.ndarray
    normal: np.ndarray
    obstacle_id: np.ndarray

    def minimum(self):
        """
        Per-segment minimum clearance and the primitive attaining it.

        Returns
        -------
        min_clearance : numpy.ndarray, shape (S,)
            metres; +inf when there are no primitives.
        index : numpy.ndarray of int64, shape (S,)
            Primitive index (column of ``clearance``); -1 when there are no primitives.

        """
        n_segments, n_primitives = self.clearance.shape
        if n_primitives == 0:
            return np.full(n_segments, np.inf), np.full(n_segments, -1, dtype=np.int64)
        index = np.argmin(self.clearance, axis=1)
        return self.clearance[np.arange(n_segments), index], index.astype(np.int64)


_KERNEL_INPUT_ERRORS = {
    1: 'seg_start must be finite, got NaN or infinity',
    2: 'seg_end must be finite, got NaN or infinity',
    3: 'seg_radius must be finite, got NaN or infinity',
    4: 'seg_radius must be >= 0',
}


def _as_float64(value, name: str, shape: tuple) -> np.ndarray:
    """
    Return ``value`` as a writeable C-contiguous float64 array, without a finiteness check.

    Like validation.finite_array but without the finiteness pass, and always a writeable
    C-contiguous float64 array: the one array type the kernel is compiled for (a read-only or
    strided array would make numba compile a second specialisation in the control loop).
    """
    if not (type(value) is np.ndarray and value.dtype == np.float64
            and value.flags.c_contiguous and value.flags.writeable):
        try:
            value = np.array(value, dtype=np.float64, order='C')
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{name} must be a numeric array of shape '
                             f'{shape_text(shape)}') from exc
    if value.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(value.shape, shape)):
        raise ValueError(f'{name} must have shape {shape_text(shape)}, got {value.shape}')
    return value


def _kernels():
    # Imported on first use so that importing this module needs neither numba nor a compile.
    from mvee_avoidance.core.geometry import _distance_kernels
    return _distance_kernels


def segments_vs_primitives(seg_start, seg_end, seg_radius, primitives: PrimitiveSet) -> Clearances:
    """
    Clearance, witness points and normal for every robot segment against every primitive.

    Pair (i, j) equals :func:`segment_capsule` / :func:`segment_box` (with ``return_normal``)
    of robot segment i against primitive j, with segment i's radius subtracted, except that a
    box with a finite ``box_margin`` m counts no nearer than its own obstacle's nearest capsule
    minus m (**choice**): the box then stands for box-intersected-with-(capsules grown by m),
    whose distance is at least the larger of the two, and where that bound is the capsules'
    the witness points and normal are the capsule's. A whole-person box overlaps every link the
    person reaches towards long before the hand arrives; taken as it is, it would be the
    nearest primitive of those links, hide the hand's approach and give them the direction of
    a box face. Computed by a numba kernel; the first call in a fresh environment compiles it (a
    few seconds; later
    processes load it from numba's on-disk cache in a fraction of a second), see
    :func:`warm_up`.

    Parameters
    ----------
    seg_start, seg_end : array_like, shape (S, 3)
        Robot segment axis endpoints, metres (a zero-length segment is a sphere).
    seg_radius : array_like, shape (S,)
        Robot segment capsule radii, metres (>= 0).
    primitives : PrimitiveSet
        The obstacles (validated when it was built).

    Returns
    -------
    Clearances
        Arrays of shape (S, P) and (S, P, 3), P = len(primitives).

    """
    # Shapes here; finiteness and radius signs inside the kernel (a separate numpy pass per
    # array would cost more than the whole query).
    seg_start = _as_float64(seg_start, 'seg_start', (None, 3))
    n_segments = seg_start.shape[0]
    seg_end = _as_float64(seg_end, 'seg_end', (n_segments, 3))
    seg_radius = _as_float64(seg_radius, 'seg_radius', (n_segments,))
    if not isinstance(primitives, PrimitiveSet):
        raise ValueError(f'primitives must be a PrimitiveSet, got {type(primitives).__name__}')
    n_primitives = len(primitives)
    clearance = np.empty((n_segments, n_primitives))
    robot_point = np.empty((n_segments, n_primitives, 3))
    obstacle_point = np.empty((n_segments, n_primitives, 3))
    normal = np.empty((n_segments, n_primitives, 3))
    status = _kernels().segments_vs_primitives_kernel(
        seg_start, seg_end, seg_radius,
        primitives.capsule_a, primitives.capsule_b, primitives.capsule_radius,
        primitives.box_center, primitives.box_rotation, primitives.box_half_extents,
        clearance, robot_point, obstacle_point, normal)
    if status:
        raise ValueError(_KERNEL_INPUT_ERRORS[status])
    cap_boxes(primitives, clearance, robot_point, obstacle_point, normal)
    return Clearances(clearance, robot_point, obstacle_point, normal, primitives.obstacle_id)


def cap_boxes(primitives: PrimitiveSet, clearance, robot_point, obstacle_point, normal) -> None:
    """Apply the boxes' ``box_margin`` to the pair results (S, P), (S, P, 3), in place."""
    if primitives.n_boxes and primitives.n_capsules and np.isfinite(primitives.box_margin).any():
        _kernels().cap_boxes_kernel(primitives.obstacle_id, primitives.n_capsules,
                                    primitives.box_margin,
                                    clearance, robot_point, obstacle_point, normal)


def warm_up() -> None:
    """Compile (or load from cache) the batched kernel now, e.g. when a node starts."""
    primitives = PrimitiveSet(capsule_a=np.zeros((1, 3)), capsule_b=np.ones((1, 3)),
                              capsule_radius=np.ones(1), box_center=np.ones((1, 3)),
                              box_rotation=np.eye(3)[None], box_half_extents=np.ones((1, 3)))
    segments_vs_primitives(np.zeros((1, 3)), np.ones((1, 3)), np.ones(1), primitives)
