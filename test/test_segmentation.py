"""core/perception/segmentation: per-pixel tests, background model, self-filter, components."""
import cv2
import numpy as np
import pytest

from mvee_avoidance.testing.scenes import distance_to_capsules, render_capsules
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics, back_project
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.core.perception.segmentation import (
    PIXEL_BACKGROUND, PIXEL_DEPTH_EDGE, PIXEL_OBSTACLE, PIXEL_OUTSIDE_WORKSPACE,
    PIXEL_ROBOT, BackgroundModel, KeepOutZone, ObstacleSegmenter, classify_pixels,
    extract_component, label_components)
from mvee_avoidance.core.geometry.transforms import look_at_rotation

KINECT = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
SMALL = CameraIntrinsics(fx=80.0, fy=82.0, cx=31.5, cy=23.0, width=64, height=48)


def reference_codes(depth, intrinsics, extrinsics, min_depth, max_depth, box_min, box_max,
                    background, margin, segments, self_margin, edge, depth_tolerance=0.0,
                    zone=None):
    """
    Classify every pixel as written out directly from METHOD.md section 2.

    Per-pixel classification written out directly from METHOD.md section 2 (slow loops),
    with the package's two additions: the robot test along the ray (the reading's stretch
    +/- depth_tolerance, sampled every 0.5 mm, against the capsules) and the keep-out zone
    (centre, radius, min_z) inside which nothing is background.
    """
    h, w = depth.shape
    codes = np.zeros((h, w), np.uint8)
    for v in range(h):
        for u in range(w):
            d = float(depth[v, u])
            if not (min_depth <= d <= max_depth):
                continue
            ray = extrinsics.rotation @ np.array([(u - intrinsics.cx) / intrinsics.fx,
                                                  (v - intrinsics.cy) / intrinsics.fy, 1.0])
            here = ray * d + extrinsics.translation
            in_zone = zone is not None and np.linalg.norm(here - zone[0]) <= zone[1] \
                and here[2] >= zone[2]
            if (background is not None and not in_zone and np.isfinite(background[v, u])
                    and d >= background[v, u] - margin):
                codes[v, u] = PIXEL_BACKGROUND
                continue
            neighbours = [float(depth[vv, uu]) for vv in range(max(v - 1, 0), min(v + 2, h))
                          for uu in range(max(u - 1, 0), min(u + 2, w))]
            if edge > 0 and any(n < d * (1 - edge) for n in neighbours if np.isfinite(n)):
                codes[v, u] = PIXEL_DEPTH_EDGE
                continue
            pc = np.array([(u - intrinsics.cx) * d / intrinsics.fx,
                           (v - intrinsics.cy) * d / intrinsics.fy, d])
            pw = extrinsics.rotation @ pc + extrinsics.translation
            if np.any(pw < box_min) or np.any(pw > box_max):
                codes[v, u] = PIXEL_OUTSIDE_WORKSPACE
                continue
            if segments and distance_to_capsules(
                    pw, [(a, b, r + self_margin) for a, b, r in segments])[0] <= 0:
                codes[v, u] = PIXEL_ROBOT
                continue
            if segments and depth_tolerance > 0:
                stretch = here + np.outer(
                    np.arange(-depth_tolerance, depth_tolerance + 1e-9, 5e-4), ray)
                if distance_to_capsules(stretch, segments).min() <= 0:
                    codes[v, u] = PIXEL_ROBOT
                    continue
            codes[v, u] = PIXEL_OBSTACLE
    return codes


