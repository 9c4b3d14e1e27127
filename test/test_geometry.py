"""
Tests of core/geometry/distance.

every distance against dense brute-force sampling and closed forms.

Sampling references and their tolerances: if a shape is sampled so that every point of it is
within ``cover`` of a sample (the covering radius, computed from the grid spacing below), the
sampled minimum distance overestimates the true one by at most the sum of the two shapes'
covering radii and never underestimates it (every sample pair is a real pair of points). So a
sampled minimum gives a tight lower-bound check (no sample pair may be closer than the returned
distance, up to rounding) and a two-sided check with the covering tolerance.
"""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from mvee_avoidance.testing.geometry import random_rotation
from mvee_avoidance.core.geometry import distance as geometry
from mvee_avoidance.core.geometry import (
    Clearances, PrimitiveSet, cuboid_inside_outside, cylinder_inside_outside, point_box,
    point_capsule, point_cylinder, segment_box, segment_capsule, segment_segment,
    segments_vs_primitives, superquadric_inside_outside)

ROUNDING = 1e-12   # metres: float64 rounding on coordinates of order 1 m


# --------------------------------------------------------------------------------------------
# samplers and independent references
# --------------------------------------------------------------------------------------------

def segment_samples(p, q, n):
    """N evenly spaced points of [p, q] and their covering radius."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p + t * (q - p), 0.5 * np.linalg.norm(q - p) / (n - 1)


def box_surface_samples(center, rotation, half_extents, m):
    """Return an m x m grid on each of the six faces and its covering radius."""
    u = np.linspace(-1.0, 1.0, m)
    grid_u, grid_v = (g.ravel() for g in np.meshgrid(u, u, indexing='ij'))
    faces, cover = [], 0.0
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for side in (-1.0, 1.0):
            local = np.empty((m * m, 3))
            local[:, k] = side * half_extents[k]
            local[:, i] = grid_u * half_extents[i]
            local[:, j] = grid_v * half_extents[j]
            faces.append(local)
        spacing = 2.0 * half_extents / (m - 1)
        cover = max(cover, 0.5 * np.hypot(spacing[i], spacing[j]))
    return center + np.concatenate(faces) @ rotation.T, cover


def cylinder_surface_samples(center, rotation, radius, half_length, n_angle, n_axial, n_radial):
    """
    Side grid (angle x height) and two polar cap grids.

    covering radius (dr/2 + r dtheta/2 bounds a polar cell, chord <= arc).
    """
    angle = np.linspace(0.0, 2 * np.pi, n_angle, endpoint=False)
    height = np.linspace(-half_length, half_length, n_axial)
    a, z = (g.ravel() for g in np.meshgrid(angle, height, indexing='ij'))
    side = np.stack([radius * np.cos(a), radius * np.sin(a), z], axis=1)
    rho = np.linspace(0.0, radius, n_radial)
    a, r = (g.ravel() for g in np.meshgrid(angle, rho, indexing='ij'))
    caps = [np.stack([r * np.cos(a), r * np.sin(a), np.full_like(r, s * half_length)], axis=1)
            for s in (-1.0, 1.0)]
    arc = radius * 2 * np.pi / n_angle
    cover = max(0.5 * (arc + 2 * half_length / (n_axial - 1)),
                0.5 * (arc + radius / (n_radial - 1)))
    return center + np.concatenate([side] + caps) @ rotation.T, cover


def _nearest_indices(points, samples, chunk=256):
    """
    Index of the (nearly) nearest sample to each point, found with a matrix product.

    |a - b|^2 = |a|^2 + |b|^2 - 2 a.b loses about 1e-16 / d of relative accuracy, so the
    index found may be a sample a few 1e-9 m worse than the best one near d = 0; callers
    recompute that sample's distance exactly, which keeps every reported value a true
    point-to-sample distance (so still never below the true minimum).
    """
    squared = (samples ** 2).sum(axis=1)
    index = np.empty(len(points), dtype=np.int64)
    for start in range(0, len(points), chunk):
        block = points[start:start + chunk]
        d2 = squared[None, :] - 2.0 * block @ samples.T
        index[start:start + chunk] = np.argmin(d2, axis=1)
    return index


def distances_to_set(points, samples):
    """Per point, the distance to its nearest sample (see _nearest_indices)."""
    return np.linalg.norm(points - samples[_nearest_indices(points, samples)], axis=1)


def pairwise_min(a, b):
    """Minimum distance between point sets a (n, 3) and b (m, 3), and the pair's indices."""
    distances = distances_to_set(a, b)
    i = int(np.argmin(distances))
    return float(distances[i]), (i, int(_nearest_indices(a[i:i + 1], b)[0]))


def box_sdf(points, center, rotation, half_extents):
    """Closed-form signed distance of a box (the textbook form: outside length + inside max)."""
    local = np.abs((np.atleast_2d(points) - center) @ rotation) - half_extents
    return (np.linalg.norm(np.maximum(local, 0.0), axis=1)
            + np.minimum(local.max(axis=1), 0.0))


def strictly_inside_box(points, center, rotation, half_extents):
    return np.all(np.abs((points - center) @ rotation) < half_extents, axis=1)


def random_box(rng, scale=0.4):
    return rng.normal(scale=0.1, size=3), random_rotation(rng), rng.uniform(0.05, scale, size=3)


def on_segment(point, p, q, tol=1e-9):
    """Point lies on [p, q]."""
    d = q - p
    t = 0.0 if d @ d == 0 else np.clip((point - p) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p + t * d - point) <= tol


# --------------------------------------------------------------------------------------------
# segment vs segment
# --------------------------------------------------------------------------------------------

def test_segment_segment_matches_dense_sampling_on_random_cases():
    rng = np.random.default_rng(1)
    for case in range(30):
        p1, q1, p2 = rng.uniform(-1, 1, size=(3, 3))
        if case % 3 == 0:        # nearly parallel
            q2 = p2 + (q1 - p1) * rng.uniform(-1.5, 1.5) + rng.normal(scale=1e-3, size=3)
        elif case % 3 == 1:      # (nearly) crossing: segment 2 through a point of segment 1
            through = p1 + rng.uniform(0, 1) * (q1 - p1) + rng.normal(scale=0.02, size=3)
            q2 = p2 + 2.0 * (through - p2)
        else:
            q2 = rng.uniform(-1, 1, size=3)
        distance, c1, c2 = segment_segment(p1, q1, p2, q2)
        assert on_segment(c1, p1, q1) and on_segment(c2, p2, q2)
        assert abs(np.linalg.norm(c1 - c2) - distance) <= ROUNDING
        s1, cover1 = segment_samples(p1, q1, 1201)
        s2, cover2 = segment_samples(p2, q2, 1201)
        sampled, _ = pairwise_min(s1, s2)
        assert sampled >= distance - ROUNDING, case          # no sampled pair is closer
        assert sampled - distance <= cover1 + cover2 + ROUNDING, case


