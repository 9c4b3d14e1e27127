"""
core/perception/skeleton and core/perception/primitives.

graph, spurs, branch ends, Douglas-Peucker, 3-D lift, capsules, their merging and the bounding box,
each against an independent reference (the plain-numpy reference kept beside every numba kernel,
brute force, closed forms).
"""
import cv2
import numpy as np
import pytest
from scipy import ndimage

from mvee_avoidance.testing.scenes import distance_to_capsules, render_capsules
from mvee_avoidance.core.perception import (_primitives_kernels, _skeleton_kernels, primitives,
                                            skeleton)
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry import cuboid_inside_outside
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.perception.primitives import (assemble_primitives, bounding_box,
                                                       capsule_links,
                                                       capsule_spans, chain_capsules,
                                                       drop_contained_capsules,
                                                       merge_capsules, skeleton_capsules,
                                                       sphere_summary, split_spans_by_radius)
from mvee_avoidance.core.perception.skeleton import (douglas_peucker, extend_branch_ends,
                                                     lift_pixels,
                                                     lift_skeleton, prune_spurs, skeleton_chains,
                                                     skeleton_graph, window_median_depth)
from mvee_avoidance.core.perception.thinning import zhang_suen

KINECT = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
EIGHT = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def neighbour_count(image):
    """Brute-force 8-neighbour count of every pixel (reference)."""
    padded = np.pad(image.astype(int), 1)
    h, w = image.shape
    return sum(padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] for dr, dc in EIGHT) * image


def check_graph_consistency(skeleton, graph):
    """Independent checks of a skeleton graph against the pixels it came from."""
    pixels = {tuple(p) for p in np.argwhere(skeleton)}
    covered = set()
    for chain in graph.branches:
        covered |= {tuple(p) for p in chain}
        steps = np.abs(np.diff(chain, axis=0))
        assert np.all(steps.max(axis=1) == 1), 'consecutive chain pixels must be 8-neighbours'
    count = neighbour_count(skeleton)
    junction = {tuple(p) for p in np.argwhere(count >= 3)}
    for p in covered - pixels:      # a join across a junction cluster may step beside it
        assert any((p[0] + dr, p[1] + dc) in junction for dr, dc in EIGHT)
    near_junction = ndimage.binary_dilation(count >= 3, structure=np.ones((7, 7)))
    assert all(near_junction[p] for p in pixels - covered), \
        'only junction pixels and the tiny loops dropped next to them may lie on no branch'
    ends = {tuple(p) for p in np.argwhere(count == 1)}
    chain_ends = {tuple(chain[0]) for chain in graph.branches} | {tuple(chain[-1])
                                                                  for chain in graph.branches}
    assert ends <= chain_ends, 'every one-neighbour pixel must end a branch'
    # a junction cluster left with one branch (its tiny loop dropped) ends a branch too
    assert graph.endpoints >= len(ends)


def shape(name):
    image = np.zeros((120, 160), np.uint8)
    if name == 'bar':
        image[50:66, 20:140] = 1
    elif name == 'T':
        image[20:36, 20:140] = 1
        image[36:110, 72:88] = 1
    elif name == 'X':
        image[52:68, 10:150] = 1
        image[5:115, 72:88] = 1
    elif name == 'ring':
        cv2.circle(image, (80, 60), 40, 1, 12)
    return image.astype(bool)


@pytest.mark.parametrize('name, branches, endpoints, junctions, rings', [
    ('bar', 1, 2, 0, 0), ('T', 3, 3, 1, 0), ('X', 4, 4, 1, 0), ('ring', 1, 0, 0, 1)])
def test_skeleton_graph_of_known_shapes(name, branches, endpoints, junctions, rings):
    skeleton = zhang_suen(shape(name))
    graph = skeleton_graph(skeleton)
    assert len(graph.branches) == branches
    assert graph.endpoints == endpoints
    assert graph.junctions == junctions
    assert graph.rings == rings
    check_graph_consistency(skeleton, graph)
    if name == 'ring':
        assert np.array_equal(graph.branches[0][0], graph.branches[0][-1]), 'a ring is closed'


def test_skeleton_graph_consistent_on_random_blobs():
    rng = np.random.default_rng(3)
    for _ in range(6):
        blob = ndimage.gaussian_filter(rng.random((90, 120)), 5) > 0.5
        skeleton = zhang_suen(blob)
        graph = skeleton_graph(skeleton)
        check_graph_consistency(skeleton, graph)
        # Junction count: clusters of >= 3-neighbour pixels (scipy labelling) that still join
        # >= 3 branches; never more than the clusters.
        clusters = ndimage.label(neighbour_count(skeleton) >= 3, structure=np.ones((3, 3)))[1]
        assert graph.junctions <= clusters
        assert graph.branch_lengths().shape == (len(graph.branches),)


def test_skeleton_graph_isolated_pixel_and_rejects_bad_input():
    image = np.zeros((5, 5), bool)
    image[2, 2] = True
    graph = skeleton_graph(image)
    assert len(graph.branches) == 1 and graph.branches[0].tolist() == [[2, 2]]
    assert graph.endpoints == 0 and graph.junctions == 0
    with pytest.raises(ValueError, match='2-D'):
        skeleton_graph(np.zeros((2, 3, 4)))