def test_classify_pixels_matches_reference():
    rng = np.random.default_rng(0)
    extrinsics = CameraExtrinsics(look_at_rotation([2.0, 0.5, 1.5], [0.0, 0.0, 0.5]),
                                  np.array([2.0, 0.5, 1.5]))
    for trial in range(3):
        depth = rng.uniform(0.3, 5.0, size=(48, 64)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = np.nan
        depth[10:30, 20:40] = rng.uniform(1.5, 1.7)       # a patch: edges around it
        background = rng.uniform(1.0, 5.0, size=depth.shape).astype(np.float32)
        background[rng.random(depth.shape) < 0.1] = np.nan
        start = rng.uniform(-0.5, 0.5, size=(3, 3)) + [0.8, 0.2, 0.8]
        end = start + rng.normal(scale=0.3, size=(3, 3))
        radius = rng.uniform(0.05, 0.2, 3)
        segments = list(zip(start, end, radius))
        box_min, box_max = np.array([-1.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.0])
        args = dict(min_depth=0.5, max_depth=4.5, background_margin=0.05, self_filter_margin=0.04,
                    depth_edge_threshold=[0.0, 0.05, 0.2][trial])
        codes, mask = classify_pixels(depth, SMALL, extrinsics, args['min_depth'],
                                      args['max_depth'],
                                      box_min, box_max, background if trial else None,
                                      args['background_margin'], (start, end, radius),
                                      args['self_filter_margin'], args['depth_edge_threshold'])
        expected = reference_codes(depth, SMALL, extrinsics, 0.5, 4.5, box_min, box_max,
                                   background if trial else None, 0.05, segments, 0.04,
                                   args['depth_edge_threshold'])
        np.testing.assert_array_equal(codes, expected)
        np.testing.assert_array_equal(mask, np.where(expected == PIXEL_OBSTACLE, 255, 0))
        assert len(np.unique(codes)) >= 4, 'the random scene must exercise several classes'


def test_classify_pixels_with_depth_tolerance_and_keep_out_zone_matches_reference():
    rng = np.random.default_rng(4)
    eye = np.array([2.0, 0.5, 1.5])
    extrinsics = CameraExtrinsics(look_at_rotation(eye, [0.0, 0.0, 0.5]), eye)
    zone = KeepOutZone((0.2, 0.0, 0.4), 1.0, 0.1)
    robot_changed = 0
    for trial in range(3):
        robot = [((0.0, 0.0, 0.1), (0.1, -0.2, 0.6), 0.08),
                 ((0.1, -0.2, 0.6), (0.5, 0.1, 0.7), 0.06)]
        depth, _ = render_capsules(SMALL, extrinsics, robot, background=np.nan)
        depth = np.where(np.isfinite(depth), depth + rng.normal(scale=0.02, size=depth.shape),
                         depth)
        clutter = rng.uniform(0.8, 4.0, size=depth.shape)
        depth = np.where(np.isfinite(depth) | (rng.random(depth.shape) < 0.3), depth,
                         clutter).astype(np.float32)
        background = np.full(depth.shape, 3.0, dtype=np.float32)  # everything nearer is foreground
        background[rng.random(depth.shape) < 0.5] = 0.5  # ... or background, but for the zone
        start, end, radius = (np.array([c[i] for c in robot], float) for i in range(3))
        tolerance = [0.0, 0.02, 0.05][trial]
        codes, _ = classify_pixels(depth, SMALL, extrinsics, 0.5, 4.5, [-3, -3, -1], [3, 3, 3],
                                   background,
                                   0.05, (start, end, radius), 0.01, 0.0, tolerance, zone)
        expected = reference_codes(depth, SMALL, extrinsics, 0.5, 4.5, np.array([-3, -3, -1]),
                                   np.array([3, 3, 3]), background, 0.05,
                                   list(zip(start, end, radius)),
                                   0.01, 0.0, tolerance,
                                   (np.array(zone.center), zone.radius, zone.min_z))
        np.testing.assert_array_equal(codes, expected)
        plain = classify_pixels(depth, SMALL, extrinsics, 0.5, 4.5, [-3, -3, -1], [3, 3, 3],
                                background, 0.05, (start, end, radius), 0.01, 0.0)[0]
        robot_changed += np.count_nonzero((codes == PIXEL_ROBOT) != (plain == PIXEL_ROBOT))
        # the zone
        assert np.count_nonzero((codes == PIXEL_OBSTACLE) & (plain == PIXEL_BACKGROUND)) > 0
    assert robot_changed > 0, 'the depth tolerance must matter in these scenes'


def test_classify_pixels_rejects_bad_input():
    depth = np.ones((48, 64), np.float32)
    ident = CameraExtrinsics.identity()
    with pytest.raises(ValueError, match='intrinsics expect'):
        classify_pixels(np.ones((10, 10)), SMALL, ident, 0.5, 4.5, [-1] * 3, [1] * 3)
    with pytest.raises(ValueError, match='background'):
        classify_pixels(depth, SMALL, ident, 0.5, 4.5, [-1] * 3, [1] * 3,
                        background=np.ones((3, 3)))
    with pytest.raises(ValueError, match='robot segments'):
        classify_pixels(depth, SMALL, ident, 0.5, 4.5, [-1] * 3, [1] * 3,
                        robot_segments=(np.zeros((2, 3)), np.zeros((3, 3)), np.zeros(2)))
    with pytest.raises(ValueError, match='NaN'):
        classify_pixels(depth, SMALL, ident, 0.5, 4.5, [-1] * 3, [1] * 3,
                        robot_segments=(np.full((1, 3), np.nan), np.zeros((1, 3)), np.ones(1)))
    with pytest.raises(ValueError, match='radii'):
        classify_pixels(depth, SMALL, ident, 0.5, 4.5, [-1] * 3, [1] * 3,
                        robot_segments=(np.zeros((1, 3)), np.zeros((1, 3)), -np.ones(1)))


def test_label_components_stats_match_opencv_and_filters():
    rng = np.random.default_rng(1)
    mask = ((cv2.GaussianBlur(rng.random((120, 160)), (0, 0), 3) > 0.52) * 255).astype(np.uint8)
    labels, values, boxes, areas = label_components(mask, 0, 1, 10000)
    count, ref_labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8,
                                                                   ltype=cv2.CV_32S)
    np.testing.assert_array_equal(labels, ref_labels)
    np.testing.assert_array_equal(boxes, stats[1:, :4])
    np.testing.assert_array_equal(areas, stats[1:, 4])
    assert values.tolist() == list(range(1, count))
    _, values, _, areas = label_components(mask, 0, 50, 3)
    expected = np.sort(np.argsort(-stats[1:, 4], kind='stable')[:3] + 1)
    expected = expected[stats[expected, 4] >= 50]
    assert values.tolist() == expected.tolist() and np.all(areas >= 50)
    opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    labels, _, _, _ = label_components(mask, 5, 1, 10000)
    np.testing.assert_array_equal(labels > 0, opened > 0)