@pytest.mark.parametrize('p1, q1, p2, q2, want_distance, want_c1, want_c2', [
    # parallel, offset sideways, projections overlapping on x in [0.5, 1]: checked separately
    # collinear, disjoint
    ((0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0), 1.0, (1, 0, 0), (2, 0, 0)),
    # parallel, projections disjoint: endpoint to endpoint
    ((0, 0, 0), (1, 0, 0), (2, 1, 0), (3, 1, 0), np.sqrt(2), (1, 0, 0), (2, 1, 0)),
    # anti-parallel, projections disjoint
    ((0, 0, 0), (1, 0, 0), (3, 1, 0), (2, 1, 0), np.sqrt(2), (1, 0, 0), (2, 1, 0)),
    # crossing in a plane
    ((-1, 0, 0), (1, 0, 0), (0.25, -1, 0), (0.25, 1, 0), 0.0, (0.25, 0, 0), (0.25, 0, 0)),
    # skew, crossing at a distance
    ((-1, 0, 0), (1, 0, 0), (0.3, -1, 0.5), (0.3, 1, 0.5), 0.5, (0.3, 0, 0), (0.3, 0, 0.5)),
    # skew, the closest point of the infinite lines outside segment 2: clamped at its end
    ((-1, 0, 0), (1, 0, 0), (0.3, 0.5, 0.5), (0.3, 1.5, 0.5), np.hypot(0.5, 0.5),
     (0.3, 0, 0), (0.3, 0.5, 0.5)),
    # touching at endpoints
    ((0, 0, 0), (1, 0, 0), (1, 0, 0), (1, 1, 0), 0.0, (1, 0, 0), (1, 0, 0)),
    # T: an endpoint touching the middle of the other
    ((0, 0, 0), (1, 0, 0), (0.5, 0, 0), (0.5, 0, 1), 0.0, (0.5, 0, 0), (0.5, 0, 0)),
    # both zero-length
    ((1, 2, 3), (1, 2, 3), (1, 2, 5), (1, 2, 5), 2.0, (1, 2, 3), (1, 2, 5)),
    # both zero-length and coincident
    ((1, 2, 3), (1, 2, 3), (1, 2, 3), (1, 2, 3), 0.0, (1, 2, 3), (1, 2, 3)),
    # first zero-length: point vs segment interior
    ((0.5, 1, 0), (0.5, 1, 0), (0, 0, 0), (1, 0, 0), 1.0, (0.5, 1, 0), (0.5, 0, 0)),
    # second zero-length: point beyond the segment's end
    ((0, 0, 0), (1, 0, 0), (2, 1, 0), (2, 1, 0), np.sqrt(2), (1, 0, 0), (2, 1, 0)),
    # nearly parallel (angle 2e-8), closest at the far ends: Ericson's s = 0 branch would
    # report the distance at the near ends (about 1 + 1e-16) instead
    ((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1 - 2e-8, 0), 1 - 2e-8, (1, 0, 0), (1, 1 - 2e-8, 0)),
])
def test_segment_segment_analytic_cases(p1, q1, p2, q2, want_distance, want_c1, want_c2):
    for args, (w1, w2) in (((p1, q1, p2, q2), (want_c1, want_c2)),
                           ((q1, p1, q2, p2), (want_c1, want_c2)),     # reversed endpoints
                           ((p2, q2, p1, q1), (want_c2, want_c1))):    # swapped segments
        distance, c1, c2 = segment_segment(*args)
        assert distance == pytest.approx(want_distance, abs=ROUNDING)
        np.testing.assert_allclose(c1, w1, atol=ROUNDING)
        np.testing.assert_allclose(c2, w2, atol=ROUNDING)


@pytest.mark.parametrize('p2, q2', [((0.5, 1, 0), (2, 1, 0)), ((2, 1, 0), (0.5, 1, 0)),
                                    ((0.2, 1, 0), (0.7, 1, 0))])
def test_segment_segment_parallel_overlapping_returns_a_valid_closest_pair(p2, q2):
    p1, q1 = np.zeros(3), np.array([1.0, 0, 0])
    distance, c1, c2 = segment_segment(p1, q1, p2, q2)
    assert distance == pytest.approx(1.0, abs=ROUNDING)
    np.testing.assert_allclose(c1 - c2, [0, -1, 0], atol=ROUNDING)   # straight across
    assert on_segment(c1, p1, q1, ROUNDING) and on_segment(c2, np.array(p2, float),
                                                           np.array(q2, float), ROUNDING)


def test_segment_segment_collinear_overlapping_is_zero_inside_both():
    distance, c1, c2 = segment_segment((0, 0, 0), (1, 0, 0), (0.4, 0, 0), (3, 0, 0))
    assert distance == pytest.approx(0.0, abs=ROUNDING)
    np.testing.assert_allclose(c1, c2, atol=ROUNDING)
    assert 0.4 - ROUNDING <= c1[0] <= 1.0 + ROUNDING


# --------------------------------------------------------------------------------------------
# point vs box
# --------------------------------------------------------------------------------------------

def test_point_box_matches_sampled_surface_on_random_cases():
    rng = np.random.default_rng(2)
    for case in range(40):
        center, rotation, half = random_box(rng)
        p = center + rotation @ (half * rng.uniform(-1.6, 1.6, size=3))
        signed, closest, normal = point_box(p, center, rotation, half, return_normal=True)
        samples, cover = box_surface_samples(center, rotation, half, 121)
        sampled = distances_to_set(p[None], samples)[0]
        inside = strictly_inside_box(p[None], center, rotation, half)[0]
        assert (signed < 0) == inside, case
        assert abs(abs(signed) - sampled) <= cover + ROUNDING, case
        if not inside:
            assert sampled >= abs(signed) - ROUNDING      # no surface sample is closer
        # closest point: on the surface, at |signed| from p, normal consistent with it
        local = rotation.T @ (closest - center)
        assert np.all(np.abs(local) <= half + ROUNDING)
        assert np.min(half - np.abs(local)) == pytest.approx(0.0, abs=ROUNDING)
        assert np.linalg.norm(p - closest) == pytest.approx(abs(signed), abs=ROUNDING)
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        if inside:   # the nearest face's outward normal: a box axis, pointing away from center
            assert np.max(np.abs(rotation.T @ normal)) == pytest.approx(1.0)
            assert normal @ (closest - center) > 0
            np.testing.assert_allclose(p + abs(signed) * normal, closest, atol=1e-9)
        else:
            np.testing.assert_allclose(closest + signed * normal, p, atol=1e-9)
        assert signed == pytest.approx(box_sdf(p, center, rotation, half)[0], abs=ROUNDING)


@pytest.mark.parametrize('p, want_signed, want_closest', [
    ((0.0, 0.0, 0.0), -1.0, (1.0, 0.0, 0.0)),       # center: nearest face x (+ side on a tie)
    ((0.0, 1.5, 0.0), -0.5, (0.0, 2.0, 0.0)),       # inside, nearer the y face
    ((0.2, 0.0, -2.9), -0.1, (0.2, 0.0, -3.0)),     # inside, near the -z face
    ((1.0, 0.5, 0.5), 0.0, (1.0, 0.5, 0.5)),        # on a face
    ((1.0, 2.0, 3.0), 0.0, (1.0, 2.0, 3.0)),        # on a corner
    ((3.0, 0.5, 0.5), 2.0, (1.0, 0.5, 0.5)),        # outside a face
    ((2.0, 3.0, 0.0), np.sqrt(2), (1.0, 2.0, 0.0)),  # outside an edge
    ((2.0, 4.0, 5.0), 3.0, (1.0, 2.0, 3.0)),        # outside a corner: |(1, 2, 2)| = 3
])
def test_point_box_analytic_cases(p, want_signed, want_closest):
    half = np.array([1.0, 2.0, 3.0])
    signed, closest = point_box(p, np.zeros(3), np.eye(3), half)
    assert signed == pytest.approx(want_signed, abs=ROUNDING)
    np.testing.assert_allclose(closest, want_closest, atol=ROUNDING)
    # the same case rotated and moved gives the same distance and the mapped point
    rng = np.random.default_rng(3)
    rotation, center = random_rotation(rng), rng.normal(size=3)
    signed2, closest2 = point_box(center + rotation @ np.asarray(p, float), center, rotation, half)
    assert signed2 == pytest.approx(want_signed, abs=1e-9)
    np.testing.assert_allclose(closest2, center + rotation @ np.asarray(want_closest), atol=1e-9)