def test_prune_spurs_removes_bump_keeps_limb():
    bumpy = shape('bar').astype(np.uint8)
    bumpy[44:50, 78:84] = 1                         # a small bump on the bar's side
    skeleton = zhang_suen(bumpy)
    graph = skeleton_graph(skeleton)
    assert graph.junctions >= 1, 'the bump must give the skeleton a spur'
    width = cv2.distanceTransform(bumpy, cv2.DIST_L2, 5)
    pruned = prune_spurs(graph, width, 1.5)
    assert len(pruned.branches) == 1 and pruned.endpoints == 2 and pruned.junctions == 0
    assert pruned.branch_lengths()[0] > 100
    tee = shape('T').astype(np.uint8)
    graph = skeleton_graph(zhang_suen(tee))
    kept = prune_spurs(graph, cv2.distanceTransform(tee, cv2.DIST_L2, 5), 1.5)
    assert len(kept.branches) == 3 and kept.junctions == 1, 'a long side branch is not a spur'
    assert prune_spurs(graph, cv2.distanceTransform(tee, cv2.DIST_L2, 5), 0.0) is graph


def test_prune_spurs_never_removes_the_whole_skeleton():
    star = np.zeros((60, 60), np.uint8)
    cv2.circle(star, (30, 30), 12, 1, -1)
    star[28:33, 10:50] = 1
    star[10:50, 28:33] = 1
    graph = skeleton_graph(zhang_suen(star))
    pruned = prune_spurs(graph, cv2.distanceTransform(star, cv2.DIST_L2, 5), 100.0)
    assert len(pruned.branches) >= 1 and pruned.chain_pixels.shape[0] > 0


def reference_douglas_peucker(points, tolerance, first=0, last=None):
    """Straightforward recursive Douglas-Peucker (the textbook definition)."""
    last = len(points) - 1 if last is None else last
    if last - first < 2:
        return {first, last}
    a, b = points[first], points[last]
    d = b - a
    best, best_distance = None, tolerance
    for i in range(first + 1, last):
        t = 0.0 if d @ d == 0 else min(max((points[i] - a) @ d / (d @ d), 0.0), 1.0)
        distance = np.linalg.norm(points[i] - a - t * d)
        if distance > best_distance:
            best, best_distance = i, distance
    if best is None:
        return {first, last}
    return reference_douglas_peucker(points, tolerance, first, best) | \
        reference_douglas_peucker(points, tolerance, best, last)


def point_polyline_distance(point, vertices):
    best = np.inf
    for a, b in zip(vertices[:-1], vertices[1:]):
        d = b - a
        t = 0.0 if d @ d == 0 else min(max((point - a) @ d / (d @ d), 0.0), 1.0)
        best = min(best, np.linalg.norm(point - a - t * d))
    return best


@pytest.mark.parametrize('dim', [2, 3])
def test_douglas_peucker_matches_reference(dim):
    rng = np.random.default_rng(10 + dim)
    for _ in range(30):
        n = int(rng.integers(2, 80))
        points = np.cumsum(rng.normal(size=(n, dim)), axis=0)
        tolerance = float(rng.uniform(0.2, 3.0))
        kept = douglas_peucker(points, tolerance)
        assert kept.tolist() == sorted(reference_douglas_peucker(points, tolerance))
        for point in points:                            # every point within tolerance
            assert point_polyline_distance(point, points[kept]) <= tolerance + 1e-9


def test_douglas_peucker_several_chains_and_bad_input():
    rng = np.random.default_rng(4)
    chains = [np.cumsum(rng.normal(size=(n, 2)), axis=0) for n in (5, 1, 30, 2)]
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in chains])])
    kept = douglas_peucker(np.concatenate(chains), 1.0, offsets)
    expected = sorted(int(o) + i for o, c in zip(offsets, chains)
                      for i in reference_douglas_peucker(c, 1.0))
    assert kept.tolist() == expected
    closed = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], float)
    assert douglas_peucker(closed, 0.5).tolist() == sorted(reference_douglas_peucker(closed, 0.5))
    with pytest.raises(ValueError, match='tolerance'):
        douglas_peucker(closed, -1.0)
    with pytest.raises(ValueError, match='shape'):
        douglas_peucker(np.zeros((0, 2)), 1.0)
    with pytest.raises(ValueError, match='offsets'):
        douglas_peucker(closed, 1.0, [0, 3])


def capsule_pipeline(capsules, **overrides):
    values = dict(background_frames=0, workspace_min=[-5, -5, 0.1], workspace_max=[5, 5, 6],
                  radius_inflation=0.0)
    values.update(overrides)
    return PerceptionPipeline(KINECT, CameraExtrinsics.identity(),
                              PerceptionParameters.from_dict(values))


