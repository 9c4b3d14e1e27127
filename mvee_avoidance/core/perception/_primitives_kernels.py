"""
numba kernels of :mod:`mvee_avoidance.core.perception.primitives`; inputs are trusted.

The wrappers, their input checks, the algorithms' descriptions and the plain-numpy references
are in that module.
"""
from __future__ import annotations

import numpy as np
from numba import njit


# Relative eigenvalue below which a principal direction is not determined by the points.
_DEGENERATE = 1e-10


# Power iterations of a fitted capsule axis (from the first-to-last direction, which is close).
_POWER_ITERATIONS = 20


@njit(cache=True)
def _fitted_axis(points, first, last, start, end):
    """
    Least-squares line through points[first:last + 1], written to ``start`` and ``end`` (3,).

    its ends at the extreme projections of the points (power iteration on the scatter matrix from
    the first-to-last direction). Scalar arithmetic: no allocation per point.
    """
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


@njit(cache=True)
def _capsule_links_kernel(spans, offsets, nodes):
    n_chains = offsets.size - 1
    first = np.full(n_chains, -1, dtype=np.int64)
    last = np.full(n_chains, -1, dtype=np.int64)
    chain = 0
    for i in range(spans.shape[0]):
        while spans[i, 0] >= offsets[chain + 1]:
            chain += 1
        if first[chain] < 0:
            first[chain] = i
        last[chain] = i
    ends = np.empty(2 * n_chains, dtype=np.int64)
    at = np.empty(2 * n_chains, dtype=np.int64)
    n_ends = 0
    for c in range(n_chains):
        if first[c] < 0 or nodes.shape[0] == 0:
            continue
        for e in range(2):
            if nodes[c, e] >= 0:
                ends[n_ends] = first[c] if e == 0 else last[c]
                at[n_ends] = nodes[c, e]
                n_ends += 1
    links = np.empty((spans.shape[0] + n_chains + n_ends * n_ends, 2), dtype=np.int64)
    n = 0
    for c in range(n_chains):
        for i in range(first[c], last[c]):
            if first[c] >= 0:
                links[n, 0], links[n, 1] = i, i + 1
                n += 1
        if first[c] >= 0 and nodes.shape[0] and nodes[c, 0] < 0 and last[c] > first[c]:
            links[n, 0], links[n, 1] = first[c], last[c]
            n += 1
    for x in range(n_ends):
        for y in range(x + 1, n_ends):
            if at[x] == at[y] and ends[x] != ends[y]:
                links[n, 0], links[n, 1] = min(ends[x], ends[y]), max(ends[x], ends[y])
                n += 1
    return links[:n].copy()


@njit(cache=True, inline='always')
def _point_segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Distance of point p to segment [a, b]."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    rx, ry, rz = px - ax, py - ay, pz - az
    length2 = dx * dx + dy * dy + dz * dz
    t = 0.0
    if length2 > 0.0:
        t = min(max((rx * dx + ry * dy + rz * dz) / length2, 0.0), 1.0)
    ex, ey, ez = rx - t * dx, ry - t * dy, rz - t * dz
    return np.sqrt(ex * ex + ey * ey + ez * ez)


@njit(cache=True, inline='always')
def _point_axis(px, py, pz, a, axis, inverse, i):
    """
    Return the distance of point p to segment i.

    Distance of point p to segment i, [a_i, a_i + axis_i] (``inverse`` = 1 / |axis_i|^2,
    0 for a point).
    """
    rx, ry, rz = px - a[i, 0], py - a[i, 1], pz - a[i, 2]
    dx, dy, dz = axis[i, 0], axis[i, 1], axis[i, 2]
    t = min(max((rx * dx + ry * dy + rz * dz) * inverse[i], 0.0), 1.0)
    ex, ey, ez = rx - t * dx, ry - t * dy, rz - t * dz
    return np.sqrt(ex * ex + ey * ey + ez * ez)


