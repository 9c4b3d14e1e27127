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
def _is_robot(px, py, pz, rx, ry, rz, depth_tol, seg_start, seg_axis, seg_inv_len2, seg_reach2,
              seg_radius2):
    """Whether a reading at world point P (ray step R(x, y, 1) = (rx, ry, rz)) is the robot."""
    for i in range(seg_start.shape[0]):
        ex = px - seg_start[i, 0]
        ey = py - seg_start[i, 1]
        ez = pz - seg_start[i, 2]
        t = (ex * seg_axis[i, 0] + ey * seg_axis[i, 1] + ez * seg_axis[i, 2]) * seg_inv_len2[i]
        t = min(max(t, 0.0), 1.0)
        fx_ = ex - t * seg_axis[i, 0]
        fy_ = ey - t * seg_axis[i, 1]
        fz_ = ez - t * seg_axis[i, 2]
        if fx_ * fx_ + fy_ * fy_ + fz_ * fz_ <= seg_reach2[i]:
            return True
        if depth_tol > 0.0:
            # the reading's stretch of ray [P - tol R(x,y,1), P + tol R(x,y,1)] against the axis
            if seg_inv_len2[i] > 0.0:
                d2 = _segment_distance2(px - depth_tol * rx, py - depth_tol * ry,
                                        pz - depth_tol * rz,
                                        px + depth_tol * rx, py + depth_tol * ry,
                                        pz + depth_tol * rz,
                                        seg_start[i, 0], seg_start[i, 1], seg_start[i, 2],
                                        seg_axis[i, 0], seg_axis[i, 1], seg_axis[i, 2],
                                        1.0 / seg_inv_len2[i])
            else:
                d2 = _segment_distance2(seg_start[i, 0], seg_start[i, 1], seg_start[i, 2],
                                        seg_start[i, 0], seg_start[i, 1], seg_start[i, 2],
                                        px - depth_tol * rx, py - depth_tol * ry,
                                        pz - depth_tol * rz,
                                        2.0 * depth_tol * rx, 2.0 * depth_tol * ry,
                                        2.0 * depth_tol * rz,
                                        4.0 * depth_tol * depth_tol * (rx * rx + ry * ry
                                                                       + rz * rz))
            if d2 <= seg_radius2[i]:
                return True
    return False


