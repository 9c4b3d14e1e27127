"""Bounding primitives of an obstacle from its 3-D skeleton (METHOD.md section 4, second half).

* Capsules: one per polyline segment [A, B] of a skeleton branch, radius the largest r_s of the
  skeleton pixels between A and B (plus a safety inflation): one concave obstacle becomes
  several convex pieces. **choice**: "largest r_s" is taken as the largest dist(s, [A, B]) + r_s,
  which is the same when the 3-D skeleton points lie on the polyline and otherwise keeps every
  skeleton sphere inside its capsule (the polyline is simplified, and depth is noisy).
  **choice** (``fit_axis``): the axis of a capsule is the least-squares line through its span's
  sphere centres, between their extreme projections, instead of the segment between the two
  vertex points: a noisy or displaced vertex (the lifted point at a bend or a junction) would
  otherwise tilt the axis and the covering radius would grow by the tilt.
* :func:`split_spans_by_radius` (**choice**): a capsule takes the largest radius of its span, so
  a span is split while its radii spread more than a tolerance; otherwise the wide bend at an
  elbow gives the whole forearm, down to the hand, the elbow's radius.
* Capsules lying wholly inside another capsule of the same obstacle add nothing and are
  dropped (:func:`drop_contained_capsules`, exact), which keeps the controller's work small.
* Superquadric bounding box (the cuboid limit e1, e2 -> 0 of paper eqs. 3-4): frame from the
  principal axes of the skeleton points (**choice**), world-aligned for degenerate sets;
  half-extents (a, b, c) and centre from the extremes of s_j +/- r_j along those axes;
  dimension vector D = (2a, 2b, 2c); eight vertices c + R (+/-a, +/-b, +/-c).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mvee_avoidance.core.geometry import PrimitiveSet

__all__ = ['BoundingBox', 'bounding_box', 'chain_capsules', 'drop_contained_capsules',
           'split_spans_by_radius', 'assemble_primitives']

# Relative eigenvalue below which a principal direction is not determined by the points.
_DEGENERATE = 1e-10
# Power iterations of a fitted capsule axis (from the first-to-last direction, which is close).
_POWER_ITERATIONS = 20


@njit(cache=True)
def _fitted_axis(points, first, last, start, end):
    """Least-squares line through points[first:last + 1], written to ``start`` and ``end`` (3,):
    its ends at the extreme projections of the points (power iteration on the scatter matrix
    from the first-to-last direction). Scalar arithmetic: no allocation per point."""
    n = last - first + 1
    cx = cy = cz = 0.0
    for j in range(first, last + 1):
        cx += points[j, 0]
        cy += points[j, 1]
        cz += points[j, 2]
    cx, cy, cz = cx / n, cy / n, cz / n
    sxx = sxy = sxz = syy = syz = szz = 0.0
    for j in range(first, last + 1):
        ex, ey, ez = points[j, 0] - cx, points[j, 1] - cy, points[j, 2] - cz
        sxx += ex * ex
        sxy += ex * ey
        sxz += ex * ez
        syy += ey * ey
        syz += ey * ez
        szz += ez * ez
    ux = points[last, 0] - points[first, 0]
    uy = points[last, 1] - points[first, 1]
    uz = points[last, 2] - points[first, 2]
    norm = np.sqrt(ux * ux + uy * uy + uz * uz)
    if norm == 0.0:
        start[:] = points[first]
        end[:] = points[last]
        return
    ux, uy, uz = ux / norm, uy / norm, uz / norm
    for _ in range(_POWER_ITERATIONS):
        vx = sxx * ux + sxy * uy + sxz * uz
        vy = sxy * ux + syy * uy + syz * uz
        vz = sxz * ux + syz * uy + szz * uz
        nv = np.sqrt(vx * vx + vy * vy + vz * vz)
        if nv == 0.0:
            break
        ux, uy, uz = vx / nv, vy / nv, vz / nv
    low, high = np.inf, -np.inf
    for j in range(first, last + 1):
        t = (points[j, 0] - cx) * ux + (points[j, 1] - cy) * uy + (points[j, 2] - cz) * uz
        low = min(low, t)
        high = max(high, t)
    start[0], start[1], start[2] = cx + low * ux, cy + low * uy, cz + low * uz
    end[0], end[1], end[2] = cx + high * ux, cy + high * uy, cz + high * uz


@njit(cache=True)
def _chain_capsules_kernel(points, radii, offsets, vertex, fit_axis):
    n_capsules = 0
    for chain in range(offsets.size - 1):
        count = 0
        for i in range(offsets[chain], offsets[chain + 1]):
            if vertex[i]:
                count += 1
        n_capsules += max(count - 1, 1)
    a = np.empty((n_capsules, 3))
    b = np.empty((n_capsules, 3))
    radius = np.empty(n_capsules)
    start = np.empty(3)
    end = np.empty(3)
    k = 0
    for chain in range(offsets.size - 1):
        lo, hi = offsets[chain], offsets[chain + 1]
        first = -1
        for i in range(lo, hi):
            if not vertex[i]:
                continue
            if first < 0:
                first = i
                if i == hi - 1:              # a single vertex: a sphere
                    a[k] = points[i]
                    b[k] = points[i]
                    radius[k] = radii[i]
                    k += 1
                continue
            # capsule [first, i]: cover every sphere (s_j, r_j) of the span
            if fit_axis:
                _fitted_axis(points, first, i, start, end)
            else:
                start[:] = points[first]
                end[:] = points[i]
            dx = end[0] - start[0]
            dy = end[1] - start[1]
            dz = end[2] - start[2]
            length2 = dx * dx + dy * dy + dz * dz
            cover = 0.0
            for j in range(first, i + 1):
                rx = points[j, 0] - start[0]
                ry = points[j, 1] - start[1]
                rz = points[j, 2] - start[2]
                t = 0.0
                if length2 > 0.0:
                    t = min(max((rx * dx + ry * dy + rz * dz) / length2, 0.0), 1.0)
                ex, ey, ez = rx - t * dx, ry - t * dy, rz - t * dz
                cover = max(cover, np.sqrt(ex * ex + ey * ey + ez * ez) + radii[j])
            a[k] = start
            b[k] = end
            radius[k] = cover
            k += 1
            first = i
    return a, b, radius


def chain_capsules(points, radii, offsets, vertices, fit_axis: bool = False):
    """Capsules along simplified skeleton chains: one per polyline segment.

    Parameters
    ----------
    points : numpy.ndarray, shape (T, 3)
        3-D axis points s_j of the chains' pixels, chains concatenated in order, metres.
    radii : numpy.ndarray, shape (T,)
        r_j of each, metres.
    offsets : numpy.ndarray of int, shape (B + 1,)
        Chain b is ``[offsets[b], offsets[b + 1])``.
    vertices : numpy.ndarray of int, shape (M,)
        Indices of the polyline vertices (Douglas-Peucker), including every chain's first and
        last point.
    fit_axis : bool
        False: a capsule's axis runs between its two vertex points. True: it is the
        least-squares line through the points of its span, between their extreme projections.

    Returns
    -------
    a, b : numpy.ndarray, shape (C, 3)
        Capsule axis endpoints: consecutive vertices of a chain, or the ends of the fitted
        axis (a sphere a = b for a chain with one vertex).
    radius : numpy.ndarray, shape (C,)
        max over the span's points j (both vertices included) of dist(s_j, [a, b]) + r_j:
        max r_s when the points lie on the axis, and in any case every sphere (s_j, r_j) of
        the span lies inside the capsule, whatever the simplification tolerance was.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64).reshape(-1)
    if radii.shape[0] != points.shape[0] or offsets[-1] != points.shape[0]:
        raise ValueError(f'chain_capsules: {points.shape[0]} points, {radii.shape[0]} radii, '
                         f'offsets ending at {offsets[-1]}')
    vertex = np.zeros(points.shape[0], dtype=np.bool_)
    vertex[np.asarray(vertices, dtype=np.int64)] = True
    vertex[offsets[:-1]] = True
    vertex[offsets[1:] - 1] = True
    return _chain_capsules_kernel(points, radii, offsets, vertex, bool(fit_axis))


