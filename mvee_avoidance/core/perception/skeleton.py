"""
From a thinned mask to a 3-D skeleton with radii (METHOD.md section 4, first half).

* :func:`skeleton_graph`: skeleton pixels, 8-connected; endpoints have one neighbour, junctions
  three or more (adjacent junction pixels form one junction); branches are the pixel chains
  between them; closed loops without a junction are branches too (rings).
* :func:`prune_spurs`: drops short junction-to-endpoint branches (boundary noise of the mask)
  and joins the two branches left at a junction that lost its third one.
* :func:`extend_branch_ends`: continues branches from their free ends to the end sphere of
  the limb (thinning stops short of the tips).
* :func:`skeleton_chains`: the three above in one kernel call (what the pipeline runs).
* :func:`douglas_peucker`: simplifies a branch to a polyline, tolerance in pixels; the pipeline
  runs it on (row, col, w_s), so that a polyline segment also ends where the width changes.
* :func:`window_median_depth` (d_s = median depth of M_k in a window around s) and
  :func:`lift_skeleton`: r_s from w_s (the distance transform at s), d_s and f, by the exact
  silhouette relation (default) or the paper's w_s d_s / f, and the axis point s
  back-projected at depth d_s + r_s (the camera sees the surface; the axis lies behind it),
  optionally r_s / sin(beta) behind the surface along the ray for a limb at angle beta to
  the line of sight. :func:`lift_pixels` does the median, the half-widths, the lift and the
  world transform in one kernel call (METHOD.md's axis model).

Pixel coordinates are (row, col) integer pairs inside the image they were found in.

The loops run in numba kernels; the plain references kept beside them (``_rebuild_reference``,
``_prune_spurs_reference``, ``_extend_branch_ends_reference``) give bit-identical graphs in the
tests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mvee_avoidance.core.perception._skeleton_kernels import (_trace_kernel, _artefact_free,
                                                              _spur_keep, _rebuild_kernel,
                                                              _end_extension, _extend_kernel,
                                                              _chains_kernel,
                                                              _douglas_peucker_kernel,
                                                              _window_median_kernel,
                                                              _lift_depth_kernel, NODE_ISOLATED,
                                                              NODE_JUNCTION, _END_LOOKBACK)

__all__ = ['SkeletonGraph', 'skeleton_graph', 'prune_spurs', 'extend_branch_ends',
           'skeleton_chains', 'douglas_peucker',
           'window_median_depth', 'lift_skeleton', 'lift_pixels', 'NODE_ISOLATED', 'NODE_ENDPOINT',
           'NODE_JUNCTION']

NODE_ENDPOINT = 1


@dataclass
class SkeletonGraph:
    """
    Graph of a skeleton image.

    Attributes
    ----------
    node_kind : numpy.ndarray, shape (N,), int
        NODE_ISOLATED, NODE_ENDPOINT or NODE_JUNCTION per node, as found in the image.
    chain_pixels : numpy.ndarray, shape (T, 2), int
        Every branch's pixel chain (row, col), concatenated.
    chain_offsets : numpy.ndarray, shape (B + 1,), int
        Branch b is ``chain_pixels[chain_offsets[b]:chain_offsets[b + 1]]``: from one node pixel
        to another, consecutive pixels 8-neighbours; a ring starts and ends on the same pixel;
        an isolated pixel is a branch of length 1. Where two branches were joined through a
        junction cluster the chain steps straight from one cluster pixel to the other (which
        may put a pixel next to the cluster into the chain).
    branch_nodes : numpy.ndarray, shape (B, 2), int
        Node id at the start and end of each branch, -1 for a ring.

    """

    node_kind: np.ndarray
    chain_pixels: np.ndarray
    chain_offsets: np.ndarray
    branch_nodes: np.ndarray

    @property
    def branches(self) -> list:
        """The pixel chain (L, 2) of every branch (views into :attr:`chain_pixels`)."""
        o = self.chain_offsets
        return [self.chain_pixels[o[b]:o[b + 1]] for b in range(o.size - 1)]

    def branch_lengths(self) -> np.ndarray:
        """Length of every branch along its chain, pixels, shape (B,)."""
        steps = np.hypot(*np.diff(self.chain_pixels, axis=0).T) if len(self.chain_pixels) > 1 \
            else np.zeros(0)
        cumulative = np.concatenate([[0.0], np.cumsum(steps)])
        o = self.chain_offsets
        return cumulative[o[1:] - 1] - cumulative[o[:-1]]

    def node_degree(self) -> np.ndarray:
        """
        Return the number of branch ends at every node.

        Branch ends at every node, shape (N,) (a loop from a node to itself counts twice,
        the one-pixel branch of an isolated pixel not at all).
        """
        degree = np.zeros(self.node_kind.size, dtype=np.int64)
        ends = self.branch_nodes[self.branch_nodes[:, 0] >= 0]
        single = (ends[:, 0] == ends[:, 1]) & (self.node_kind[ends[:, 0]] == NODE_ISOLATED)
        np.add.at(degree, ends[~single].ravel(), 1)
        return degree

    @property
    def endpoints(self) -> int:
        """Number of nodes where exactly one branch ends."""
        return int(np.count_nonzero(self.node_degree() == 1))

    @property
    def junctions(self) -> int:
        """Number of nodes where three or more branches meet."""
        return int(np.count_nonzero(self.node_degree() >= 3))

    @property
    def rings(self) -> int:
        """Number of closed branches without a node."""
        return int(np.count_nonzero(self.branch_nodes[:, 0] < 0))


def skeleton_graph(skeleton) -> SkeletonGraph:
    """
    Build the graph of a skeleton (METHOD.md section 4).

    Tiny loops at a junction (thinning artefacts, see ``_MIN_LOOP_INTERIOR``) are dropped, and
    a junction with two branch ends (staircase corners of thinned curves produce such pixel
    clusters) joins its two branches.

    Parameters
    ----------
    skeleton : numpy.ndarray, shape (H, W)
        Non-zero = skeleton pixel (e.g.
        :func:`~mvee_avoidance.core.perception.thinning.zhang_suen`).

    Returns
    -------
    SkeletonGraph
        Pixel coordinates are (row, col) in ``skeleton``.

    """
    image = np.asarray(skeleton)
    if image.ndim != 2:
        raise ValueError(f'skeleton must be 2-D, got shape {image.shape}')
    h, w = image.shape
    padded = np.zeros((h + 2, w + 2), dtype=np.uint8)
    padded[1:-1, 1:-1] = image != 0
    _, node_kind, chain, offsets, branch_nodes = _trace_kernel(padded)
    node_kind = node_kind.astype(np.int64)
    branch_nodes = branch_nodes.astype(np.int64).reshape(-1, 2)
    pixels = np.empty((chain.size, 2), dtype=np.int64)
    pixels[:, 0], pixels[:, 1] = np.divmod(chain, w + 2)
    pixels -= 1
    changed, pixels2, offsets2, nodes2 = _rebuild_kernel(node_kind, branch_nodes, offsets, pixels,
                                                         _artefact_free(node_kind, branch_nodes,
                                                                        offsets))
    if not changed:
        return SkeletonGraph(node_kind, pixels, offsets, branch_nodes)
    return SkeletonGraph(node_kind, pixels2, offsets2, nodes2)


def prune_spurs(graph: SkeletonGraph, half_width, ratio: float) -> SkeletonGraph:
    """
    Drop spurs: junction-to-endpoint branches shorter than ``ratio`` x the half-width there.

    One pass (so real limbs are never eaten away step by step). A junction always keeps at
    least two branches (its longest spurs if need be), so no component loses its skeleton;
    a junction left with exactly two branches joins them into one.

    Parameters
    ----------
    graph : SkeletonGraph
        The skeleton graph.
    half_width : numpy.ndarray, shape (H, W)
        Distance transform of the mask the skeleton came from, pixels.
    ratio : float
        Spur length threshold in units of the half-width at the junction; 0 = no pruning.

    Returns
    -------
    SkeletonGraph
        Same nodes (pruned endpoints keep their id but touch no branch).

    """
    if ratio <= 0 or graph.branch_nodes.shape[0] == 0:
        return graph
    half_width = np.asarray(half_width)
    if half_width.dtype not in (np.float32, np.float64):
        half_width = half_width.astype(np.float64)
    keep, any_candidate = _spur_keep(graph.node_kind, graph.branch_nodes, graph.chain_offsets,
                                     graph.chain_pixels, half_width, half_width.dtype.type(ratio))
    if not any_candidate:
        return graph
    return _rebuild(graph, keep)


def _prune_spurs_reference(graph: SkeletonGraph, half_width, ratio: float) -> SkeletonGraph:
    """Plain-numpy reference of :func:`prune_spurs`."""
    n_branches = graph.branch_nodes.shape[0]
    if ratio <= 0 or n_branches == 0:
        return graph
    degree = graph.node_degree()
    a, z = graph.branch_nodes.T
    valid = (a >= 0) & (a != z)
    a_safe, z_safe = np.maximum(a, 0), np.maximum(z, 0)
    spur_at_end = valid & (degree[a_safe] == 1) & (degree[z_safe] >= 3)
    spur_at_start = valid & (degree[z_safe] == 1) & (degree[a_safe] >= 3)
    candidate = spur_at_end | spur_at_start
    if not candidate.any():
        return graph
    o = graph.chain_offsets
    junction_pixel = graph.chain_pixels[np.where(spur_at_end, o[1:] - 1, o[:-1])]
    lengths = graph.branch_lengths()
    threshold = ratio * np.asarray(half_width)[junction_pixel[:, 0], junction_pixel[:, 1]]
    spur = candidate & (lengths < threshold)
    keep = ~spur
    junction = np.where(spur_at_end, z, a)
    for node in np.unique(junction[spur]):
        spurs = np.flatnonzero(spur & (junction == node))
        others = degree[node] - spurs.size
        if others < 2:
            longest = spurs[np.argsort(-lengths[spurs], kind='stable')[:2 - others]]
            keep[longest] = True
    return _rebuild_reference(graph, keep)


def _rebuild(graph: SkeletonGraph, keep) -> SkeletonGraph:
    """
    Rebuild the graph of the kept branches, joined through two-ended junctions.

    The graph of the kept branches, joined through every junction left with two branch ends
    (:func:`_rebuild_kernel`; the same graph object when nothing changes).
    """
    changed, pixels, offsets, nodes = _rebuild_kernel(graph.node_kind, graph.branch_nodes,
                                                      graph.chain_offsets, graph.chain_pixels,
                                                      np.asarray(keep, dtype=np.bool_))
    if not changed:
        return graph
    return SkeletonGraph(graph.node_kind, pixels, offsets, nodes)


def _rebuild_reference(graph: SkeletonGraph, keep) -> SkeletonGraph:
    """
    Plain-Python reference of :func:`_rebuild_kernel`.

    Joins are planned on the small branch list (paths of (branch, reversed) steps) and the
    pixel chains assembled once at the end.
    """
    kept = np.flatnonzero(keep).tolist()
    ends = graph.branch_nodes.tolist()
    kind = graph.node_kind.tolist()
    incident = {}
    for b in kept:
        a, z = ends[b]
        if a >= 0:
            incident.setdefault(a, []).append(b)
            incident.setdefault(z, []).append(b)
    through = {n for n, bs in incident.items() if len(bs) == 2 and kind[n] == NODE_JUNCTION}
    if not through and len(kept) == len(ends):
        return graph

    def other_branch(node, branch):
        first, second = incident[node]
        return second if first == branch else first

    used = [False] * len(ends)
    paths = []                             # (steps [(branch, reversed)], start node, end node)
    for b in kept:
        if used[b]:
            continue
        used[b] = True
        steps = [(b, False)]
        start, end = ends[b]
        closed = False
        # Forwards from `end`, then backwards from `start`, through pass-through junctions.
        while start >= 0 and end in through:
            nxt = other_branch(end, steps[-1][0])
            if nxt == steps[0][0]:
                closed = True               # back at the first branch: a ring of branches
                break
            if used[nxt]:
                break
            used[nxt] = True
            reverse = ends[nxt][0] != end
            steps.append((nxt, reverse))
            end = ends[nxt][0] if reverse else ends[nxt][1]
        while not closed and start >= 0 and start in through:
            prv = other_branch(start, steps[0][0])
            if used[prv]:
                break
            used[prv] = True
            reverse = ends[prv][1] != start
            steps.insert(0, (prv, reverse))
            start = ends[prv][1] if reverse else ends[prv][0]
        if closed:
            start = end = -1
        paths.append((steps, start, end))

    o = graph.chain_offsets.tolist()
    pixels = graph.chain_pixels
    firsts = pixels[o[:-1]].tolist() if len(o) > 1 else []
    lasts = pixels[[x - 1 for x in o[1:]]].tolist() if len(o) > 1 else []
    pieces, offsets, nodes = [], [0], []
    for steps, start, end in paths:
        parts, tail = [], None
        for branch, reverse in steps:
            part = pixels[o[branch]:o[branch + 1]]
            head, last = (lasts[branch], firsts[branch]) if reverse \
                else (firsts[branch], lasts[branch])
            if reverse:
                part = part[::-1]
            if tail is not None:
                parts.extend(_bridge_reference(tail, head, part))
            else:
                parts.append(part)
            tail = last
        if start < 0 and len(steps) > 1:          # a ring of branches: close it
            first = firsts[steps[0][0]] if not steps[0][1] else lasts[steps[0][0]]
            parts.extend(_bridge_reference(tail, first, np.array([first], dtype=pixels.dtype)))
        chain = np.concatenate(parts) if len(parts) > 1 else parts[0]
        pieces.append(chain)
        offsets.append(offsets[-1] + len(chain))
        nodes.append((start, end))
    chain_pixels = np.concatenate(pieces) if pieces else np.zeros((0, 2), dtype=np.int64)
    return SkeletonGraph(graph.node_kind, chain_pixels, np.array(offsets, dtype=np.int64),
                         np.array(nodes, dtype=np.int64).reshape(-1, 2))


def _bridge_reference(last, head, part):
    """
    Return the arrays that continue a chain ending at pixel ``last`` with ``part``.

    The arrays that continue a chain ending at pixel ``last`` (row, col) with ``part``
    (whose first pixel is ``head``): two pixels of one junction cluster need not touch, so
    the straight line between them is put in between; a repeated pixel is dropped.
    """
    dr, dc = head[0] - last[0], head[1] - last[1]
    steps = max(abs(dr), abs(dc))
    if steps == 0:
        return [part[1:]]
    if steps == 1:
        return [part]
    fractions = np.arange(1, steps) / steps
    between = np.column_stack(
        [np.rint(last[0] + fractions * dr), np.rint(last[1] + fractions * dc)])
    return [between.astype(part.dtype), part]


def extend_branch_ends(graph: SkeletonGraph, mask, half_width) -> SkeletonGraph:
    """
    Continue every branch beyond its free endpoints to where the limb's end sphere belongs.

    Thinning stops a branch well short of the tip of the shape (by up to the half-width), so
    capsules built on it would leave the tips of limbs (hands, feet, head) uncovered. At a free
    end e with outward direction t (from the chain's last ``_END_LOOKBACK`` pixels) and width
    W (the largest distance transform there), the mask boundary along t is at distance l; the
    end sphere of a round limb end is centred W before the boundary, so the chain is continued
    by the pixels of the straight line from e to e + (l - W) t (when that is >= 1 pixel).
    **choice**; on exact renderings of capsules this moves the branch ends onto the true
    capsule ends (test_skeleton_primitives).

    Parameters
    ----------
    graph : SkeletonGraph
        The skeleton graph.
    mask : numpy.ndarray, shape (H, W)
        The mask the skeleton came from (non-zero inside).
    half_width : numpy.ndarray, shape (H, W)
        Its distance transform, pixels.

    Returns
    -------
    SkeletonGraph
        Same nodes and branches; chains ending at an endpoint node are longer.

    """
    if graph.branch_nodes.shape[0] == 0:
        return graph
    mask = np.ascontiguousarray(mask, dtype=np.uint8)
    half_width = np.ascontiguousarray(half_width, dtype=np.float32)
    changed, pixels, offsets = _extend_kernel(mask, half_width, graph.node_kind,
                                              graph.branch_nodes, graph.chain_offsets,
                                              np.ascontiguousarray(graph.chain_pixels,
                                                                   dtype=np.int64))
    if not changed:
        return graph
    return SkeletonGraph(graph.node_kind, pixels, offsets, graph.branch_nodes)


def _extend_branch_ends_reference(graph: SkeletonGraph, mask, half_width) -> SkeletonGraph:
    """Plain-numpy reference of :func:`extend_branch_ends` (per-branch loop)."""
    if graph.branch_nodes.shape[0] == 0:
        return graph
    mask = np.ascontiguousarray(mask, dtype=np.uint8)
    half_width = np.ascontiguousarray(half_width, dtype=np.float32)
    degree = graph.node_degree()
    a, z = graph.branch_nodes.T
    free_start = (a >= 0) & (degree[np.maximum(a, 0)] == 1)
    free_end = (z >= 0) & (degree[np.maximum(z, 0)] == 1)
    if not (free_start.any() or free_end.any()):
        return graph
    o = graph.chain_offsets
    pixels = np.ascontiguousarray(graph.chain_pixels, dtype=np.int64)
    pieces, offsets = [], [0]
    for b in range(o.size - 1):
        lo, hi = int(o[b]), int(o[b + 1]) - 1
        chain = pixels[lo:hi + 1]
        if hi > lo and (free_start[b] or free_end[b]):
            back = min(_END_LOOKBACK, hi - lo)
            parts = []
            if free_start[b]:
                parts.append(_end_extension(mask, half_width, pixels, lo, lo + back)[::-1])
            parts.append(chain)
            if free_end[b]:
                parts.append(_end_extension(mask, half_width, pixels, hi, hi - back))
            chain = np.concatenate(parts)
        pieces.append(chain)
        offsets.append(offsets[-1] + len(chain))
    return SkeletonGraph(graph.node_kind, np.concatenate(pieces),
                         np.array(offsets, dtype=np.int64), graph.branch_nodes)


def skeleton_chains(skeleton, mask, half_width, spur_ratio: float,
                    extend: bool = True) -> SkeletonGraph:
    """
    Return the skeleton graph, its spurs pruned and its free ends extended, in one kernel call.

    The same graph as ``extend_branch_ends(prune_spurs(skeleton_graph(skeleton), half_width,
    spur_ratio), mask, half_width)`` (without the last step when ``extend`` is False).

    Parameters
    ----------
    skeleton : numpy.ndarray, shape (H, W)
        Non-zero = skeleton pixel.
    mask : numpy.ndarray, shape (H, W)
        The mask it came from.
    half_width : numpy.ndarray, shape (H, W), float32
        The distance transform that sizes spurs and branch ends, pixels.
    spur_ratio : float
        :func:`prune_spurs`'s ratio.
    extend : bool
        Extend the free branch ends (:func:`extend_branch_ends`).

    Returns
    -------
    SkeletonGraph

    """
    image = np.asarray(skeleton)
    if image.ndim != 2 or np.shape(mask) != image.shape or np.shape(half_width) != image.shape:
        raise ValueError(f'skeleton_chains: skeleton {image.shape}, mask {np.shape(mask)} and '
                         f'half_width {np.shape(half_width)} must be the same 2-D shape')
    if image.dtype == np.bool_:
        image = image.view(np.uint8)
    half_width = np.ascontiguousarray(half_width, dtype=np.float32)
    node_kind, pixels, offsets, nodes = _chains_kernel(
        image, np.ascontiguousarray(mask, dtype=np.uint8), half_width,
        np.float32(spur_ratio), bool(extend))
    return SkeletonGraph(node_kind, pixels, offsets, nodes)


def douglas_peucker(points, tolerance: float, offsets=None) -> np.ndarray:
    """
    Douglas-Peucker simplification of a polyline (or of several chained ones), any dimension.

    The span [first, last] keeps the point farthest from the segment between them (distance to
    the segment, not the line; the first such point on ties) when that distance exceeds
    ``tolerance``, and recurses into both halves. A closed chain (first = last point) works:
    its first split is at the point farthest from that point.

    Parameters
    ----------
    points : array_like, shape (N, D)
        The chain (or the chains, concatenated), N >= 1, D >= 1.
    tolerance : float
        Maximum distance of a dropped point from the simplified polyline, same unit, >= 0.
    offsets : array_like of int, shape (B + 1,), optional
        Chain b is ``points[offsets[b]:offsets[b + 1]]``; default one chain.

    Returns
    -------
    numpy.ndarray, shape (M,), int
        Increasing indices of the kept points; always includes every chain's first and last.

    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 1 or points.shape[0] < 1:
        raise ValueError(f'points must have shape (N, D) with N, D >= 1, got {points.shape}')
    if not np.all(np.isfinite(points)):
        raise ValueError('points must be finite')
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f'tolerance must be finite and >= 0, got {tolerance}')
    offsets = (np.array([0, points.shape[0]], dtype=np.int64) if offsets is None
               else np.asarray(offsets, dtype=np.int64))
    if offsets.ndim != 1 or offsets.size < 2 or offsets[0] != 0 or offsets[-1] != points.shape[0] \
            or np.any(np.diff(offsets) < 1):
        raise ValueError('offsets must rise strictly from 0 to len(points)')
    return np.flatnonzero(_douglas_peucker_kernel(points, offsets, float(tolerance)))