@njit(cache=True)
def _classify_kernel(depth, background, use_background, background_margin, min_depth, max_depth,
                     edge_threshold, fx, fy, cx, cy, rotation, translation, box_min, box_max,
                     seg_start, seg_axis, seg_inv_len2, seg_reach2, seg_radius2, depth_tol,
                     reach_min, reach_max, zone_lo, zone_hi, use_zone, codes, mask):
    h, w = depth.shape
    n_segments = seg_start.shape[0]
    for v in range(h):
        ray_y = (v - cy) / fy
        for u in range(w):
            d = depth[v, u]
            mask[v, u] = 0
            if not (d >= min_depth and d <= max_depth):    # NaN fails both
                codes[v, u] = 0
                continue
            in_zone = use_zone and zone_lo[v, u] <= d <= zone_hi[v, u]
            if use_background and not in_zone:
                b = background[v, u]
                if b == b and d >= b - background_margin:  # b == b: b has a reading
                    codes[v, u] = 2
                    continue
            if edge_threshold > 0.0:
                # Clamped neighbour indices: at the border the pixel itself stands in, and it is
                # never nearer than itself. NaN neighbours compare False.
                nearer = d * (1.0 - edge_threshold)
                vm, vp = max(v - 1, 0), min(v + 1, h - 1)
                um, up = max(u - 1, 0), min(u + 1, w - 1)
                if ((depth[vm, um] < nearer) | (depth[vm, u] < nearer) | (depth[vm, up] < nearer)
                        | (depth[v, um] < nearer) | (depth[v, up] < nearer)
                        | (depth[vp, um] < nearer) | (depth[vp, u] < nearer) | (
                            depth[vp, up] < nearer)):
                    codes[v, u] = 1
                    continue
            ray_x = (u - cx) / fx
            rx = rotation[0, 0] * ray_x + rotation[0, 1] * ray_y + rotation[0, 2]
            ry = rotation[1, 0] * ray_x + rotation[1, 1] * ray_y + rotation[1, 2]
            rz = rotation[2, 0] * ray_x + rotation[2, 1] * ray_y + rotation[2, 2]
            px = rx * d + translation[0]
            py = ry * d + translation[1]
            pz = rz * d + translation[2]
            if (px < box_min[0] or px > box_max[0] or py < box_min[1] or py > box_max[1]
                    or pz < box_min[2] or pz > box_max[2]):
                codes[v, u] = 3
                continue
            if (n_segments > 0 and reach_min[0] <= px <= reach_max[0]
                and reach_min[1] <= py <= reach_max[1]
                    and reach_min[2] <= pz <= reach_max[2]
                    and _is_robot(px, py, pz, rx, ry, rz, depth_tol, seg_start, seg_axis,
                                  seg_inv_len2, seg_reach2, seg_radius2)):
                codes[v, u] = 4
                continue
            codes[v, u] = 5
            mask[v, u] = 255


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
def _crop_kernel(labels, codes, depth, label, top, left, crop_h, crop_w, fx, fy, cx, cy,
                 want_fill):
    """
    One obstacle's crop (see extract_component), in two passes over it.

    Returns mask (uint8), depth (float32, NaN off the mask), extent (uint8: the mask, the
    depth-edge pixels and the occluders nearer than the mask's farthest reading; the image's
    border rows and columns repeated where the crop leaves the image), robot depth, edge depth
    (float32, NaN elsewhere), missing (uint8) and the sums (x, y, z, count) of the mask's
    camera-frame points. Without ``want_fill`` the robot depth, edge depth and missing arrays,
    which only the occlusion fill reads, are empty (0, 0).
    """
    height, width = labels.shape
    mask = np.zeros((crop_h, crop_w), np.uint8)
    crop_depth = np.full((crop_h, crop_w), np.nan, np.float32)
    fill_shape = (crop_h, crop_w) if want_fill else (0, 0)
    edge_depth = np.full(fill_shape, np.nan, np.float32)
    robot_depth = np.full(fill_shape, np.nan, np.float32)
    missing = np.zeros(fill_shape, np.uint8)
    sums = np.zeros(4)
    farthest = -np.inf
    r0, r1 = max(0, -top), min(crop_h, height - top)
    c0, c1 = max(0, -left), min(crop_w, width - left)
    for r in range(r0, r1):
        v = top + r
        for c in range(c0, c1):
            u = left + c
            if labels[v, u] == label:
                d = depth[v, u]
                mask[r, c] = 1
                crop_depth[r, c] = d
                if d > farthest:
                    farthest = d
                sums[0] += (u - cx) / fx * d
                sums[1] += (v - cy) / fy * d
                sums[2] += d
                sums[3] += 1.0
            elif want_fill:
                code = codes[v, u]
                if code == 1:
                    edge_depth[r, c] = depth[v, u]
                elif code == 4:
                    robot_depth[r, c] = depth[v, u]
                elif code == 0 and labels[v, u] == 0:
                    missing[r, c] = 1
    extent = np.zeros((crop_h, crop_w), np.uint8)
    for r in range(r0, r1):
        v = top + r
        for c in range(c0, c1):
            u = left + c
            k = labels[v, u]
            if k == label:
                extent[r, c] = 1
                continue
            # depth-edge pixels, and occluders: anything nearer than the obstacle's farthest
            # reading (NaN compares False)
            d = depth[v, u]
            code = codes[v, u]
            if code == 1:
                if d == d:
                    extent[r, c] = 1
            elif (k > 0 or code == 4) and d < farthest:
                extent[r, c] = 1
    # where the crop leaves the image the obstacle continues out of view: repeat the border
    if r1 > r0 and c1 > c0:
        for r in range(crop_h):
            rr = min(max(r, r0), r1 - 1)
            for c in range(crop_w):
                if r0 <= r < r1 and c0 <= c < c1:
                    continue
                extent[r, c] = extent[rr, min(max(c, c0), c1 - 1)]
    return mask, crop_depth, extent, robot_depth, edge_depth, missing, sums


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
def _occlusion_fill(mask, crop_depth, robot_depth, edge_depth, missing_near_robot, fx,
                    fill_distance, robot_thickness, gap, fill_depth):
    """
    Grow the obstacle mask into what hides it (see :func:`extract_component`).

    A breadth-first walk (8-neighbours, chessboard steps) from the mask through robot pixels
    nearer than the obstacle by more than ``gap``, depth-edge pixels and missing readings next
    to the robot, at most ``fill_distance`` metres (at the source pixel's depth) from the mask.
    Writes the assumed depth of every reached pixel into ``fill_depth``; returns the number.
    """
    h, w = mask.shape
    steps = np.full((h, w), -1, np.int32)
    source = np.zeros((h, w), np.float32)
    queue_r = np.empty(h * w, np.int32)
    queue_c = np.empty(h * w, np.int32)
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
        if not ds == ds or k * ds / fx > fill_distance:
            continue
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                rr, cc = r + dr, c + dc
                if rr < 0 or rr >= h or cc < 0 or cc >= w or steps[rr, cc] >= 0:
                    continue
                forward = ds - k * ds / fx
                robot = robot_depth[rr, cc]
                if robot == robot:
                    if not robot < ds - gap:       # the arm is not in front: it hides nothing here
                        continue
                    value = max(robot + robot_thickness, forward)
                elif edge_depth[rr, cc] == edge_depth[rr, cc]:
                    value = edge_depth[rr, cc]
                elif missing_near_robot[rr, cc]:
                    value = forward
                else:
                    continue
                steps[rr, cc] = k
                source[rr, cc] = ds
                fill_depth[rr, cc] = value
                queue_r[tail] = rr
                queue_c[tail] = cc
                tail += 1
                filled += 1
    return filled