def wall_scene(capsules, wall=4.0):
    depth, hit = render_capsules(KINECT, CameraExtrinsics.identity(), capsules, background=wall)
    return depth, hit


def params(**values):
    base = dict(background_frames=0, workspace_min=[-5, -5, 0.1], workspace_max=[5, 5, 6.0])
    base.update(values)
    return PerceptionParameters.from_dict(base)


def test_several_obstacles_come_out_as_separate_components():
    capsules = [((-0.8, -0.3, 2.0), (-0.7, 0.4, 2.1), 0.1),
                ((0.0, -0.4, 2.5), (0.1, 0.5, 2.5), 0.12),
                ((0.7, 0.0, 1.8), (1.0, 0.1, 1.8), 0.06)]
    depth, hit = wall_scene(capsules)
    segmenter = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(), params(background_frames=0,
                                                                              workspace_max=[5, 5,
                                                                                             3.5]))
    result = segmenter.segment(depth)
    assert result.count == 3
    for k in range(3):
        truth = [np.count_nonzero(result.mask(k) & (hit == i)) for i in range(3)]
        i = int(np.argmax(truth))
        assert truth[i] >= 0.97 * np.count_nonzero(hit == i)
        assert sum(truth) - truth[i] == 0, 'a component holds one capsule only'


def test_depth_edge_separates_objects_touching_in_the_image():
    capsules = [((-0.3, 0.0, 1.5), (0.3, 0.0, 1.5), 0.08),        # in front
                ((0.0, -0.5, 2.5), (0.0, 0.5, 2.5), 0.12)]  # behind, crossing it in the image
    depth, hit = wall_scene(capsules, wall=np.nan)
    with_edges = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(),
                                   params(depth_edge_threshold=0.05))
    without = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(),
                                params(depth_edge_threshold=0.0))
    assert without.segment(depth).count == 1
    result = with_edges.segment(depth)
    assert result.count == 3, 'the near bar, and the far bar cut in two by it'
    near = [k for k in range(result.count) if np.all(hit[result.mask(k)] == 0)]
    assert len(near) == 1
    assert np.count_nonzero(result.mask(near[0])) >= 0.97 * np.count_nonzero(hit == 0), \
        'the nearer object keeps its silhouette'
    edge = result.codes == PIXEL_DEPTH_EDGE
    assert np.all(hit[edge] == 1), 'only pixels behind the edge are dropped'


