"""numba kernels of the depth sensor model (mvee_avoidance.sim.kinect.apply_sensor_model).

Two passes over the image instead of a dozen numpy temporaries: `classify` finds, per pixel,
whether a surface is seen, whether the projector's pattern reaches it and whether it sits on a
depth discontinuity; `finalize` adds the axial noise, applies the range and quantises. Private:
call them through apply_sensor_model. Compiled on first use and cached on disk.
"""
import math

import numpy as np
from numba import njit

NO_SURFACE = 0
SURFACE = 1
SHADOW = 2
EDGE = 3


@njit(cache=True)
def classify(z, fx, baseline, edge_j0, edge_j2, edge_width, detect_edges, state):
    """Fill `state` (H, W) uint8 with NO_SURFACE / SURFACE / SHADOW / EDGE.

    Shadow: the projector sits `baseline` metres along the optical +x axis; surface pixel u at
    depth z appears in the projector at u_p = u - fx baseline / z, and it is shadowed when a
    pixel on the projector's side maps to a column at or beyond u_p (stereo ordering
    constraint). Edge: a 4-neighbour differs by more than j0 + j2 z_near^2, or has no surface;
    the band is widened to `edge_width` pixels. Shadow wins over edge.
    """
    height, width = z.shape
    for v in range(height):
        for u in range(width):
            value = z[v, u]
            state[v, u] = SURFACE if (value > 0.0 and value < np.inf) else NO_SURFACE
    if detect_edges:
        edge = np.zeros((height, width), dtype=np.bool_)
        for v in range(height):
            for u in range(width):
                if state[v, u] == NO_SURFACE:
                    continue
                here = z[v, u]
                for dv, du in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                    vv, uu = v + dv, u + du
                    if vv < 0 or vv >= height or uu < 0 or uu >= width:
                        continue
                    if state[vv, uu] == NO_SURFACE:
                        edge[v, u] = True
                        break
                    other = z[vv, uu]
                    near = min(here, other)
                    if abs(here - other) > edge_j0 + edge_j2 * near * near:
                        edge[v, u] = True
                        break
        for _ in range(edge_width - 1):
            grown = edge.copy()
            for v in range(height):
                for u in range(width):
                    if edge[v, u]:
                        if v > 0:
                            grown[v - 1, u] = True
                        if v + 1 < height:
                            grown[v + 1, u] = True
                        if u > 0:
                            grown[v, u - 1] = True
                        if u + 1 < width:
                            grown[v, u + 1] = True
            edge = grown
        for v in range(height):
            for u in range(width):
                if edge[v, u] and state[v, u] == SURFACE:
                    state[v, u] = EDGE
    if baseline != 0.0:
        shift = fx * baseline
        for v in range(height):
            if baseline > 0.0:
                running = np.inf
                for u in range(width - 1, -1, -1):
                    if state[v, u] == NO_SURFACE:
                        continue
                    column = u - shift / z[v, u]
                    if column >= running:
                        state[v, u] = SHADOW
                    else:
                        running = column
            else:
                running = -np.inf
                for u in range(width):
                    if state[v, u] == NO_SURFACE:
                        continue
                    column = u - shift / z[v, u]
                    if column <= running:
                        state[v, u] = SHADOW
                    else:
                        running = column


@njit(cache=True)
def finalize(z, state, normals, axial_a, axial_b, axial_z0, min_range, max_range, quantize,
             depth_mm, depth_m):
    """Noise, range and quantisation for every SURFACE / EDGE pixel of `state`.

    `normals` holds one standard normal per such pixel in C order (empty: no noise).
    Writes depth_mm (uint16, 0 = no reading) and depth_m (float32, NaN = no reading).
    """
    height, width = z.shape
    noisy = normals.size > 0
    k = 0
    for v in range(height):
        for u in range(width):
            s = state[v, u]
            if s != SURFACE and s != EDGE:
                depth_mm[v, u] = 0
                depth_m[v, u] = np.nan
                continue
            value = z[v, u]
            if noisy:
                offset = value - axial_z0
                value = value + (axial_a + axial_b * offset * offset) * normals[k]
                k += 1
            millimetres = math.floor(value * 1000.0 + 0.5)
            if value < min_range or value > max_range or millimetres <= 0 or millimetres > 65535:
                depth_mm[v, u] = 0
                depth_m[v, u] = np.nan
                continue
            depth_mm[v, u] = millimetres
            depth_m[v, u] = millimetres / 1000.0 if quantize else value