@njit(cache=True)
def _segment_segment(a1, b1, a2, b2):
    """
    Distance between segments [a1, b1] and [a2, b2] (3-vectors).

    Ericson's closest points, with the best of the four endpoint-to-segment distances for (nearly)
    parallel segments.
    """
    d1x, d1y, d1z = b1[0] - a1[0], b1[1] - a1[1], b1[2] - a1[2]
    d2x, d2y, d2z = b2[0] - a2[0], b2[1] - a2[1], b2[2] - a2[2]
    rx, ry, rz = a1[0] - a2[0], a1[1] - a2[1], a1[2] - a2[2]
    aa = d1x * d1x + d1y * d1y + d1z * d1z
    ee = d2x * d2x + d2y * d2y + d2z * d2z
    bb = d1x * d2x + d1y * d2y + d1z * d2z
    if aa <= 1e-24 or ee <= 1e-24 or aa * ee - bb * bb <= 1e-14 * aa * ee:
        return min(min(_point_segment(a1[0], a1[1], a1[2], a2[0], a2[1], a2[2], b2[0], b2[1],
                                      b2[2]),
                       _point_segment(b1[0], b1[1], b1[2], a2[0], a2[1], a2[2], b2[0], b2[1],
                                      b2[2])),
                   min(_point_segment(a2[0], a2[1], a2[2], a1[0], a1[1], a1[2], b1[0], b1[1],
                                      b1[2]),
                       _point_segment(b2[0], b2[1], b2[2], a1[0], a1[1], a1[2], b1[0], b1[1],
                                      b1[2])))
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    s = min(max((bb * f - c * ee) / (aa * ee - bb * bb), 0.0), 1.0)
    t = (bb * s + f) / ee
    if t < 0.0:
        t = 0.0
        s = min(max(-c / aa, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((bb - c) / aa, 0.0), 1.0)
    ex = rx + s * d1x - t * d2x
    ey = ry + s * d1y - t * d2y
    ez = rz + s * d1z - t * d2z
    return np.sqrt(ex * ex + ey * ey + ez * ez)


@njit(cache=True)
def _containers_kernel(a, b, radius, order, tolerance):
    """container[i]: the first capsule kept before i (in ``order``) that holds capsule i, or -1."""
    n = radius.size
    container = np.full(n, -1, dtype=np.int64)
    kept = np.empty(n, dtype=np.int64)
    n_kept = 0
    for k in range(n):
        i = order[k]
        for m in range(n_kept):
            j = kept[m]
            limit = radius[j] + tolerance - radius[i]
            if (_point_segment(a[i, 0], a[i, 1], a[i, 2], a[j, 0], a[j, 1], a[j, 2], b[j, 0],
                               b[j, 1], b[j, 2]) <= limit
                    and _point_segment(b[i, 0], b[i, 1], b[i, 2], a[j, 0], a[j, 1], a[j, 2],
                                       b[j, 0], b[j, 1], b[j, 2]) <= limit):
                container[i] = j
                break
        if container[i] < 0:
            kept[n_kept] = i
            n_kept += 1
    return container


#: Power iterations for the least-squares axis of a merge candidate (from the longer group
#: axis, which is near; where they do not converge the direction is ill-defined anyway).
_MERGE_ITERATIONS = 8


@njit(cache=True)
def _group_line(moments, g, h, ga, gb, start, u):
    """
    Fit a least-squares line through the sphere centres of groups g and h.

    Least-squares line (a point into ``start``, unit direction into ``u``) through the sphere
    centres of groups g and h, from their moments (count, sums and sums of products of the
    centres relative to a common origin, see :func:`_sphere_moments`): power iteration from the
    longer of the two group axes.
    """
    n = moments[g, 0] + moments[h, 0]
    cx = (moments[g, 1] + moments[h, 1]) / n
    cy = (moments[g, 2] + moments[h, 2]) / n
    cz = (moments[g, 3] + moments[h, 3]) / n
    sxx = moments[g, 4] + moments[h, 4] - n * cx * cx
    sxy = moments[g, 5] + moments[h, 5] - n * cx * cy
    sxz = moments[g, 6] + moments[h, 6] - n * cx * cz
    syy = moments[g, 7] + moments[h, 7] - n * cy * cy
    syz = moments[g, 8] + moments[h, 8] - n * cy * cz
    szz = moments[g, 9] + moments[h, 9] - n * cz * cz
    start[0], start[1], start[2] = cx + moments[0, 10], cy + moments[0, 11], cz + moments[0, 12]
    ux, uy, uz = 1.0, 0.0, 0.0
    best = -1.0
    for group in (g, h):
        dx, dy, dz = (gb[group, 0] - ga[group, 0], gb[group, 1] - ga[group, 1],
                      gb[group, 2] - ga[group, 2])
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if length > best and length > 0.0:
            best = length
            ux, uy, uz = dx / length, dy / length, dz / length
    for _ in range(_MERGE_ITERATIONS):
        vx = sxx * ux + sxy * uy + sxz * uz
        vy = sxy * ux + syy * uy + syz * uz
        vz = sxz * ux + syz * uy + szz * uz
        norm = np.sqrt(vx * vx + vy * vy + vz * vz)
        if norm == 0.0:
            break
        vx, vy, vz = vx / norm, vy / norm, vz / norm
        change = abs(vx - ux) + abs(vy - uy) + abs(vz - uz)
        ux, uy, uz = vx, vy, vz
        if change < 1e-13:
            break
    u[0], u[1], u[2] = ux, uy, uz


@njit(cache=True)
def _sphere_moments(points, spans, container):
    """
    Per group (row).

    count, sum (3) and sum of outer products (xx, xy, xz, yy, yz, zz) of its sphere centres
    relative to points[0], and (row 0 only, columns 10-12) that origin.
    """
    n = spans.shape[0]
    moments = np.zeros((max(n, 1), 13))
    for k in range(3):
        moments[0, 10 + k] = points[0, k] if points.shape[0] else 0.0
    for i in range(n):
        g = i if container[i] < 0 else container[i]
        for j in range(spans[i, 0], spans[i, 1] + 1):
            x = points[j, 0] - moments[0, 10]
            y = points[j, 1] - moments[0, 11]
            z = points[j, 2] - moments[0, 12]
            moments[g, 0] += 1.0
            moments[g, 1] += x
            moments[g, 2] += y
            moments[g, 3] += z
            moments[g, 4] += x * x
            moments[g, 5] += x * y
            moments[g, 6] += x * z
            moments[g, 7] += y * y
            moments[g, 8] += y * z
            moments[g, 9] += z * z
    return moments


@njit(cache=True)
def _gather(points, radii, spans, head, follow, g, h, centres, sizes):
    """
    Copy the spheres of groups g and h into ``centres`` and ``sizes``; return their count.

    Copy the spheres of groups g and h into ``centres`` (Q, 3) and ``sizes`` (Q,), the end
    spheres of every span first (they decide most covers early); their count.
    """
    n = 0
    for interior in range(2):
        for group in (g, h):
            i = head[group]
            while i >= 0:
                lo, hi = spans[i, 0], spans[i, 1]
                if interior:
                    lo, hi = lo + 1, hi - 1
                for j in range(lo, hi + 1):
                    if interior == 0 and lo < j < hi:
                        continue
                    centres[n, 0], centres[n, 1], centres[n, 2] = (points[j, 0], points[j, 1],
                                                                   points[j, 2])
                    sizes[n] = radii[j]
                    n += 1
                i = follow[i]
    return n


@njit(cache=True)
def _cover_on_line(centres, sizes, n, p0, u, along, across, out, hopeless):
    """
    Find the shortest capsule on the line p0 + t u covering the given spheres.

    The shortest capsule on the line p0 + t u covering the spheres (centres[:n], sizes[:n]):
    out = (ax, ay, az, bx, by, bz, R); ``along`` and ``across`` are work space (Q,). False
    (out unset) as soon as R exceeds ``hopeless``.
    """
    ux, uy, uz = u[0], u[1], u[2]
    big = 0.0
    for j in range(n):
        rx, ry, rz = centres[j, 0] - p0[0], centres[j, 1] - p0[1], centres[j, 2] - p0[2]
        t = rx * ux + ry * uy + rz * uz
        ex, ey, ez = rx - t * ux, ry - t * uy, rz - t * uz
        along[j] = t
        across[j] = ex * ex + ey * ey + ez * ez
        big = max(big, np.sqrt(across[j]) + sizes[j])
        if big > hopeless:
            return False
    # The axis need only reach, for every sphere j, within s_j = sqrt((R - r_j)^2 - perp_j^2)
    # of its projection t_j: [lo, hi] meets every such interval.
    lo, hi = np.inf, -np.inf
    for j in range(n):
        slack = (big - sizes[j]) ** 2 - across[j]
        s = np.sqrt(slack) if slack > 0.0 else 0.0
        lo = min(lo, along[j] + s)
        hi = max(hi, along[j] - s)
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    out[0], out[1], out[2] = p0[0] + lo * ux, p0[1] + lo * uy, p0[2] + lo * uz
    out[3], out[4], out[5] = p0[0] + hi * ux, p0[1] + hi * uy, p0[2] + hi * uz
    out[6] = big
    return True


@njit(cache=True, inline='always')
def _allowed(radius, absolute, ratio):
    """Return the excess allowed to a merged capsule of this radius: max(absolute, ratio R)."""
    return max(absolute, ratio * radius)


@njit(cache=True, inline='always')
def _largest_feasible(fattest, absolute, ratio):
    """
    Return the largest radius R of a merged capsule whose excess, at least R.

    ``fattest`` (:func:`_fattest_cover`), can be within max(absolute, ratio R); ratio < 1.
    """
    return max(fattest + absolute, fattest / (1.0 - ratio))


@njit(cache=True)
def _near_capsules(centres, n, middle, reach_of, originals, limit, near):
    """
    Collect the capsules that can matter to any capsule covering the given spheres.

    The capsules that can matter to any capsule covering the spheres centres[:n] (into
    ``near``; their count): every axis point x of such a capsule (radius R) lies within
    2 rho + R of the centre c of the spheres' bounding ball (radius rho), so f_i(x) <= limit
    needs |c - m_i| - L_i / 2 - r_i <= 2 rho + limit.
    """
    x0 = x1 = centres[0, 0]
    y0 = y1 = centres[0, 1]
    z0 = z1 = centres[0, 2]
    for j in range(1, n):
        x0, x1 = min(x0, centres[j, 0]), max(x1, centres[j, 0])
        y0, y1 = min(y0, centres[j, 1]), max(y1, centres[j, 1])
        z0, z1 = min(z0, centres[j, 2]), max(z1, centres[j, 2])
    cx, cy, cz = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)
    rho = 0.0
    for j in range(n):
        rho = max(
            rho, (centres[j, 0] - cx) ** 2 + (centres[j, 1] - cy) ** 2 + (centres[j, 2] - cz) ** 2)
    rho = np.sqrt(rho)
    count = 0
    for k in range(originals.size):
        i = originals[k]
        reach = 2.0 * rho + limit + reach_of[i]
        if (middle[i, 0] - cx) ** 2 + (middle[i, 1] - cy) ** 2 + (middle[i, 2]
                                                                  - cz) ** 2 <= reach * reach:
            near[count] = i
            count += 1
    return count


