"""
numba kernels of the analytic depth renderer (mvee_avoidance.sim.raycast) and of compositing.

For every primitive, the pixels of its projected bounding box are intersected with it
analytically: ray p(t) = t (x, y, 1) in the camera optical frame, x = (u - cx) / fx,
y = (v - cy) / fy, so the ray parameter t is the optical depth itself. The primitives can be
drawn straight over a copy of the static layer with compose's tie rule, which gives the same
images as drawing them alone and composing. Compiled on first use and cached on disk.
"""
import math

import numpy as np
from numba import njit

SPHERE = 0
CAPSULE = 1
CYLINDER = 2
BOX = 3
#: Depth difference (m) below which the static and moving layers count as the same surface.
TIE_TOLERANCE = 2e-5
#: Columns of a primitive row: type, body id, p0 (3), p1 (3), radius, rotation (9, row-major), half
#: extents (3).
ROW = 21


@njit(cache=True)
def _sphere(dx, dy, dd, cx, cy, cz, r):
    """Nearest t > 0 with |t d - c| = r, d = (dx, dy, 1); inf when missed."""
    b = dx * cx + dy * cy + cz
    c = cx * cx + cy * cy + cz * cz - r * r
    h = b * b - dd * c
    if h < 0.0:
        return np.inf
    return (b - math.sqrt(h)) / dd


@njit(cache=True)
def _capsule(dx, dy, dd, ax, ay, az, bx, by, bz, r, capped_cylinder):
    """
    Nearest hit of ray t d with a capsule (or a capped cylinder) on segment a-b, radius r.

    The reference form of the intersection; `_draw_capsule` evaluates the same expressions with
    the per-primitive terms hoisted out of the pixel loop and calls this one for its rare cases.
    """
    bax, bay, baz = bx - ax, by - ay, bz - az
    oax, oay, oaz = -ax, -ay, -az
    baba = bax * bax + bay * bay + baz * baz
    if baba < 1e-18:
        return np.inf if capped_cylinder else _sphere(dx, dy, dd, ax, ay, az, r)
    bard = bax * dx + bay * dy + baz
    baoa = bax * oax + bay * oay + baz * oaz
    rdoa = dx * oax + dy * oay + oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    k2 = baba * dd - bard * bard
    k1 = baba * rdoa - baoa * bard
    k0 = baba * oaoa - baoa * baoa - r * r * baba
    if k2 <= 1e-12 * baba * dd:  # ray parallel to the axis: only the ends can be hit first
        if capped_cylinder:
            if k0 > 0.0 or abs(bard) < 1e-300:
                return np.inf
            t0, t1 = -baoa / bard, (baba - baoa) / bard
            t = min(t0, t1)
            return t if t > 0.0 else np.inf
        return min(_sphere(dx, dy, dd, ax, ay, az, r), _sphere(dx, dy, dd, bx, by, bz, r))
    h = k1 * k1 - k2 * k0
    if h < 0.0:
        return np.inf
    sq = math.sqrt(h)
    t = (-k1 - sq) / k2
    y = baoa + t * bard
    if 0.0 < y < baba:
        return t
    if capped_cylinder:
        if abs(bard) < 1e-300:
            return np.inf
        t = ((0.0 if y <= 0.0 else baba) - baoa) / bard
        if abs(k1 + k2 * t) < sq:
            return t
        return np.inf
    if y <= 0.0:
        return _sphere(dx, dy, dd, ax, ay, az, r)
    return _sphere(dx, dy, dd, bx, by, bz, r)


@njit(cache=True, inline='always')
def _wins(t, current, is_static):
    """Whether hit t replaces the surface at depth `current` (a static layer's when is_static)."""
    return not static_nearer(current, t) if is_static else t < current


@njit(cache=True, inline='always')
def static_nearer(static_depth, moving_depth):
    """
    Whether a static surface beats a moving one (compose, raycast).

    nearer by more than TIE_TOLERANCE.

    Surfaces within TIE_TOLERANCE of each other count as coplanar and go to the moving layer:
    the arm's base plate is flush with the pedestal top, and the two layers' depths differ in
    the last float32 bits.
    """
    return static_depth < moving_depth - TIE_TOLERANCE


@njit(cache=True)
def _draw_sphere(window, dxs, cy, fy, cx_, cy_, cz_, r, near, far, hit, out):
    """Sphere centre c, radius r over the window's pixels (same arithmetic as _sphere)."""
    v0, v1, u0, u1 = window
    body, label, instance = hit
    depth, ids, static, depth32, labels, instances = out
    labelled = depth32.size > 0
    c = cx_ * cx_ + cy_ * cy_ + cz_ * cz_ - r * r
    for v in range(v0, v1 + 1):
        dy = (v - cy) / fy
        for u in range(u0, u1 + 1):
            dx = dxs[u]
            dd = dx * dx + dy * dy + 1.0
            b = dx * cx_ + dy * cy_ + cz_
            h = b * b - dd * c
            if h < 0.0:
                continue
            t = (b - math.sqrt(h)) / dd
            # the writes stay inline: behind a helper taking the arrays this loop runs 3x slower
            if near <= t <= far and _wins(t, depth[v, u], static[v, u]):
                depth[v, u] = t
                ids[v, u] = body
                static[v, u] = False
                if labelled:
                    depth32[v, u] = t
                    labels[v, u] = label
                    instances[v, u] = instance