def axis_and_radius_errors(model, a, b, radius):
    """Distance of each lifted point from the true axis and radius error, middle 70 % only."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    e = (b - a) / np.linalg.norm(b - a)
    s = (model.skeleton_points - a) @ e
    length = np.linalg.norm(b - a)
    middle = (s > 0.15 * length) & (s < 0.85 * length)
    off_axis = np.linalg.norm(model.skeleton_points - a - np.outer(s, e), axis=1)
    return off_axis[middle], model.skeleton_radii[middle] - radius


@pytest.mark.parametrize('a, b, radius', [
    ((-0.4, 0.0, 2.0), (0.4, 0.05, 2.1), 0.08),       # across the view
    ((0.0, -0.5, 3.0), (0.1, 0.5, 3.0), 0.05)])       # thin and far
def test_lift_recovers_axis_and_radius_of_rendered_capsule(a, b, radius):
    depth, _ = render_capsules(KINECT, CameraExtrinsics.identity(), [(a, b, radius)])
    result = capsule_pipeline(None).process(depth, 0.0)
    assert len(result.obstacles) == 1
    off_axis, radius_error = axis_and_radius_errors(result.obstacles[0], a, b, radius)
    assert off_axis.size > 50
    assert np.median(off_axis) < 0.004 and off_axis.max() < 0.008
    assert abs(np.median(radius_error)) < 0.003 and np.abs(radius_error).max() < 0.006
    # The branch ends are moved onto the capsule's end centres (extend_branch_ends).
    ends = np.concatenate([result.primitives.capsule_a, result.primitives.capsule_b])
    for end in (a, b):
        assert np.min(np.linalg.norm(ends - np.asarray(end), axis=1)) < 0.012


def test_paper_radius_is_short_and_oblique_axis_is_better_for_tilted_capsule():
    a, b, radius = (-0.3, -0.4, 1.5), (0.2, 0.5, 1.8), 0.12     # reaching towards the camera
    depth, _ = render_capsules(KINECT, CameraExtrinsics.identity(), [(a, b, radius)])
    errors = {}
    for radius_model in ('silhouette', 'paper'):
        for axis_model in ('depth', 'oblique'):
            result = capsule_pipeline(None, radius_model=radius_model,
                                      axis_model=axis_model).process(depth, 0.0)
            errors[radius_model, axis_model] = axis_and_radius_errors(result.obstacles[0], a, b,
                                                                      radius)
    # The paper's r = w d / f is short by about r * w / f (1 cm here); the silhouette form is not.
    assert np.median(errors['paper', 'depth'][1]) < -0.007
    assert abs(np.median(errors['silhouette', 'depth'][1])) < 0.004
    # Axis r / sin(beta) behind the surface along the ray: nearer the truth than d_s + r.
    assert np.median(errors['silhouette', 'oblique'][0]) < 0.6 * np.median(
        errors['silhouette', 'depth'][0])
    assert np.median(errors['silhouette', 'oblique'][0]) < 0.005


def test_window_median_and_lift_formulas():
    depth = np.full((9, 9), np.nan, np.float32)
    depth[2:7, 2:7] = np.arange(25, dtype=np.float32).reshape(5, 5) + 1.0
    d_s = window_median_depth(depth, [4, 0, 1], [4, 0, 1], window=2)
    assert d_s[0] == pytest.approx(np.median(np.arange(25) + 1.0))
    assert d_s[1] == pytest.approx(1.0)                         # only (2, 2) in its window
    assert d_s[2] == pytest.approx(np.median([1.0, 2.0, 6.0, 7.0]))
    assert np.isnan(window_median_depth(depth, [0], [0], window=1)[0])
    points, radii = lift_skeleton([239], [319.5 - 0.5], [2.0], [21.0], KINECT, axis_model='depth')
    tau = 21.0 / 525.0
    assert radii[0] == pytest.approx(2.0 * tau / (np.sqrt(1 + tau * tau) - tau))
    assert points[0, 2] == pytest.approx(2.0 + radii[0])
    _, paper = lift_skeleton([239], [319], [2.0], [21.0], KINECT, radius_model='paper')
    assert paper[0] == pytest.approx(2.0 * tau)
    with pytest.raises(ValueError, match='radius_model'):
        lift_skeleton([0], [0], [1.0], [1.0], KINECT, radius_model='x')


def test_extend_branch_ends_reaches_capsule_tips():
    a, b, radius = (-0.35, 0.0, 2.0), (0.35, 0.0, 2.0), 0.07
    depth, hit = render_capsules(KINECT, CameraExtrinsics.identity(), [(a, b, radius)])
    mask = np.pad((hit >= 0).astype(np.uint8), 1)
    width = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    graph = prune_spurs(skeleton_graph(zhang_suen(mask)), width, 1.0)
    extended = extend_branch_ends(graph, mask, width)
    ends = np.array([extended.chain_pixels[0], extended.chain_pixels[-1]]) - 1
    expected = KINECT.project(np.array([a, b]))[:, ::-1]          # (row, col)
    for end in expected:
        assert np.min(np.linalg.norm(ends - end, axis=1)) < 3.0
    before = np.array([graph.chain_pixels[0], graph.chain_pixels[-1]]) - 1
    assert min(np.min(np.linalg.norm(before - e, axis=1)) for e in expected) > 5.0, \
        'thinning alone stops short of the tips'


def test_chain_capsules_cover_every_sphere():
    rng = np.random.default_rng(7)
    points = np.cumsum(rng.normal(scale=0.02, size=(60, 3)), axis=0)
    radii = rng.uniform(0.02, 0.08, size=60)
    offsets = np.array([0, 25, 26, 60])
    vertices = np.array([0, 10, 24, 25, 26, 40, 59])
    a, b, radius = chain_capsules(points, radii, offsets, vertices)
    assert a.shape == (5, 3)                    # 2 + 1 (sphere) + 2
    spans = [(0, 10), (10, 24), (25, 25), (26, 40), (40, 59)]
    for k, (lo, hi) in enumerate(spans):
        inside = distance_to_capsules(points[lo:hi + 1],
                                      [(a[k], b[k], radius[k])]) + radii[lo:hi + 1]
        assert np.all(inside <= 1e-9), 'every sphere (s_j, r_j) of the span lies in its capsule'
        assert radius[k] >= radii[lo:hi + 1].max() - 1e-12
    line = np.column_stack([np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)])
    _, _, r_line = chain_capsules(line, np.linspace(0.1, 0.2, 11), [0, 11], [0, 10])
    assert r_line[0] == pytest.approx(0.2), 'points on the axis: the radius is max r_s'


def test_fitted_capsule_axes_cover_every_sphere_and_ignore_displaced_vertices():
    rng = np.random.default_rng(11)
    points = np.cumsum(rng.normal(scale=0.02, size=(60, 3)), axis=0)
    radii = rng.uniform(0.02, 0.08, size=60)
    offsets, vertices = np.array([0, 25, 26, 60]), np.array([0, 10, 24, 25, 26, 40, 59])
    a, b, radius = chain_capsules(points, radii, offsets, vertices, fit_axis=True)
    for k, (lo, hi) in enumerate([(0, 10), (10, 24), (25, 25), (26, 40), (40, 59)]):
        inside = distance_to_capsules(points[lo:hi + 1],
                                      [(a[k], b[k], radius[k])]) + radii[lo:hi + 1]
        assert np.all(inside <= 1e-9)
    # A limb whose two small end spheres were lifted 2 cm in front of its axis (tips, bends):
    # the vertex-to-vertex axis lies 2 cm off the limb and the radius grows by that much; the
    # fitted one stays on the limb (the least-squares line of the points, checked against
    # numpy's SVD).
    t = np.linspace(0.0, 0.3, 31)
    limb = np.column_stack([t, np.zeros_like(t), np.full_like(t, 2.0)])
    limb[[0, -1], 2] -= 0.02
    r = np.full(31, 0.04)
    r[[0, -1]] = 0.01
    _, _, r_vertices = chain_capsules(limb, r, [0, 31], [0, 30])
    fa, fb, r_fitted = chain_capsules(limb, r, [0, 31], [0, 30], fit_axis=True)
    centre = limb.mean(axis=0)
    direction = np.linalg.svd(limb - centre)[2][0]
    for end in (fa[0], fb[0]):
        offset = end - centre
        assert np.linalg.norm(offset - (offset @ direction) * direction) < 1e-9
    expected = np.max(np.linalg.norm(np.cross(limb - centre, direction), axis=1) + r)
    assert r_fitted[0] == pytest.approx(expected, abs=1e-9)
    assert r_vertices[0] == pytest.approx(0.06) and r_fitted[0] < 0.04 + 0.003


def reference_radius_split(radii, lo, hi, spread, ratio, min_span):
    """Vertices added to span [lo, hi] by the rule of split_spans_by_radius, brute force."""
    part = radii[lo:hi + 1]
    if hi - lo < 2 * min_span or part.max() - part.min() <= max(spread, ratio * part.min()):
        return []
    costs = {j: max(np.ptp(radii[lo:j + 1]), np.ptp(radii[j:hi + 1]))
             for j in range(lo + min_span, hi - min_span + 1)}
    best = min(costs, key=lambda j: (costs[j], j))
    return ([best] + reference_radius_split(radii, lo, best, spread, ratio, min_span)
            + reference_radius_split(radii, best, hi, spread, ratio, min_span))


@pytest.mark.parametrize('spread, ratio, min_span',
                         [(0.01, 0.0, 1), (0.01, 0.3, 4), (0.0, 0.2, 8)])
def test_split_spans_by_radius_matches_brute_force(spread, ratio, min_span):
    rng = np.random.default_rng(12)
    # Tapers, steps (an elbow) and pixel noise along three chains.
    radii = np.concatenate([np.linspace(0.08, 0.03, 40) + rng.normal(0, 0.001, 40),
                            np.where(np.arange(30) < 6, 0.05, 0.035) + rng.normal(0, 0.001, 30),
                            0.15 + rng.normal(0, 0.004, 50)])
    offsets = np.array([0, 40, 70, 120])
    vertices = np.array([0, 20, 39, 40, 69, 70, 119])
    result = split_spans_by_radius(radii, offsets, vertices, spread, ratio, min_span)
    expected = set(vertices.tolist())
    for lo, hi in zip(vertices[:-1], vertices[1:]):
        if not any(o <= lo and hi < e for o, e in zip(offsets[:-1], offsets[1:])):
            continue                               # from one chain into the next
        expected.update(reference_radius_split(radii, int(lo), int(hi), spread, ratio, min_span))
    assert result.tolist() == sorted(expected)
    assert set(vertices.tolist()) < set(result.tolist()), 'the taper and the step are split'
    for lo, hi in zip(result[:-1], result[1:]):
        part = radii[lo:hi + 1]
        if any(o <= lo and hi < e for o, e in zip(offsets[:-1], offsets[1:])):
            assert np.ptp(part) <= max(spread, ratio * part.min()) or hi - lo < 2 * min_span
    assert split_spans_by_radius(radii, offsets, vertices, 1.0).tolist() == vertices.tolist()
    with pytest.raises(ValueError, match='offsets'):
        split_spans_by_radius(radii, [0, 50], vertices, 0.01)
    with pytest.raises(ValueError, match='min_span'):
        split_spans_by_radius(radii, offsets, vertices, 0.01, 0.0, 0)


def test_drop_contained_capsules_keeps_the_union():
    rng = np.random.default_rng(8)
    a = rng.normal(scale=0.2, size=(12, 3))
    b = a + rng.normal(scale=0.1, size=(12, 3))
    radius = rng.uniform(0.02, 0.1, 12)
    # capsules inside capsule 0: shrunken copies along its axis
    inner_a = np.array([a[0] + 0.2 * (b[0] - a[0]), a[0]])
    inner_b = np.array([a[0] + 0.6 * (b[0] - a[0]), a[0] + 0.5 * (b[0] - a[0])])
    a, b = np.concatenate([a, inner_a]), np.concatenate([b, inner_b])
    radius = np.concatenate([radius, [0.5 * radius[0], radius[0]]])
    kept = drop_contained_capsules(a, b, radius)
    assert 12 not in kept and 13 not in kept and 0 in kept
    samples = rng.uniform(-0.6, 0.6, size=(20000, 3))
    all_caps = list(zip(a, b, radius))
    kept_caps = [all_caps[i] for i in kept]
    inside_all = distance_to_capsules(samples, all_caps) <= 0
    inside_kept = distance_to_capsules(samples, kept_caps) <= 1e-9
    assert np.array_equal(inside_all, inside_kept)


def test_bounding_box_contains_spheres_and_is_consistent():
    rng = np.random.default_rng(9)
    direction = np.array([0.6, -0.2, 0.77])
    points = np.outer(np.linspace(-0.5, 0.5, 40),
                      direction) + rng.normal(scale=0.05, size=(40, 3)) + [1, 2, 0.5]
    radii = rng.uniform(0.02, 0.1, 40)
    box = bounding_box(points, radii, inflation=0.01)
    r = box.rotation
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert abs(r[:, 0] @ direction) / np.linalg.norm(direction) > 0.98, \
        'major axis along the points'
    local = (points - box.center) @ r
    assert np.all(np.abs(local) + radii[:, None] <= box.half_extents - 0.01 + 1e-9)
    # tight: every face touched by some sphere (before the inflation)
    assert np.allclose((np.abs(local) + radii[:, None]).max(axis=0), box.half_extents - 0.01)
    np.testing.assert_allclose(box.dimensions, 2 * box.half_extents)
    vertices = box.vertices
    assert vertices.shape == (8, 3)
    np.testing.assert_allclose(vertices.mean(axis=0), box.center, atol=1e-12)
    np.testing.assert_allclose(np.sort(np.abs((vertices - box.center) @ r), axis=0),
                               np.tile(box.half_extents, (8, 1)), atol=1e-12)
    np.testing.assert_allclose(cuboid_inside_outside(vertices, box.center, r, box.half_extents),
                               1.0)
    edges = [np.linalg.norm(vertices[i] - vertices[i ^ (1 << k)]) for i in range(8)
             for k in range(3)]
    np.testing.assert_allclose(sorted(set(np.round(edges, 9))), np.sort(box.dimensions), atol=1e-9)


def test_bounding_box_degenerate_sets_fall_back_to_world_axes():
    single = bounding_box([[1.0, 2.0, 3.0]], [0.1])
    np.testing.assert_allclose(single.rotation, np.eye(3))
    np.testing.assert_allclose(single.half_extents, [0.1, 0.1, 0.1])
    collinear = bounding_box([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]], [0.1, 0.1, 0.1])
    assert abs(collinear.rotation[:, 0] @ [1, 0, 0]) == pytest.approx(1.0)
    np.testing.assert_allclose(collinear.half_extents, [1.1, 0.1, 0.1], atol=1e-12)
    world = bounding_box([[0, 0, 0], [1, 1, 0.0]], [0.0, 0.0], frame='world')
    np.testing.assert_allclose(world.rotation, np.eye(3))
    with pytest.raises(ValueError, match='radii'):
        bounding_box([[0, 0, 0.0]], [-1.0])
    with pytest.raises(ValueError, match='frame'):
        bounding_box([[0, 0, 0.0]], [1.0], frame='x')


def test_assemble_primitives_orders_capsules_then_boxes():
    box = bounding_box([[0, 0, 0.0]], [0.1])
    primitives = assemble_primitives(
        [(7, np.zeros((2, 3)), np.ones((2, 3)), np.array([0.1, 0.2])),
         (3, np.zeros((1, 3)), np.ones((1, 3)), np.array([0.3]))],
        [(7, box), (3, box)])
    assert primitives.n_capsules == 3 and primitives.n_boxes == 2
    assert primitives.obstacle_id.tolist() == [7, 7, 3, 7, 3]
    assert len(assemble_primitives([], [])) == 0


# --- numba kernels against their plain references ---------------------------------------------

def random_blobs(seed, count):
    rng = np.random.default_rng(seed)
    return [(ndimage.gaussian_filter(rng.random((120, 160)), rng.uniform(2, 8))
             > rng.uniform(0.48, 0.55)).astype(np.uint8) for _ in range(count)]


def reference_graph(image):
    """skeleton_graph from the tracing kernel and the plain-Python join of branches."""
    h, w = image.shape
    padded = np.zeros((h + 2, w + 2), np.uint8)
    padded[1:-1, 1:-1] = image != 0
    _, kind, chain, offsets, nodes = skeleton._trace_kernel(padded)
    rows, cols = np.divmod(chain, w + 2)
    graph = skeleton.SkeletonGraph(kind.astype(np.int64), np.column_stack([rows - 1, cols - 1]),
                                   offsets, nodes.astype(np.int64).reshape(-1, 2))
    a, z = graph.branch_nodes.T
    artefact = ((a >= 0) & (a == z) & (np.diff(offsets) - 2 < _skeleton_kernels._MIN_LOOP_INTERIOR)
                & (graph.node_kind[np.maximum(a, 0)] == skeleton.NODE_JUNCTION))
    return skeleton._rebuild_reference(graph, ~artefact)


def assert_same_graph(got, expected):
    for name in ('node_kind', 'chain_pixels', 'chain_offsets', 'branch_nodes'):
        assert np.array_equal(getattr(got, name), getattr(expected, name)), name


def test_graph_kernels_are_bit_identical_to_their_references():
    rng = np.random.default_rng(21)
    for mask in random_blobs(20,
                             25) + [shape(n).astype(np.uint8) for n in ('bar', 'T', 'X', 'ring')]:
        thin = zhang_suen(mask)
        graph = skeleton_graph(thin)
        assert_same_graph(graph, reference_graph(thin))
        for _ in range(3):                        # joins after arbitrary removals
            keep = rng.random(graph.branch_nodes.shape[0]) < 0.7
            assert_same_graph(skeleton._rebuild(graph, keep),
                              skeleton._rebuild_reference(graph, keep))
        width = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        for ratio in (0.0, 0.5, 1.0, 3.0):
            pruned = prune_spurs(graph, width, ratio)
            assert_same_graph(pruned, skeleton._prune_spurs_reference(graph, width, ratio))
            extended = extend_branch_ends(pruned, mask, width)
            assert_same_graph(extended,
                              skeleton._extend_branch_ends_reference(pruned, mask, width))
            assert_same_graph(skeleton_chains(thin, mask, width, ratio, True), extended)
            assert_same_graph(skeleton_chains(thin, mask, width, ratio, False), pruned)


def test_lift_pixels_matches_median_and_lift_skeleton():
    depth, hit = render_capsules(KINECT, CameraExtrinsics.identity(),
                                 [((-0.3, -0.2, 1.8), (0.3, 0.3, 2.2), 0.09)])
    crop = (slice(100, 400), slice(150, 500))
    mask = (hit[crop] >= 0).astype(np.uint8)
    crop_depth = np.where(mask > 0, depth[crop], np.nan).astype(np.float32)
    width = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    pixels = skeleton_chains(zhang_suen(mask), mask, width, 1.0).chain_pixels
    extrinsics = CameraExtrinsics.from_pose([0.5, -1.0, 1.2], [0.2, -0.3, 0.1, 0.93])
    for model in ('silhouette', 'paper'):
        surface, widths, points, radii = lift_pixels(crop_depth, pixels, width, KINECT, (100, 150),
                                                     2, model, extrinsics)
        expected_surface = window_median_depth(crop_depth, pixels[:, 0], pixels[:, 1], 2)
        assert np.array_equal(surface, expected_surface) and np.all(np.isfinite(surface))
        assert np.array_equal(widths, width[pixels[:, 0], pixels[:, 1]].astype(np.float64))
        camera, expected_radii = lift_skeleton(pixels[:, 0], pixels[:, 1], surface, widths, KINECT,
                                               (100, 150), model, axis_model='depth')
        assert np.array_equal(radii, expected_radii)
        np.testing.assert_allclose(points, extrinsics.to_world(camera), rtol=0, atol=1e-12)


def test_containment_kernel_and_bounding_box_kernel_match_their_references():
    rng = np.random.default_rng(22)
    for _ in range(20):
        a = rng.normal(scale=0.2, size=(15, 3))
        b = a + rng.normal(scale=0.1, size=(15, 3))
        b[:3] = a[:3]                                   # some spheres
        radius = rng.uniform(0.02, 0.2, 15)
        assert np.array_equal(primitives._containers(a, b, radius, 1e-9),
                              primitives._containers_reference(a, b, radius))
        points = (rng.normal(size=(40, 3)) * [1.0, 0.4, 0.1]) @ np.linalg.qr(
            rng.normal(size=(3, 3)))[0]
        radii = rng.uniform(0.0, 0.1, 40)
        got, expected = bounding_box(points, radii,
                                     0.01), primitives._bounding_box_reference(points, radii, 0.01)
        for name in ('center', 'rotation', 'half_extents'):
            np.testing.assert_allclose(getattr(got, name), getattr(expected, name), rtol=0,
                                       atol=1e-9)


def test_symmetric_eigen3_against_numpy():
    rng = np.random.default_rng(23)
    for _ in range(50):
        m = rng.normal(size=(3, 3))
        m = m @ m.T
        values, vectors = _primitives_kernels._symmetric_eigen3(m)
        np.testing.assert_allclose(values, np.linalg.eigvalsh(m)[::-1], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(m @ vectors, vectors * values, atol=1e-9)
        np.testing.assert_allclose(vectors.T @ vectors, np.eye(3), atol=1e-12)


def random_chains(rng, n_chains=4):
    """Noisy limbs: points (T, 3), tapering radii (T,), chain offsets and polyline vertices."""
    points, radii, offsets = [], [], [0]
    for _ in range(n_chains):
        n = int(rng.integers(10, 60))
        start, direction = rng.normal(scale=0.2, size=3), rng.normal(size=3)
        t = np.linspace(0.0, rng.uniform(0.2, 0.5), n)
        points.append(start + np.outer(t, direction / np.linalg.norm(direction))
                      + np.cumsum(rng.normal(scale=0.003, size=(n, 3)), axis=0))
        radii.append(np.clip(rng.uniform(0.03, 0.1) + np.cumsum(rng.normal(scale=0.002, size=n)),
                             0.005, None))
        offsets.append(offsets[-1] + n)
    offsets = np.array(offsets)
    total = offsets[-1]
    vertices = np.unique(np.concatenate([offsets[:-1], offsets[1:] - 1, rng.choice(total, 12)]))
    return np.concatenate(points), np.concatenate(radii), offsets, vertices


def test_capsule_spans_and_links_against_brute_force():
    rng = np.random.default_rng(24)
    for _ in range(10):
        points, radii, offsets, vertices = random_chains(rng, 5)
        offsets = np.concatenate([offsets[:-1], [offsets[-1] - 1, offsets[-1]]])  # a 1-point chain
        spans = capsule_spans(offsets, vertices)
        expected = []
        for lo, hi in zip(offsets[:-1], offsets[1:]):
            v = sorted({lo, hi - 1} | {int(x) for x in vertices if lo <= x < hi})
            expected += list(zip(v[:-1], v[1:])) if len(v) > 1 else [(v[0], v[0])]
        assert spans.tolist() == [list(e) for e in expected]
        assert chain_capsules(points, radii, offsets, vertices)[2].size == len(spans)
        nodes = rng.integers(-1, 4, size=(offsets.size - 1, 2))
        nodes[nodes[:, 0] < 0, 1] = -1                                    # rings
        for given in (None, nodes):
            links = {tuple(x) for x in capsule_links(spans, offsets, given).tolist()}
            assert links == {tuple(x) for x in primitives._capsule_links_reference(spans, offsets,
                                                                                   given).tolist()}
            chain = np.searchsorted(offsets, spans[:, 0], side='right') - 1
            for i, j in links:
                assert i < j
                if chain[i] != chain[j]:
                    assert given is not None
                    ends_i = {given[chain[i], 0] if i == np.flatnonzero(chain == chain[i])[0]
                              else -2,
                              given[chain[i], 1] if i == np.flatnonzero(
                                  chain == chain[i])[-1] else -2}
                    ends_j = {given[chain[j], 0] if j == np.flatnonzero(chain == chain[j])[0]
                              else -2,
                              given[chain[j], 1] if j == np.flatnonzero(
                                  chain == chain[j])[-1] else -2}
                    assert (ends_i & ends_j) - {-1, -2}, \
                        'capsules of two chains linked only at a shared node'


def test_sphere_summary_is_held_by_any_capsule_holding_it():
    rng = np.random.default_rng(25)
    for _ in range(10):
        points, radii, offsets, vertices = random_chains(rng)
        spans = capsule_spans(offsets, vertices)
        got = sphere_summary(points, radii, spans, 0.002)
        expected = primitives._sphere_summary_reference(points, radii, spans, 0.002)
        assert np.array_equal(got[2], expected[2])
        np.testing.assert_allclose(got[0], expected[0], atol=0)
        np.testing.assert_allclose(got[1], expected[1], atol=1e-15)
        q_points, q_radii, q_spans = got
        assert q_points.shape[0] < points.shape[0]
        # The shortest capsule holding a span's summary on a random line holds all its spheres.
        for (lo, hi), (qlo, qhi) in zip(spans, q_spans):
            for _ in range(3):
                u = rng.normal(size=3)
                u /= np.linalg.norm(u)
                p0 = q_points[qlo]
                t = (q_points[qlo:qhi + 1] - p0) @ u
                perp = np.linalg.norm(q_points[qlo:qhi + 1] - p0 - np.outer(t, u), axis=1)
                big = np.max(perp + q_radii[qlo:qhi + 1])
                # conservative axis: the whole projection range of the summary
                capsule = [(p0 + t.min() * u, p0 + t.max() * u, big)]
                inside = distance_to_capsules(points[lo:hi + 1], capsule) + radii[lo:hi + 1]
                assert np.all(inside <= 1e-9)


# --- capsule merging -----------------------------------------------------------------------------

def sample_in_capsule(rng, a, b, radius, count):
    """Points uniformly in a capsule (rejection sampling in its bounding box)."""
    low, high = np.minimum(a, b) - radius, np.maximum(a, b) + radius
    found = []
    while sum(len(f) for f in found) < count:
        candidates = rng.uniform(low, high, size=(4 * count, 3))
        found.append(candidates[distance_to_capsules(candidates, [(a, b, radius)]) <= 0])
    return np.concatenate(found)[:count]


@pytest.mark.parametrize('excess, ratio, linked', [(0.0, 0.0, False), (0.01, 0.0, True),
                                                   (0.02, 0.25, True), (0.03, 0.0, False)])
def test_merge_capsules_matches_its_reference(excess, ratio, linked):
    rng = np.random.default_rng(26)
    for _ in range(6):
        points, radii, offsets, vertices = random_chains(rng)
        a, b, radius = chain_capsules(points, radii, offsets, vertices, fit_axis=True)
        spans = capsule_spans(offsets, vertices)
        links = capsule_links(spans, offsets) if linked else None
        got = merge_capsules(points, radii, spans, a, b, radius, excess, ratio, links=links)
        expected = primitives._merge_capsules_reference(points, radii, spans, a, b, radius, excess,
                                                        ratio, links=links)
        assert np.array_equal(got[3], expected[3]), 'the same merges'
        for g, e in zip(got[:3], expected[:3]):
            np.testing.assert_allclose(g, e, rtol=0, atol=1e-9)


def test_merged_capsules_cover_every_sphere_and_stay_within_their_allowance():
    rng = np.random.default_rng(27)
    for trial in range(4):
        points, radii, offsets, vertices = random_chains(rng, 5)
        a, b, radius = chain_capsules(points, radii, offsets, vertices, fit_axis=True)
        spans = capsule_spans(offsets, vertices)
        excess, ratio = 0.02, 0.25
        ma, mb, mr, group = merge_capsules(points, radii, spans, a, b, radius, excess, ratio)
        assert mr.size < radius.size, 'something merged'
        inputs = list(zip(a, b, radius))
        for i, (lo, hi) in enumerate(spans):          # every sphere inside its merged capsule
            k = group[i]
            inside = distance_to_capsules(points[lo:hi + 1],
                                          [(ma[k], mb[k], mr[k])]) + radii[lo:hi + 1]
            assert np.all(inside <= 1e-9)
        for k in range(mr.size):                       # no point farther out than the allowance
            samples = sample_in_capsule(rng, ma[k], mb[k], mr[k], 3000)
            outside = distance_to_capsules(samples, inputs)
            assert outside.max() <= max(excess, ratio * mr[k]) + 1e-9
        # skeleton_capsules is the whole chain of steps in one call
        one = skeleton_capsules(points, radii, offsets, np.full((offsets.size - 1, 2), -1),
                                vertices, 0.01, 0.3, 4, True, excess, ratio)
        split = split_spans_by_radius(radii, offsets, vertices, 0.01, 0.3, 4)
        sa, sb, sr = chain_capsules(points, radii, offsets, split, fit_axis=True)
        sspans = capsule_spans(offsets, split)
        expected = merge_capsules(points, radii, sspans, sa, sb, sr, excess, ratio,
                                  links=capsule_links(sspans, offsets,
                                                      np.full((offsets.size - 1, 2), -1)))
        for g, e in zip(one, expected[:3]):
            np.testing.assert_allclose(g, e, rtol=0, atol=1e-12)


def limb(start, end, radius, count=40):
    """Spheres along a straight limb with linearly varying radius, and the chain's data."""
    t = np.linspace(0.0, 1.0, count)[:, None]
    points = (1 - t) * np.asarray(start, float) + t * np.asarray(end, float)
    radii = np.interp(t[:, 0], [0, 1], np.broadcast_to(radius, 2))
    return points, radii