@njit(cache=True)
def _excess_bound(cap, a, axis, inverse, r, middle, reach_of, near, n_near, limit, step, relevant,
                  previous):
    """
    Bound the distance from the capsule ``cap`` to the union of the near capsules.

    Upper bound on max over the capsule ``cap`` (ax, ay, az, bx, by, bz, R) of the distance
    to the union of the capsules ``near[:n_near]`` (all that can matter,
    :func:`_near_capsules`); any value > ``limit`` once it exceeds it.

    ``axis``, ``inverse``, ``middle`` and ``reach_of`` are the capsules' b - a, 1 / |b - a|^2,
    midpoints and half-lengths + radii. Every point p of the capsule is within R of its nearest
    axis point x, so dist(p, C_i) <=
    f_i(x) = R + dist(x, S_i) - r_i. Each f_i is convex along the axis, so on the axis piece
    between two samples it is at most the larger of its two sample values: the bound is the
    largest over the pieces of min_i max(f_i(x_k), f_i(x_k+1)), exact for any sample spacing.
    """
    ax, ay, az, bx, by, bz, big = cap[0], cap[1], cap[2], cap[3], cap[4], cap[5], cap[6]
    dx, dy, dz = bx - ax, by - ay, bz - az
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    mx, my, mz = 0.5 * (ax + bx), 0.5 * (ay + by), 0.5 * (az + bz)
    # Only capsules that can bring f_i below the limit somewhere on the axis matter: f_i >=
    # R + |m - m_i| - L / 2 - L_i / 2 - r_i (midpoints m, lengths L).
    n = 0
    for k in range(n_near):
        i = near[k]
        reach = limit - big + 0.5 * length + reach_of[i]
        if reach < 0.0:
            continue
        cx, cy, cz = middle[i, 0] - mx, middle[i, 1] - my, middle[i, 2] - mz
        if cx * cx + cy * cy + cz * cz <= reach * reach:
            relevant[n] = i
            n += 1
    if n == 0:
        return np.inf
    pieces = max(int(np.ceil(length / step)), 1) if length > 0.0 else 0
    worst = -np.inf
    for k in range(pieces + 1):
        f = k / pieces if pieces > 0 else 0.0
        x, y, z = ax + f * dx, ay + f * dy, az + f * dz
        piece = np.inf
        for m in range(n):
            i = relevant[m]
            value = big + _point_axis(x, y, z, a, axis, inverse, i) - r[i]
            if k == 0:
                piece = min(piece, value)
            else:
                piece = min(piece, max(value, previous[m]))
            previous[m] = value
        if k > 0 or pieces == 0:
            worst = max(worst, piece)
            if worst > limit:
                return worst
    return worst


