"""
numba kernels of the depth sensor model (mvee_avoidance.sim.kinect.apply_sensor_model).

Two passes over the image instead of a dozen numpy temporaries: `classify` finds, per pixel,
whether a surface is seen, whether the projector's pattern reaches it and whether it sits on a
depth discontinuity; `finalize` drops discontinuity pixels, adds the axial noise, applies the
range and quantises. Private: call them through apply_sensor_model. Compiled on first use and
cached on disk.
"""
import numpy as np
from numba import njit

NO_SURFACE = 0
SURFACE = 1
SHADOW = 2
EDGE = 3


@njit(cache=True, inline='always')
def _is_surface(value):
    return value > 0.0 and value < np.inf   # NaN fails both


@njit(cache=True, inline='always')
def _apart(a, b, surface_a, surface_b, edge_j0, edge_j2):
    """Whether 4-neighbours at depths a and b sit across a discontinuity (symmetric in a, b)."""
    near = a if a < b else b
    return (not (surface_a and surface_b)) or abs(a - b) > edge_j0 + edge_j2 * near * near


@njit(cache=True)
def _shadow_row(z, state, v, shift):
    """Mark SHADOW along row v; shift = fx * baseline (pixels metres)."""
    width = z.shape[1]
    if shift > 0.0:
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
def classify(z, fx, baseline, edge_j0, edge_j2, edge_width, detect_edges, state):
    """
    Fill `state` (H, W) uint8 with NO_SURFACE / SURFACE / SHADOW / EDGE; return the EDGE count.

    Shadow: the projector sits `baseline` metres along the optical +x axis; surface pixel u at
    depth z appears in the projector at u_p = u - fx baseline / z, and it is shadowed when a
    pixel on the projector's side maps to a column at or beyond u_p (stereo ordering
    constraint). Edge: a 4-neighbour differs by more than j0 + j2 z_near^2, or has no surface;
    the band is widened to `edge_width` pixels. Shadow wins over edge.
    """
    height, width = z.shape
    shift = fx * baseline
    banded = detect_edges and edge_width > 1
    # One sweep down the rows, each neighbour pair tested once: row v needs the pairs with row
    # v + 1 (below) and, kept from the previous row, with row v - 1 (above).
    surface = np.empty(width, dtype=np.bool_)
    surface_below = np.empty(width, dtype=np.bool_)
    above = np.zeros(width, dtype=np.bool_)
    below = np.zeros(width, dtype=np.bool_)
    beside = np.zeros(width + 1, dtype=np.bool_)  # beside[u + 1]: pair (u, u + 1); ends stay False
    for u in range(width):
        surface_below[u] = _is_surface(z[0, u])
    edges = 0
    for v in range(height):
        surface, surface_below = surface_below, surface
        if v + 1 < height:
            for u in range(width):
                surface_below[u] = _is_surface(z[v + 1, u])
        if detect_edges:
            if v + 1 < height:
                for u in range(width):
                    below[u] = _apart(z[v, u], z[v + 1, u], surface[u], surface_below[u], edge_j0,
                                      edge_j2)
            else:
                below[:] = False
            for u in range(width - 1):
                beside[u + 1] = _apart(z[v, u], z[v, u + 1], surface[u], surface[u + 1], edge_j0,
                                       edge_j2)
            for u in range(width):
                if surface[u]:
                    state[v, u] = EDGE if (beside[u] or beside[u + 1] or above[u] or below[u]) \
                        else SURFACE
                else:
                    state[v, u] = NO_SURFACE
            above, below = below, above
        else:
            for u in range(width):
                state[v, u] = SURFACE if surface[u] else NO_SURFACE
        if not banded:
            if baseline != 0.0:
                _shadow_row(z, state, v, shift)
            for u in range(width):
                edges += state[v, u] == EDGE
    if banded:
        edge = np.empty((height, width), dtype=np.bool_)
        for v in range(height):
            for u in range(width):
                edge[v, u] = state[v, u] == EDGE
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
                _shadow_row(z, state, v, shift)
            for u in range(width):
                edges += state[v, u] == EDGE
    return edges


@njit(cache=True)
def finalize(z, state, uniforms, edge_dropout, normals, offset, axial_a, axial_b, axial_z0,
             min_range, max_range, quantize, depth_mm, depth_m):
    """
    Dropout, noise, range and quantisation for every SURFACE / EDGE pixel of `state`.

    EDGE pixel number e (C order) goes missing when uniforms[e] < edge_dropout (`uniforms`
    empty: no dropout). The k-th SURFACE / EDGE pixel left (C order) gets the standard normal
    normals[(offset + k) mod normals.size] (`normals` empty: no noise).
    Writes depth_mm (uint16, 0 = no reading) and depth_m (float32, NaN = no reading).
    """
    height, width = z.shape
    dropout = uniforms.size > 0
    n = normals.size
    k = offset % n if n > 0 else 0
    e = 0
    for v in range(height):
        for u in range(width):
            s = state[v, u]
            if s == EDGE and dropout:
                if uniforms[e] < edge_dropout:
                    s = NO_SURFACE
                e += 1
            value = z[v, u]
            millimetres = 0.0                    # no reading
            if s == SURFACE or s == EDGE:
                if n > 0:
                    deviation = value - axial_z0
                    value = value + (axial_a + axial_b * deviation * deviation) * normals[k]
                    k += 1
                    if k == n:
                        k = 0
                millimetres = np.floor(value * 1000.0 + 0.5)
                if value < min_range or value > max_range or millimetres > 65535.0:
                    millimetres = 0.0
            if millimetres > 0.0:
                depth_mm[v, u] = np.uint16(millimetres)
                depth_m[v, u] = millimetres / 1000.0 if quantize else value
            else:
                depth_mm[v, u] = 0
                depth_m[v, u] = np.nan