# --------------------------------------------------------------------------------------------
# segment vs box
# --------------------------------------------------------------------------------------------

def _random_segment_near_box(rng, case, center, rotation, half):
    local_p = half * rng.uniform(-2.0, 2.0, size=3)
    kind = case % 4
    if kind == 0:      # parallel to a box axis (the minimum may be attained along a stretch)
        direction = np.zeros(3)
        direction[case % 3] = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 1.0)
        local_q = local_p + direction
    elif kind == 1:    # through the box (an interior point in the middle)
        local_q = 2 * half * rng.uniform(-0.8, 0.8, size=3) - local_p
    else:
        local_q = half * rng.uniform(-2.0, 2.0, size=3)
    return center + rotation @ local_p, center + rotation @ local_q


def test_segment_box_matches_dense_sampling_on_random_cases():
    rng = np.random.default_rng(4)
    n_overlapping = 0
    for case in range(24):
        center, rotation, half = random_box(rng, scale=0.3)
        p, q = _random_segment_near_box(rng, case, center, rotation, half)
        signed, c_seg, c_box, normal = segment_box(p, q, center, rotation, half,
                                                   return_normal=True)
        # (1) both shapes sampled: segment points against the sampled surface, signed by an
        # independent inside test; |error| <= segment cover + surface cover (module docstring;
        # signed distance is 1-Lipschitz).
        seg_pts, seg_cover = segment_samples(p, q, 301)
        surface, surface_cover = box_surface_samples(center, rotation, half, 81)
        to_surface = distances_to_set(seg_pts, surface)
        inside = strictly_inside_box(seg_pts, center, rotation, half)
        sampled = np.min(np.where(inside, -to_surface, to_surface))
        assert abs(sampled - signed) <= seg_cover + surface_cover + ROUNDING, case
        # (2) segment sampled 20001 times against the closed-form signed distance of a box:
        # the minimum over the segment of a 1-Lipschitz function, within half a step.
        fine, fine_cover = segment_samples(p, q, 20001)
        fine_min = box_sdf(fine, center, rotation, half).min()
        assert fine_min >= signed - ROUNDING, case
        assert fine_min - signed <= fine_cover + ROUNDING, case
        # (3) sign = overlap, decided by sampling points inside both shapes
        if inside.any():
            assert signed < 0, case
        if signed < -seg_cover:
            assert inside.any(), case
        n_overlapping += inside.any()
        # (4) witnesses: c_seg on the segment, c_box on the surface, consistent with the value
        assert on_segment(c_seg, p, q)
        assert box_sdf(c_box, center, rotation, half)[0] == pytest.approx(0.0, abs=ROUNDING)
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        if signed > 0:
            assert np.linalg.norm(c_seg - c_box) == pytest.approx(signed, abs=ROUNDING)
            np.testing.assert_allclose(c_box + signed * normal, c_seg, atol=1e-9)
        else:
            assert box_sdf(c_seg, center, rotation, half)[0] == pytest.approx(signed,
                                                                              abs=ROUNDING)
            np.testing.assert_allclose(c_seg - signed * normal, c_box, atol=1e-9)
    assert 5 <= n_overlapping <= 19          # both kinds of case were exercised


def test_segment_box_exact_against_edges_on_many_separated_cases():
    """
    The endpoint + 12 edges minimum is exact.

    compare with a fine 1-D minimisation of the closed-form box distance on many separated random
    segments (cheap enough for 300 cases).
    """
    rng = np.random.default_rng(5)
    checked = 0
    for case in range(300):
        center, rotation, half = random_box(rng, scale=0.3)
        p, q = _random_segment_near_box(rng, case, center, rotation, half)
        signed, _, _ = segment_box(p, q, center, rotation, half)
        fine, fine_cover = segment_samples(p, q, 4001)
        fine_min = box_sdf(fine, center, rotation, half).min()
        assert fine_min >= signed - ROUNDING, case
        assert fine_min - signed <= fine_cover + ROUNDING, case
        checked += signed > 0
    assert checked > 100


def test_segment_box_analytic_cases():
    half = np.array([1.0, 2.0, 3.0])
    c, eye = np.zeros(3), np.eye(3)
    # through the center along x: the deepest point is the center, depth min(1, 2, 3) = 1
    signed, c_seg, c_box, n = segment_box((-5, 0, 0), (5, 0, 0), c, eye, half, True)
    assert signed == pytest.approx(-1.0)
    np.testing.assert_allclose(c_seg, [0, 0, 0], atol=ROUNDING)
    np.testing.assert_allclose(np.abs(c_box), [1, 0, 0], atol=ROUNDING)
    np.testing.assert_allclose(n, c_box, atol=ROUNDING)        # outward face normal
    # through along z off-center at x = 0.7: depth 0.3 all along |z| <= 2.7
    signed, c_seg, c_box, n = segment_box((0.7, 0, -5), (0.7, 0, 5), c, eye, half, True)
    assert signed == pytest.approx(-0.3)
    assert abs(c_seg[2]) <= 2.7 + ROUNDING
    np.testing.assert_allclose(c_box, [1.0, 0, c_seg[2]], atol=ROUNDING)
    np.testing.assert_allclose(n, [1, 0, 0], atol=ROUNDING)
    # an endpoint on a face, pointing away: touching, 0
    signed, c_seg, c_box, n = segment_box((1, 0.5, 0.5), (3, 0.5, 0.5), c, eye, half, True)
    assert signed == pytest.approx(0.0, abs=ROUNDING)
    np.testing.assert_allclose(c_seg, [1, 0.5, 0.5], atol=ROUNDING)
    np.testing.assert_allclose(c_box, [1, 0.5, 0.5], atol=ROUNDING)
    np.testing.assert_allclose(n, [1, 0, 0], atol=ROUNDING)
    # an endpoint just inside a face
    signed, c_seg, _ = segment_box((0.9, 0.5, 0.5), (3, 0.5, 0.5), c, eye, half)
    assert signed == pytest.approx(-0.1)
    np.testing.assert_allclose(c_seg, [0.9, 0.5, 0.5], atol=ROUNDING)
    # lying in a face plane, across the face: touching
    signed, _, _ = segment_box((1, -5, 0), (1, 5, 0), c, eye, half)
    assert signed == pytest.approx(0.0, abs=ROUNDING)
    # parallel to a face above it, longer than the face: a whole stretch is closest
    signed, c_seg, c_box, n = segment_box((1.5, -5, 1), (1.5, 5, 1), c, eye, half, True)
    assert signed == pytest.approx(0.5)
    assert abs(c_seg[1]) <= 2 + ROUNDING and c_seg[2] == pytest.approx(1)
    np.testing.assert_allclose(n, [1, 0, 0], atol=ROUNDING)
    # skew past an edge: the edge x = 1, y = 2 (along z) vs a segment in the plane z = 0
    # through (2, 3, 0) along (1, -1, 0): the distance is that of (1, 2) to the line x + y = 5
    signed, c_seg, c_box = segment_box((1, 4, 0), (4, 1, 0), c, eye, half)
    assert signed == pytest.approx(2 / np.sqrt(2))
    np.testing.assert_allclose(c_box, [1, 2, 0], atol=ROUNDING)
    np.testing.assert_allclose(c_seg, [2, 3, 0], atol=ROUNDING)
    # skew past an edge in 3-D: segment along x at y = 3, z = 4 (past the edge y = 2, z = 3)
    signed, c_seg, c_box = segment_box((-5, 3, 4), (5, 3, 4), c, eye, half)
    assert signed == pytest.approx(np.sqrt(2))
    assert c_box[1:] == pytest.approx([2, 3]) and c_seg[1:] == pytest.approx([3, 4])
    # zero-length segment = point_box
    signed, c_seg, c_box = segment_box((2, 4, 5), (2, 4, 5), c, eye, half)
    assert signed == pytest.approx(3.0)
    np.testing.assert_allclose(c_box, [1, 2, 3], atol=ROUNDING)
    signed, c_seg, c_box = segment_box((0.2, 0.0, -2.9), (0.2, 0.0, -2.9), c, eye, half)
    assert signed == pytest.approx(-0.1)
    np.testing.assert_allclose(c_box, [0.2, 0, -3], atol=ROUNDING)