@njit(cache=True)
def _draw_capsule(window, dxs, cy, fy, ax, ay, az, bx, by, bz, r, capped, near, far, hit, out):
    """
    Draw _capsule over the window's pixels.

    The same arithmetic, with its per-primitive terms hoisted.
    """
    v0, v1, u0, u1 = window
    body, label, instance = hit
    depth, ids, static, depth32, labels, instances = out
    labelled = depth32.size > 0
    bax, bay, baz = bx - ax, by - ay, bz - az
    oax, oay, oaz = -ax, -ay, -az
    baba = bax * bax + bay * bay + baz * baz
    baoa = bax * oax + bay * oay + baz * oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    k0 = baba * oaoa - baoa * baoa - r * r * baba
    degenerate = baba < 1e-18
    for v in range(v0, v1 + 1):
        dy = (v - cy) / fy
        for u in range(u0, u1 + 1):
            dx = dxs[u]
            dd = dx * dx + dy * dy + 1.0
            if degenerate:
                t = _capsule(dx, dy, dd, ax, ay, az, bx, by, bz, r, capped)
            else:
                bard = bax * dx + bay * dy + baz
                rdoa = dx * oax + dy * oay + oaz
                k2 = baba * dd - bard * bard
                k1 = baba * rdoa - baoa * bard
                if k2 <= 1e-12 * baba * dd:
                    t = _capsule(dx, dy, dd, ax, ay, az, bx, by, bz, r, capped)
                else:
                    h = k1 * k1 - k2 * k0
                    if h < 0.0:
                        continue
                    sq = math.sqrt(h)
                    t = (-k1 - sq) / k2
                    y = baoa + t * bard
                    if 0.0 < y < baba:
                        pass
                    elif capped:
                        if abs(bard) < 1e-300:
                            continue
                        t = ((0.0 if y <= 0.0 else baba) - baoa) / bard
                        if not abs(k1 + k2 * t) < sq:
                            continue
                    elif y <= 0.0:
                        t = _sphere(dx, dy, dd, ax, ay, az, r)
                    else:
                        t = _sphere(dx, dy, dd, bx, by, bz, r)
            if near <= t <= far and _wins(t, depth[v, u], static[v, u]):  # as in _draw_sphere
                depth[v, u] = t
                ids[v, u] = body
                static[v, u] = False
                if labelled:
                    depth32[v, u] = t
                    labels[v, u] = label
                    instances[v, u] = instance


@njit(cache=True)
def _draw_box(window, dxs, cy, fy, cx_, cy_, cz_, rot, hx, hy, hz, near, far, hit, out):
    """
    Box (centre c, axes = columns of rot, half extents h) over the window's pixels.

    nearest t > 0 where the ray enters it.
    """
    v0, v1, u0, u1 = window
    body, label, instance = hit
    depth, ids, static, depth32, labels, instances = out
    labelled = depth32.size > 0
    half = (hx, hy, hz)
    origin = np.empty(3)
    for i in range(3):
        # ray origin and direction in the box frame: o = R^T (0 - c), dir = R^T d
        origin[i] = -(rot[0, i] * cx_ + rot[1, i] * cy_ + rot[2, i] * cz_)
    for v in range(v0, v1 + 1):
        dy = (v - cy) / fy
        for u in range(u0, u1 + 1):
            dx = dxs[u]
            t_near, t_far = -np.inf, np.inf
            for i in range(3):
                o = origin[i]
                direction = rot[0, i] * dx + rot[1, i] * dy + rot[2, i]
                if abs(direction) < 1e-300:
                    if abs(o) > half[i]:
                        t_near = np.inf
                        break
                    continue
                t1 = (-half[i] - o) / direction
                t2 = (half[i] - o) / direction
                if t1 > t2:
                    t1, t2 = t2, t1
                t_near = max(t_near, t1)
                t_far = min(t_far, t2)
                if t_near > t_far:
                    t_near = np.inf
                    break
            if not t_near > 0.0:
                continue
            t = t_near
            if near <= t <= far and _wins(t, depth[v, u], static[v, u]):  # as in _draw_sphere
                depth[v, u] = t
                ids[v, u] = body
                static[v, u] = False
                if labelled:
                    depth32[v, u] = t
                    labels[v, u] = label
                    instances[v, u] = instance


