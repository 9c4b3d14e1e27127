"""
numba kernels of :mod:`mvee_avoidance.core.perception.segmentation`; inputs are trusted.

The wrappers, their input checks, the algorithms' descriptions and the plain-numpy references
are in that module.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _segment_distance2(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, d2x, d2y, d2z, e):
    """
    Squared distance between two segments.

    Segment [p1, q1] and segment p2 + s d2, s in [0, 1] (e = d2.d2 > 0).
    """
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= 1e-18:
        t = min(max(f / e, 0.0), 1.0)
        s = 0.0
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        b = d1x * d2x + d1y * d2y + d1z * d2z
        den = a * e - b * b
        s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-18 * a * e else 0.0
        t = (b * s + f) / e
        if t < 0.0:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        elif t > 1.0:
            t = 1.0
            s = min(max((b - c) / a, 0.0), 1.0)
    x = rx + s * d1x - t * d2x
    y = ry + s * d1y - t * d2y
    z = rz + s * d1z - t * d2z
    return x * x + y * y + z * z


@njit(cache=True)
def _robot_hits(points, rays, n, depth_tol, seg_start, seg_axis, seg_inv_len2, seg_reach2,
                seg_radius2, hit, near):
    """
    Mark the readings that are the robot: hit[m] for world points[:, m], m < n.

    ``hit`` is False on entry.

    rays[:, m] is the reading's ray step R (x, y, 1). A reading is the robot when it lies
    within the reach sqrt(seg_reach2[i]) of segment i, or when its stretch of ray
    [P - depth_tol R, P + depth_tol R] comes within r_i = sqrt(seg_radius2[i]) of it. That
    stretch is within depth_tol |R| of P, so the segment-segment distance is only computed
    where P is within r_i + depth_tol |R| of the segment (1 um to spare for rounding: the
    same result). Segment by segment over all the points (the point-segment distances
    vectorise); a reading hit by one segment is the robot whatever the others say.
    """
    for i in range(seg_start.shape[0]):
        sx, sy, sz = seg_start[i, 0], seg_start[i, 1], seg_start[i, 2]
        ax, ay, az = seg_axis[i, 0], seg_axis[i, 1], seg_axis[i, 2]
        inverse, reach2, radius = seg_inv_len2[i], seg_reach2[i], np.sqrt(seg_radius2[i])
        any_near = False
        for m in range(n):
            ex = points[0, m] - sx
            ey = points[1, m] - sy
            ez = points[2, m] - sz
            t = (ex * ax + ey * ay + ez * az) * inverse
            t = min(max(t, 0.0), 1.0)
            fx_ = ex - t * ax
            fy_ = ey - t * ay
            fz_ = ez - t * az
            point2 = fx_ * fx_ + fy_ * fy_ + fz_ * fz_
            hit[m] |= point2 <= reach2
            rx, ry, rz = rays[0, m], rays[1, m], rays[2, m]
            bound = radius + depth_tol * np.sqrt(rx * rx + ry * ry + rz * rz) + 1e-6
            near[m] = (depth_tol > 0.0) & (point2 <= bound * bound) & ~hit[m]
            any_near |= near[m]
        if not any_near:
            continue
        for m in range(n):
            if not near[m]:
                continue
            px, py, pz = points[0, m], points[1, m], points[2, m]
            rx, ry, rz = rays[0, m], rays[1, m], rays[2, m]
            if inverse > 0.0:
                d2 = _segment_distance2(
                    px - depth_tol * rx, py - depth_tol * ry, pz - depth_tol * rz,
                    px + depth_tol * rx, py + depth_tol * ry, pz + depth_tol * rz,
                    sx, sy, sz, ax, ay, az, 1.0 / inverse)
            else:
                d2 = _segment_distance2(
                    sx, sy, sz, sx, sy, sz,
                    px - depth_tol * rx, py - depth_tol * ry, pz - depth_tol * rz,
                    2.0 * depth_tol * rx, 2.0 * depth_tol * ry, 2.0 * depth_tol * rz,
                    4.0 * depth_tol * depth_tol * (rx * rx + ry * ry + rz * rz))
            hit[m] |= d2 <= seg_radius2[i]


@njit(cache=True)
def _row_min3(row, out):
    """Set out[u] = min(row[u - 1], row[u], row[u + 1]) (indices clamped), NaN as +inf."""
    w = row.shape[0]
    inf = np.float32(np.inf)
    for u in range(w):              # branch-free selects: vectorised by LLVM
        x = row[u]
        out[u] = x if x == x else inf
    if w == 1:
        return
    left = out[0]
    for u in range(w - 1):
        here = out[u]
        right = out[u + 1]
        out[u] = min(min(left, here), right)
        left = here
    out[w - 1] = min(left, out[w - 1])


@njit(cache=True)
def _classify_kernel(depth, background, use_background, background_margin, min_depth, max_depth,
                     edge_threshold, fx, fy, cx, cy, rotation, translation, box_min, box_max,
                     seg_start, seg_axis, seg_inv_len2, seg_reach2, seg_radius2, depth_tol,
                     reach_min, reach_max, zone_lo, zone_hi, use_zone, codes, mask):
    """
    Classify every pixel (classify_pixels) in one pass over the image.

    The depth-edge test (some 8-neighbour nearer than d (1 - edge_threshold), border indices
    clamped, NaN never nearer) is the 3x3 minimum of the depth (NaN as +inf) against that
    bound: the pixel itself is never nearer than itself, so including it changes nothing. The
    minimum is separable: a horizontal minimum per row (three rows kept in a ring) and the
    vertical minimum of three of them, computed as the rows are reached.
    """
    h, w = depth.shape
    n_segments = seg_start.shape[0]
    use_edges = edge_threshold > 0.0
    keep = 1.0 - edge_threshold
    # scalars, not array reads in the loops (the stores to codes could alias the arrays)
    x_min, y_min, z_min = box_min[0], box_min[1], box_min[2]
    x_max, y_max, z_max = box_max[0], box_max[1], box_max[2]
    ray_table = np.empty(w)
    for u in range(w):
        ray_table[u] = (u - cx) / fx
    world_x, world_y, world_z = np.empty(w), np.empty(w), np.empty(w)
    cand_u = np.empty(w, dtype=np.int64)
    cand_p = np.empty((3, w))
    cand_r = np.empty((3, w))
    cand_hit = np.empty(w, dtype=np.bool_)
    cand_near = np.empty(w, dtype=np.bool_)
    ring = np.empty((3, w), dtype=np.float32)
    column_min = np.empty(w, dtype=np.float32)
    if use_edges:
        _row_min3(depth[0], ring[0])
    for v in range(h):
        if use_edges:
            vm, vp = max(v - 1, 0), min(v + 1, h - 1)
            if vp != v:
                _row_min3(depth[vp], ring[vp % 3])
            above, here, below = ring[vm % 3], ring[v % 3], ring[vp % 3]
            for u in range(w):
                column_min[u] = min(min(above[u], here[u]), below[u])
        ray_y = (v - cy) / fy
        # the ray R (ray_x, ray_y, 1) of pixel (u, v) in the world, summed in the same order
        # as rotation @ (ray_x, ray_y, 1) term by term (the same bits)
        row_x = rotation[0, 1] * ray_y
        row_y = rotation[1, 1] * ray_y
        row_z = rotation[2, 1] * ray_y
        r00, r10, r20 = rotation[0, 0], rotation[1, 0], rotation[2, 0]
        r02, r12, r22 = rotation[0, 2], rotation[1, 2], rotation[2, 2]
        t0, t1, t2 = translation[0], translation[1], translation[2]
        depth_row = depth[v]
        code_row = codes[v]
        mask_row = mask[v]
        background_row = background[v] if use_background else background[0]
        lo_row = zone_lo[v] if use_zone else zone_lo[0]
        hi_row = zone_hi[v] if use_zone else zone_hi[0]
        # The world points of the row first (pure arithmetic, vectorised), then every test
        # but the robot's, branch-free (selects, no jumps: the classes change from pixel to
        # pixel at holes and edges, where branches would be mispredicted).
        for u in range(w):
            d = np.float64(depth_row[u])
            ray_x = ray_table[u]
            world_x[u] = (r00 * ray_x + row_x + r02) * d + t0
            world_y[u] = (r10 * ray_x + row_y + r12) * d + t1
            world_z[u] = (r20 * ray_x + row_z + r22) * d + t2
        for u in range(w):
            d = depth_row[u]
            valid = (d >= min_depth) & (d <= max_depth)        # NaN fails both
            behind = False
            if use_background:
                b = background_row[u]
                behind = (b == b) & (d >= b - background_margin)   # b == b: b has a reading
                if use_zone:
                    behind &= ~((lo_row[u] <= d) & (d <= hi_row[u]))
            edge = use_edges & (column_min[u] < d * keep)
            px, py, pz = world_x[u], world_y[u], world_z[u]
            outside = ((px < x_min) | (px > x_max) | (py < y_min) | (py > y_max) | (pz < z_min)
                       | (pz > z_max))
            code = np.uint8(5)
            code = np.uint8(3) if outside else code
            code = np.uint8(1) if edge else code
            code = np.uint8(2) if behind else code
            code = np.uint8(0) if not valid else code
            code_row[u] = code
        if n_segments > 0:
            # The row's candidates (obstacle so far, inside the robot's reach box), then the
            # robot test segment by segment over all of them (vectorised), the ray-stretch
            # test only where the point is near enough for it to matter (see _robot_hits).
            n = 0
            for u in range(w):
                if code_row[u] != 5:
                    continue
                d = depth_row[u]
                ray_x = ray_table[u]
                rx = r00 * ray_x + row_x + r02
                ry = r10 * ray_x + row_y + r12
                rz = r20 * ray_x + row_z + r22
                px = rx * d + t0
                py = ry * d + t1
                pz = rz * d + t2
                if (reach_min[0] <= px <= reach_max[0] and reach_min[1] <= py <= reach_max[1]
                        and reach_min[2] <= pz <= reach_max[2]):
                    cand_u[n] = u
                    cand_p[0, n], cand_p[1, n], cand_p[2, n] = px, py, pz
                    cand_r[0, n], cand_r[1, n], cand_r[2, n] = rx, ry, rz
                    cand_hit[n] = False
                    n += 1
            if n > 0:
                _robot_hits(cand_p, cand_r, n, depth_tol, seg_start, seg_axis, seg_inv_len2,
                            seg_reach2, seg_radius2, cand_hit, cand_near)
                for m in range(n):
                    if cand_hit[m]:
                        code_row[cand_u[m]] = 4
        for u in range(w):
            mask_row[u] = np.uint8(255) if code_row[u] == 5 else np.uint8(0)


@njit(cache=True)
def _component_stats(labels, count):
    """(count, 5) int64: x, y, width, height, area of every label (row 0: background)."""
    h, w = labels.shape
    x0 = np.full(count, w, dtype=np.int64)
    y0 = np.full(count, h, dtype=np.int64)
    x1 = np.full(count, -1, dtype=np.int64)
    y1 = np.full(count, -1, dtype=np.int64)
    area = np.zeros(count, dtype=np.int64)
    for v in range(h):
        for u in range(w):
            k = labels[v, u]
            if k > 0:
                area[k] += 1
                if u < x0[k]:
                    x0[k] = u
                if u > x1[k]:
                    x1[k] = u
                if v < y0[k]:
                    y0[k] = v
                y1[k] = v
    stats = np.zeros((count, 5), dtype=np.int64)
    for k in range(count):
        stats[k, 0] = x0[k]
        stats[k, 1] = y0[k]
        stats[k, 2] = x1[k] - x0[k] + 1
        stats[k, 3] = y1[k] - y0[k] + 1
        stats[k, 4] = area[k]
    return stats


@njit(cache=True)
def _near_arm(labels, arm, stats, candidates, reach):
    """
    Tell which ``candidates`` labels come within ``reach`` pixels of the arm.

    Returns bool (len(candidates),): whether the label has a pixel within ``reach`` pixels
    (chessboard distance, inside the image) of a non-zero ``arm`` pixel. The same as testing
    each label against ``cv2.dilate(arm, ones((2 reach + 1,) * 2))``, but only over the
    candidates' boxes: first whether the box grown by ``reach`` holds any arm pixel at all
    (most do not), then pixel by pixel.
    """
    h, w = labels.shape
    near = np.zeros(candidates.size, dtype=np.bool_)
    for m in range(candidates.size):
        k = candidates[m]
        x0, y0, bw, bh = stats[k, 0], stats[k, 1], stats[k, 2], stats[k, 3]
        r0, r1 = max(y0 - reach, 0), min(y0 + bh + reach, h)
        c0, c1 = max(x0 - reach, 0), min(x0 + bw + reach, w)
        any_arm = False
        for r in range(r0, r1):
            for c in range(c0, c1):
                any_arm |= arm[r, c] != 0
        if not any_arm:
            continue
        for r in range(y0, y0 + bh):
            for c in range(x0, x0 + bw):
                if labels[r, c] != k:
                    continue
                for rr in range(max(r - reach, 0), min(r + reach + 1, h)):
                    for cc in range(max(c - reach, 0), min(c + reach + 1, w)):
                        if arm[rr, cc] != 0:
                            near[m] = True
                            break
                    if near[m]:
                        break
                if near[m]:
                    break
            if near[m]:
                break
    return near


@njit(cache=True)
def _crop_kernel(labels, codes, depth, label, top, left, crop_h, crop_w, fx, fy, cx, cy):
    """
    Crop one obstacle (see extract_component) in one pass over the crop.

    Returns mask (uint8), depth (float32, NaN off the mask), extent (uint8: the mask, the
    depth-edge pixels and the occluders nearer than the mask's farthest reading; the image's
    border rows and columns repeated where the crop leaves the image) and the sums (x, y, z,
    count) of the mask's camera-frame points.

    The occluder test needs the mask's farthest reading, known only at the end of the pass:
    the candidates (other obstacles' pixels and robot pixels) are listed during the pass and
    decided after it. ``_crop_reference`` in segmentation.py is the plain-numpy reference.
    """
    height, width = labels.shape
    mask = np.zeros((crop_h, crop_w), np.uint8)
    extent = np.zeros((crop_h, crop_w), np.uint8)
    crop_depth = np.full((crop_h, crop_w), np.nan, np.float32)
    sums = np.zeros(4)
    farthest = -np.inf
    r0, r1 = max(0, -top), min(crop_h, height - top)
    c0, c1 = max(0, -left), min(crop_w, width - left)
    candidates = np.empty(max((r1 - r0) * (c1 - c0), 0), np.int64)
    candidate_depth = np.empty(candidates.size, np.float32)
    n_candidates = 0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    count = 0
    for r in range(r0, r1):
        v = top + r
        ray_y = (v - cy) / fy
        label_row = labels[v]
        code_row = codes[v]
        depth_row = depth[v]
        for c in range(c0, c1):
            u = left + c
            k = label_row[u]
            if k == label:
                d = depth_row[u]
                mask[r, c] = 1
                extent[r, c] = 1
                crop_depth[r, c] = d
                if d > farthest:
                    farthest = d
                sx += (u - cx) / fx * d
                sy += ray_y * d
                sz += d
                count += 1
                continue
            code = code_row[u]
            if code == 1:
                if depth_row[u] == depth_row[u]:
                    extent[r, c] = 1
            elif k > 0 or code == 4:
                # an occluder when nearer than the mask's farthest reading: decided below
                candidates[n_candidates] = r * crop_w + c
                candidate_depth[n_candidates] = depth_row[u]
                n_candidates += 1
    # occluders: anything nearer than the obstacle's farthest reading (NaN compares False)
    for i in range(n_candidates):
        if candidate_depth[i] < farthest:
            extent[candidates[i] // crop_w, candidates[i] % crop_w] = 1
    sums[0] = sx
    sums[1] = sy
    sums[2] = sz
    sums[3] = count
    # where the crop leaves the image the obstacle continues out of view: repeat the border
    if r1 > r0 and c1 > c0:
        # (reads only the inside, which it does not write: any order will do)
        for r in range(crop_h):
            rr = min(max(r, r0), r1 - 1)
            if r0 <= r < r1:
                for c in range(c0):
                    extent[r, c] = extent[r, c0]
                for c in range(c1, crop_w):
                    extent[r, c] = extent[r, c1 - 1]
            else:
                for c in range(crop_w):
                    extent[r, c] = extent[rr, min(max(c, c0), c1 - 1)]
    return mask, crop_depth, extent, sums


@njit(cache=True)
def _nearest_reading(labels, depth, label, x0, y0, w, h):
    """Smallest depth of the obstacle's readings within its bounding box (inf: none)."""
    best = np.inf
    for v in range(y0, y0 + h):
        for u in range(x0, x0 + w):
            if labels[v, u] == label and depth[v, u] < best:
                best = depth[v, u]
    return best


@njit(cache=True)
def _ray_near_robot(u, v, fx, fy, cx, cy, seg_a, seg_b, seg_reach2):
    """
    Whether the ray through image pixel (u, v) passes within reach of a robot segment.

    seg_a, seg_b (S, 3): the segments' ends in the camera frame; seg_reach2 (S,): each one's
    (radius + range)^2. The ray runs from the camera 20 m out (beyond any depth reading).
    """
    dx, dy, dz = 20.0 * (u - cx) / fx, 20.0 * (v - cy) / fy, 20.0
    e = dx * dx + dy * dy + dz * dz
    for i in range(seg_a.shape[0]):
        d2 = _segment_distance2(seg_a[i, 0], seg_a[i, 1], seg_a[i, 2],
                                seg_b[i, 0], seg_b[i, 1], seg_b[i, 2],
                                0.0, 0.0, 0.0, dx, dy, dz, e)
        if d2 <= seg_reach2[i]:
            return True
    return False


@njit(cache=True)
def _occlusion_fill(mask, crop_depth, robot_depth, other_depth, edge_depth,
                    missing_near_occluder, missing_floor, fx, fill_distance, robot_thickness,
                    gap, fill_depth, top, left, fy, cx, cy, seg_a, seg_b, seg_reach2):
    """
    Grow the obstacle mask into what hides it (see :func:`extract_component`).

    A breadth-first walk (8-neighbours, chessboard steps) from the mask through robot pixels
    and other obstacles' pixels nearer than the obstacle by more than ``gap``, depth-edge
    pixels and missing readings next to those occluders, at most ``fill_distance`` metres (at
    the source pixel's depth) from the mask. The assumed depth of a reached pixel D metres
    from the mask is the nearest the reach L = ``fill_distance`` allows from the source
    pixel's depth ds, ds - sqrt(L^2 - D^2) (a limb hidden behind the occluder may point
    towards the camera), but never in front of the robot's back (front +
    ``robot_thickness``), of the other obstacle's seen surface, or, on a missing reading, of
    ``missing_floor`` (the nearest reading around it: a projector shadow lies behind what casts
    it, a dropout behind the nearest surface beside it). Pixels other than the
    robot's are reached only where their ray passes within reach of a robot segment
    (:func:`_ray_near_robot`; the crop's pixel (r, c) is image pixel (left + c, top + r)):
    elsewhere a hidden part could not come near the arm. Writes the depth into
    ``fill_depth``; returns the number of pixels reached.
    """
    h, w = mask.shape
    steps = np.full((h, w), -1, np.int32)
    source = np.zeros((h, w), np.float32)
    near = np.zeros((h, w), np.int8)               # 0 not yet known, 1 near the arm, 2 far
    queue_r = np.empty(h * w, np.int32)
    queue_c = np.empty(h * w, np.int32)
    reach2 = fill_distance * fill_distance
    tail = 0
    for r in range(h):
        for c in range(w):
            if mask[r, c]:
                steps[r, c] = 0
                source[r, c] = crop_depth[r, c]
                queue_r[tail] = r
                queue_c[tail] = c
                tail += 1
    head = 0
    filled = 0
    while head < tail:
        r, c = queue_r[head], queue_c[head]
        head += 1
        k = steps[r, c] + 1
        ds = source[r, c]
        aside = k * ds / fx
        if not ds == ds or aside > fill_distance:
            continue
        forward = ds - np.sqrt(max(reach2 - aside * aside, 0.0))
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                rr, cc = r + dr, c + dc
                if rr < 0 or rr >= h or cc < 0 or cc >= w or steps[rr, cc] >= 0:
                    continue
                robot = robot_depth[rr, cc]
                other = other_depth[rr, cc]
                if robot == robot:
                    if not robot < ds - gap:       # the arm is not in front: it hides nothing here
                        continue
                    value = max(robot + robot_thickness, forward)
                else:
                    if other == other:
                        if not other < ds - gap:   # nor does an obstacle that is not in front
                            continue
                        value = max(other, forward)
                    elif edge_depth[rr, cc] == edge_depth[rr, cc]:
                        value = edge_depth[rr, cc]
                    elif missing_near_occluder[rr, cc]:
                        value = max(forward, missing_floor[rr, cc])
                    else:
                        continue
                    if near[rr, cc] == 0:
                        near[rr, cc] = 1 if _ray_near_robot(left + cc, top + rr, fx, fy, cx, cy,
                                                            seg_a, seg_b, seg_reach2) else 2
                    if near[rr, cc] == 2:
                        continue
                steps[rr, cc] = k
                source[rr, cc] = ds
                fill_depth[rr, cc] = value
                queue_r[tail] = rr
                queue_c[tail] = cc
                tail += 1
                filled += 1
    return filled


@njit(cache=True)
def _coarse_fill_grid(labels, codes, depth, label, x0, y0, w, h, k, top, left, rows, cols):
    """
    Classify the blocks around one obstacle, k x k pixels each (see extract_component).

    Block (i, j) is image rows k (top + i) .. + k - 1, columns k (left + j) .. + k - 1. A block
    holding any of the obstacle's pixels (looked for inside its box (x0, y0, w, h) only) is
    its own, with the nearest of their readings; any other block is classified by its centre
    pixel: robot (code 4) with the robot's reading, another obstacle with its reading, a
    depth edge (code 1) with its reading, or a missing reading (code 0, no label). Returns
    own (uint8), own depth, robot depth, other depth, edge depth (float32, NaN elsewhere),
    missing (uint8) and the obstacle's farthest reading.
    """
    height, width = labels.shape
    own = np.zeros((rows, cols), np.uint8)
    own_depth = np.full((rows, cols), np.nan, np.float32)
    robot_depth = np.full((rows, cols), np.nan, np.float32)
    other_depth = np.full((rows, cols), np.nan, np.float32)
    edge_depth = np.full((rows, cols), np.nan, np.float32)
    missing = np.zeros((rows, cols), np.uint8)
    farthest = -np.inf
    for v in range(max(y0, k * top), min(y0 + h, k * (top + rows), height)):
        i = v // k - top
        for u in range(max(x0, k * left), min(x0 + w, k * (left + cols), width)):
            if labels[v, u] == label:
                j = u // k - left
                d = depth[v, u]
                own[i, j] = 1
                if d == d:
                    if not own_depth[i, j] <= d:
                        own_depth[i, j] = d
                    if d > farthest:
                        farthest = d
    half = k // 2
    for i in range(rows):
        v = k * (top + i) + half
        if v < 0 or v >= height:
            continue
        for j in range(cols):
            u = k * (left + j) + half
            if own[i, j] or u < 0 or u >= width:
                continue
            code = codes[v, u]
            lab = labels[v, u]
            d = depth[v, u]
            if code == 1:
                edge_depth[i, j] = d
            elif code == 4:
                robot_depth[i, j] = d
            elif lab > 0 and lab != label:
                other_depth[i, j] = d
            elif code == 0 and lab == 0:
                missing[i, j] = 1
    return own, own_depth, robot_depth, other_depth, edge_depth, missing, farthest