@njit(cache=True)
def _split_kernel(radii, offsets, vertex, spread, ratio, min_span):
    keep = vertex.copy()
    stack = np.empty((radii.size + 1, 2), dtype=np.int64)
    low = np.empty(radii.size)
    high = np.empty(radii.size)
    for chain in range(offsets.size - 1):
        first = -1
        for i in range(offsets[chain], offsets[chain + 1]):
            if not vertex[i]:
                continue
            if first < 0:
                first = i
                continue
            top = 0
            stack[0, 0] = first
            stack[0, 1] = i
            while top >= 0:
                lo, hi = stack[top, 0], stack[top, 1]
                top -= 1
                if hi - lo < 2 * min_span:
                    continue
                r_min, r_max = np.inf, -np.inf
                for j in range(lo, hi + 1):
                    r_min = min(r_min, radii[j])
                    r_max = max(r_max, radii[j])
                if r_max - r_min <= max(spread, ratio * r_min):
                    continue
                # Split where the larger of the two parts' spreads is smallest: the spread of
                # the prefix lo..j and of the suffix j..hi from running minima and maxima.
                suffix_min, suffix_max = np.inf, -np.inf
                for j in range(hi, lo - 1, -1):
                    suffix_min = min(suffix_min, radii[j])
                    suffix_max = max(suffix_max, radii[j])
                    low[j] = suffix_min
                    high[j] = suffix_max
                prefix_min, prefix_max = np.inf, -np.inf
                best, best_spread = -1, np.inf
                for j in range(lo, hi - min_span + 1):
                    prefix_min = min(prefix_min, radii[j])
                    prefix_max = max(prefix_max, radii[j])
                    if j - lo < min_span:
                        continue
                    worst = max(prefix_max - prefix_min, high[j] - low[j])
                    if worst < best_spread:
                        best, best_spread = j, worst
                if best < 0:
                    continue
                keep[best] = True
                top += 1
                stack[top, 0] = lo
                stack[top, 1] = best
                top += 1
                stack[top, 0] = best
                stack[top, 1] = hi
            first = i
    return keep


