"""
Bounding primitives of an obstacle from its 3-D skeleton (METHOD.md section 4, second half).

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
  dropped (:func:`drop_contained_capsules`, exact).
* :func:`merge_capsules` (**choice**): neighbouring capsules are merged while every skeleton
  sphere stays inside a capsule and every merged capsule stays within max(2 cm, 0.25 R) of the
  capsules it replaces (a proven bound), so a person is a few tens of capsules; contained
  capsules are absorbed on the way. :func:`skeleton_capsules` runs splitting, capsules and
  merging in one kernel call.
* Superquadric bounding box (the cuboid limit e1, e2 -> 0 of paper eqs. 3-4): frame from the
  principal axes of the skeleton points (**choice**), world-aligned for degenerate sets;
  half-extents (a, b, c) and centre from the extremes of s_j +/- r_j along those axes;
  dimension vector D = (2a, 2b, 2c); eight vertices c + R (+/-a, +/-b, +/-c).

The loops run in numba kernels; each keeps a plain-numpy reference beside it
(``_containers_reference``, ``_merge_capsules_reference``, ``_sphere_summary_reference``,
``_capsule_links_reference``, ``_bounding_box_reference``) that the tests compare it with.
numba's disk cache only notices changes to the file a kernel is in, so the kernels here call
no kernel of another module.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvee_avoidance.core.geometry.distance import PrimitiveSet
from mvee_avoidance.core.perception._primitives_kernels import (_chain_capsules_kernel,
                                                                _split_kernel,
                                                                _capsule_links_kernel,
                                                                _segment_segment,
                                                                _containers_kernel, _merge_kernel,
                                                                _sphere_summary_kernel,
                                                                _capsules_kernel,
                                                                _bounding_box_kernel, _DEGENERATE,
                                                                _MERGE_ITERATIONS)

__all__ = ['BoundingBox', 'MERGE_EXCESS_RATIO', 'MERGE_MAX_EXCESS', 'MERGE_SUMMARY_TOLERANCE',
           'assemble_primitives', 'bounding_box', 'capsule_links', 'capsule_spans',
           'chain_capsules', 'drop_contained_capsules', 'merge_capsules', 'skeleton_capsules',
           'sphere_summary', 'split_spans_by_radius']


def chain_capsules(points, radii, offsets, vertices, fit_axis: bool = False):
    """
    Capsules along simplified skeleton chains: one per polyline segment.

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