def test_background_model_learn_save_load_relearn(tmp_path):
    rng = np.random.default_rng(2)
    frames = [rng.normal(3.0, 0.01, size=(48, 64)).astype(np.float32) for _ in range(5)]
    for frame in frames:
        frame[0, 0] = np.nan                       # never a reading: no background there
    frames[2][5, 5] = 0.0                          # a zero is no reading too
    model = BackgroundModel(5)
    assert [model.add(f) for f in frames] == [False] * 4 + [True]
    stack = np.stack(frames).astype(np.float64)
    stack[stack <= 0] = np.nan
    with np.errstate(all='ignore'):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            expected = np.nanmedian(stack, axis=0)
    np.testing.assert_allclose(model.depth, expected, rtol=1e-6, equal_nan=True)
    assert np.isnan(model.depth[0, 0])
    path = tmp_path / 'background.npz'
    model.save(path)
    loaded = BackgroundModel.load(path)
    assert loaded.ready
    np.testing.assert_array_equal(loaded.depth, model.depth)
    model.relearn()
    assert not model.ready and model.depth is None and model.frames_seen == 0
    shifted = [np.where(f > 0, f + 1.0, f) for f in frames]
    for frame in shifted[:4]:
        assert not model.add(frame)
    assert model.add(shifted[4])
    np.testing.assert_allclose(model.depth, expected + 1.0, rtol=1e-6, equal_nan=True)
    with pytest.raises(ValueError, match='not learned'):
        BackgroundModel(3).save(path)
    with pytest.raises(ValueError, match='n_frames'):
        BackgroundModel(0)
    np.savez(tmp_path / 'bad.npz', other=np.zeros(3))
    with pytest.raises(ValueError, match='depth'):
        BackgroundModel.load(tmp_path / 'bad.npz')


def test_segmenter_learns_background_then_finds_new_object():
    empty, _ = wall_scene([], wall=3.0)
    empty = empty.copy()
    empty[100:200, 100:140] = 2.0                  # a static object: part of the background
    segmenter = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(), params(background_frames=3))
    for _ in range(3):
        result = segmenter.segment(empty)
    assert result.background_ready and result.count == 0
    scene, hit = render_capsules(KINECT, CameraExtrinsics.identity(),
                                 [((0.2, -0.2, 1.5), (0.4, 0.2, 1.5), 0.07)], background=empty)
    result = segmenter.segment(scene)
    assert result.count == 1
    assert np.array_equal(result.mask(0),
                          (hit == 0) & (result.codes == PIXEL_OBSTACLE) & result.mask(0))
    assert np.count_nonzero(result.mask(0)) >= 0.95 * np.count_nonzero(hit == 0)
    assert np.all(result.codes[100:200, 100:140] == PIXEL_BACKGROUND)
    fresh = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(), params(background_frames=2))
    first = fresh.segment(scene)
    assert not first.background_ready and first.count == 0, 'no obstacles while learning'
    with pytest.raises(ValueError, match='obstacle index'):
        first.mask(0)


