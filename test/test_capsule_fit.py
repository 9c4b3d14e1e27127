"""
Capsules fitted to point sets and to a URDF's collision meshes.

Capsules fitted to point sets and to a URDF's collision meshes (core/geometry/capsule_fit.py,
kinematics).

References: brute force (every pair and triple of points for the enclosing circle, dense samples
along the axis for point-capsule distances), trimesh's own enclosing-cylinder optimiser and convex
hull, and pybullet's link frames for placing the KUKA iiwa's meshes.
"""
from __future__ import annotations

import itertools
import os

import numpy as np
import pybullet
import pybullet_data
import pytest
import trimesh

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.capsule_fit import (capsule_volume, fit_capsule,
                                                      point_segment_distances,
                                                      segment_radius, smallest_enclosing_circle)
from mvee_avoidance.core.geometry.kinematics import ArmModel, with_segment_radii

KUKA_PATH = os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'model.urdf')
MESHES = os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'meshes')


def sampled_distances(points, a, b, samples=4001):
    """
    Return the distance of each point to [a, b] from dense samples of the segment.

    Distance of each point to [a, b] from dense samples of the segment (over-estimates by at
    most half the sample spacing).
    """
    axis = a + np.linspace(0.0, 1.0, samples)[:, None] * (b - a)
    return np.array([np.linalg.norm(axis - point, axis=1).min() for point in points])


def brute_force_circle(points):
    """Smallest circle holding the points: the best of every pair's and every triple's circle."""
    best = np.inf
    candidates = []
    for p, q in itertools.combinations(points, 2):
        candidates.append((0.5 * (p + q), 0.5 * np.linalg.norm(p - q)))
    for p, q, r in itertools.combinations(points, 3):
        m = np.array([q - p, r - p])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        centre = np.linalg.solve(2.0 * m, [m[0] @ (q + p), m[1] @ (r + p)])
        candidates.append((centre, np.linalg.norm(p - centre)))
    for centre, radius in candidates:
        if radius < best and np.all(np.linalg.norm(points - centre, axis=1) <= radius + 1e-9):
            best = radius
    return best


def link_vertices(k):
    return np.asarray(trimesh.load(os.path.join(MESHES, f'link_{k}.stl'), force='mesh').vertices)


@pytest.fixture(scope='module')
def kuka():
    return ArmModel.from_urdf(KUKA_PATH)


# --------------------------------------------------------------------------- point sets
def test_smallest_enclosing_circle_matches_brute_force():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 12, 25):
        for _ in range(4):
            points = rng.normal(size=(n, 2)) * rng.uniform(0.1, 2.0, 2)
            centre, radius = smallest_enclosing_circle(points)
            assert np.all(np.linalg.norm(points - centre, axis=1) <= radius + 1e-9)
            expected = 0.0 if n == 1 else brute_force_circle(points)
            assert radius == pytest.approx(expected, abs=1e-9)


def test_segment_radius_is_the_farthest_point_from_the_segment():
    rng = np.random.default_rng(4)
    for _ in range(20):
        points = rng.normal(size=(200, 3)) * 0.2
        a, b = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2
        distances = point_segment_distances(points, a, b)
        sampled = sampled_distances(points, a, b)
        spacing = np.linalg.norm(b - a) / 4000
        assert np.all(sampled >= distances - 1e-12) and np.all(sampled <= distances + spacing)
        assert segment_radius(points, a, b) == pytest.approx(sampled.max(), abs=spacing)
    # a zero-length segment is a sphere
    assert segment_radius([[0.0, 0.3, 0.4]], np.zeros(3), np.zeros(3)) == pytest.approx(0.5)