@njit(cache=True)
def _merge_candidate(points, radii, spans, head, follow, moments, g, h, ga, gb, a, b, r, middle,
                     reach_of, originals, absolute, ratio, step, best_cap, work, fattest):
    """
    Cost (excess bound) of a capsule covering groups g and h, written to best_cap.

    inf when none is within its allowance (:func:`_allowed`). Tried axes, up to the first within
    it: the axis of the group with more spheres, the least-squares line of their spheres, the other
    group's axis. ``work`` holds the work space; ``fattest`` is the smaller of the two groups'
    :func:`_fattest_cover` (a radius beyond :func:`_largest_feasible` is hopeless).
    """
    centres, sizes, along, across, cap, start, u, relevant, previous, near, axis, inverse = work
    n = _gather(points, radii, spans, head, follow, g, h, centres, sizes)
    biggest = _largest_feasible(fattest, absolute, ratio)
    n_near = _near_capsules(centres, n, middle, reach_of, originals,
                            _allowed(biggest, absolute, ratio), near)
    best = np.inf
    big_first = moments[h, 0] > moments[g, 0]
    for line in range(3):
        if best < np.inf:
            break
        if line == 1:
            _group_line(moments, g, h, ga, gb, start, u)
        else:
            group = (h if big_first else g) if line == 0 else (g if big_first else h)
            dx, dy, dz = (gb[group, 0] - ga[group, 0], gb[group, 1] - ga[group, 1],
                          gb[group, 2] - ga[group, 2])
            length = np.sqrt(dx * dx + dy * dy + dz * dz)
            if length <= 0.0:
                continue
            start[0], start[1], start[2] = ga[group, 0], ga[group, 1], ga[group, 2]
            u[0], u[1], u[2] = dx / length, dy / length, dz / length
        if not _cover_on_line(centres, sizes, n, start, u, along, across, cap, biggest):
            continue
        allowed = _allowed(cap[6], absolute, ratio)
        cost = _excess_bound(cap, a, axis, inverse, r, middle, reach_of, near, n_near, allowed,
                             step, relevant, previous)
        if cost <= allowed:
            best = cost
            best_cap[:] = cap
    return best


