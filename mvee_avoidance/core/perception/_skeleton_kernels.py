"""
numba kernels of :mod:`mvee_avoidance.core.perception.skeleton`; inputs are trusted.

The wrappers, their input checks, the algorithms' descriptions and the plain-numpy references
are in that module.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


NODE_ISOLATED = 0   # a skeleton pixel without neighbours


NODE_JUNCTION = 3


@njit(cache=True)
def _nonzero_indices(flat):
    """
    Return the nonzero indices of a contiguous uint8 array, skipping zero words.

    np.flatnonzero of a contiguous uint8 array, skipping zero 8-byte words (a skeleton
    is a few hundred pixels of a crop's tens of thousands).
    """
    n = flat.size
    n8 = n - n % 8
    words = flat[:n8].view(np.uint64)
    count = 0
    for k in range(words.size):
        if words[k] != 0:
            for i in range(8 * k, 8 * k + 8):
                count += flat[i] != 0
    for i in range(n8, n):
        count += flat[i] != 0
    out = np.empty(count, dtype=np.int64)
    m = 0
    for k in range(words.size):
        if words[k] != 0:
            for i in range(8 * k, 8 * k + 8):
                if flat[i] != 0:
                    out[m] = i
                    m += 1
    for i in range(n8, n):
        if flat[i] != 0:
            out[m] = i
            m += 1
    return out


@njit(cache=True)
def _trace_kernel(img):
    """
    Graph of the non-zero pixels of a uint8 image whose outer ring is 0.

    Returns (node_of, node_kind, chain_pixels, chain_offsets, branch_nodes): node_of[i] is the
    node id of flat pixel i (-1 for chain-interior pixels, undefined off the skeleton); chains
    are flat pixel indices. The per-pixel arrays are only ever read at skeleton pixels, so only
    those are initialised (a skeleton is a few hundred of a crop's tens of thousands).
    """
    h, w = img.shape
    flat = img.ravel()
    n = h * w
    offsets = np.array([-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1])
    pixels = _nonzero_indices(flat)
    degree = np.empty(n, dtype=np.int8)
    node_of = np.empty(n, dtype=np.int32)
    visited = np.empty(n, dtype=np.bool_)
    for i in pixels:
        node_of[i] = -1
        visited[i] = False
    for i in pixels:
        count = 0
        for o in offsets:
            if flat[i + o] != 0:
                count += 1
        degree[i] = count

    node_kind = np.empty(pixels.size + 1, dtype=np.int8)
    n_nodes = 0
    stack = np.empty(pixels.size + 1, dtype=np.int64)
    for i in pixels:                       # junction clusters (8-connected junction pixels)
        if degree[i] >= 3 and node_of[i] < 0:
            node_of[i] = n_nodes
            top = 0
            stack[0] = i
            while top >= 0:
                j = stack[top]
                top -= 1
                for o in offsets:
                    k = j + o
                    if flat[k] != 0 and degree[k] >= 3 and node_of[k] < 0:
                        node_of[k] = n_nodes
                        top += 1
                        stack[top] = k
            node_kind[n_nodes] = 3
            n_nodes += 1
    for i in pixels:
        if degree[i] <= 1:
            node_of[i] = n_nodes
            node_kind[n_nodes] = degree[i]
            n_nodes += 1

    capacity = 9 * pixels.size + 2
    chain_pixels = np.empty(capacity, dtype=np.int64)
    chain_offsets = np.zeros(pixels.size + 2, dtype=np.int64)
    branch_nodes = np.empty((pixels.size + 1, 2), dtype=np.int32)
    n_branches = 0
    length = 0
    for i in pixels:
        a = node_of[i]
        if a < 0:
            continue
        if node_kind[a] == 0:              # isolated pixel: a one-pixel branch
            chain_pixels[length] = i
            length += 1
            branch_nodes[n_branches, 0] = a
            branch_nodes[n_branches, 1] = a
            n_branches += 1
            chain_offsets[n_branches] = length
            continue
        for o in offsets:
            j = i + o
            if flat[j] == 0:
                continue
            if node_of[j] >= 0:            # two node pixels side by side
                if node_of[j] != a and i < j:
                    chain_pixels[length] = i
                    chain_pixels[length + 1] = j
                    length += 2
                    branch_nodes[n_branches, 0] = a
                    branch_nodes[n_branches, 1] = node_of[j]
                    n_branches += 1
                    chain_offsets[n_branches] = length
                continue
            if visited[j]:
                continue
            chain_pixels[length] = i
            length += 1
            previous, current = i, j
            while True:
                chain_pixels[length] = current
                length += 1
                if node_of[current] >= 0:
                    break
                visited[current] = True
                following = -1
                for oo in offsets:
                    k = current + oo
                    if flat[k] != 0 and k != previous:
                        following = k
                        break
                previous, current = current, following
            branch_nodes[n_branches, 0] = a
            branch_nodes[n_branches, 1] = node_of[current]
            n_branches += 1
            chain_offsets[n_branches] = length
    for i in pixels:                       # rings: loops of degree-2 pixels only
        if node_of[i] >= 0 or visited[i]:
            continue
        start = i
        previous, current = -1, i
        while True:
            chain_pixels[length] = current
            length += 1
            visited[current] = True
            following = -1
            for oo in offsets:
                k = current + oo
                if flat[k] != 0 and k != previous and not visited[k]:
                    following = k
                    break
            if following < 0:
                break
            previous, current = current, following
        chain_pixels[length] = start      # close the loop
        length += 1
        branch_nodes[n_branches, 0] = -1
        branch_nodes[n_branches, 1] = -1
        n_branches += 1
        chain_offsets[n_branches] = length
    return (node_of, node_kind[:n_nodes].copy(), chain_pixels[:length].copy(),
            chain_offsets[:n_branches + 1].copy(), branch_nodes[:n_branches].copy())


#: A branch from a junction back to itself with fewer interior pixels than this is a thinning
#: artefact (a corner pixel next to a junction), not a loop round a hole: dropped.
_MIN_LOOP_INTERIOR = 4


@njit(cache=True)
def _artefact_free(node_kind, branch_nodes, offsets):
    """Keep mask of the branches that are not tiny loops at a junction (``_MIN_LOOP_INTERIOR``)."""
    n = branch_nodes.shape[0]
    keep = np.ones(n, dtype=np.bool_)
    for b in range(n):
        a, z = branch_nodes[b, 0], branch_nodes[b, 1]
        if (a >= 0 and a == z and offsets[b + 1] - offsets[b] - 2 < _MIN_LOOP_INTERIOR
                and node_kind[a] == NODE_JUNCTION):
            keep[b] = False
    return keep


@njit(cache=True)
def _node_degree_kernel(node_kind, branch_nodes):
    """:meth:`SkeletonGraph.node_degree`."""
    degree = np.zeros(node_kind.size, dtype=np.int64)
    for b in range(branch_nodes.shape[0]):
        a, z = branch_nodes[b, 0], branch_nodes[b, 1]
        if a < 0 or (a == z and node_kind[a] == NODE_ISOLATED):
            continue
        degree[a] += 1
        degree[z] += 1
    return degree


@njit(cache=True)
def _spur_keep(node_kind, branch_nodes, offsets, pixels, half_width, ratio):
    """
    Keep mask of :func:`prune_spurs` and whether anything was a spur candidate.

    ``ratio`` has ``half_width``'s dtype: the threshold is computed in it, as numpy does.
    Branch lengths are differences of the running length along all chains, as
    :meth:`SkeletonGraph.branch_lengths` computes them.
    """
    n = branch_nodes.shape[0]
    keep = np.ones(n, dtype=np.bool_)
    degree = _node_degree_kernel(node_kind, branch_nodes)
    cumulative = np.zeros(max(pixels.shape[0], 1))
    for k in range(1, pixels.shape[0]):
        cumulative[k] = cumulative[k - 1] + math.hypot(pixels[k, 0] - pixels[k - 1, 0],
                                                       pixels[k, 1] - pixels[k - 1, 1])
    junction = np.full(n, -1, dtype=np.int64)
    length = np.zeros(n)
    any_candidate = False
    for b in range(n):
        a, z = branch_nodes[b, 0], branch_nodes[b, 1]
        if a < 0 or a == z:
            continue
        at_end = degree[a] == 1 and degree[z] >= 3
        at_start = degree[z] == 1 and degree[a] >= 3
        if not (at_end or at_start):
            continue
        any_candidate = True
        length[b] = cumulative[offsets[b + 1] - 1] - cumulative[offsets[b]]
        p = offsets[b + 1] - 1 if at_end else offsets[b]
        if length[b] < ratio * half_width[pixels[p, 0], pixels[p, 1]]:
            keep[b] = False
            junction[b] = z if at_end else a
    # A junction keeps at least two branches: its longest spurs (first on ties) if need be.
    spurs_at = np.zeros(node_kind.size, dtype=np.int64)
    for b in range(n):
        if junction[b] >= 0:
            spurs_at[junction[b]] += 1
    for node in range(node_kind.size):
        wanted = 2 - (degree[node] - spurs_at[node])
        while spurs_at[node] > 0 and wanted > 0:
            best = -1
            for b in range(n):
                if junction[b] == node and not keep[b] and (best < 0 or length[b] > length[best]):
                    best = b
            if best < 0:
                break
            keep[best] = True
            wanted -= 1
    return keep, any_candidate


@njit(cache=True)
def _other_branch(first, second, branch):
    return second if first == branch else first


@njit(cache=True)
def _emit_chain(steps_branch, steps_reverse, n_steps, closed, offsets, pixels, out, length, write):
    """
    Append the pixels of one path of branches to ``out``.

    Append the pixels of one path of branches to ``out`` from index ``length`` (only count
    them when not ``write``): each branch in its direction, consecutive branches bridged by the
    straight line between their end pixels (:func:`_bridge_reference`), a closed path closed.
    """
    tail_r = tail_c = 0
    for k in range(n_steps):
        branch, reverse = steps_branch[k], steps_reverse[k]
        lo, hi = offsets[branch], offsets[branch + 1] - 1
        first, last, step = (hi, lo, -1) if reverse else (lo, hi, 1)
        skip = 0
        if k > 0:
            dr, dc = pixels[first, 0] - tail_r, pixels[first, 1] - tail_c
            steps = max(abs(dr), abs(dc))
            if steps == 0:
                skip = 1
            for m in range(1, steps):
                if write:
                    f = m / steps
                    out[length, 0] = np.int64(np.rint(tail_r + f * dr))
                    out[length, 1] = np.int64(np.rint(tail_c + f * dc))
                length += 1
        for i in range(first + skip * step, last + step, step):
            if write:
                out[length, 0], out[length, 1] = pixels[i, 0], pixels[i, 1]
            length += 1
        tail_r, tail_c = pixels[last, 0], pixels[last, 1]
    if closed and n_steps > 1:
        branch = steps_branch[0]
        start = offsets[branch + 1] - 1 if steps_reverse[0] else offsets[branch]
        dr, dc = pixels[start, 0] - tail_r, pixels[start, 1] - tail_c
        steps = max(abs(dr), abs(dc))
        for m in range(1, steps + 1):
            if write:
                if m == steps:
                    out[length, 0], out[length, 1] = pixels[start, 0], pixels[start, 1]
                else:
                    f = m / steps
                    out[length, 0] = np.int64(np.rint(tail_r + f * dr))
                    out[length, 1] = np.int64(np.rint(tail_c + f * dc))
            length += 1
    return length


@njit(cache=True)
def _rebuild_kernel(node_kind, branch_nodes, offsets, pixels, keep):
    """
    Rebuild the kept branches, joined through every two-ended junction.

    (changed, chain pixels, offsets, branch nodes) of the kept branches joined through
    every junction left with exactly two branch ends; the same plan as
    :func:`_rebuild_reference`, in one pass over the branch list and one over the pixels.
    """
    n_nodes = node_kind.size
    n_branches = branch_nodes.shape[0]
    count = np.zeros(n_nodes, dtype=np.int64)
    first_at = np.full(n_nodes, -1, dtype=np.int64)
    second_at = np.full(n_nodes, -1, dtype=np.int64)
    n_kept = 0
    for b in range(n_branches):
        if not keep[b]:
            continue
        n_kept += 1
        if branch_nodes[b, 0] < 0:
            continue
        for e in range(2):
            node = branch_nodes[b, e]
            if count[node] == 0:
                first_at[node] = b
            elif count[node] == 1:
                second_at[node] = b
            count[node] += 1
    through = np.zeros(n_nodes, dtype=np.bool_)
    any_through = False
    for node in range(n_nodes):
        if count[node] == 2 and node_kind[node] == NODE_JUNCTION:
            through[node] = True
            any_through = True
    empty = np.zeros((0, 2), dtype=np.int64)
    if not any_through and n_kept == n_branches:
        return False, empty, offsets, branch_nodes

    # Plan the paths: (branch, reversed) steps in a buffer growing both ways from its middle.
    used = np.zeros(n_branches, dtype=np.bool_)
    buffer_branch = np.empty(2 * n_branches + 1, dtype=np.int64)
    buffer_reverse = np.empty(2 * n_branches + 1, dtype=np.bool_)
    path_steps = np.empty(n_branches, dtype=np.int64)
    path_offsets = np.zeros(n_branches + 1, dtype=np.int64)
    steps_branch = np.empty(n_branches, dtype=np.int64)
    steps_reverse = np.empty(n_branches, dtype=np.bool_)
    path_nodes = np.empty((n_branches, 2), dtype=np.int64)
    path_closed = np.zeros(n_branches, dtype=np.bool_)
    n_paths = 0
    for b in range(n_branches):
        if not keep[b] or used[b]:
            continue
        used[b] = True
        left = right = n_branches
        buffer_branch[right], buffer_reverse[right] = b, False
        right += 1
        start, end = branch_nodes[b, 0], branch_nodes[b, 1]
        closed = False
        while start >= 0 and through[end]:
            nxt = _other_branch(first_at[end], second_at[end], buffer_branch[right - 1])
            if nxt == buffer_branch[left]:
                closed = True
                break
            if used[nxt]:
                break
            used[nxt] = True
            reverse = branch_nodes[nxt, 0] != end
            buffer_branch[right], buffer_reverse[right] = nxt, reverse
            right += 1
            end = branch_nodes[nxt, 0] if reverse else branch_nodes[nxt, 1]
        while not closed and start >= 0 and through[start]:
            prv = _other_branch(first_at[start], second_at[start], buffer_branch[left])
            if used[prv]:
                break
            used[prv] = True
            reverse = branch_nodes[prv, 1] != start
            left -= 1
            buffer_branch[left], buffer_reverse[left] = prv, reverse
            start = branch_nodes[prv, 1] if reverse else branch_nodes[prv, 0]
        if closed:
            start = end = -1
        m = path_offsets[n_paths]
        for k in range(left, right):
            steps_branch[m], steps_reverse[m] = buffer_branch[k], buffer_reverse[k]
            m += 1
        path_offsets[n_paths + 1] = m
        path_steps[n_paths] = right - left
        path_nodes[n_paths, 0], path_nodes[n_paths, 1] = start, end
        path_closed[n_paths] = start < 0
        n_paths += 1

    # Assemble: count, then write.
    chain_offsets = np.zeros(n_paths + 1, dtype=np.int64)
    for p in range(n_paths):
        lo = path_offsets[p]
        chain_offsets[p + 1] = _emit_chain(steps_branch[lo:], steps_reverse[lo:], path_steps[p],
                                           path_closed[p], offsets, pixels, empty,
                                           chain_offsets[p], False)
    out = np.empty((chain_offsets[n_paths], 2), dtype=np.int64)
    for p in range(n_paths):
        lo = path_offsets[p]
        _emit_chain(steps_branch[lo:], steps_reverse[lo:], path_steps[p], path_closed[p],
                    offsets, pixels, out, chain_offsets[p], True)
    return True, out, chain_offsets, path_nodes[:n_paths].copy()


#: Pixels looked back along a branch to find its direction and width at an endpoint.
_END_LOOKBACK = 8


@njit(cache=True)
def _end_extension(mask, half_width, pixels, end, inner):
    """
    Return the pixels continuing the chain beyond its end pixel.

    Pixels (K, 2) continuing the chain beyond its end pixel ``pixels[end]`` (see
    :func:`extend_branch_ends`); ``inner`` is the chain pixel _END_LOOKBACK steps back.
    """
    h, w = mask.shape
    er, ec = pixels[end, 0], pixels[end, 1]
    dr, dc = er - pixels[inner, 0], ec - pixels[inner, 1]
    norm = np.sqrt(dr * dr + dc * dc)
    out = np.empty((0, 2), dtype=np.int64)
    if norm == 0.0:
        return out
    dr, dc = dr / norm, dc / norm
    width = 0.0
    lo, hi = min(end, inner), max(end, inner)
    for i in range(lo, hi + 1):
        width = max(width, half_width[pixels[i, 0], pixels[i, 1]])
    reach = 0.0
    for step in range(1, h + w):
        r = int(np.floor(er + step * dr + 0.5))
        c = int(np.floor(ec + step * dc + 0.5))
        if r < 0 or r >= h or c < 0 or c >= w or mask[r, c] == 0:
            reach = step - 0.5
            break
    extension = int(np.floor(reach - width + 0.5))
    if extension < 1:
        return out
    out = np.empty((extension, 2), dtype=np.int64)
    count = 0
    for step in range(1, extension + 1):
        r = int(np.floor(er + step * dr + 0.5))
        c = int(np.floor(ec + step * dc + 0.5))
        if count > 0 and out[count - 1, 0] == r and out[count - 1, 1] == c:
            continue
        if mask[r, c] == 0:
            break
        out[count, 0] = r
        out[count, 1] = c
        count += 1
    return out[:count]


@njit(cache=True)
def _extend_kernel(mask, half_width, node_kind, branch_nodes, offsets, pixels):
    """Return (changed, chain pixels, offsets) of :func:`extend_branch_ends`."""
    degree = _node_degree_kernel(node_kind, branch_nodes)
    n = branch_nodes.shape[0]
    free_start = np.zeros(n, dtype=np.bool_)
    free_end = np.zeros(n, dtype=np.bool_)
    n_free = 0
    for b in range(n):
        a, z = branch_nodes[b, 0], branch_nodes[b, 1]
        free_start[b] = a >= 0 and degree[a] == 1
        free_end[b] = z >= 0 and degree[z] == 1
        n_free += free_start[b] + free_end[b]
    if n_free == 0:
        return False, pixels, offsets
    h, w = mask.shape
    out = np.empty((pixels.shape[0] + n_free * (h + w), 2), dtype=np.int64)
    new_offsets = np.zeros(n + 1, dtype=np.int64)
    length = 0
    for b in range(n):
        lo, hi = offsets[b], offsets[b + 1] - 1
        extend = hi > lo and (free_start[b] or free_end[b])
        back = min(_END_LOOKBACK, hi - lo)
        if extend and free_start[b]:
            part = _end_extension(mask, half_width, pixels, lo, lo + back)
            for k in range(part.shape[0] - 1, -1, -1):
                out[length, 0], out[length, 1] = part[k, 0], part[k, 1]
                length += 1
        for i in range(lo, hi + 1):
            out[length, 0], out[length, 1] = pixels[i, 0], pixels[i, 1]
            length += 1
        if extend and free_end[b]:
            part = _end_extension(mask, half_width, pixels, hi, hi - back)
            for k in range(part.shape[0]):
                out[length, 0], out[length, 1] = part[k, 0], part[k, 1]
                length += 1
        new_offsets[b + 1] = length
    return True, out[:length].copy(), new_offsets


@njit(cache=True)
def _padded(image):
    """uint8 copy of ``image != 0`` with a ring of zeros around it."""
    h, w = image.shape
    padded = np.zeros((h + 2, w + 2), dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            if image[r, c] != 0:
                padded[r + 1, c + 1] = 1
    return padded


@njit(cache=True)
def _ring_is_zero(image):
    """Whether the outermost rows and columns of a 2-D image are all 0."""
    h, w = image.shape
    for c in range(w):
        if image[0, c] != 0 or image[h - 1, c] != 0:
            return False
    for r in range(h):
        if image[r, 0] != 0 or image[r, w - 1] != 0:
            return False
    return True


@njit(cache=True)
def _chains_kernel(image, mask, half_width, ratio, extend):
    """
    Run :func:`skeleton_chains` in one call: (node_kind, chain pixels, offsets, branch nodes).

    The trace needs a ring of zeros round the image; an obstacle crop has one already (its
    margin), and is then traced as it is instead of copied into a padded image.
    """
    h, w = image.shape
    if h >= 3 and w >= 3 and _ring_is_zero(image):
        _, node_kind8, chain, offsets, nodes32 = _trace_kernel(image)
        shift = 0
    else:
        _, node_kind8, chain, offsets, nodes32 = _trace_kernel(_padded(image))
        w += 2
        shift = 1
    node_kind = node_kind8.astype(np.int64)
    nodes = nodes32.astype(np.int64)
    pixels = np.empty((chain.size, 2), dtype=np.int64)
    for k in range(chain.size):
        pixels[k, 0] = chain[k] // w - shift
        pixels[k, 1] = chain[k] % w - shift
    changed, p2, o2, n2 = _rebuild_kernel(node_kind, nodes, offsets, pixels,
                                          _artefact_free(node_kind, nodes, offsets))
    if changed:
        pixels, offsets, nodes = p2, o2, n2
    if ratio > 0 and nodes.shape[0] > 0:
        keep, any_candidate = _spur_keep(node_kind, nodes, offsets, pixels, half_width, ratio)
        if any_candidate:
            changed, p2, o2, n2 = _rebuild_kernel(node_kind, nodes, offsets, pixels, keep)
            if changed:
                pixels, offsets, nodes = p2, o2, n2
    if extend and nodes.shape[0] > 0:
        changed, p2, o2 = _extend_kernel(mask, half_width, node_kind, nodes, offsets, pixels)
        if changed:
            pixels, offsets = p2, o2
    return node_kind, pixels, offsets, nodes


@njit(cache=True)
def _douglas_peucker_kernel(points, offsets, tolerance):
    """Kept-vertex mask (T,) of Douglas-Peucker on every chain points[offsets[b]:offsets[b+1]]."""
    total, dim = points.shape
    keep = np.zeros(total, dtype=np.bool_)
    stack = np.empty((max(total, 1), 2), dtype=np.int64)
    direction = np.empty(dim)
    tol2 = tolerance * tolerance
    for chain in range(offsets.size - 1):
        lo, hi = offsets[chain], offsets[chain + 1] - 1
        if hi < lo:
            continue
        keep[lo] = True
        keep[hi] = True
        top = 0
        stack[0, 0] = lo
        stack[0, 1] = hi
        while top >= 0:
            first = stack[top, 0]
            last = stack[top, 1]
            top -= 1
            if last - first < 2:
                continue
            length2 = 0.0
            for k in range(dim):
                direction[k] = points[last, k] - points[first, k]
                length2 += direction[k] * direction[k]
            best, best_d2 = -1, tol2
            for i in range(first + 1, last):
                t = 0.0
                if length2 > 0.0:
                    for k in range(dim):
                        t += (points[i, k] - points[first, k]) * direction[k]
                    t = min(max(t / length2, 0.0), 1.0)
                d2 = 0.0
                for k in range(dim):
                    e = points[i, k] - points[first, k] - t * direction[k]
                    d2 += e * e
                if d2 > best_d2:
                    best, best_d2 = i, d2
            if best >= 0:
                keep[best] = True
                top += 1
                stack[top, 0] = first
                stack[top, 1] = best
                top += 1
                stack[top, 0] = best
                stack[top, 1] = last
    return keep


@njit(cache=True)
def _window_median_kernel(depth, rows, cols, half):
    h, w = depth.shape
    out = np.empty(rows.size)
    values = np.empty((2 * half + 1) ** 2)
    for k in range(rows.size):
        count = 0
        for r in range(max(rows[k] - half, 0), min(rows[k] + half + 1, h)):
            for c in range(max(cols[k] - half, 0), min(cols[k] + half + 1, w)):
                d = depth[r, c]
                if d == d:
                    # insertion sort: the window holds at most a few dozen values
                    j = count
                    while j > 0 and values[j - 1] > d:
                        values[j] = values[j - 1]
                        j -= 1
                    values[j] = d
                    count += 1
        if count == 0:
            out[k] = np.nan
        elif count % 2:
            out[k] = values[count // 2]
        else:
            out[k] = 0.5 * (values[count // 2 - 1] + values[count // 2])
    return out


@njit(cache=True)
def _lift_depth_kernel(depth, pixels, half_width, half, focal, fx, fy, cx, cy, row0, col0, paper,
                       rotation, translation):
    """d_s, w_s, world axis points and r_s of every pixel (:func:`lift_pixels`)."""
    n = pixels.shape[0]
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    for k in range(n):
        rows[k], cols[k] = pixels[k, 0], pixels[k, 1]
    surface = _window_median_kernel(depth, rows, cols, half)
    widths = np.empty(n)
    radii = np.empty(n)
    points = np.empty((n, 3))
    for k in range(n):
        widths[k] = half_width[rows[k], cols[k]]
        tau = widths[k] / focal
        d = surface[k]
        radii[k] = tau * d if paper else d * tau * (np.sqrt(1.0 + tau * tau) + tau)
        scale = d + radii[k]
        x = (cols[k] + col0 - cx) / fx * scale
        y = (rows[k] + row0 - cy) / fy * scale
        for m in range(3):
            points[k, m] = (rotation[m, 0] * x + rotation[m, 1] * y + rotation[m, 2] * scale
                            + translation[m])
    return surface, widths, points, radii