def test_segment_box_negative_exactly_when_overlapping_on_grazing_cases():
    """Segments that just miss, touch and just enter a face, edge and corner."""
    half = np.array([0.3, 0.2, 0.1])
    rng = np.random.default_rng(6)
    center, rotation = rng.normal(size=3), random_rotation(rng)
    for target_local in ([0.3, 0.05, 0.02], [0.3, 0.2, 0.0], [0.3, 0.2, 0.1]):
        target_local = np.asarray(target_local)
        outward = np.sign(target_local) * (np.abs(target_local) == half)
        outward /= np.linalg.norm(outward)
        tangent = _unit_perp(outward)
        for offset in (1e-3, 0.0, -1e-3):
            middle = target_local + offset * outward
            local_p, local_q = middle - 0.5 * tangent, middle + 0.5 * tangent
            p, q = center + rotation @ local_p, center + rotation @ local_q
            signed, _, _ = segment_box(p, q, center, rotation, half)
            if offset == 0.0:      # touching: 0 up to the rounding of building the case
                assert abs(signed) <= ROUNDING
                continue
            samples, _ = segment_samples(p, q, 20001)
            overlaps = strictly_inside_box(samples, center, rotation, half).any()
            assert (signed < 0) == overlaps == (offset < 0), (target_local, offset)
            # Outside, the segment lies in a plane 1e-3 beyond the box's support plane through
            # the target; inside, every point of it is short of the active faces by offsets
            # summing to 1e-3 * sqrt(n) (n active faces), the depth is at most their mean.
            n_active = np.count_nonzero(outward)
            want = offset if offset > 0 else offset / np.sqrt(n_active)
            assert signed == pytest.approx(want, abs=1e-12), (target_local, offset)


def _unit_perp(v):
    """Return a unit vector perpendicular to v, not along any box axis (so it crosses edges)."""
    w = np.cross(v, [0.3, 0.5, 0.8])
    return w / np.linalg.norm(w)


# --------------------------------------------------------------------------------------------
# capsule
# --------------------------------------------------------------------------------------------

def test_point_capsule_matches_sampled_axis_on_random_cases():
    rng = np.random.default_rng(7)
    for case in range(40):
        a, b = rng.uniform(-0.5, 0.5, size=(2, 3))
        if case % 5 == 0:
            b = a.copy()                                     # a sphere
        radius = rng.uniform(0.0, 0.3)
        p = rng.uniform(-0.8, 0.8, size=3)
        signed, surface, normal = point_capsule(p, a, b, radius)
        axis_pts, cover = segment_samples(a, b, 20001)
        sampled = distances_to_set(p[None], axis_pts)[0] - radius   # capsule = axis + ball
        assert signed <= sampled + ROUNDING and sampled - signed <= cover + ROUNDING, case
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        np.testing.assert_allclose(surface + signed * normal, p, atol=1e-9)
        # the surface point is at exactly radius from the axis
        axis_distance = distances_to_set(surface[None], axis_pts)[0]
        assert abs(axis_distance - radius) <= cover + ROUNDING


def test_point_capsule_analytic_and_degenerate_cases():
    a, b = np.array([0.0, 0, 0]), np.array([0.0, 0, 2])
    signed, surface, normal = point_capsule((0.5, 0, 1), a, b, 0.2)
    assert signed == pytest.approx(0.3)
    np.testing.assert_allclose(surface, [0.2, 0, 1])
    np.testing.assert_allclose(normal, [1, 0, 0])
    signed, surface, normal = point_capsule((0, 0, 2.5), a, b, 0.2)   # beyond a cap
    assert signed == pytest.approx(0.3)
    np.testing.assert_allclose(surface, [0, 0, 2.2])
    signed, surface, normal = point_capsule((0, 0.1, 1), a, b, 0.2)   # inside
    assert signed == pytest.approx(-0.1)
    np.testing.assert_allclose(surface, [0, 0.2, 1])
    # on the axis: a fixed unit normal perpendicular to the axis, surface point at the radius
    signed, surface, normal = point_capsule((0, 0, 1), a, b, 0.2)
    assert signed == pytest.approx(-0.2)
    assert np.linalg.norm(normal) == pytest.approx(1.0) and abs(normal[2]) < 1e-12
    np.testing.assert_allclose(surface, [0, 0, 1] + 0.2 * normal)
    # a sphere's center: +z
    signed, surface, normal = point_capsule((1, 1, 1), (1, 1, 1), (1, 1, 1), 0.5)
    assert signed == pytest.approx(-0.5)
    np.testing.assert_allclose(normal, [0, 0, 1])
    np.testing.assert_allclose(surface, [1, 1, 1.5])
    # zero radius: the capsule is its axis
    signed, surface, _ = point_capsule((1, 0, 1), a, b, 0.0)
    assert signed == pytest.approx(1.0)
    np.testing.assert_allclose(surface, [0, 0, 1])


def test_segment_capsule_matches_dense_sampling_on_random_cases():
    rng = np.random.default_rng(8)
    n_overlapping = 0
    for case in range(30):
        p, q, a, b = rng.uniform(-0.5, 0.5, size=(4, 3))
        if case % 6 == 0:
            b = a.copy()                      # a sphere
        if case % 6 == 1:
            q = p.copy()                      # a point
        radius = rng.uniform(0.0, 0.3)
        signed, c_seg, c_surface, normal = segment_capsule(p, q, a, b, radius,
                                                           return_normal=True)
        seg_pts, cover1 = segment_samples(p, q, 1201)
        axis_pts, cover2 = segment_samples(a, b, 1201)
        sampled, _ = pairwise_min(seg_pts, axis_pts)
        assert sampled - radius >= signed - ROUNDING, case
        assert sampled - radius - signed <= cover1 + cover2 + ROUNDING, case
        # sign = overlap, by sampling: a segment sample strictly inside the capsule, i.e.
        # closer than the radius to a sample of the axis, exists exactly when signed < 0
        # (up to the sampling: deeper than the covers always shows)
        inside = distances_to_set(seg_pts, axis_pts) < radius
        if inside.any():
            assert signed < 0, case
        if signed < -(cover1 + cover2):
            assert inside.any(), case
        n_overlapping += inside.any()
        assert on_segment(c_seg, p, q)
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        np.testing.assert_allclose(c_surface + (signed) * normal, c_seg, atol=1e-9)
        surface_to_axis = distances_to_set(c_surface[None], axis_pts)[0]
        assert abs(surface_to_axis - radius) <= cover2 + ROUNDING
    assert 3 <= n_overlapping <= 27