def test_fit_capsule_encloses_the_points_and_is_tight_on_shapes_with_a_known_capsule():
    rng = np.random.default_rng(5)
    # points filling a known capsule (a random segment, radius 0.07): the fit is never larger
    # than that capsule by volume and holds every point
    for _ in range(10):
        a, b = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2
        t = rng.uniform(0, 1, 3000)
        direction = rng.normal(size=(3000, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        points = a + t[:, None] * (b - a) + direction * 0.07 * rng.uniform(0, 1,
                                                                           (3000, 1)) ** (1 / 3)
        fa, fb, radius = fit_capsule(points)
        assert np.all(sampled_distances(points, fa, fb) <= radius + np.linalg.norm(fb - fa) / 4000
                      + 1e-12)
        assert capsule_volume(fa, fb, radius) <= capsule_volume(a, b, 0.07) * 1.05
        assert radius <= 0.07 * 1.05      # the principal axis is the true one only up to sampling
    # a flat disc of radius 0.1: a sphere-like capsule of radius 0.1
    angle = rng.uniform(0, 2 * np.pi, 500)
    disc = np.column_stack([0.1 * np.cos(angle), 0.1 * np.sin(angle), np.zeros(500)])
    _, _, radius = fit_capsule(disc)
    assert radius == pytest.approx(0.1, abs=1e-9)


@pytest.mark.parametrize('k', range(8))
def test_fitted_capsules_of_the_iiwa_meshes_hold_every_vertex_and_are_near_the_least_possible(k):
    vertices = link_vertices(k)
    a, b, radius = fit_capsule(vertices)
    length = np.linalg.norm(b - a)
    assert np.all(sampled_distances(vertices, a, b) <= radius + length / 4000 + 1e-12)
    # a cylinder of radius R holding the points is held by the capsule of radius R on its axis,
    # so an enclosing capsule that thin exists: the fit is no fatter than trimesh's cylinder
    cylinder = trimesh.bounds.minimum_cylinder(trimesh.Trimesh(vertices))['radius']
    assert radius <= 1.02 * cylinder, (radius, cylinder)
    # it holds the convex hull, and is not grossly larger by volume
    hull = trimesh.Trimesh(vertices).convex_hull.volume
    assert hull <= capsule_volume(a, b, radius) <= 3.0 * hull, (capsule_volume(a, b, radius), hull)


def test_bad_points_raise():
    with pytest.raises(ValueError, match=r'points must have shape \(N, 3\)'):
        fit_capsule(np.zeros((0, 3)))
    with pytest.raises(ValueError, match='points must be finite'):
        segment_radius([[0.0, np.nan, 0.0]], np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match=r'points2d must have shape'):
        smallest_enclosing_circle(np.zeros((3, 3)))
    with pytest.raises(ValueError, match='non-zero'):
        fit_capsule(np.ones((4, 3)), directions=[[0.0, 0.0, 0.0]])


# --------------------------------------------------------------------------- the iiwa's model
def test_iiwa_segments_enclose_their_link_meshes_placed_by_pybullet(kuka):
    assert len(kuka.joint_names) == 7 and kuka.n_segments == 7
    assert kuka.radius_sources == ('mesh',) * 7 and kuka.unread_meshes == ()
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(KUKA_PATH, useFixedBase=True, physicsClientId=client)
        rng = np.random.default_rng(6)
        meshes = {k: link_vertices(k) for k in range(1, 8)}
        for _ in range(5):
            q = kuka.random_configuration(rng)
            for j, value in enumerate(q):
                pybullet.resetJointState(body, j, float(value), physicsClientId=client)
            skeleton = kuka.skeleton(q)
            for s in range(7):
                # segment s is rigid in link s + 1 (the iiwa has no coincident joint origins)
                state = pybullet.getLinkState(body, s, computeForwardKinematics=True,
                                              physicsClientId=client)
                rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                world = meshes[s + 1] @ rotation.T + np.array(state[4])
                distances = sampled_distances(world, skeleton.start[s], skeleton.end[s])
                spacing = np.linalg.norm(skeleton.end[s] - skeleton.start[s]) / 4000
                # pybullet's link frames are single precision (about 1e-7 m)
                assert distances.max() <= kuka.segment_radii[s] + spacing + 1e-6
                # tight: the farthest vertex lies on the capsule (the radius is not padded)
                assert distances.max() >= kuka.segment_radii[s] - 1e-6
    finally:
        pybullet.disconnect(physicsClientId=client)
    # the mesh base (link 0) is bounded by a fitted capsule for the self-filter
    base = kuka.base_capsules
    assert base.skipped == () and len(base.radius) == 1
    assert np.all(sampled_distances(link_vertices(0), base.start[0], base.end[0]) <= base.radius[0]
                  + 1e-4)


def test_radius_overrides_replace_only_the_given_segments(kuka):
    fitted = kuka.segment_radii
    override = ArmModel.from_urdf(KUKA_PATH, radii=[0, 0.09, None, 0, 0, 0, 0.2])
    expected = fitted.copy()
    expected[1], expected[6] = 0.09, 0.2
    np.testing.assert_array_equal(override.segment_radii, expected)
    assert override.radius_sources[1] == 'override' and override.radius_sources[0] == 'mesh'
    np.testing.assert_array_equal(
        with_segment_radii(kuka, [0, 0.09, 0, 0, 0, 0, 0.2]).segment_radii, expected)
    assert with_segment_radii(kuka, []) is kuka
    np.testing.assert_array_equal(
        ArmModel.from_urdf(KUKA_PATH, radii={'lbr_iiwa_link_3': 0.1}).segment_radii[2], 0.1)
    with pytest.raises(ValueError, match=r'radii must have shape \(7,\)'):
        with_segment_radii(kuka, [0.1, 0.1])
    with pytest.raises(ValueError, match=r'radii\[3\] must be a positive finite number'):
        with_segment_radii(kuka, [0, 0, 0, -0.1, 0, 0, 0])
    # without mesh fitting the old behaviour: the default radius, the base mesh skipped
    plain = ArmModel.from_urdf(KUKA_PATH, fit_meshes=False, default_radius=0.08)
    np.testing.assert_array_equal(plain.segment_radii, np.full(7, 0.08))
    assert plain.radius_sources == ('default',) * 7 \
        and plain.base_capsules.skipped == ('lbr_iiwa_link_0',)
    # the package arm's capsules come from its primitives, untouched
    arm = ArmModel.from_urdf(default_urdf_path())
    np.testing.assert_array_equal(arm.segment_radii, [0.07, 0.06, 0.05, 0.045])
    assert arm.radius_sources == ('primitives',) * 4