def split_spans_by_radius(radii, offsets, vertices, spread: float, ratio: float = 0.0,
                          min_span: int = 1) -> np.ndarray:
    """Add vertices so that the radii within every span between vertices spread little.

    A span [lo, hi] of a chain whose radii spread (max - min) by more than
    max(``spread``, ``ratio`` x min) is split at the index that makes the larger of the two
    parts' spreads smallest, recursively, as long as both parts keep ``min_span`` steps.

    Parameters
    ----------
    radii : array_like, shape (T,)
        r_j of the chains' points, chains concatenated, metres.
    offsets : array_like of int, shape (B + 1,)
        Chain b is ``[offsets[b], offsets[b + 1])``.
    vertices : array_like of int, shape (M,)
        The vertices so far (e.g. Douglas-Peucker's); every chain's first and last point are
        vertices in any case.
    spread : float
        Spread always tolerated, metres, >= 0.
    ratio : float
        Spread tolerated in units of the span's smallest radius, >= 0.
    min_span : int
        Fewest steps (points - 1) of either part of a split, >= 1.

    Returns
    -------
    numpy.ndarray, shape (M',), int
        Increasing indices of the vertices, a superset of ``vertices``.
    """
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64).reshape(-1)
    if offsets.size < 2 or offsets[0] != 0 or offsets[-1] != radii.size or np.any(np.diff(offsets) < 1):
        raise ValueError('split_spans_by_radius: offsets must rise strictly from 0 to len(radii)')
    if not np.all(np.isfinite(radii)):
        raise ValueError('split_spans_by_radius: radii must be finite')
    if not (np.isfinite(spread) and spread >= 0 and np.isfinite(ratio) and ratio >= 0):
        raise ValueError(f'split_spans_by_radius: spread and ratio must be finite and >= 0, '
                         f'got {spread}, {ratio}')
    if int(min_span) < 1:
        raise ValueError(f'split_spans_by_radius: min_span must be >= 1, got {min_span}')
    vertex = np.zeros(radii.size, dtype=np.bool_)
    vertex[np.asarray(vertices, dtype=np.int64)] = True
    vertex[offsets[:-1]] = True
    vertex[offsets[1:] - 1] = True
    return np.flatnonzero(_split_kernel(radii, offsets, vertex, float(spread), float(ratio),
                                        int(min_span)))