def test_segment_capsule_analytic_and_degenerate_cases():
    # parallel, beside: distance between the lines minus the radius
    signed, c_seg, c_surface = segment_capsule((1, 0, 0), (1, 0, 1), (0, 0, 0), (0, 0, 2), 0.25)
    assert signed == pytest.approx(0.75)
    assert c_surface[0] == pytest.approx(0.25) and c_seg[0] == pytest.approx(1.0)
    # touching
    signed, _, _ = segment_capsule((0.25, -1, 1), (0.25, 1, 1), (0, 0, 0), (0, 0, 2), 0.25)
    assert signed == pytest.approx(0.0, abs=ROUNDING)
    # crossing the axis: depth = radius, normal perpendicular to both segment and axis
    signed, c_seg, c_surface, normal = segment_capsule(
        (-1, 0, 1), (1, 0, 1), (0, 0, 0), (0, 0, 2), 0.25, return_normal=True)
    assert signed == pytest.approx(-0.25)
    np.testing.assert_allclose(c_seg, [0, 0, 1], atol=ROUNDING)
    np.testing.assert_allclose(np.abs(normal), [0, 1, 0], atol=ROUNDING)
    np.testing.assert_allclose(c_surface, c_seg + 0.25 * normal, atol=ROUNDING)
    # collinear with the axis, inside: normal perpendicular to the axis
    signed, _, _, normal = segment_capsule((0, 0, 0.5), (0, 0, 1.5), (0, 0, 0), (0, 0, 2), 0.25,
                                           return_normal=True)
    assert signed == pytest.approx(-0.25)
    assert abs(normal[2]) < 1e-12 and np.linalg.norm(normal) == pytest.approx(1.0)
    # a point segment equals point_capsule
    s1 = segment_capsule((0.3, 0.4, 3), (0.3, 0.4, 3), (0, 0, 0), (0, 0, 2), 0.1)
    s2 = point_capsule((0.3, 0.4, 3), (0, 0, 0), (0, 0, 2), 0.1)
    assert s1[0] == pytest.approx(s2[0]) and np.allclose(s1[2], s2[1])
    # a sphere obstacle
    signed, _, c_surface = segment_capsule((-1, 1, 0), (1, 1, 0), (0, 0, 0), (0, 0, 0), 0.5)
    assert signed == pytest.approx(0.5)
    np.testing.assert_allclose(c_surface, [0, 0.5, 0], atol=ROUNDING)


# --------------------------------------------------------------------------------------------
# cylinder
# --------------------------------------------------------------------------------------------

def test_point_cylinder_matches_sampled_surface_on_random_cases():
    rng = np.random.default_rng(9)
    for case in range(40):
        center, rotation = rng.normal(scale=0.1, size=3), random_rotation(rng)
        radius, half_length = rng.uniform(0.05, 0.3), rng.uniform(0.05, 0.4)
        local = rng.uniform(-1.5, 1.5, size=3) * [radius, radius, half_length]
        p = center + rotation @ local
        signed, closest, normal = point_cylinder(p, center, rotation, radius, half_length)
        samples, cover = cylinder_surface_samples(center, rotation, radius, half_length,
                                                  720, 201, 101)
        sampled = distances_to_set(p[None], samples)[0]
        inside = np.hypot(local[0], local[1]) < radius and abs(local[2]) < half_length
        assert (signed < 0) == inside, case
        assert abs(abs(signed) - sampled) <= cover + ROUNDING, case
        if not inside:
            assert sampled >= signed - ROUNDING
        assert np.linalg.norm(p - closest) == pytest.approx(abs(signed), abs=ROUNDING)
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        # closest lies on the surface
        c_local = rotation.T @ (closest - center)
        rho, z = np.hypot(c_local[0], c_local[1]), abs(c_local[2])
        assert rho <= radius + ROUNDING and z <= half_length + ROUNDING
        assert min(radius - rho, half_length - z) == pytest.approx(0.0, abs=ROUNDING)
        if inside:
            np.testing.assert_allclose(p - signed * normal, closest, atol=1e-9)
        else:
            np.testing.assert_allclose(closest + signed * normal, p, atol=1e-9)


@pytest.mark.parametrize('p, want_signed, want_closest, want_normal', [
    ((0.5, 0, 0), 0.3, (0.2, 0, 0), (1, 0, 0)),             # beside the side
    ((0, 0, 1.5), 0.5, (0, 0, 1), (0, 0, 1)),               # above the cap
    ((0.5, 0, 1.4), 0.5, (0.2, 0, 1), (0.6, 0, 0.8)),       # beyond the rim: (0.3, 0.4)
    ((0.15, 0, 0), -0.05, (0.2, 0, 0), (1, 0, 0)),          # inside, nearer the side
    ((0.0, 0.05, -0.95), -0.05, (0, 0.05, -1), (0, 0, -1)),  # inside, nearer the bottom cap
    ((0.0, 0.0, 0.0), -0.2, (0.2, 0, 0), (1, 0, 0)),        # on the axis: side fallback x'
    ((0.2, 0, 0.3), 0.0, (0.2, 0, 0.3), (1, 0, 0)),         # on the side
])
def test_point_cylinder_analytic_cases(p, want_signed, want_closest, want_normal):
    signed, closest, normal = point_cylinder(p, np.zeros(3), np.eye(3), 0.2, 1.0)
    assert signed == pytest.approx(want_signed, abs=ROUNDING)
    np.testing.assert_allclose(closest, want_closest, atol=ROUNDING)
    np.testing.assert_allclose(normal, want_normal, atol=ROUNDING)


def test_point_cylinder_axis_is_third_rotation_column():
    rotation = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])    # axis = world x
    signed, closest, _ = point_cylinder((1.5, 0, 0), (0, 0, 0), rotation, 0.2, 1.0)
    assert signed == pytest.approx(0.5)
    np.testing.assert_allclose(closest, [1, 0, 0])


# --------------------------------------------------------------------------------------------
# superquadric inside-outside function
# --------------------------------------------------------------------------------------------

def _superquadric_surface(rng, abc, e1, e2, n=400):
    """Points on the surface from Barr's parametric form (signed powers)."""
    def spow(x, e):
        return np.sign(x) * np.abs(x) ** e
    eta = rng.uniform(-np.pi / 2, np.pi / 2, n)
    omega = rng.uniform(-np.pi, np.pi, n)
    return np.stack([abc[0] * spow(np.cos(eta), e1) * spow(np.cos(omega), e2),
                     abc[1] * spow(np.cos(eta), e1) * spow(np.sin(omega), e2),
                     abc[2] * spow(np.sin(eta), e1)], axis=1)


@pytest.mark.parametrize('e1, e2', [(1.0, 1.0), (0.1, 0.1), (0.5, 1.0), (1.5, 0.3), (0.2, 1.8)])
def test_superquadric_is_one_on_surface_and_below_inside(e1, e2):
    rng = np.random.default_rng(10)
    abc = np.array([0.3, 0.2, 0.5])
    center, rotation = rng.normal(size=3), random_rotation(rng)
    local = _superquadric_surface(rng, abc, e1, e2)
    world = center + local @ rotation.T
    np.testing.assert_allclose(
        superquadric_inside_outside(world, center, rotation, abc, e1, e2), 1.0, rtol=1e-9)
    # F is homogeneous: F(lambda p') = lambda^(2/e1) F(p'); < 1 inside, > 1 outside
    for scale in (0.3, 0.9, 1.2):
        scaled = center + scale * local @ rotation.T
        value = superquadric_inside_outside(scaled, center, rotation, abc, e1, e2)
        np.testing.assert_allclose(value, scale ** (2 / e1), rtol=1e-9)
        assert np.all(value < 1) if scale < 1 else np.all(value > 1)
    assert superquadric_inside_outside(center[None], center, rotation, abc, e1, e2)[0] == 0.0


