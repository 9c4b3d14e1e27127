"""
numba kernel of :func:`mvee_avoidance.core.geometry.segments_vs_primitives`.

The same algorithms as the plain-numpy reference functions in ``geometry.py`` (read those
first), written on 3-tuples of floats so that nothing is allocated inside the loops. Private:
call it through ``geometry.segments_vs_primitives``, which validates the input. Compiled
lazily on the first call and cached on disk (``cache=True``), so importing this module costs
only numba's own import.
"""
import math

import numpy as np

from numba import njit

# numba freezes globals into the cached machine code and only re-compiles when *this* file
# changes, so the constants are repeated here rather than imported from geometry.py; a test
# checks that both files agree.
TINY_LENGTH = 1e-12
PARALLEL_SIN_SQUARED = 1e-14
TIE_TOLERANCE = 1e-12
_TINY_SQUARED = TINY_LENGTH * TINY_LENGTH


# --- 3-vector helpers on tuples ---------------------------------------------------------------

@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True)
def _axpy(a, s, b):
    """Return a + s * b."""
    return (a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2])


@njit(cache=True)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _norm(a):
    return math.sqrt(_dot(a, a))


@njit(cache=True)
def _clamp01(x):
    return min(max(x, 0.0), 1.0)


@njit(cache=True)
def _unit_perpendicular(v):
    ax, ay, az = abs(v[0]), abs(v[1]), abs(v[2])
    if ax <= ay and ax <= az:
        w = _cross(v, (1.0, 0.0, 0.0))
    elif ay <= az:
        w = _cross(v, (0.0, 1.0, 0.0))
    else:
        w = _cross(v, (0.0, 0.0, 1.0))
    length = _norm(w)
    return (w[0] / length, w[1] / length, w[2] / length)


@njit(cache=True)
def _row(array, i):
    return (array[i, 0], array[i, 1], array[i, 2])


@njit(cache=True)
def _to_local(p, center, rotation, j):
    """rotation[j].T @ (p - center)."""
    d = _sub(p, center)
    return (rotation[j, 0, 0] * d[0] + rotation[j, 1, 0] * d[1] + rotation[j, 2, 0] * d[2],
            rotation[j, 0, 1] * d[0] + rotation[j, 1, 1] * d[1] + rotation[j, 2, 1] * d[2],
            rotation[j, 0, 2] * d[0] + rotation[j, 1, 2] * d[1] + rotation[j, 2, 2] * d[2])


@njit(cache=True)
def _rotate(v, rotation, j):
    """rotation[j] @ v."""
    return (rotation[j, 0, 0] * v[0] + rotation[j, 0, 1] * v[1] + rotation[j, 0, 2] * v[2],
            rotation[j, 1, 0] * v[0] + rotation[j, 1, 1] * v[1] + rotation[j, 1, 2] * v[2],
            rotation[j, 2, 0] * v[0] + rotation[j, 2, 1] * v[1] + rotation[j, 2, 2] * v[2])


# --- segment vs segment ---------------------------------------------------------------------

@njit(cache=True)
def _point_segment_parameter(p, a, d):
    dd = _dot(d, d)
    if dd <= _TINY_SQUARED:
        return 0.0
    return _clamp01(_dot(_sub(p, a), d) / dd)


@njit(cache=True)
def _gap(p1, d1, s, p2, d2, t):
    return _norm(_sub(_axpy(p1, s, d1), _axpy(p2, t, d2)))


@njit(cache=True)
def _parallel_parameters(p1, d1, p2, d2):
    s_best = 0.0
    t_best = _point_segment_parameter(p1, p2, d2)
    g_best = _gap(p1, d1, s_best, p2, d2, t_best)
    t = _point_segment_parameter(_axpy(p1, 1.0, d1), p2, d2)
    g = _gap(p1, d1, 1.0, p2, d2, t)
    if g < g_best - TIE_TOLERANCE:
        s_best, t_best, g_best = 1.0, t, g
    s = _point_segment_parameter(p2, p1, d1)
    g = _gap(p1, d1, s, p2, d2, 0.0)
    if g < g_best - TIE_TOLERANCE:
        s_best, t_best, g_best = s, 0.0, g
    s = _point_segment_parameter(_axpy(p2, 1.0, d2), p1, d1)
    g = _gap(p1, d1, s, p2, d2, 1.0)
    if g < g_best - TIE_TOLERANCE:
        s_best, t_best, g_best = s, 1.0, g
    return s_best, t_best


@njit(cache=True)
def _segment_segment_parameters(p1, d1, p2, d2):
    r = _sub(p1, p2)
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    if a <= _TINY_SQUARED and e <= _TINY_SQUARED:
        return 0.0, 0.0
    if a <= _TINY_SQUARED:
        return 0.0, _clamp01(f / e)
    c = _dot(d1, r)
    if e <= _TINY_SQUARED:
        return _clamp01(-c / a), 0.0
    b = _dot(d1, d2)
    denominator = a * e - b * b
    if denominator <= PARALLEL_SIN_SQUARED * a * e:
        return _parallel_parameters(p1, d1, p2, d2)
    s = _clamp01((b * f - c * e) / denominator)
    t = (b * s + f) / e
    if t < 0.0:
        return _clamp01(-c / a), 0.0
    if t > 1.0:
        return _clamp01((b - c) / a), 1.0
    return s, t