@njit(cache=True)
def raycast(prims, fx, fy, cx, cy, rotation_wc, translation_wc, near, far, labels_lut,
            instances_lut, out):
    """
    Draw every primitive row of `prims` (N, ROW), world frame, into the images of `out`.

    out = (depth, ids, static, depth32, labels, instances), each (H, W): depth (float64) holds
    the nearest optical z found so far (inf = nothing) and is updated in place; ids (int32)
    receives the primitive's body id where it is nearest; static (bool) marks the pixels whose
    depth and id are still a static layer's (see compose): a primitive's hit replaces those
    unless static_nearer, and clears the mark. Where a primitive is nearest, depth32 (float32)
    gets its depth and labels / instances the body's entries of labels_lut / instances_lut
    (indexed by id + 1); pass those three empty to skip them. Hits outside [near, far] are
    ignored.
    """
    depth = out[0]
    height, width = depth.shape
    rot = np.empty((3, 3))
    pts = np.empty((2, 3))
    lo = np.empty(3)
    hi = np.empty(3)
    extent = np.empty(3)
    dxs = np.empty(width)
    for u in range(width):
        dxs[u] = (u - cx) / fx
    for k in range(prims.shape[0]):
        kind = int(prims[k, 0])
        body = int(prims[k, 1])
        # endpoints / centre into the camera frame: Pc = R^T (Pw - t)
        for e in range(2):
            wx = prims[k, 2 + 3 * e] - translation_wc[0]
            wy = prims[k, 3 + 3 * e] - translation_wc[1]
            wz = prims[k, 4 + 3 * e] - translation_wc[2]
            for i in range(3):
                pts[e, i] = (rotation_wc[0, i] * wx + rotation_wc[1, i] * wy
                             + rotation_wc[2, i] * wz)
        radius = prims[k, 8]
        if kind == BOX:
            for i in range(3):
                for j in range(3):
                    rot[i, j] = 0.0
                    for m in range(3):
                        rot[i, j] += rotation_wc[m, i] * prims[k, 9 + 3 * m + j]
            for i in range(3):
                extent[i] = (abs(rot[i, 0]) * prims[k, 18] + abs(rot[i, 1]) * prims[k, 19]
                             + abs(rot[i, 2]) * prims[k, 20])
            for i in range(3):
                lo[i] = pts[0, i] - extent[i]
                hi[i] = pts[0, i] + extent[i]
        else:
            for i in range(3):
                lo[i] = min(pts[0, i], pts[1, i]) - radius
                hi[i] = max(pts[0, i], pts[1, i]) + radius
        if hi[2] <= near or lo[2] >= far:
            continue
        # Only hits at depth >= near count, so the part of the box behind the near plane can
        # be cut off: the clipped box lies in front of the camera and its corners bound its image.
        lo[2] = max(lo[2], near)
        umin = np.inf
        umax = -np.inf
        vmin = np.inf
        vmax = -np.inf
        for corner in range(8):
            x = hi[0] if corner & 1 else lo[0]
            y = hi[1] if corner & 2 else lo[1]
            z = hi[2] if corner & 4 else lo[2]
            u = fx * x / z + cx
            v = fy * y / z + cy
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
        window = (max(0, int(math.floor(vmin))), min(height - 1, int(math.ceil(vmax))),
                  max(0, int(math.floor(umin))), min(width - 1, int(math.ceil(umax))))
        if window[0] > window[1] or window[2] > window[3]:
            continue
        hit = (body, int(labels_lut[body + 1]), int(instances_lut[body + 1])) if labels_lut.size \
            else (body, 0, 0)
        if kind == SPHERE:
            _draw_sphere(window, dxs, cy, fy, pts[0, 0], pts[0, 1], pts[0, 2], radius, near, far,
                         hit, out)
        elif kind == CAPSULE or kind == CYLINDER:
            _draw_capsule(window, dxs, cy, fy, pts[0, 0], pts[0, 1], pts[0, 2], pts[1, 0],
                          pts[1, 1], pts[1, 2], radius, kind == CYLINDER, near, far, hit, out)
        else:
            _draw_box(window, dxs, cy, fy, pts[0, 0], pts[0, 1], pts[0, 2], rot, prims[k, 18],
                      prims[k, 19], prims[k, 20], near, far, hit, out)


@njit(cache=True)
def compose(static_depth, static_ids, depth, ids, labels_lut, instances_lut,
            out_depth, out_ids, out_labels, out_instances):
    """
    Compose the static and the moving depth layers per pixel.

    Per pixel: the nearer of the static layer and the moving layer (static_nearer), its body
    id, the body's label and person instance (lookup tables indexed by id + 1).
    """
    height, width = depth.shape
    for v in range(height):
        for u in range(width):
            if static_nearer(static_depth[v, u], depth[v, u]):
                d, body = static_depth[v, u], static_ids[v, u]
            else:
                d, body = depth[v, u], ids[v, u]
            out_depth[v, u] = d
            out_ids[v, u] = body
            out_labels[v, u] = labels_lut[body + 1]
            out_instances[v, u] = instances_lut[body + 1]