def window_median_depth(depth, rows, cols, window: int = 2) -> np.ndarray:
    """
    d_s: median of the finite depths in the (2 window + 1)^2 window around each pixel.

    Parameters
    ----------
    depth : numpy.ndarray, shape (h, w)
        Depth on M_k, NaN elsewhere, metres.
    rows, cols : array_like, shape (N,), int
        Pixel coordinates of the window centres.
    window : int
        Half-size of the window, pixels.

    Returns
    -------
    numpy.ndarray, shape (N,)
        metres; NaN where the window holds no depth.

    """
    return _window_median_kernel(np.ascontiguousarray(depth, dtype=np.float32),
                                 np.asarray(rows, dtype=np.int64),
                                 np.asarray(cols, dtype=np.int64), int(window))


def lift_pixels(depth, pixels, half_width, intrinsics, origin, window: int = 2,
                radius_model: str = 'silhouette', extrinsics=None):
    """
    d_s, w_s, r_s and the 3-D axis point of every skeleton pixel, in one kernel call.

    The same numbers as :func:`window_median_depth`, the half-width lookup and
    :func:`lift_skeleton` with ``axis_model='depth'`` (then ``extrinsics.to_world``), up to
    rounding of the last bit in the world transform.

    Parameters
    ----------
    depth : numpy.ndarray, shape (h, w)
        Depth on M_k, NaN elsewhere, metres.
    pixels : numpy.ndarray of int, shape (N, 2)
        (row, col) in the crop.
    half_width : numpy.ndarray, shape (h, w)
        w_s at every crop pixel, pixels.
    intrinsics : CameraIntrinsics
        The camera's intrinsics.
    origin : (int, int)
        Image (row, col) of crop pixel (0, 0).
    window : int
        Half-size of the median window, pixels.
    radius_model : {'silhouette', 'paper'}
        How the radius is measured (PerceptionParameters.radius_model).
    extrinsics : CameraExtrinsics, optional
        The points are returned in its world frame (default: the camera frame).

    Returns
    -------
    surface : numpy.ndarray, shape (N,)
        d_s, metres (NaN where the window holds no depth; the other outputs are then NaN).
    widths : numpy.ndarray, shape (N,)
        w_s, pixels.
    points : numpy.ndarray, shape (N, 3)
        Axis points, metres.
    radii : numpy.ndarray, shape (N,)
        r_s, metres.

    """
    if radius_model not in ('silhouette', 'paper'):
        raise ValueError(f"radius_model must be 'silhouette' or 'paper', got {radius_model!r}")
    rotation = np.eye(3) if extrinsics is None \
        else np.asarray(extrinsics.rotation, dtype=np.float64)
    translation = np.zeros(3) if extrinsics is None \
        else np.asarray(extrinsics.translation, dtype=np.float64)
    return _lift_depth_kernel(np.ascontiguousarray(depth, dtype=np.float32),
                              np.ascontiguousarray(pixels, dtype=np.int64).reshape(-1, 2),
                              np.ascontiguousarray(half_width), int(window),
                              0.5 * (intrinsics.fx + intrinsics.fy), float(intrinsics.fx),
                              float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy),
                              int(origin[0]), int(origin[1]), radius_model == 'paper',
                              np.ascontiguousarray(rotation),
                              np.ascontiguousarray(translation).reshape(3))