@njit(cache=True)
def _segment_segment(p1, q1, p2, q2):
    d1 = _sub(q1, p1)
    d2 = _sub(q2, p2)
    s, t = _segment_segment_parameters(p1, d1, p2, d2)
    c1 = _axpy(p1, s, d1)
    c2 = _axpy(p2, t, d2)
    return _norm(_sub(c1, c2)), c1, c2


# --- capsule --------------------------------------------------------------------------------

@njit(cache=True)
def _capsule_direction(from_axis, query_direction, axis_direction):
    length = _norm(from_axis)
    if length > TINY_LENGTH:
        return (from_axis[0] / length, from_axis[1] / length, from_axis[2] / length)
    both = _cross(query_direction, axis_direction)
    scale = _norm(query_direction) * _norm(axis_direction)
    both_length = _norm(both)
    if both_length > 1e-9 * scale and scale > 0.0:
        return (both[0] / both_length, both[1] / both_length, both[2] / both_length)
    if _dot(axis_direction, axis_direction) > _TINY_SQUARED:
        return _unit_perpendicular(axis_direction)
    if _dot(query_direction, query_direction) > _TINY_SQUARED:
        return _unit_perpendicular(query_direction)
    return (0.0, 0.0, 1.0)


@njit(cache=True)
def _segment_capsule(p, q, a, b, radius):
    distance, on_segment, on_axis = _segment_segment(p, q, a, b)
    normal = _capsule_direction(_sub(on_segment, on_axis), _sub(q, p), _sub(b, a))
    return distance - radius, on_segment, _axpy(on_axis, radius, normal), normal


# --- box (all in the box frame: the box is [-h, h]) -----------------------------------------

@njit(cache=True)
def _point_box_local(q, h):
    e0 = abs(q[0]) - h[0]
    e1 = abs(q[1]) - h[1]
    e2 = abs(q[2]) - h[2]
    if e0 > 0.0 or e1 > 0.0 or e2 > 0.0:
        o0, o1, o2 = max(e0, 0.0), max(e1, 0.0), max(e2, 0.0)
        distance = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        closest = (min(max(q[0], -h[0]), h[0]), min(max(q[1], -h[1]), h[1]),
                   min(max(q[2], -h[2]), h[2]))
        normal = (math.copysign(o0, q[0]) / distance, math.copysign(o1, q[1]) / distance,
                  math.copysign(o2, q[2]) / distance)
        return distance, closest, normal
    # Nearest face: largest excess, ties (within TIE_TOLERANCE) to the lower axis.
    k = 0
    best = e0
    if e1 > best + TIE_TOLERANCE:
        k, best = 1, e1
    if e2 > best + TIE_TOLERANCE:
        k = 2
    side = 1.0 if q[k] >= -TIE_TOLERANCE else -1.0
    signed = side * q[k] - h[k]
    if k == 0:
        return signed, (side * h[0], q[1], q[2]), (side, 0.0, 0.0)
    if k == 1:
        return signed, (q[0], side * h[1], q[2]), (0.0, side, 0.0)
    return signed, (q[0], q[1], side * h[2]), (0.0, 0.0, side)


@njit(cache=True)
def _lines_minimum(intercepts, slopes, t):
    depth = intercepts[0] + t * slopes[0]
    for i in range(1, 6):
        depth = min(depth, intercepts[i] + t * slopes[i])
    return depth


@njit(cache=True)
def _deepest_point_parameter(p, d, h):
    """See geometry._deepest_point_parameter: max over [0, 1] of the min of six lines."""
    intercepts = (h[0] - p[0], h[1] - p[1], h[2] - p[2], h[0] + p[0], h[1] + p[1], h[2] + p[2])
    slopes = (-d[0], -d[1], -d[2], d[0], d[1], d[2])
    t_best = 0.0
    depth_best = _lines_minimum(intercepts, slopes, 0.0)
    depth = _lines_minimum(intercepts, slopes, 1.0)
    if depth > depth_best + TIE_TOLERANCE:
        t_best, depth_best = 1.0, depth
    for i in range(6):
        for j in range(i + 1, 6):
            if slopes[i] != slopes[j]:
                t = (intercepts[j] - intercepts[i]) / (slopes[i] - slopes[j])
                if 0.0 < t < 1.0:
                    depth = _lines_minimum(intercepts, slopes, t)
                    if depth > depth_best + TIE_TOLERANCE:
                        t_best, depth_best = t, depth
    return t_best, depth_best


@njit(cache=True)
def _place(k, i, vk, vi, vj):
    """Return the 3-tuple with value vk at index k, vi at index i and vj at the remaining index."""
    x = vk if k == 0 else (vi if i == 0 else vj)
    y = vk if k == 1 else (vi if i == 1 else vj)
    z = vk if k == 2 else (vi if i == 2 else vj)
    return (x, y, z)