@njit(cache=True)
def _fattest_cover(a, b, r, middle, reach_of, originals, limit):
    """
    Per capsule k.

    the largest radius of a capsule i that may lie within limit + r_i + r_k of it (|m_k - m_i| -
    L_k / 2 - L_i / 2 <= limit + r_i + r_k); ``limit`` bounds every allowance.

    A merged capsule of radius R holding a sphere j of capsule k has an axis point x within
    R - r_j of s_j; a capsule i with f_i(x) <= limit there is that close to capsule k, so
    the excess bound is at least R - fattest[k]: a merge whose spheres' largest radius
    exceeds :func:`_largest_feasible` of min_k fattest[k] is hopeless, whatever its axis.
    """
    n = r.size
    fattest = np.zeros(n)
    for k in range(n):
        for m in range(originals.size):
            i = originals[m]
            reach = limit + r[i] + r[k] + (reach_of[i] - r[i]) + (reach_of[k] - r[k])
            dx, dy, dz = (middle[i, 0] - middle[k, 0], middle[i, 1] - middle[k, 1],
                          middle[i, 2] - middle[k, 2])
            if r[i] > fattest[k] and dx * dx + dy * dy + dz * dz <= reach * reach:
                fattest[k] = r[i]
    return fattest


@njit(cache=True)
def _add_edges(g, alive, linked, ga, gb, gr, points, radii, spans, head, follow, moments, a, b, r,
               middle, reach_of, originals, absolute, ratio, step, work, edge_g, edge_h, edge_cost,
               edge_cap, n_edges, largest, fattest):
    """
    Append every affordable merge of group g with a linked, touching group; new count.

    ``largest`` and ``fattest`` per group: the largest sphere radius and the smallest
    :func:`_fattest_cover` of its capsules.
    """
    for k in originals:
        if not alive[k] or k == g or not linked[g, k]:
            continue
        if max(largest[g], largest[k]) > _largest_feasible(min(fattest[g], fattest[k]), absolute,
                                                           ratio):
            continue
        if _segment_segment(ga[g], gb[g], ga[k], gb[k]) > gr[g] + gr[k]:
            continue
        lo, hi = min(g, k), max(g, k)
        c = _merge_candidate(points, radii, spans, head, follow, moments, lo, hi, ga, gb, a, b, r,
                             middle, reach_of, originals, absolute, ratio, step, edge_cap[n_edges],
                             work, min(fattest[g], fattest[k]))
        if c < np.inf:
            edge_g[n_edges], edge_h[n_edges], edge_cost[n_edges] = lo, hi, c
            n_edges += 1
    return n_edges