#: Chain pixels on each side used for the local direction of a limb (axis_model 'oblique').
_DIRECTION_HALF_SPAN = 12
#: Smallest sin(angle between ray and limb) used (axis_model 'oblique'): a limb pointing at the
#: camera would otherwise put its axis arbitrarily far behind its surface.
_MIN_SIN_OBLIQUE = 0.7


def lift_skeleton(rows, cols, surface_depth, half_widths, intrinsics, origin=(0, 0),
                  radius_model: str = 'silhouette', offsets=None, axis_model: str = 'depth'):
    """
    Lift skeleton pixels to 3-D camera-frame axis points with radii.

    Radius. With tau = w_s / f, the paper's radius is r_s = tau d_s (METHOD.md section 4). It
    takes the half-width seen at the surface's depth for the radius, but a round limb's
    silhouette is the tangent cone from the camera: sin(theta) = r / (d_s + r) with
    tan(theta) = tau, so r_s = d_s sin(theta) / (1 - sin(theta)) = d_s tau / (sqrt(1 + tau^2)
    - tau), the paper's value times about (1 + tau). **choice** ('silhouette', the default): on
    exact renderings of capsules (test_skeleton_primitives) the paper's formula comes out short
    by r tau (10 mm for r = 12 cm at 1.5 m), and the axis as much too near; the silhouette form
    is within about 2 mm. ``radius_model='paper'`` keeps the paper's.

    Axis. METHOD.md puts the axis point at depth d_s + r_s ('depth', the default). The ray
    through s meets the axis r_s / sin(beta) behind the surface, beta being the angle between
    the ray and the limb: the same for a limb across the view, but 1.7 r_s for a forearm at 35
    degrees to the line of sight (the simulated reaching hand: 3 cm too near the camera along
    the ray). 'oblique' (needs ``offsets``): the surface points (s at d_s) of a round limb lie
    on a line parallel to its axis, so beta comes from their direction along the chain (+/-
    ``_DIRECTION_HALF_SPAN`` pixels), sin(beta) >= ``_MIN_SIN_OBLIQUE``, and the axis point is
    the surface point moved r_s / sin(beta) along the ray. It cuts the axis error of a tilted
    rendered capsule from 6.6 to 2.1 mm (test_skeleton_primitives), but on the simulated
    person, whose junctions and merged silhouettes are no round limbs, it did not help
    overall (clearance error -1.7 vs -1.9 cm mean, person coverage 93.5 vs 94.3 % worst
    frame), so METHOD.md's rule stays the default.

    Parameters
    ----------
    rows, cols : array_like, shape (N,), int
        Skeleton pixels (row, col) in the crop, chains concatenated.
    surface_depth : array_like, shape (N,)
        d_s (:func:`window_median_depth`), metres.
    half_widths : array_like, shape (N,)
        w_s, pixels.
    intrinsics : CameraIntrinsics
        The camera's intrinsics.
    origin : (int, int)
        Image (row, col) of crop pixel (0, 0).
    radius_model : {'silhouette', 'paper'}
        How the radius is measured (PerceptionParameters.radius_model).
    offsets : array_like of int, shape (B + 1,), optional
        Chain b is ``[offsets[b], offsets[b + 1])``; without it, 'oblique' falls back on 'depth'.
    axis_model : {'oblique', 'depth'}
        How the axis is lifted (PerceptionParameters.axis_model).

    Returns
    -------
    points : numpy.ndarray, shape (N, 3)
        Axis points in the camera frame, metres.
    radii : numpy.ndarray, shape (N,)
        r_s, metres.

    """
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    d_s = np.asarray(surface_depth, dtype=np.float64)
    focal = 0.5 * (intrinsics.fx + intrinsics.fy)
    tau = np.asarray(half_widths, dtype=np.float64) / focal
    if radius_model == 'paper':
        radii = tau * d_s
    elif radius_model == 'silhouette':
        radii = d_s * tau * (np.sqrt(1.0 + tau * tau) + tau)
    else:
        raise ValueError(f"radius_model must be 'silhouette' or 'paper', got {radius_model!r}")
    if axis_model not in ('oblique', 'depth'):
        raise ValueError(f"axis_model must be 'oblique' or 'depth', got {axis_model!r}")
    rays = np.column_stack([(cols + origin[1] - intrinsics.cx) / intrinsics.fx,
                            (rows + origin[0] - intrinsics.cy) / intrinsics.fy,
                            np.ones(rows.size)])
    if axis_model == 'depth' or offsets is None:
        return rays * (d_s + radii)[:, None], radii
    offsets = np.asarray(offsets, dtype=np.int64)
    surface = rays * d_s[:, None]
    lengths = np.diff(offsets)
    lo = np.repeat(offsets[:-1], lengths)
    hi = np.repeat(offsets[1:] - 1, lengths)
    index = np.arange(rows.size)
    chord = (surface[np.minimum(index + _DIRECTION_HALF_SPAN, hi)]
             - surface[np.maximum(index - _DIRECTION_HALF_SPAN, lo)])
    unit_rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    chord_length = np.linalg.norm(chord, axis=1)
    with np.errstate(invalid='ignore', divide='ignore'):
        sin_beta = np.linalg.norm(np.cross(unit_rays, chord), axis=1) / chord_length
    sin_beta = np.where(chord_length > 0, sin_beta, 1.0)
    sin_beta = np.clip(np.nan_to_num(sin_beta, nan=1.0), _MIN_SIN_OBLIQUE, 1.0)
    return surface + unit_rays * (radii / sin_beta)[:, None], radii