def _point_segment_distance(points, a, b):
    """Distance of points (N, 3) to every segment [a_j, b_j] (M, 3): shape (N, M)."""
    axis = b - a
    length2 = np.einsum('ij,ij->i', axis, axis)
    rel = points[:, None, :] - a[None, :, :]
    t = np.einsum('nmk,mk->nm', rel, axis) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(np.where(length2 > 0, t, 0.0), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * axis[None], axis=2)


def drop_contained_capsules(a, b, radius, tolerance: float = 1e-9):
    """Indices of the capsules to keep: every capsule inside another one is dropped.

    A capsule is the convex hull of its two end spheres, so it lies inside a (convex) capsule
    exactly when both end spheres do: dist(end, other axis) + r <= R. Capsules are visited
    from the largest volume down, each tested against the ones kept so far (a capsule's
    container is never smaller, so it is always visited first; of identical capsules one stays).

    Parameters
    ----------
    a, b : numpy.ndarray, shape (N, 3)
        Axis endpoints, metres.
    radius : numpy.ndarray, shape (N,)
        metres.
    tolerance : float
        Slack of the containment test, metres.

    Returns
    -------
    numpy.ndarray, shape (M,), int
        Increasing indices of the kept capsules; the union of the kept capsules is the union
        of all of them.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    n = radius.size
    if n <= 1:
        return np.arange(n)
    length = np.linalg.norm(b - a, axis=1)
    volume = np.pi * radius ** 2 * length + 4.0 / 3.0 * np.pi * radius ** 3
    order = np.argsort(-volume, kind='stable')
    inside_a = _point_segment_distance(a, a, b) + radius[:, None] <= radius[None, :] + tolerance
    inside_b = _point_segment_distance(b, a, b) + radius[:, None] <= radius[None, :] + tolerance
    contained = inside_a & inside_b          # [i, j]: capsule i inside capsule j
    inside = contained.tolist()
    kept = []
    for i in order.tolist():
        row = inside[i]
        if not any(row[j] for j in kept):
            kept.append(i)
    return np.array(sorted(kept), dtype=np.int64)


@dataclass(frozen=True)
class BoundingBox:
    """An oriented box (the cuboid superquadric) bounding one obstacle.

    Attributes
    ----------
    center : numpy.ndarray, shape (3,)
        metres.
    rotation : numpy.ndarray, shape (3, 3)
        Columns are the box axes (a proper rotation).
    half_extents : numpy.ndarray, shape (3,)
        (a, b, c), metres.
    """

    center: np.ndarray
    rotation: np.ndarray
    half_extents: np.ndarray

    @property
    def dimensions(self) -> np.ndarray:
        """Dimension vector D = (2a, 2b, 2c), metres."""
        return 2.0 * self.half_extents

    @property
    def vertices(self) -> np.ndarray:
        """The eight corners c + R (+/-a, +/-b, +/-c), shape (8, 3); bit k of the row index
        set means the minus sign on axis k."""
        signs = np.array([[1 - 2 * ((i >> k) & 1) for k in range(3)] for i in range(8)], dtype=np.float64)
        return self.center + (signs * self.half_extents) @ self.rotation.T


def _principal_frame(points) -> np.ndarray:
    """Right-handed frame (columns) of the principal axes of ``points`` (N, 3), major first.

    Signs are fixed (each axis's largest world component is positive, the third axis then
    completes a right-handed frame) so the box does not flip between similar frames. Axes the
    points do not determine (a point, collinear points) fall back to world axes.
    """
    if points.shape[0] < 2:
        return np.eye(3)
    centred = points - points.mean(axis=0)
    covariance = centred.T @ centred / points.shape[0]
    values, vectors = np.linalg.eigh(covariance)
    values, vectors = values[::-1], vectors[:, ::-1]
    scale = max(values[0], 0.0)
    if scale <= 0.0 or not np.all(np.isfinite(vectors)):
        return np.eye(3)
    first = vectors[:, 0]
    if values[1] <= _DEGENERATE * scale:
        # Collinear: the minor axes are arbitrary; take the world axis most perpendicular.
        world = np.eye(3)[np.argmin(np.abs(first))]
        second = world - first * (world @ first)
        second /= np.linalg.norm(second)
    else:
        second = vectors[:, 1]
    first = first * (1.0 if first[np.argmax(np.abs(first))] > 0 else -1.0)
    second = second * (1.0 if second[np.argmax(np.abs(second))] > 0 else -1.0)
    third = np.array([first[1] * second[2] - first[2] * second[1],
                      first[2] * second[0] - first[0] * second[2],
                      first[0] * second[1] - first[1] * second[0]])
    return np.column_stack([first, second, third])


def bounding_box(points, radii, inflation: float = 0.0, frame: str = 'principal') -> BoundingBox:
    """Oriented bounding box of spheres (s_j, r_j) (METHOD.md section 4).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Skeleton points s_j, metres, N >= 1.
    radii : array_like, shape (N,)
        r_j >= 0, metres.
    inflation : float
        Added to every half-extent, metres.
    frame : {'principal', 'world'}
        Principal axes of the s_j (world axes where they are undetermined), or world axes.

    Returns
    -------
    BoundingBox
        The smallest box with those axes containing every sphere, grown by ``inflation``.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    if points.shape[0] == 0 or radii.shape != (points.shape[0],):
        raise ValueError(f'bounding_box needs points (N, 3) with N >= 1 and radii (N,), got '
                         f'{points.shape} and {radii.shape}')
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(radii))) or np.any(radii < 0):
        raise ValueError('bounding_box points and radii must be finite, radii >= 0')
    if frame not in ('principal', 'world'):
        raise ValueError(f"frame must be 'principal' or 'world', got {frame!r}")
    rotation = _principal_frame(points) if frame == 'principal' else np.eye(3)
    local = points @ rotation
    low = (local - radii[:, None]).min(axis=0)
    high = (local + radii[:, None]).max(axis=0)
    center = rotation @ (0.5 * (low + high))
    return BoundingBox(center, rotation, 0.5 * (high - low) + float(inflation))