@njit(cache=True)
def _merge_kernel(points, radii, spans, a, b, r, container, linked, absolute, ratio, step):
    n = r.size
    head = np.full(n, -1, dtype=np.int64)
    follow = np.full(n, -1, dtype=np.int64)      # member lists, increasing original index
    for i in range(n - 1, -1, -1):
        g = i if container[i] < 0 else container[i]
        follow[i] = head[g]
        head[g] = i
    alive = container < 0
    originals = np.flatnonzero(alive)
    ga, gb, gr = a.copy(), b.copy(), r.copy()
    moments = _sphere_moments(points, spans, container)
    linked = linked.copy()
    for i in range(n):                       # a capsule's links pass to its container
        if container[i] >= 0:
            for k in range(n):
                if linked[i, k]:
                    linked[container[i], k] = linked[k, container[i]] = True
    n_links = 0
    for x in range(originals.size):
        for y in range(x + 1, originals.size):
            n_links += linked[originals[x], originals[y]]
    middle = 0.5 * (a + b)
    reach_of = np.empty(n)
    for i in range(n):
        reach_of[i] = 0.5 * np.sqrt((b[i, 0] - a[i, 0]) ** 2 + (b[i, 1] - a[i, 1]) ** 2
                                    + (b[i, 2] - a[i, 2]) ** 2) + r[i]
    q = points.shape[0]
    axis = b - a
    inverse = np.zeros(n)
    for i in range(n):
        length2 = axis[i, 0] ** 2 + axis[i, 1] ** 2 + axis[i, 2] ** 2
        if length2 > 0.0:
            inverse[i] = 1.0 / length2
    work = (np.empty((q, 3)), np.empty(q), np.empty(q), np.empty(q), np.empty(7), np.empty(3),
            np.empty(3), np.empty(n, dtype=np.int64), np.empty(n), np.empty(n, dtype=np.int64),
            axis, inverse)
    # The affordable merges between alive groups: linked pairs of alive groups
    # are never more than the linked pairs of capsules at the start.
    edge_g = np.empty(n_links + 1, dtype=np.int64)
    edge_h = np.empty(n_links + 1, dtype=np.int64)
    edge_cost = np.empty(n_links + 1)
    edge_cap = np.empty((n_links + 1, 7))
    # Per group: its spheres' largest radius, and its capsules' smallest _fattest_cover.
    widest = 0.0
    for i in originals:
        widest = max(widest, r[i])
    fattest = _fattest_cover(a, b, r, middle, reach_of, originals,
                             _allowed(_largest_feasible(widest, absolute, ratio), absolute, ratio))
    largest = np.zeros(n)
    for i in range(n):
        g = i if container[i] < 0 else container[i]
        if container[i] >= 0:
            fattest[g] = min(fattest[g], fattest[i])
        for j in range(spans[i, 0], spans[i, 1] + 1):
            largest[g] = max(largest[g], radii[j])
    n_edges = 0
    for x in range(originals.size):
        g = originals[x]
        for y in range(x + 1, originals.size):
            h = originals[y]
            if not linked[g, h] or max(largest[g], largest[h]) > _largest_feasible(
                    min(fattest[g], fattest[h]), absolute, ratio):
                continue
            if _segment_segment(ga[g], gb[g], ga[h], gb[h]) <= gr[g] + gr[h]:
                c = _merge_candidate(points, radii, spans, head, follow, moments, g, h, ga, gb, a,
                                     b, r,
                                     middle, reach_of, originals, absolute, ratio, step,
                                     edge_cap[n_edges], work, min(fattest[g], fattest[h]))
                if c < np.inf:
                    edge_g[n_edges], edge_h[n_edges], edge_cost[n_edges] = g, h, c
                    n_edges += 1
    while n_edges > 0:
        best = 0                             # cheapest, then lowest (g, h)
        for e in range(1, n_edges):
            if (edge_cost[e] < edge_cost[best] or (edge_cost[e] == edge_cost[best] and (
                    edge_g[e] < edge_g[best]
                    or (edge_g[e] == edge_g[best] and edge_h[e] < edge_h[best])))):
                best = e
        keep, gone = edge_g[best], edge_h[best]
        ga[keep] = edge_cap[best, 0:3]
        gb[keep] = edge_cap[best, 3:6]
        gr[keep] = edge_cap[best, 6]
        moments[keep, :10] += moments[gone, :10]
        largest[keep] = max(largest[keep], largest[gone])
        fattest[keep] = min(fattest[keep], fattest[gone])
        for k in range(n):
            if linked[gone, k]:
                linked[keep, k] = linked[k, keep] = True
        # Splice the member lists, keeping increasing order.
        p, q, tail = head[keep], head[gone], -1
        while p >= 0 or q >= 0:
            if q < 0 or (p >= 0 and p < q):
                nxt, p = p, follow[p]
            else:
                nxt, q = q, follow[q]
            if tail < 0:
                head[keep] = nxt
            else:
                follow[tail] = nxt
            tail = nxt
        follow[tail] = -1
        head[gone] = -1
        alive[gone] = False
        m = 0
        for e in range(n_edges):             # drop the merges of the two groups ...
            if edge_g[e] != keep and edge_h[e] != keep and edge_g[e] != gone and edge_h[e] != gone:
                edge_g[m], edge_h[m], edge_cost[m] = edge_g[e], edge_h[e], edge_cost[e]
                edge_cap[m] = edge_cap[e]
                m += 1
        n_edges = _add_edges(keep, alive, linked, ga, gb, gr, points, radii, spans, head, follow,
                             moments, a, b, r, middle, reach_of, originals, absolute, ratio, step,
                             work,
                             # ... and price the new group's
                             edge_g, edge_h, edge_cost, edge_cap, m, largest, fattest)
    roots = np.flatnonzero(alive)
    index = np.full(n, -1, dtype=np.int64)
    for m in range(roots.size):
        i = head[roots[m]]
        while i >= 0:
            index[i] = m
            i = follow[i]
    return ga[roots], gb[roots], gr[roots], index