def test_superquadric_ellipsoid_closed_form():
    rng = np.random.default_rng(11)
    abc = np.array([0.3, 0.2, 0.5])
    points = rng.normal(size=(100, 3))
    value = superquadric_inside_outside(points, np.zeros(3), np.eye(3), abc, 1.0, 1.0)
    np.testing.assert_allclose(value, ((points / abc) ** 2).sum(axis=1), rtol=1e-12)


def test_superquadric_converges_to_the_exact_cuboid_and_cylinder_limits():
    rng = np.random.default_rng(12)
    abc = np.array([0.4, 0.25, 0.3])
    center, rotation = rng.normal(size=3), random_rotation(rng)
    points = center + rng.uniform(-0.6, 0.6, size=(500, 3)) @ rotation.T
    cuboid = cuboid_inside_outside(points, center, rotation, abc)
    cylinder = cylinder_inside_outside(points, center, rotation, abc)
    previous_cuboid = previous_cylinder = np.inf
    for e in (0.5, 0.2, 0.1, 0.05, 0.02, 0.01):
        # F^(e1/2) is a p-norm (p = 2/e) of the axis ratios, so between the max-norm limit
        # and 3^(e/2) (cuboid: three terms) or 2^(e/2) (cylinder: two) times it.
        radial = superquadric_inside_outside(points, center, rotation, abc, e, e) ** (e / 2)
        assert np.all(radial >= cuboid * (1 - 1e-12))
        assert np.all(radial <= cuboid * 3 ** (e / 2) * (1 + 1e-12))
        error = np.max(np.abs(radial - cuboid))
        assert error < previous_cuboid
        previous_cuboid = error
        radial = superquadric_inside_outside(points, center, rotation, abc, e, 1.0) ** (e / 2)
        assert np.all(radial >= cylinder * (1 - 1e-12))
        assert np.all(radial <= cylinder * 2 ** (e / 2) * (1 + 1e-12))
        error = np.max(np.abs(radial - cylinder))
        assert error < previous_cylinder
        previous_cylinder = error
    assert previous_cuboid < 0.01 * cuboid.max() and previous_cylinder < 0.01 * cylinder.max()
    # and the superquadric lies inside its limit solid: F < 1 implies limit < 1
    for e in (0.3, 0.05):
        inside = superquadric_inside_outside(points, center, rotation, abc, e, e) < 1
        assert inside.any() and np.all(cuboid[inside] < 1)


def test_exact_limits_are_one_on_their_surfaces():
    rng = np.random.default_rng(13)
    center, rotation = rng.normal(size=3), random_rotation(rng)
    abc = np.array([0.4, 0.25, 0.3])
    box_points, _ = box_surface_samples(center, rotation, abc, 9)
    np.testing.assert_allclose(cuboid_inside_outside(box_points, center, rotation, abc), 1.0)
    cyl_points, _ = cylinder_surface_samples(center, np.eye(3), 1.0, 1.0, 16, 5, 4)
    # an elliptic cylinder: stretch the unit one by (a, b, c)
    cyl_points = center + ((cyl_points - center) * abc) @ rotation.T
    np.testing.assert_allclose(cylinder_inside_outside(cyl_points, center, rotation, abc), 1.0)
    # the limits match the distance functions' inside tests
    points = center + rng.uniform(-0.6, 0.6, size=(300, 3)) @ rotation.T
    inside_box = np.array([point_box(p, center, rotation, abc)[0] < 0 for p in points])
    assert np.array_equal(cuboid_inside_outside(points, center, rotation, abc) < 1, inside_box)
    round_abc = np.array([0.3, 0.3, 0.4])
    inside_cyl = np.array([point_cylinder(p, center, rotation, 0.3, 0.4)[0] < 0 for p in points])
    assert np.array_equal(cylinder_inside_outside(points, center, rotation, round_abc) < 1,
                          inside_cyl)


def test_superquadric_survives_tiny_exponents():
    abc = np.ones(3)
    points = np.array([[0.0, 0, 0], [0.5, 0.5, 0.5], [0.999, 0, 0], [2.0, 0, 0], [0, 0, 1.0]])
    value = superquadric_inside_outside(points, np.zeros(3), np.eye(3), abc, 1e-4, 1e-4)
    assert value[0] == 0.0 and value[1] == 0.0
    assert value[2] == pytest.approx(0.999 ** 20000, rel=1e-9)   # about 2e-9, not flushed to 0
    assert value[3] == np.inf and value[4] == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------
# PrimitiveSet, Clearances and the batched query
# --------------------------------------------------------------------------------------------

def random_primitive_set(rng, n_capsules, n_boxes):
    a = rng.uniform(-0.6, 0.6, size=(n_capsules, 3))
    b = a + rng.normal(scale=0.3, size=(n_capsules, 3))
    b[::3] = a[::3]                                   # every third capsule a sphere
    return PrimitiveSet(
        capsule_a=a, capsule_b=b, capsule_radius=rng.uniform(0.0, 0.2, n_capsules),
        box_center=rng.uniform(-0.6, 0.6, size=(n_boxes, 3)),
        box_rotation=np.array([random_rotation(rng) for _ in range(n_boxes)]).reshape(
            n_boxes, 3, 3),
        box_half_extents=rng.uniform(0.02, 0.3, size=(n_boxes, 3)),
        obstacle_id=rng.integers(0, 4, n_capsules + n_boxes))


def scalar_reference(seg_start, seg_end, seg_radius, primitives):
    """Return the batched query written as a per-pair loop over the public scalar functions."""
    n_seg, n_prim, nc = len(seg_start), len(primitives), primitives.n_capsules
    out = (np.empty((n_seg, n_prim)), np.empty((n_seg, n_prim, 3)),
           np.empty((n_seg, n_prim, 3)), np.empty((n_seg, n_prim, 3)))
    for i in range(n_seg):
        for j in range(n_prim):
            if j < nc:
                d, x, y, n = segment_capsule(seg_start[i], seg_end[i], primitives.capsule_a[j],
                                             primitives.capsule_b[j],
                                             primitives.capsule_radius[j], return_normal=True)
            else:
                k = j - nc
                d, x, y, n = segment_box(seg_start[i], seg_end[i], primitives.box_center[k],
                                         primitives.box_rotation[k],
                                         primitives.box_half_extents[k], return_normal=True)
            out[0][i, j] = d - seg_radius[i]
            out[1][i, j], out[2][i, j], out[3][i, j] = x, y, n
    return out


@pytest.mark.parametrize('seed, n_segments, n_capsules, n_boxes',
                         [(20, 4, 6, 4), (21, 7, 10, 0), (22, 3, 0, 9), (23, 1, 1, 1),
                          (24, 6, 12, 12)])