def test_merge_closed_forms():
    # A straight limb of one radius cut into four capsules: one capsule, end to end.
    points, radii = limb((0, 0, 2), (0.6, 0, 2), 0.05)
    offsets, vertices = np.array([0, 40]), np.array([0, 10, 20, 30, 39])
    a, b, radius = chain_capsules(points, radii, offsets, vertices)
    ma, mb, mr, group = merge_capsules(points, radii, capsule_spans(offsets, vertices), a, b,
                                       radius, 0.005, 0.0)
    assert mr.size == 1 and group.tolist() == [0, 0, 0, 0]
    assert mr[0] == pytest.approx(0.05, abs=1e-12)
    assert sorted([ma[0][0], mb[0][0]]) == pytest.approx([0.0, 0.6], abs=1e-9)
    # A forearm (4 cm) on the end of an elbow (8 cm): merged, the forearm would be 4 cm too fat.
    fore, fore_r = limb((0.3, 0, 2), (0.6, 0, 2), 0.04, 30)
    elbow, elbow_r = limb((0.0, 0, 2), (0.3, 0, 2), 0.08, 30)
    points, radii = np.concatenate([elbow, fore]), np.concatenate([elbow_r, fore_r])
    offsets, vertices = np.array([0, 60]), np.array([0, 29, 30, 59])
    a, b, radius = chain_capsules(points, radii, offsets, vertices)
    spans = capsule_spans(offsets, vertices)
    _, _, mr, group = merge_capsules(points, radii, spans, a, b, radius, 0.02, 0.0)
    assert group.tolist() == [0, 0, 1] and mr.tolist() == pytest.approx([0.08, 0.04]), \
        'the step between them joins the elbow, the forearm keeps its radius'
    assert merge_capsules(points, radii, spans, a, b, radius, 0.05,
                          0.0)[2].tolist() == pytest.approx([0.08])
    # A capsule inside another is absorbed even when nothing may grow.
    points = np.array([[0, 0, 2.0], [0.5, 0, 2.0], [0.2, 0.01, 2.0], [0.3, 0.01, 2.0]])
    radii = np.array([0.1, 0.1, 0.02, 0.02])
    offsets, vertices = np.array([0, 2, 4]), np.array([0, 1, 2, 3])
    a, b, radius = chain_capsules(points, radii, offsets, vertices)
    ma, mb, mr, group = merge_capsules(points, radii, capsule_spans(offsets, vertices), a, b,
                                       radius, 0.0, 0.0)
    assert mr.size == 1 and group.tolist() == [0, 0] and mr[0] == pytest.approx(0.1)
    # Unlinked capsules never merge.
    points, radii = limb((0, 0, 2), (0.6, 0, 2), 0.05)
    offsets, vertices = np.array([0, 20, 40]), np.array([0, 19, 20, 39])
    a, b, radius = chain_capsules(points, radii, offsets, vertices)
    spans = capsule_spans(offsets, vertices)
    assert merge_capsules(points, radii, spans, a, b, radius, 0.01, 0.0,
                          links=np.zeros((0, 2)))[2].size == 2
    assert merge_capsules(points, radii, spans, a, b, radius, 0.01, 0.0,
                          links=[[0, 1]])[2].size == 1
    with pytest.raises(ValueError, match='excess_ratio'):
        merge_capsules(points, radii, spans, a, b, radius, 0.01, 1.0)