@njit(cache=True, inline='always')
def _protrusion(points, radii, j, p, q):
    """
    Return how far sphere j sticks out of the sweep of the spheres p and q.

    How far sphere j sticks out of the sweep of the spheres p and q (the ball moving
    linearly from one to the other, inside their convex hull), measured at the projection of
    s_j: |s_j - c(t)| + r_j - ((1 - t) r_p + t r_q).
    """
    dx, dy, dz = (points[q, 0] - points[p, 0], points[q, 1] - points[p, 1],
                  points[q, 2] - points[p, 2])
    rx, ry, rz = (points[j, 0] - points[p, 0], points[j, 1] - points[p, 1],
                  points[j, 2] - points[p, 2])
    length2 = dx * dx + dy * dy + dz * dz
    t = 0.0
    if length2 > 0.0:
        t = min(max((rx * dx + ry * dy + rz * dz) / length2, 0.0), 1.0)
    ex, ey, ez = rx - t * dx, ry - t * dy, rz - t * dz
    return np.sqrt(ex * ex + ey * ey + ez * ez) + radii[j] - ((1.0 - t) * radii[p] + t * radii[q])


@njit(cache=True)
def _sphere_summary_kernel(points, radii, spans, tolerance):
    """
    Summarise each span by a few spheres whose convex hull holds all of its spheres.

    Few spheres per span whose convex hull holds all of the span's spheres (see
    :func:`sphere_summary`): Douglas-Peucker on the protrusion from the sweep between the
    kept ends, then each kept sphere grown by the largest protrusion left next to it.
    """
    n_spans = spans.shape[0]
    keep = np.zeros(points.shape[0], dtype=np.bool_)
    grow = np.zeros(points.shape[0])
    stack = np.empty((points.shape[0] + 1, 2), dtype=np.int64)
    out_points = np.empty((points.shape[0] + n_spans, 3))
    out_radii = np.empty(points.shape[0] + n_spans)
    out_spans = np.empty((n_spans, 2), dtype=np.int64)
    count = 0
    for s in range(n_spans):
        lo, hi = spans[s, 0], spans[s, 1]
        for j in range(lo, hi + 1):
            keep[j] = False
            grow[j] = 0.0
        keep[lo] = keep[hi] = True
        top = 0
        stack[0, 0], stack[0, 1] = lo, hi
        while top >= 0:
            first, last = stack[top, 0], stack[top, 1]
            top -= 1
            best, worst = -1, 0.0
            for j in range(first + 1, last):
                e = _protrusion(points, radii, j, first, last)
                if e > worst:
                    best, worst = j, e
            if best >= 0 and worst > tolerance:
                keep[best] = True
                top += 1
                stack[top, 0], stack[top, 1] = first, best
                top += 1
                stack[top, 0], stack[top, 1] = best, last
            elif best >= 0:
                grow[first] = max(grow[first], worst)
                grow[last] = max(grow[last], worst)
        out_spans[s, 0] = count
        for j in range(lo, hi + 1):
            if keep[j]:
                out_points[count] = points[j]
                out_radii[count] = radii[j] + grow[j]
                count += 1
        out_spans[s, 1] = count - 1
    return out_points[:count].copy(), out_radii[:count].copy(), out_spans


@njit(cache=True)
def _spans_kernel(offsets, vertex):
    """:func:`capsule_spans` from the vertex mask."""
    count = 0
    for chain in range(offsets.size - 1):
        k = 0
        for i in range(offsets[chain], offsets[chain + 1]):
            k += vertex[i]
        count += max(k - 1, 1)
    spans = np.empty((count, 2), dtype=np.int64)
    m = 0
    for chain in range(offsets.size - 1):
        first = -1
        for i in range(offsets[chain], offsets[chain + 1]):
            if not vertex[i]:
                continue
            if first >= 0:
                spans[m, 0], spans[m, 1] = first, i
                m += 1
            elif i == offsets[chain + 1] - 1:
                spans[m, 0], spans[m, 1] = i, i
                m += 1
            first = i
    return spans


@njit(cache=True)
def _capsules_kernel(points, radii, offsets, nodes, vertex, spread, ratio, min_span, fit_axis,
                     absolute, excess_ratio, step, summary_tolerance, tolerance):
    vertex = _split_kernel(radii, offsets, vertex, spread, ratio, min_span)
    a, b, r = _chain_capsules_kernel(points, radii, offsets, vertex, fit_axis)
    n = r.size
    spans = _spans_kernel(offsets, vertex)
    links = _capsule_links_kernel(spans, offsets, nodes)
    linked = np.zeros((n, n), dtype=np.bool_)
    for k in range(links.shape[0]):
        linked[links[k, 0], links[k, 1]] = linked[links[k, 1], links[k, 0]] = True
    volume = np.empty(n)
    for i in range(n):
        length = np.sqrt((b[i, 0] - a[i, 0]) ** 2 + (b[i, 1] - a[i, 1]) ** 2
                         + (b[i, 2] - a[i, 2]) ** 2)
        volume[i] = -(np.pi * r[i] ** 2 * length + 4.0 / 3.0 * np.pi * r[i] ** 3)
    container = _containers_kernel(a, b, r, np.argsort(volume, kind='mergesort'), tolerance)
    q_points, q_radii, q_spans = _sphere_summary_kernel(points, radii, spans, summary_tolerance)
    return _merge_kernel(q_points, q_radii, q_spans, a, b, r, container, linked, absolute,
                         excess_ratio, step)