def test_batched_query_equals_scalar_functions_pair_by_pair(seed, n_segments, n_capsules,
                                                            n_boxes):
    rng = np.random.default_rng(seed)
    primitives = random_primitive_set(rng, n_capsules, n_boxes)
    seg_start = rng.uniform(-0.6, 0.6, size=(n_segments, 3))
    seg_end = seg_start + rng.normal(scale=0.4, size=(n_segments, 3))
    seg_end[-1] = seg_start[-1]                      # a zero-length robot segment (merged joints)
    seg_radius = rng.uniform(0.0, 0.1, n_segments)
    result = segments_vs_primitives(seg_start, seg_end, seg_radius, primitives)
    assert isinstance(result, Clearances)
    want = scalar_reference(seg_start, seg_end, seg_radius, primitives)
    np.testing.assert_allclose(result.clearance, want[0], atol=1e-12)
    np.testing.assert_allclose(result.robot_point, want[1], atol=1e-12)
    np.testing.assert_allclose(result.obstacle_point, want[2], atol=1e-12)
    np.testing.assert_allclose(result.normal, want[3], atol=1e-9)
    np.testing.assert_array_equal(result.obstacle_id, primitives.obstacle_id)
    # contract of the fields: unit normals; outside, normal = (robot - obstacle) / distance
    np.testing.assert_allclose(np.linalg.norm(result.normal, axis=2), 1.0, atol=1e-12)
    axis_distance = result.clearance + seg_radius[:, None]
    outside = axis_distance > 1e-9
    gap = result.robot_point - result.obstacle_point
    np.testing.assert_allclose(gap[outside], axis_distance[outside][:, None]
                               * result.normal[outside], atol=1e-9)
    # minimum(): per segment, against a plain search of the scalar results
    values, index = result.minimum()
    np.testing.assert_allclose(values, want[0].min(axis=1), atol=1e-12)
    np.testing.assert_allclose(want[0][np.arange(n_segments), index], values, atol=1e-12)


def test_batched_query_resolves_symmetric_ties_like_the_scalar_functions():
    """
    Check that the batched query resolves symmetric ties like the scalar functions.

    Axis-aligned scenes are full of ties (equally near faces, parallel overlaps, segments
    through a center or along an axis): both implementations must pick the same witnesses.
    """
    quarter_turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    primitives = PrimitiveSet(
        capsule_a=[[0, 0, 0], [0.5, 0, 0.5], [-0.3, 0.4, 0.5]],
        capsule_b=[[0, 0, 1], [0.5, 0, 0.5], [0.3, 0.4, 0.5]],
        capsule_radius=[0.1, 0.2, 0.05],
        box_center=[[0, 0, 0.5], [0.5, 0.5, 0.5], [-0.5, 0, 0.5]],
        box_rotation=[np.eye(3), np.eye(3), quarter_turn],
        box_half_extents=[[0.2, 0.2, 0.2], [0.1, 0.3, 0.2], [0.1, 0.2, 0.3]])
    seg_start = np.array([[0, 0, -0.5], [0.5, 0, -0.5], [-1, 0, 0.5], [0.3, 0, 0.2],
                          [0, 0, 0.5], [-0.6, 0.4, 0.5], [-0.5, -1, 0.5]])
    seg_end = np.array([[0, 0, 1.5], [0.5, 0, 1.5], [1, 0, 0.5], [0.3, 0, 0.8],
                        [0, 0, 0.5], [0.6, 0.4, 0.5], [-0.5, 1, 0.5]])
    seg_radius = np.full(7, 0.05)
    result = segments_vs_primitives(seg_start, seg_end, seg_radius, primitives)
    want = scalar_reference(seg_start, seg_end, seg_radius, primitives)
    for got, expected in zip((result.clearance, result.robot_point, result.obstacle_point,
                              result.normal), want):
        np.testing.assert_allclose(got, expected, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(result.normal, axis=2), 1.0, atol=1e-12)
    # closed forms: through the cube's center its depth is 0.2; along the vertical capsule's
    # axis its radius; through the sphere's center its radius
    assert result.clearance[0, 3] == pytest.approx(-0.25)
    assert result.clearance[2, 3] == pytest.approx(-0.25)
    assert result.clearance[4, 3] == pytest.approx(-0.25)
    assert np.max(np.abs(result.normal[4, 3])) == pytest.approx(1.0)   # a face normal
    assert result.clearance[0, 0] == pytest.approx(-0.15)
    assert result.clearance[1, 1] == pytest.approx(-0.25)
    assert result.clearance[3, 0] == pytest.approx(0.15)               # parallel, beside
    assert result.clearance[5, 2] == pytest.approx(-0.1)               # collinear, inside
    assert result.clearance[6, 5] == pytest.approx(-0.15)              # through the turned box


def test_batched_query_against_sampling_for_overlap_sign():
    """A robot capsule overlaps a primitive exactly when the clearance is negative."""
    rng = np.random.default_rng(25)
    primitives = random_primitive_set(rng, 5, 5)
    seg_start = rng.uniform(-0.6, 0.6, size=(6, 3))
    # each segment through the middle of one primitive, so that overlaps occur
    middles = np.concatenate([0.5 * (primitives.capsule_a + primitives.capsule_b),
                              primitives.box_center])
    seg_end = 2 * middles[[0, 3, 5, 8, 2, 9]] - seg_start
    seg_radius = np.zeros(6)               # axis only, so sampling the axis decides overlap
    result = segments_vs_primitives(seg_start, seg_end, seg_radius, primitives)
    n_overlapping = 0
    for i in range(6):
        samples, cover = segment_samples(seg_start[i], seg_end[i], 4001)
        for j in range(5):
            axis, axis_cover = segment_samples(primitives.capsule_a[j], primitives.capsule_b[j],
                                               401)
            inside = distances_to_set(samples, axis) < primitives.capsule_radius[j]
            if inside.any():
                assert result.clearance[i, j] < 0
            if result.clearance[i, j] < -(cover + axis_cover):
                assert inside.any()
            n_overlapping += inside.any()
            k = 5 + j
            inside = strictly_inside_box(samples, primitives.box_center[j],
                                         primitives.box_rotation[j],
                                         primitives.box_half_extents[j])
            if inside.any():
                assert result.clearance[i, k] < 0
            if result.clearance[i, k] < -cover:
                assert inside.any()
            n_overlapping += inside.any()
    assert n_overlapping >= 6


def test_empty_primitive_set_and_minimum():
    empty = PrimitiveSet.empty()
    assert len(empty) == 0 and empty.n_capsules == 0 and empty.n_boxes == 0
    result = segments_vs_primitives(np.zeros((3, 3)), np.ones((3, 3)), np.full(3, 0.1), empty)
    assert result.clearance.shape == (3, 0) and result.normal.shape == (3, 0, 3)
    values, index = result.minimum()
    assert np.all(values == np.inf) and np.all(index == -1)
    no_segments = segments_vs_primitives(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                                         random_primitive_set(np.random.default_rng(0), 2, 2))
    assert no_segments.clearance.shape == (0, 4)