def assemble_primitives(capsules, boxes) -> PrimitiveSet:
    """One PrimitiveSet for all obstacles: every capsule first, then every box.

    Parameters
    ----------
    capsules : list of (obstacle_id, a (n, 3), b (n, 3), radius (n,))
    boxes : list of (obstacle_id, BoundingBox)

    Returns
    -------
    PrimitiveSet
        ``obstacle_id`` tells which obstacle every primitive belongs to.
    """
    if capsules:
        a = np.concatenate([c[1] for c in capsules])
        b = np.concatenate([c[2] for c in capsules])
        radius = np.concatenate([c[3] for c in capsules])
        capsule_ids = np.concatenate([np.full(len(c[3]), c[0], dtype=np.int64) for c in capsules])
    else:
        a = b = np.zeros((0, 3))
        radius = np.zeros(0)
        capsule_ids = np.zeros(0, dtype=np.int64)
    if boxes:
        center = np.array([box.center for _, box in boxes])
        rotation = np.array([box.rotation for _, box in boxes])
        half = np.array([box.half_extents for _, box in boxes])
        box_ids = np.array([k for k, _ in boxes], dtype=np.int64)
    else:
        center, rotation, half = np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
        box_ids = np.zeros(0, dtype=np.int64)
    return PrimitiveSet(capsule_a=a, capsule_b=b, capsule_radius=radius, box_center=center,
                        box_rotation=rotation, box_half_extents=half,
                        obstacle_id=np.concatenate([capsule_ids, box_ids]))