def split_spans_by_radius(radii, offsets, vertices, spread: float, ratio: float = 0.0,
                          min_span: int = 1) -> np.ndarray:
    """
    Add vertices so that the radii within every span between vertices spread little.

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
    if (offsets.size < 2 or offsets[0] != 0 or offsets[-1] != radii.size
            or np.any(np.diff(offsets) < 1)):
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


def capsule_spans(offsets, vertices) -> np.ndarray:
    """
    Return the span of skeleton points behind each capsule of :func:`chain_capsules`.

    Parameters
    ----------
    offsets : array_like of int, shape (B + 1,)
        Chain b is ``[offsets[b], offsets[b + 1])``.
    vertices : array_like of int, shape (M,)
        The polyline vertices (every chain's first and last point are vertices in any case).

    Returns
    -------
    numpy.ndarray, shape (C, 2), int
        (first, last) point index of every capsule, in :func:`chain_capsules`'s order:
        consecutive vertices of a chain, (v, v) for a chain with one vertex.

    """
    offsets = np.asarray(offsets, dtype=np.int64).reshape(-1)
    total = int(offsets[-1])
    vertex = np.zeros(total, dtype=np.bool_)
    vertex[np.asarray(vertices, dtype=np.int64)] = True
    vertex[offsets[:-1]] = True
    vertex[offsets[1:] - 1] = True
    index = np.flatnonzero(vertex)
    chain = np.searchsorted(offsets, index, side='right') - 1
    same = chain[1:] == chain[:-1]
    pairs = np.column_stack([index[:-1][same], index[1:][same]])
    single = np.flatnonzero(np.bincount(chain, minlength=offsets.size - 1) == 1)
    if single.size == 0:
        return pairs
    singles = np.repeat(offsets[single][:, None], 2, axis=1)
    # Chain order: each chain's spans, chains in turn (sort by first point; ties cannot occur
    # between a single-vertex chain and another chain's span).
    spans = np.concatenate([pairs, singles])
    return spans[np.argsort(spans[:, 0], kind='stable')]


def capsule_links(spans, offsets, branch_nodes=None) -> np.ndarray:
    """
    Pairs of capsules that are neighbours along the skeleton.

    Parameters
    ----------
    spans : array_like of int, shape (C, 2)
        :func:`capsule_spans`.
    offsets : array_like of int, shape (B + 1,)
        The chains.
    branch_nodes : array_like of int, shape (B, 2), optional
        Node id at each chain's start and end, -1 for a ring
        (:attr:`~mvee_avoidance.core.perception.skeleton.SkeletonGraph.branch_nodes`); without
        it, only consecutive capsules of a chain are neighbours.

    Returns
    -------
    numpy.ndarray of int, shape (L, 2)
        (i, j), i < j, possibly repeated: consecutive capsules of a chain, the two end
        capsules of a ring, and every two capsules ending at the same node.

    """
    nodes = (np.zeros((0, 2), dtype=np.int64) if branch_nodes is None
             else np.ascontiguousarray(branch_nodes, dtype=np.int64).reshape(-1, 2))
    return _capsule_links_kernel(np.ascontiguousarray(spans, dtype=np.int64).reshape(-1, 2),
                                 np.ascontiguousarray(offsets, dtype=np.int64).reshape(-1), nodes)


def _capsule_links_reference(spans, offsets, branch_nodes=None) -> np.ndarray:
    """Plain-numpy reference of :func:`capsule_links` (unique pairs, sorted)."""
    spans = np.asarray(spans, dtype=np.int64).reshape(-1, 2)
    offsets = np.asarray(offsets, dtype=np.int64).reshape(-1)
    chain = np.searchsorted(offsets, spans[:, 0], side='right') - 1
    index = np.arange(spans.shape[0])
    same = chain[1:] == chain[:-1]
    links = [np.column_stack([index[:-1][same], index[1:][same]])]
    if branch_nodes is not None and spans.shape[0]:
        nodes = np.asarray(branch_nodes, dtype=np.int64).reshape(-1, 2)
        first = np.full(offsets.size - 1, -1)
        last = np.full(offsets.size - 1, -1)
        first[chain[::-1]] = index[::-1]
        last[chain] = index
        has = first >= 0
        ring = has & (nodes[:, 0] < 0) & (last > first)
        links.append(np.column_stack([first[ring], last[ring]]))
        end_capsule = np.concatenate([first[has], last[has]])
        end_node = np.concatenate([nodes[has, 0], nodes[has, 1]])
        valid = end_node >= 0
        end_capsule, end_node = end_capsule[valid], end_node[valid]
        i, j = np.nonzero((end_node[:, None] == end_node[None, :])
                          & (end_capsule[:, None] < end_capsule[None, :]))
        links.append(np.column_stack([end_capsule[i], end_capsule[j]]))
    return np.unique(np.concatenate(links), axis=0).reshape(-1, 2)


# --- small scalar geometry shared by the kernels below ------------------------------------------


# --- capsules inside other capsules --------------------------------------------------------------

def _containers_reference(a, b, radius, tolerance=1e-9):
    """Plain-numpy reference of :func:`_containers_kernel` (the original implementation)."""
    n = radius.size
    container = np.full(n, -1, dtype=np.int64)
    if n <= 1:
        return container
    length = np.linalg.norm(b - a, axis=1)
    volume = np.pi * radius ** 2 * length + 4.0 / 3.0 * np.pi * radius ** 3
    order = np.argsort(-volume, kind='stable')
    inside_a = _point_segment_distance(a, a, b) + radius[:, None] <= radius[None, :] + tolerance
    inside_b = _point_segment_distance(b, a, b) + radius[:, None] <= radius[None, :] + tolerance
    contained = inside_a & inside_b          # [i, j]: capsule i inside capsule j
    kept = []
    for i in order:
        inside = [j for j in kept if contained[i, j]]
        if inside:
            container[i] = inside[0]
        else:
            kept.append(i)
    return container


def _point_segment_distance(points, a, b):
    """Distance of points (N, 3) to every segment [a_j, b_j] (M, 3): shape (N, M)."""
    axis = b - a
    length2 = np.einsum('ij,ij->i', axis, axis)
    rel = points[:, None, :] - a[None, :, :]
    t = np.einsum('nmk,mk->nm', rel, axis) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(np.where(length2 > 0, t, 0.0), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * axis[None], axis=2)


def _capsule_arrays(a, b, radius):
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3)
    radius = np.ascontiguousarray(radius, dtype=np.float64).reshape(-1)
    if not (a.shape == b.shape and radius.shape == (a.shape[0],)):
        raise ValueError(f'capsules: a {a.shape}, b {b.shape} and radius {radius.shape} '
                         'do not match')
    return a, b, radius


def _containers(a, b, radius, tolerance):
    n = radius.size
    if n <= 1:
        return np.full(n, -1, dtype=np.int64)
    length = np.sqrt(np.einsum('ij,ij->i', b - a, b - a))
    volume = np.pi * radius ** 2 * length + 4.0 / 3.0 * np.pi * radius ** 3
    return _containers_kernel(a, b, radius, np.argsort(-volume, kind='stable'), float(tolerance))


def drop_contained_capsules(a, b, radius, tolerance: float = 1e-9):
    """
    Return indices of the capsules to keep: every capsule inside another one is dropped.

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
    a, b, radius = _capsule_arrays(a, b, radius)
    return np.flatnonzero(_containers(a, b, radius, tolerance) < 0)


# --- merging ---------------------------------------------------------------------------------

#: Default largest excess of a merged capsule over the capsules it replaces (see merge_capsules).
MERGE_MAX_EXCESS = 0.02


def sphere_summary(points, radii, spans, tolerance: float):
    """
    Replace each span's spheres by a few whose convex hull holds them all.

    Sphere j between two kept spheres p and q is dropped when it sticks out of their sweep
    (the ball moving linearly from (s_p, r_p) to (s_q, r_q), which lies in their convex hull)
    by at most ``tolerance``; the kept spheres are grown by the largest such protrusion next
    to them, so the hull of the grown spheres holds the dropped ones exactly. Any convex set
    (a capsule) holding the summary therefore holds every sphere, and is fatter than needed
    by at most ``tolerance``.

    Parameters
    ----------
    points : numpy.ndarray, shape (P, 3)
        Sphere centres, metres.
    radii : numpy.ndarray, shape (P,)
        Sphere radii, metres.
    spans : numpy.ndarray of int, shape (N, 2)
        (first, last) sphere index of each span, first <= last.
    tolerance : float
        metres, >= 0.

    Returns
    -------
    points, radii : numpy.ndarray, shapes (Q, 3) and (Q,)
        The kept spheres (grown), spans in turn.
    spans : numpy.ndarray of int, shape (N, 2)
        (first, last) index of each span's kept spheres.

    """
    return _sphere_summary_kernel(np.ascontiguousarray(points, dtype=np.float64),
                                  np.ascontiguousarray(radii, dtype=np.float64),
                                  np.ascontiguousarray(spans, dtype=np.int64), float(tolerance))


def _merge_limits(max_excess, excess_ratio, step):
    if not (np.isfinite(max_excess) and max_excess >= 0):
        raise ValueError(f'merge_capsules: max_excess must be finite and >= 0, got {max_excess}')
    if not (np.isfinite(excess_ratio) and 0 <= excess_ratio < 1):
        raise ValueError(f'merge_capsules: excess_ratio must be in [0, 1), got {excess_ratio}')
    step = 0.5 * max_excess if step is None else float(step)
    if not (np.isfinite(step) and step > 0):
        step = 1e-3
    return float(max_excess), float(excess_ratio), step


def _merge_arrays(points, radii, spans, a, b, radius, max_excess, excess_ratio, step, links):
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    spans = np.ascontiguousarray(spans, dtype=np.int64).reshape(-1, 2)
    a, b, radius = _capsule_arrays(a, b, radius)
    n = radius.size
    if radii.shape[0] != points.shape[0] or spans.shape[0] != n:
        raise ValueError(f'merge_capsules: {points.shape[0]} points, {radii.shape[0]} radii, '
                         f'{spans.shape[0]} spans, {n} capsules')
    if spans.size and (spans.min() < 0 or spans.max() >= points.shape[0]
                       or np.any(spans[:, 1] < spans[:, 0])):
        raise ValueError('merge_capsules: spans must be (first, last) point indices, '
                         'first <= last')
    max_excess, excess_ratio, step = _merge_limits(max_excess, excess_ratio, step)
    linked = np.ones((n, n), dtype=np.bool_)
    if links is not None:
        links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
        if links.size and (links.min() < 0 or links.max() >= n):
            raise ValueError(f'merge_capsules: links must index the {n} capsules')
        linked[:] = False
        linked[links[:, 0], links[:, 1]] = linked[links[:, 1], links[:, 0]] = True
    return points, radii, spans, a, b, radius, max_excess, excess_ratio, step, linked


#: Part of a merged capsule's radius allowed as excess beyond MERGE_MAX_EXCESS
#: (see merge_capsules).
MERGE_EXCESS_RATIO = 0.25
#: Protrusion tolerated when the spheres of a span are summarised for merging (sphere_summary).
MERGE_SUMMARY_TOLERANCE = 0.002


def merge_capsules(points, radii, spans, a, b, radius, max_excess: float = MERGE_MAX_EXCESS,
                   excess_ratio: float = MERGE_EXCESS_RATIO, step=None, links=None,
                   tolerance: float = 1e-9, summary_tolerance: float = MERGE_SUMMARY_TOLERANCE):
    """
    Merge the capsules of one obstacle into fewer, keeping every skeleton sphere covered.

    Capsule i stands for the skeleton spheres (s_j, r_j), j in ``spans[i]``, and contains them.
    First every capsule lying inside another is absorbed by it (as in
    :func:`drop_contained_capsules`). Then, greedily, the pair of linked, touching capsules
    whose merge costs least is merged, as long as a merge costs at most the allowance
    max(``max_excess``, ``excess_ratio`` x R) of the merged capsule (radius R):

    * the merged capsule holds every sphere of both (radius max_j dist(s_j, axis) + r_j, the
      axis as short as that radius allows), on the first affordable of three axes: the axis
      of the capsule with more spheres, the least-squares line of all their centres, the
      other capsule's axis. The spheres enter through
      :func:`sphere_summary` (``summary_tolerance``), which holds them all and makes a merged
      capsule at most that much fatter than needed;
    * its cost is an upper bound on how far any of its points lies from the union of the
      input capsules (:func:`_excess_bound`).

    So the union of the merged capsules holds every sphere, and every merged capsule lies
    within its allowance of the union of the input capsules: a clearance measured against the
    merged capsules is at most max(``max_excess``, ``excess_ratio`` R) smaller than against the
    input ones, R the radius of the merged capsule nearest. It can be larger (the merged
    capsule need not hold the parts of the input capsules that cover no sphere), but never
    beyond a sphere. **choice**; see docs/method_choices.md for the measured effect.

    Parameters
    ----------
    points : array_like, shape (P, 3)
        Skeleton sphere centres s_j, metres.
    radii : array_like, shape (P,)
        r_j, metres.
    spans : array_like of int, shape (N, 2)
        (first, last) sphere index of each capsule (:func:`capsule_spans`).
    a, b : array_like, shape (N, 3)
        Capsule axis endpoints, metres; capsule i must contain its spheres.
    radius : array_like, shape (N,)
        metres.
    max_excess : float
        Excess always allowed, metres, >= 0 (0 with ``excess_ratio`` 0: only contained
        capsules are absorbed).
    excess_ratio : float
        Excess allowed in units of the merged capsule's radius, in [0, 1) (fat parts such as a
        torso, already over-estimated by round capsules, merge more).
    step : float, optional
        Axis sample spacing of the excess bound, metres (default max_excess / 2): smaller is
        tighter and slower; the bound holds for any.
    links : array_like of int, shape (L, 2), optional
        Pairs of capsules that may be merged (e.g. neighbours along the skeleton); two groups
        are linked when any of their capsules are. Default: every pair.
    tolerance : float
        Slack of the containment test, metres.
    summary_tolerance : float
        :func:`sphere_summary`'s tolerance, metres.

    Returns
    -------
    a, b : numpy.ndarray, shape (M, 3)
    radius : numpy.ndarray, shape (M,)
        The merged capsules, ordered by their lowest input capsule.
    group : numpy.ndarray of int, shape (N,)
        The merged capsule that covers input capsule i's spheres.

    """
    points, radii, spans, a, b, radius, max_excess, excess_ratio, step, linked = _merge_arrays(
        points, radii, spans, a, b, radius, max_excess, excess_ratio, step, links)
    if radius.size == 0:
        return a.copy(), b.copy(), radius.copy(), np.zeros(0, dtype=np.int64)
    points, radii, spans = _sphere_summary_kernel(points, radii, spans, float(summary_tolerance))
    container = _containers(a, b, radius, tolerance)
    return _merge_kernel(points, radii, spans, a, b, radius, container, linked, max_excess,
                         excess_ratio, step)


def skeleton_capsules(points, radii, offsets, branch_nodes, vertices, spread: float, ratio: float,
                      min_span: int, fit_axis: bool, max_excess: float = MERGE_MAX_EXCESS,
                      excess_ratio: float = MERGE_EXCESS_RATIO, step=None,
                      summary_tolerance: float = MERGE_SUMMARY_TOLERANCE, tolerance: float = 1e-9):
    """
    Return the capsules of one obstacle's lifted skeleton, in one kernel call.

    The same as :func:`split_spans_by_radius`, :func:`chain_capsules`, :func:`capsule_spans`,
    :func:`capsule_links` and :func:`merge_capsules` in turn (see those).

    Parameters
    ----------
    points : numpy.ndarray, shape (T, 3)
        Lifted skeleton points, chains concatenated, metres.
    radii : numpy.ndarray, shape (T,)
        r_s, metres.
    offsets : numpy.ndarray of int, shape (B + 1,)
        The chains.
    branch_nodes : numpy.ndarray of int, shape (B, 2)
        Node at each chain's start and end (-1: ring).
    vertices : numpy.ndarray of int, shape (M,)
        Polyline vertices (e.g. Douglas-Peucker's).
    spread, ratio, min_span
        :func:`split_spans_by_radius`'s.
    fit_axis : bool
        :func:`chain_capsules`'s.
    max_excess, excess_ratio, step, summary_tolerance, tolerance
        :func:`merge_capsules`'s.

    Returns
    -------
    a, b : numpy.ndarray, shape (M, 3)
    radius : numpy.ndarray, shape (M,)
        metres.

    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64).reshape(-1)
    vertex = np.zeros(radii.size, dtype=np.bool_)
    vertex[np.asarray(vertices, dtype=np.int64)] = True
    vertex[offsets[:-1]] = True
    vertex[offsets[1:] - 1] = True
    max_excess, excess_ratio, step = _merge_limits(max_excess, excess_ratio, step)
    a, b, r, _ = _capsules_kernel(
        points, radii, offsets, np.ascontiguousarray(branch_nodes, dtype=np.int64).reshape(-1, 2),
        vertex, float(spread), float(ratio), int(min_span), bool(fit_axis), max_excess,
        excess_ratio, step, float(summary_tolerance), float(tolerance))
    return a, b, r


def _sphere_summary_reference(points, radii, spans, tolerance):
    """Plain-numpy reference of :func:`sphere_summary`."""
    def protrusion(j, p, q):
        d = points[q] - points[p]
        t = 0.0 if d @ d == 0 else min(max((points[j] - points[p]) @ d / (d @ d), 0.0), 1.0)
        return (np.linalg.norm(points[j] - points[p] - t * d) + radii[j]
                - ((1 - t) * radii[p] + t * radii[q]))

    out_points, out_radii, out_spans = [], [], []
    for lo, hi in spans:
        kept, grow = {lo, hi}, {}

        def split(first, last):
            if last - first < 2:
                return
            e = [protrusion(j, first, last) for j in range(first + 1, last)]
            best = int(np.argmax(e))
            if e[best] > tolerance:
                kept.add(first + 1 + best)
                split(first, first + 1 + best)
                split(first + 1 + best, last)
            elif e[best] > 0:
                grow[first] = max(grow.get(first, 0.0), e[best])
                grow[last] = max(grow.get(last, 0.0), e[best])
        split(lo, hi)
        out_spans.append((len(out_points), len(out_points) + len(kept) - 1))
        for j in sorted(kept):
            out_points.append(points[j])
            out_radii.append(radii[j] + grow.get(j, 0.0))
    return (np.array(out_points).reshape(-1, 3), np.array(out_radii),
            np.array(out_spans).reshape(-1, 2))


def _merge_capsules_reference(points, radii, spans, a, b, radius, max_excess=MERGE_MAX_EXCESS,
                              excess_ratio=MERGE_EXCESS_RATIO, step=None, links=None,
                              tolerance=1e-9, summary_tolerance=MERGE_SUMMARY_TOLERANCE):
    """
    Plain-numpy reference of :func:`merge_capsules`.

    Plain-numpy reference of :func:`merge_capsules` (same rule, same order of merges): every
    pair re-evaluated at every step, the cheapest merged.
    """
    points, radii, spans, a, b, radius, max_excess, excess_ratio, step, linked = _merge_arrays(
        points, radii, spans, a, b, radius, max_excess, excess_ratio, step, links)
    n = radius.size
    if n == 0:
        return a.copy(), b.copy(), radius.copy(), np.zeros(0, dtype=np.int64)
    points, radii, spans = _sphere_summary_reference(points, radii, spans, summary_tolerance)
    container = _containers_reference(a, b, radius, tolerance)
    originals = np.flatnonzero(container < 0)
    members = {int(g): sorted(int(i)
                              for i in np.flatnonzero((container == g) | (np.arange(n) == g)))
               for g in originals}
    capsule = {int(g): (a[g].copy(), b[g].copy(), float(radius[g])) for g in originals}

    def spheres(group_ids):
        index = np.concatenate([np.arange(spans[i, 0], spans[i, 1] + 1)
                                for g in group_ids for i in members[g]])
        return points[index], radii[index]

    def line_of_spheres(g, h, centres):
        centre = centres.mean(axis=0)
        scatter = (centres - centre).T @ (centres - centre)
        u = np.array([1.0, 0.0, 0.0])
        best = -1.0
        for group in (g, h):
            axis = capsule[group][1] - capsule[group][0]
            length = np.linalg.norm(axis)
            if length > best and length > 0.0:
                best, u = length, axis / length
        for _ in range(_MERGE_ITERATIONS):
            v = scatter @ u
            if np.linalg.norm(v) == 0.0:
                break
            v = v / np.linalg.norm(v)
            change = np.abs(v - u).sum()
            u = v
            if change < 1e-13:
                break
        return centre, u

    def cover(p0, u, centres, r):
        t = (centres - p0) @ u
        perp = np.linalg.norm(centres - p0 - np.outer(t, u), axis=1)
        big = np.max(perp + r)
        s = np.sqrt(np.maximum((big - r) ** 2 - perp ** 2, 0.0))
        lo, hi = np.min(t + s), np.max(t - s)
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
        return p0 + lo * u, p0 + hi * u, big

    def excess(ma, mb, big):
        length = np.linalg.norm(mb - ma)
        pieces = max(int(np.ceil(length / step)), 1) if length > 0 else 0
        samples = ma + np.outer(np.arange(pieces + 1) / max(pieces, 1), mb - ma)
        f = big + _point_segment_distance(samples, a[originals], b[originals]) - radius[originals]
        if pieces == 0:
            return f[0].min()
        return np.max(np.min(np.maximum(f[:-1], f[1:]), axis=1))

    def axis_line(group):
        axis = capsule[group][1] - capsule[group][0]
        length = np.linalg.norm(axis)
        return (capsule[group][0], axis / length) if length > 0 else None

    def candidate(g, h):
        centres, r = spheres([g, h])
        first, other = (h, g) if len(spheres([h])[1]) > len(spheres([g])[1]) else (g, h)
        for line in (lambda: axis_line(first), lambda: line_of_spheres(g, h, centres),
                     lambda: axis_line(other)):
            if line() is None:
                continue
            merged = cover(*line(), centres, r)
            cost = excess(*merged)
            if cost <= max(max_excess, excess_ratio * merged[2]):
                return cost, merged
        return np.inf, None

    while True:
        alive = sorted(capsule)
        best = (np.inf, None, None, None)
        for x, g in enumerate(alive):
            for h in alive[x + 1:]:
                (ga, gb, gr), (ha, hb, hr) = capsule[g], capsule[h]
                if not linked[np.ix_(members[g], members[h])].any():
                    continue
                if _segment_segment(ga, gb, ha, hb) > gr + hr:
                    continue
                cost, merged = candidate(g, h)
                if cost < best[0]:
                    best = (cost, g, h, merged)
        if best[1] is None:
            break
        _, g, h, merged = best
        members[g] = sorted(members[g] + members.pop(h))
        del capsule[h]
        capsule[g] = merged
    roots = sorted(capsule)
    group = np.full(n, -1, dtype=np.int64)
    for m, g in enumerate(roots):
        group[members[g]] = m
    return (np.array([capsule[g][0] for g in roots]).reshape(-1, 3),
            np.array([capsule[g][1] for g in roots]).reshape(-1, 3),
            np.array([capsule[g][2] for g in roots]), group)


@dataclass(frozen=True)
class BoundingBox:
    """
    An oriented box (the cuboid superquadric) bounding one obstacle.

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
        """
        The eight corners c + R (+/-a, +/-b, +/-c), shape (8, 3).

        The eight corners c + R (+/-a, +/-b, +/-c), shape (8, 3); bit k of the row index
        set means the minus sign on axis k.
        """
        signs = np.array([[1 - 2 * ((i >> k) & 1) for k in range(3)] for i in range(8)],
                         dtype=np.float64)
        return self.center + (signs * self.half_extents) @ self.rotation.T


def _principal_frame(points) -> np.ndarray:
    """
    Plain-numpy reference of :func:`_principal_frame_kernel`.

    Right-handed frame (columns) of the principal axes of ``points`` (N, 3), major first.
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


def _box_arrays(points, radii, frame):
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    if points.shape[0] == 0 or radii.shape != (points.shape[0],):
        raise ValueError(f'bounding_box needs points (N, 3) with N >= 1 and radii (N,), got '
                         f'{points.shape} and {radii.shape}')
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(radii))) or np.any(radii < 0):
        raise ValueError('bounding_box points and radii must be finite, radii >= 0')
    if frame not in ('principal', 'world'):
        raise ValueError(f"frame must be 'principal' or 'world', got {frame!r}")
    return points, radii


def bounding_box(points, radii, inflation: float = 0.0, frame: str = 'principal') -> BoundingBox:
    """
    Oriented bounding box of spheres (s_j, r_j) (METHOD.md section 4).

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
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    if points.shape[0] == 0 or radii.shape != (points.shape[0],):
        raise ValueError(f'bounding_box needs points (N, 3) with N >= 1 and radii (N,), got '
                         f'{points.shape} and {radii.shape}')
    if frame not in ('principal', 'world'):
        raise ValueError(f"frame must be 'principal' or 'world', got {frame!r}")
    valid, center, rotation, half = _bounding_box_kernel(points, radii, frame == 'principal')
    if not valid:
        raise ValueError('bounding_box points and radii must be finite, radii >= 0')
    return BoundingBox(center, rotation, half + float(inflation))


def _bounding_box_reference(points, radii, inflation=0.0, frame='principal') -> BoundingBox:
    """Plain-numpy reference of :func:`bounding_box` (numpy's eigh)."""
    points, radii = _box_arrays(points, radii, frame)
    rotation = _principal_frame(points) if frame == 'principal' else np.eye(3)
    local = points @ rotation
    low = (local - radii[:, None]).min(axis=0)
    high = (local + radii[:, None]).max(axis=0)
    center = rotation @ (0.5 * (low + high))
    return BoundingBox(center, rotation, 0.5 * (high - low) + float(inflation))


def assemble_primitives(capsules, boxes, capsule_ids=None, box_margin=None,
                        capsule_assumed=None) -> PrimitiveSet:
    """
    One PrimitiveSet for all obstacles: every capsule first, then every box.

    Parameters
    ----------
    capsules : list of (obstacle_id, a (n, 3), b (n, 3), radius (n,))
        Each obstacle's capsules.
    boxes : list of (obstacle_id, BoundingBox)
        Each obstacle's bounding boxes.
    capsule_ids : array_like of int, shape (Nc,), optional
        The capsules' obstacle ids, instead of each group's ``obstacle_id``.
    box_margin, capsule_assumed : array_like, optional
        Passed on to :class:`~mvee_avoidance.core.geometry.distance.PrimitiveSet`.

    Returns
    -------
    PrimitiveSet
        ``obstacle_id`` tells which obstacle every primitive belongs to.

    """
    if capsules:
        a = np.concatenate([c[1] for c in capsules])
        b = np.concatenate([c[2] for c in capsules])
        radius = np.concatenate([c[3] for c in capsules])
        if capsule_ids is None:
            capsule_ids = np.concatenate([np.full(len(c[3]), c[0], dtype=np.int64)
                                          for c in capsules])
    else:
        a = b = np.zeros((0, 3))
        radius = np.zeros(0)
        if capsule_ids is None:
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
                        obstacle_id=np.concatenate([np.asarray(capsule_ids, dtype=np.int64),
                                                    box_ids]),
                        box_margin=box_margin, capsule_assumed=capsule_assumed)
