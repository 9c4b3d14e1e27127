"""core/skeleton and core/primitives: graph, spurs, branch ends, Douglas-Peucker, 3-D lift,
capsules and the bounding box, each against an independent reference."""
import cv2
import numpy as np
import pytest
from scipy import ndimage

from capsule_scene import distance_to_capsules, render_capsules
from mvee_avoidance.core.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry import cuboid_inside_outside
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.primitives import (assemble_primitives, bounding_box, chain_capsules,
                                            drop_contained_capsules, split_spans_by_radius)
from mvee_avoidance.core.skeleton import (douglas_peucker, extend_branch_ends, lift_skeleton,
                                          prune_spurs, skeleton_graph, window_median_depth)
from mvee_avoidance.core.thinning import zhang_suen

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
    chain_ends = {tuple(chain[0]) for chain in graph.branches} | {tuple(chain[-1]) for chain in graph.branches}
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
    return PerceptionPipeline(KINECT, CameraExtrinsics.identity(), PerceptionParameters.from_dict(values))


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
            result = capsule_pipeline(None, radius_model=radius_model, axis_model=axis_model).process(depth, 0.0)
            errors[radius_model, axis_model] = axis_and_radius_errors(result.obstacles[0], a, b, radius)
    # The paper's r = w d / f is short by about r * w / f (1 cm here); the silhouette form is not.
    assert np.median(errors['paper', 'depth'][1]) < -0.007
    assert abs(np.median(errors['silhouette', 'depth'][1])) < 0.004
    # Axis r / sin(beta) behind the surface along the ray: nearer the truth than d_s + r.
    assert np.median(errors['silhouette', 'oblique'][0]) < 0.6 * np.median(errors['silhouette', 'depth'][0])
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
        inside = distance_to_capsules(points[lo:hi + 1], [(a[k], b[k], radius[k])]) + radii[lo:hi + 1]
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
        inside = distance_to_capsules(points[lo:hi + 1], [(a[k], b[k], radius[k])]) + radii[lo:hi + 1]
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


@pytest.mark.parametrize('spread, ratio, min_span', [(0.01, 0.0, 1), (0.01, 0.3, 4), (0.0, 0.2, 8)])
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
    points = np.outer(np.linspace(-0.5, 0.5, 40), direction) + rng.normal(scale=0.05, size=(40, 3)) + [1, 2, 0.5]
    radii = rng.uniform(0.02, 0.1, 40)
    box = bounding_box(points, radii, inflation=0.01)
    r = box.rotation
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert abs(r[:, 0] @ direction) / np.linalg.norm(direction) > 0.98, 'major axis along the points'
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
    np.testing.assert_allclose(cuboid_inside_outside(vertices, box.center, r, box.half_extents), 1.0)
    edges = [np.linalg.norm(vertices[i] - vertices[i ^ (1 << k)]) for i in range(8) for k in range(3)]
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