@njit(cache=True)
def _symmetric_eigen3(matrix):
    """
    Return the eigenvalues and eigenvectors of a symmetric 3x3 matrix by Jacobi rotations.

    Eigenvalues (descending) and unit eigenvectors (columns) of a symmetric 3x3 matrix by
    cyclic Jacobi rotations (numpy.linalg.eigh is a LAPACK call costing tens of microseconds).
    """
    m = matrix.copy()
    v = np.eye(3)
    scale = m[0, 0] * m[0, 0] + m[1, 1] * m[1, 1] + m[2, 2] * m[2, 2]
    for _ in range(50):
        off = m[0, 1] * m[0, 1] + m[0, 2] * m[0, 2] + m[1, 2] * m[1, 2]
        if off == 0.0 or off <= 1e-32 * scale:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if m[p, q] == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * m[p, q])
            t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            apq = m[p, q]
            m[p, p] -= t * apq
            m[q, q] += t * apq
            m[p, q] = m[q, p] = 0.0
            for k in range(3):
                if k != p and k != q:
                    akp, akq = m[k, p], m[k, q]
                    m[k, p] = m[p, k] = c * akp - s * akq
                    m[k, q] = m[q, k] = s * akp + c * akq
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    values = np.array([m[0, 0], m[1, 1], m[2, 2]])
    order = np.argsort(-values)
    return values[order], v[:, order]


@njit(cache=True)
def _largest_component_positive(v):
    k = 0
    for i in range(1, 3):
        if abs(v[i]) > abs(v[k]):
            k = i
    return v if v[k] > 0 else -v


@njit(cache=True)
def _principal_frame_kernel(points):
    """:func:`_principal_frame` with the Jacobi eigen-decomposition."""
    n = points.shape[0]
    if n < 2:
        return np.eye(3)
    mean = np.zeros(3)
    for j in range(n):
        for k in range(3):
            mean[k] += points[j, k]
    mean /= n
    covariance = np.zeros((3, 3))
    for j in range(n):
        for k in range(3):
            for m in range(3):
                covariance[k, m] += (points[j, k] - mean[k]) * (points[j, m] - mean[m])
    covariance /= n
    values, vectors = _symmetric_eigen3(covariance)
    scale = max(values[0], 0.0)
    if scale <= 0.0 or not np.all(np.isfinite(vectors)):
        return np.eye(3)
    first = vectors[:, 0].copy()
    if values[1] <= _DEGENERATE * scale:
        k = 0
        for i in range(1, 3):
            if abs(first[i]) < abs(first[k]):
                k = i
        second = -first[k] * first
        second[k] += 1.0
        second /= np.sqrt(second[0] ** 2 + second[1] ** 2 + second[2] ** 2)
    else:
        second = vectors[:, 1].copy()
    first = _largest_component_positive(first)
    second = _largest_component_positive(second)
    frame = np.empty((3, 3))
    frame[:, 0] = first
    frame[:, 1] = second
    frame[0, 2] = first[1] * second[2] - first[2] * second[1]
    frame[1, 2] = first[2] * second[0] - first[0] * second[2]
    frame[2, 2] = first[0] * second[1] - first[1] * second[0]
    return frame


@njit(cache=True)
def _box_extremes(points, radii, rotation):
    """(centre (3,), half-extents (3,)) of the spheres in the frame ``rotation`` (columns)."""
    low = np.full(3, np.inf)
    high = np.full(3, -np.inf)
    for j in range(points.shape[0]):
        for k in range(3):
            t = (points[j, 0] * rotation[0, k] + points[j, 1] * rotation[1, k]
                 + points[j, 2] * rotation[2, k])
            low[k] = min(low[k], t - radii[j])
            high[k] = max(high[k], t + radii[j])
    middle = 0.5 * (low + high)
    center = np.empty(3)
    for k in range(3):
        center[k] = (rotation[k, 0] * middle[0] + rotation[k, 1] * middle[1]
                     + rotation[k, 2] * middle[2])
    return center, 0.5 * (high - low)


@njit(cache=True)
def _bounding_box_kernel(points, radii, principal):
    """
    Compute the oriented bounding box of :func:`bounding_box`.

    (valid, centre, rotation, half-extents) of :func:`bounding_box` (valid: finite input,
    radii >= 0).
    """
    for j in range(points.shape[0]):
        if not (np.isfinite(points[j, 0]) and np.isfinite(points[j, 1])
                and np.isfinite(points[j, 2])
                and np.isfinite(radii[j]) and radii[j] >= 0):
            return False, np.zeros(3), np.eye(3), np.zeros(3)
    rotation = _principal_frame_kernel(points) if principal else np.eye(3)
    center, half = _box_extremes(points, radii, rotation)
    return True, center, rotation, half