def test_primitive_set_is_frozen_and_read_only():
    primitives = random_primitive_set(np.random.default_rng(26), 2, 2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        primitives.capsule_radius = np.ones(2)
    with pytest.raises(ValueError, match='read-only'):
        primitives.capsule_a[0, 0] = 1.0
    defaults = PrimitiveSet(capsule_a=np.zeros((2, 3)), capsule_b=np.ones((2, 3)),
                            capsule_radius=[0.1, 0.2])
    np.testing.assert_array_equal(defaults.obstacle_id, [0, 1])
    assert defaults.box_rotation.shape == (0, 3, 3)


def test_one_compiled_kernel_serves_every_input_form():
    """
    Check that one compiled kernel serves every input form.

    Lists, read-only, strided and float32 segment arrays all reach the kernel as the one
    array type it was compiled for (no second JIT compile inside a control loop).
    """
    from mvee_avoidance.core.geometry import _distance_kernels as _geometry_kernels
    rng = np.random.default_rng(27)
    primitives = random_primitive_set(rng, 3, 3)
    start, end = rng.normal(size=(2, 4, 3))
    radius = np.full(4, 0.05)
    want = segments_vs_primitives(start, end, radius, primitives).clearance
    # other callers in this process (the controller) may have compiled their own specialisation
    # already; what matters is that none of these input forms adds one
    compiled = len(_geometry_kernels.segments_vs_primitives_kernel.signatures)
    read_only = start.copy()
    read_only.flags.writeable = False
    strided = np.zeros((4, 6))
    strided[:, ::2] = end
    for args in ((start.tolist(), end, radius), (read_only, end, radius),
                 (start, strided[:, ::2], radius), (start, end, radius.astype(np.float32))):
        got = segments_vs_primitives(*args, primitives).clearance
        np.testing.assert_allclose(got, want, atol=1e-7)
    assert len(_geometry_kernels.segments_vs_primitives_kernel.signatures) == compiled


def test_kernel_constants_match_reference():
    from mvee_avoidance.core.geometry import _distance_kernels as _geometry_kernels
    assert _geometry_kernels.TINY_LENGTH == geometry.TINY_LENGTH
    assert _geometry_kernels.PARALLEL_SIN_SQUARED == geometry.PARALLEL_SIN_SQUARED
    assert _geometry_kernels.TIE_TOLERANCE == geometry.TIE_TOLERANCE


def test_importing_geometry_does_not_import_numba():
    code = ('import sys, mvee_avoidance.core.geometry as g; '
            'sys.exit(1 if "numba" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------

EYE = np.eye(3)
SHEARED = np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]])
REFLECTION = np.diag([1.0, 1.0, -1.0])
ORIGIN, X, Z, ONES = (0, 0, 0), (1, 0, 0), (0, 0, 1), (1, 1, 1)
NAN, INF = np.nan, np.inf
POINTS = np.zeros((2, 3))


@pytest.mark.parametrize('call, message', [
    (lambda: segment_segment((0, 0), X, Z, ONES), r'p1 must have shape \(3,\)'),
    (lambda: segment_segment(ORIGIN, (1, 0, NAN), Z, ONES), 'q1 must be finite'),
    (lambda: segment_segment(ORIGIN, X, 'abc', ONES), 'p2 must be a numeric'),
    (lambda: point_box(ORIGIN, ORIGIN, SHEARED, ONES), 'rotation must be orthonormal'),
    (lambda: point_box(ORIGIN, ORIGIN, REFLECTION, ONES), 'proper rotation'),
    (lambda: point_box(ORIGIN, ORIGIN, np.eye(2), ONES), r'rotation must have shape \(3, 3\)'),
    (lambda: point_box(ORIGIN, ORIGIN, EYE, (1, -1, 1)), 'half_extents must be >= 0'),
    (lambda: point_box((0, 0, INF), ORIGIN, EYE, ONES), 'p must be finite'),
    (lambda: segment_box(ORIGIN, (1, 1), ORIGIN, EYE, ONES), 'q must have shape'),
    (lambda: segment_box(ORIGIN, ONES, ORIGIN, SHEARED, ONES), 'orthonormal'),
    (lambda: point_capsule(ORIGIN, ORIGIN, Z, -0.1), 'radius must be >= 0'),
    (lambda: point_capsule(ORIGIN, ORIGIN, Z, NAN), 'radius must be finite'),
    (lambda: point_capsule(ORIGIN, ORIGIN, Z, [0.1, 0.2]), 'radius must have shape'),
    (lambda: segment_capsule(ORIGIN, X, ORIGIN, (0, NAN, 1), 0.1), 'b must be finite'),
    (lambda: point_cylinder(ORIGIN, ORIGIN, SHEARED, 0.1, 1.0), 'orthonormal'),
    (lambda: point_cylinder(ORIGIN, ORIGIN, EYE, 0.1, -1.0), 'half_length must be >= 0'),
    (lambda: superquadric_inside_outside(np.zeros(3), ORIGIN, EYE, ONES, 1, 1),
     r'points must have shape \(N, 3\)'),
    (lambda: superquadric_inside_outside(POINTS, ORIGIN, EYE, ONES, 0, 1), 'e1 must be > 0'),
    (lambda: superquadric_inside_outside(POINTS, ORIGIN, EYE, ONES, 1, NAN), 'e2 must be finite'),
    (lambda: cuboid_inside_outside(POINTS, ORIGIN, EYE, (1, 0, 1)), 'abc .* must be > 0'),
    (lambda: cylinder_inside_outside(POINTS, ORIGIN, SHEARED, ONES), 'orthonormal'),
])
def test_scalar_functions_reject_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def _primitive_kwargs():
    return dict(capsule_a=np.zeros((2, 3)), capsule_b=np.ones((2, 3)), capsule_radius=[0.1, 0.2],
                box_center=np.zeros((1, 3)), box_rotation=np.eye(3)[None],
                box_half_extents=np.ones((1, 3)), obstacle_id=[0, 0, 1])


@pytest.mark.parametrize('change, message', [
    (dict(capsule_b=np.ones((3, 3))), r'capsule_b must have shape \(2, 3\)'),
    (dict(capsule_a=np.zeros((2, 2))), r'capsule_a must have shape \(N, 3\)'),
    (dict(capsule_radius=[0.1, -0.2]), 'capsule_radius must be >= 0'),
    (dict(capsule_radius=[0.1, np.nan]), 'capsule_radius must be finite'),
    (dict(box_center=np.full((1, 3), np.inf)), 'box_center must be finite'),
    (dict(box_rotation=SHEARED[None]), 'box_rotation must be orthonormal'),
    (dict(box_rotation=REFLECTION[None]), 'box_rotation must be a proper rotation'),
    (dict(box_rotation=np.eye(3)), r'box_rotation must have shape \(1, 3, 3\)'),
    (dict(box_half_extents=-np.ones((1, 3))), 'box_half_extents must be >= 0'),
    (dict(obstacle_id=[0, 1]), r'obstacle_id must have shape \(3,\)'),
    (dict(obstacle_id=[0, 1.5, 2]), 'obstacle_id must hold integers'),
])
def test_primitive_set_rejects_bad_input(change, message):
    PrimitiveSet(**_primitive_kwargs())                      # the unchanged set is fine
    with pytest.raises(ValueError, match=message):
        PrimitiveSet(**{**_primitive_kwargs(), **change})


@pytest.mark.parametrize('args, message', [
    ((np.zeros((2, 2)), np.ones((2, 3)), np.ones(2)), r'seg_start must have shape \(N, 3\)'),
    ((np.zeros((2, 3)), np.ones((3, 3)), np.ones(2)), r'seg_end must have shape \(2, 3\)'),
    ((np.zeros((2, 3)), np.ones((2, 3)), np.ones(3)), r'seg_radius must have shape \(2,\)'),
    ((np.array([[0, 0, 0], [0, NAN, 0]]), np.ones((2, 3)), np.ones(2)),
     'seg_start must be finite'),
    ((np.zeros((2, 3)), np.full((2, 3), np.inf), np.ones(2)), 'seg_end must be finite'),
    ((np.zeros((2, 3)), np.ones((2, 3)), [0.1, np.nan]), 'seg_radius must be finite'),
    ((np.zeros((2, 3)), np.ones((2, 3)), [0.1, -0.1]), 'seg_radius must be >= 0'),
    (([[0, 0, 'x']], np.ones((1, 3)), np.ones(1)), 'seg_start must be a numeric'),
])
def test_batched_query_rejects_bad_input(args, message):
    primitives = PrimitiveSet(**_primitive_kwargs())
    with pytest.raises(ValueError, match=message):
        segments_vs_primitives(*args, primitives)


def test_batched_query_rejects_a_non_primitive_set():
    with pytest.raises(ValueError, match='primitives must be a PrimitiveSet'):
        segments_vs_primitives(np.zeros((1, 3)), np.ones((1, 3)), np.ones(1), {'capsules': []})