def test_self_filter_removes_robot_pixels_and_keeps_the_person():
    eye = np.array([2.2, 1.0, 1.2])
    extrinsics = CameraExtrinsics(look_at_rotation(eye, [0.0, 0.0, 0.5]), eye)
    robot = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.6), 0.06), ((0.0, 0.0, 0.6), (0.35, -0.1, 0.8), 0.05),
             ((0.35, -0.1, 0.8), (0.5, -0.2, 0.6), 0.04)]
    # the person's hand ends 1 cm from the last robot capsule's surface, inside the margin
    a, b, r = np.asarray(robot[2][0], float), np.asarray(robot[2][1], float), robot[2][2]
    middle, direction = 0.5 * (a + b), (b - a) / np.linalg.norm(b - a)
    normal = np.cross(direction, [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    hand = middle - normal * (r + 0.045 + 0.01)
    person = [((0.6, 0.45, 0.2), (0.6, 0.45, 1.0), 0.15), ((0.55, 0.3, 0.85), tuple(hand), 0.045)]
    depth, hit = render_capsules(KINECT, extrinsics, robot + person, background=np.nan)
    start, end, radius = (np.array([c[i] for c in robot], float) for i in range(3))
    margin = 0.03
    codes, _ = classify_pixels(depth, KINECT, extrinsics, 0.5, 4.5, [-3, -3, -1], [3, 3, 3],
                               robot_segments=(start, end, radius), self_filter_margin=margin)
    robot_px = (hit >= 0) & (hit < len(robot))
    person_px = hit >= len(robot)
    assert np.all(codes[robot_px] == PIXEL_ROBOT)
    points = back_project(depth, KINECT, extrinsics)
    clearance = distance_to_capsules(points[person_px], robot)
    keep = clearance > margin + 1e-6
    assert np.all(codes[person_px][keep] == PIXEL_OBSTACLE)
    assert np.all(codes[person_px][~keep] == PIXEL_ROBOT)
    assert np.count_nonzero(~keep) > 0, 'the scene must put part of the person within the margin'


def test_occluding_robot_does_not_thin_the_obstacle():
    """The arm passing in front of a person cuts the person's mask; its width must not shrink."""
    person = ((0.0, -0.6, 2.5), (0.0, 0.6, 2.5), 0.15)
    arm = ((-0.5, 0.0, 1.6), (0.5, 0.05, 1.6), 0.05)
    depth, hit = render_capsules(KINECT, CameraExtrinsics.identity(), [person, arm],
                                 background=np.nan)
    segmenter = ObstacleSegmenter(KINECT, CameraExtrinsics.identity(), params())
    result = segmenter.segment(depth, (np.array([arm[0]]), np.array([arm[1]]), np.array([arm[2]])))
    assert result.count == 2, 'the arm cuts the person into two components'
    expected_px = 0.15 * KINECT.fx / 2.5 * 1.03       # half-width of the person's silhouette
    arm_row = np.mean(np.nonzero(hit == 1)[0])
    for k in range(result.count):
        crop = result.component(k, depth, KINECT, margin=48)
        assert crop.mask.sum() == np.count_nonzero(result.mask(k))
        assert np.all(crop.extent >= crop.mask)
        plain = cv2.distanceTransform(crop.mask, cv2.DIST_L2, 5)
        full = cv2.distanceTransform(crop.extent, cv2.DIST_L2, 5)
        # on the person's centre column, the mask pixel right next to the cut
        column = int(round(np.mean(np.nonzero(crop.mask)[1])))
        rows = np.flatnonzero(crop.mask[:, column])
        above = crop.origin[0] + np.mean(np.nonzero(crop.mask)[0]) < arm_row
        row = rows.max() if above else rows.min()
        assert plain[row, column] < 3, 'the cut makes the plain mask thin there'
        assert full[row, column] == pytest.approx(expected_px, rel=0.15)
        small = result.component(k, depth, KINECT, margin=10)
        assert cv2.distanceTransform(small.extent, cv2.DIST_L2, 5)[row - 38, column] <= 12, \
            'the margin bounds the width an occlusion restores'
    crop = extract_component(result.labels, result.label_values[0], result.boxes[0], depth, KINECT)
    assert np.array_equal(crop.extent, crop.mask), 'without codes there are no occluders'


def _fill_row(fill_distance, gate_far=False):
    """Run the occlusion fill on one row: the obstacle, 3 robot cells, 3 missing readings."""
    from mvee_avoidance.core.perception._segmentation_kernels import _occlusion_fill
    shape = (1, 8)
    nan = np.float32(np.nan)
    own = np.zeros(shape, np.uint8)
    own[0, 0] = 1
    own_depth = np.full(shape, nan, np.float32)
    own_depth[0, 0] = 2.0
    robot = np.full(shape, nan, np.float32)
    robot[0, 1:4] = 1.4
    missing = np.zeros(shape, np.uint8)
    missing[0, 4:7] = 1
    floor = np.full(shape, np.float32(1.4))                    # the robot's reading beside them
    fill = np.full(shape, nan, np.float32)
    if gate_far:    # one robot segment 50 m off every ray of the row, range 0.5 m
        seg = np.array([[50.0, 50.0, 1.0]]), np.array([[50.0, 50.0, 2.0]]), np.array([0.56 ** 2])
    else:
        seg = np.zeros((1, 3)), np.zeros((1, 3)), np.array([np.inf])
    count = _occlusion_fill(own, own_depth, robot, np.full(shape, nan, np.float32),
                            np.full(shape, nan, np.float32), missing, floor, 100.0,
                            fill_distance, 0.1, 0.02, fill, 0, 0, 100.0, 0.0, 0.0, *seg)
    return count, fill[0]


def test_the_occlusion_fill_takes_the_nearest_depth_its_reach_allows():
    """
    Check each hidden cell's depth against the rule in closed form.

    A cell k steps from the obstacle (depth ds = 2 m, 2 cm per step at fx = 100) is hidden
    at max(ds - sqrt(L^2 - D^2), floor) with D = 0.02 k: floor the robot's back (1.4 + 0.1)
    on robot cells, the nearest reading around (1.4) on missing ones, never nearer.
    """
    for reach in (0.45, 1.0):
        count, depth = _fill_row(reach)
        assert count == 6
        for k in range(1, 7):
            forward = 2.0 - np.sqrt(reach ** 2 - (0.02 * k) ** 2)
            floor = 1.5 if k <= 3 else 1.4
            assert depth[k] == pytest.approx(max(forward, floor), abs=1e-6)
    # reach 1 m: a missing reading would be 1.0 m away, in front of the arm casting its shadow
    assert _fill_row(1.0)[1][4] == pytest.approx(1.4)


def test_the_occlusion_fill_stays_where_it_could_come_near_the_arm():
    """Robot cells are always filled; other cells only where their ray passes near the arm."""
    count, depth = _fill_row(0.45, gate_far=True)
    assert count == 3 and np.isfinite(depth[1:4]).all() and np.isnan(depth[4:]).all()