@njit(cache=True)
def _segment_box_local(p, q, h):
    d = _sub(q, p)
    t, depth = _deepest_point_parameter(p, d, h)
    if depth >= 0.0:
        x = _axpy(p, t, d)
        signed, closest, normal = _point_box_local(x, h)
        return signed, x, closest, normal
    # Separated: exact minimum over both endpoints and the 12 edges (argument in geometry.py).
    best_distance, best_y, _ = _point_box_local(p, h)
    best_x = p
    distance, closest, _ = _point_box_local(q, h)
    if distance < best_distance - TIE_TOLERANCE:
        best_distance, best_x, best_y = distance, q, closest
    for k in range(3):
        i = (k + 1) % 3
        j = (k + 2) % 3
        for si in (-1.0, 1.0):
            for sj in (-1.0, 1.0):
                start = _place(k, i, -h[k], si * h[i], sj * h[j])
                end = _place(k, i, h[k], si * h[i], sj * h[j])
                distance, x, y = _segment_segment(p, q, start, end)
                if distance < best_distance - TIE_TOLERANCE:
                    best_distance, best_x, best_y = distance, x, y
    if best_distance > TINY_LENGTH:
        g = _sub(best_x, best_y)
        normal = (g[0] / best_distance, g[1] / best_distance, g[2] / best_distance)
    else:
        normal = _point_box_local(best_x, h)[2]
    return best_distance, best_x, best_y, normal


# --- the batched query ------------------------------------------------------------------------

@njit(cache=True)
def _store(out, i, j, v):
    out[i, j, 0] = v[0]
    out[i, j, 1] = v[1]
    out[i, j, 2] = v[2]


@njit(cache=True, fastmath=False)
def segments_vs_primitives_kernel(seg_start, seg_end, seg_radius, capsule_a, capsule_b,
                                  capsule_radius, box_center, box_rotation, box_half_extents,
                                  clearance, robot_point, obstacle_point, normal):
    """
    Fill clearance (S, P), robot_point, obstacle_point, normal (S, P, 3) in place.

    Column j < Nc is capsule j, column Nc + j box j. The caller has checked the shapes and
    the primitives; the robot segments are checked here, where it costs nanoseconds.

    Returns
    -------
    int
        0 on success (outputs filled), else the first problem found in the robot segments
        (nothing filled): 1 seg_start not finite, 2 seg_end not finite, 3 seg_radius not
        finite, 4 seg_radius negative.

    """
    n_segments = seg_start.shape[0]
    for i in range(n_segments):
        for k in range(3):
            if not math.isfinite(seg_start[i, k]):
                return 1
            if not math.isfinite(seg_end[i, k]):
                return 2
        if not math.isfinite(seg_radius[i]):
            return 3
        if seg_radius[i] < 0.0:
            return 4
    n_capsules = capsule_a.shape[0]
    for i in range(n_segments):
        p = _row(seg_start, i)
        q = _row(seg_end, i)
        for j in range(n_capsules):
            signed, x, y, n = _segment_capsule(p, q, _row(capsule_a, j), _row(capsule_b, j),
                                               capsule_radius[j])
            clearance[i, j] = signed - seg_radius[i]
            _store(robot_point, i, j, x)
            _store(obstacle_point, i, j, y)
            _store(normal, i, j, n)
        for j in range(box_center.shape[0]):
            c = _row(box_center, j)
            signed, x, y, n = _segment_box_local(
                _to_local(p, c, box_rotation, j), _to_local(q, c, box_rotation, j),
                _row(box_half_extents, j))
            column = n_capsules + j
            clearance[i, column] = signed - seg_radius[i]
            _store(robot_point, i, column, _axpy(c, 1.0, _rotate(x, box_rotation, j)))
            _store(obstacle_point, i, column, _axpy(c, 1.0, _rotate(y, box_rotation, j)))
            _store(normal, i, column, _rotate(n, box_rotation, j))
    return 0


@njit(cache=True)
def cap_boxes_kernel(obstacle_id, n_capsules, box_margin, clearance, robot_point, obstacle_point,
                     normal):
    """
    Raise every box column to its obstacle's nearest capsule clearance less the margin.

    Raise every box column to (its obstacle's nearest capsule - margin), taking that capsule's
    witness points and normal where the bound applies; see geometry.segments_vs_primitives.
    """
    n_segments, n_primitives = clearance.shape
    for j in range(n_capsules, n_primitives):
        margin = box_margin[j - n_capsules]
        if not margin < np.inf:
            continue
        for i in range(n_segments):
            best = -1
            for c in range(n_capsules):
                if obstacle_id[c] == obstacle_id[j] \
                        and (best < 0 or clearance[i, c] < clearance[i, best]):
                    best = c
            if best < 0:
                continue
            lower = clearance[i, best] - margin
            if clearance[i, j] < lower:
                clearance[i, j] = lower
                for k in range(3):
                    robot_point[i, j, k] = robot_point[i, best, k]
                    normal[i, j, k] = normal[i, best, k]
                    obstacle_point[i, j, k] = (obstacle_point[i, best, k]
                                               + margin * normal[i, best, k])
