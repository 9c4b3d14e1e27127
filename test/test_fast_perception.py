"""
The fast paths of the perception pipeline against independent references.

* :func:`classify_pixels` (one fused numba pass: the depth-edge test as a separable 3x3
  minimum, the world points and the tests branch-free per row) against
  ``segmentation._classify_reference``: each test on the whole image with numpy, the robot by
  core/geometry's batched segment-capsule distances.
* The crop kernel of :func:`extract_component` (one pass, occluders decided after it) against
  ``segmentation._crop_reference``.
* :func:`model_obstacle` (which calls the stage kernels directly) against the composition of
  the public stage functions it stands for.
"""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics, back_project
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.perception import pipeline as perception_pipeline
from mvee_avoidance.core.perception import segmentation
from mvee_avoidance.core.perception._segmentation_kernels import _crop_kernel
from mvee_avoidance.core.perception.primitives import (MERGE_EXCESS_RATIO, MERGE_MAX_EXCESS,
                                                       bounding_box, skeleton_capsules)
from mvee_avoidance.core.perception.skeleton import douglas_peucker, lift_pixels, skeleton_chains
from mvee_avoidance.core.perception.thinning import zhang_suen
from mvee_avoidance.testing import load_depth_mm

REAL_DEPTH = Path(__file__).resolve().parent / 'data' / 'real_depth'
REAL_PARAMS = dict(background_frames=0, workspace_min=[-3.0, -3.0, 0.5],
                   workspace_max=[3.0, 0.9, 3.5])


def real_frames():
    """[(intrinsics, depth)] of the six real frames (test/data/real_depth)."""
    info = json.loads((REAL_DEPTH / 'tue_people' / 'camera_info.json').read_text())
    tue = CameraIntrinsics.from_matrix(info['K'], info['width'], info['height'])
    frames = [(tue, load_depth_mm(p))
              for p in sorted((REAL_DEPTH / 'tue_people').glob('*_depth_mm.png'))]
    pcl = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    pcl_path = REAL_DEPTH / 'pcl_five_people' / 'five_people_depth_mm.png'
    frames.append((pcl, load_depth_mm(pcl_path)))
    return frames


def random_scene(rng, h=48, w=64):
    """Make a small depth image with holes, jumps, odd values; its camera; robot capsules."""
    intrinsics = CameraIntrinsics(fx=60.0, fy=62.0, cx=w / 2 - 0.5, cy=h / 2 + 0.3, width=w,
                                  height=h)
    depth = (1.5 + 0.8 * rng.random((h, w))).astype(np.float32)
    depth[rng.random((h, w)) < 0.3] = np.float32(1.0)        # a nearer layer: depth edges
    depth[rng.random((h, w)) < 0.1] = np.nan
    depth[0, :3] = [np.inf, -1.0, 0.0]
    q = rng.normal(size=4)
    extrinsics = CameraExtrinsics.from_pose(rng.normal(size=3) * 0.2, q / np.linalg.norm(q))
    points = back_project(np.where(np.isfinite(depth), depth, 2.0), intrinsics,
                          extrinsics).reshape(-1, 3)
    start = points[rng.integers(0, points.shape[0], 3)]
    end = start + rng.normal(size=(3, 3)) * 0.3
    end[2] = start[2]                                          # a degenerate segment (a sphere)
    return intrinsics, extrinsics, depth, (start, end, np.array([0.08, 0.12, 0.1]))


@pytest.mark.parametrize('seed', range(6))
def test_classify_matches_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    intrinsics, extrinsics, depth, robot = random_scene(rng)
    h, w = depth.shape
    background = (depth + rng.normal(0.0, 0.1, depth.shape)).astype(np.float32)
    background[rng.random((h, w)) < 0.1] = np.nan
    zone = (np.full((h, w), 1.2, np.float32), np.full((h, w), 1.9, np.float32))
    cases = [dict(), dict(background=background), dict(background=background, keep_out=zone),
             dict(robot_segments=robot),
             dict(robot_segments=robot, self_filter_depth_tolerance=0.05),
             dict(background=background, robot_segments=robot, self_filter_depth_tolerance=0.03,
                  keep_out=zone)]
    for case in cases:
        for threshold in (0.0, 0.03, 0.4):
            args = dict(min_depth=0.5, max_depth=4.5, workspace_min=[-1.5, -1.5, -1.0],
                        workspace_max=[1.5, 1.2, 3.0], depth_edge_threshold=threshold,
                        self_filter_margin=0.015, **case)
            codes, mask = segmentation.classify_pixels(depth, intrinsics, extrinsics, **args)
            ref_codes, ref_mask = segmentation._classify_reference(depth, intrinsics, extrinsics,
                                                                   **args)
            assert np.array_equal(codes, ref_codes), (case.keys(), threshold)
            assert np.array_equal(mask, ref_mask)
            assert len(np.unique(codes)) >= 3


def test_classify_matches_the_reference_on_real_frames():
    for intrinsics, depth in real_frames()[::2]:
        args = dict(min_depth=0.5, max_depth=4.5, workspace_min=REAL_PARAMS['workspace_min'],
                    workspace_max=REAL_PARAMS['workspace_max'], depth_edge_threshold=0.03)
        codes, _ = segmentation.classify_pixels(depth, intrinsics, CameraExtrinsics.identity(),
                                                **args)
        ref, _ = segmentation._classify_reference(depth, intrinsics, CameraExtrinsics.identity(),
                                                  **args)
        assert np.array_equal(codes, ref)
        assert np.count_nonzero(codes == segmentation.PIXEL_DEPTH_EDGE) > 1000


def crop_cases():
    """
    Yield crop cases from real frames' components.

    (labels, codes, depth, label, top, left, crop_h, crop_w) from real frames' components,
    with robot pixels sprinkled in, margins 1 to 60 (crops leaving the image).
    """
    rng = np.random.default_rng(7)
    for intrinsics, depth in real_frames()[::3]:
        pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(),
                                      PerceptionParameters.from_dict(REAL_PARAMS))
        result = pipeline.segmenter.segment(depth)
        codes = result.codes.copy()
        codes[(rng.random(codes.shape) < 0.05) & (result.labels == 0)] = segmentation.PIXEL_ROBOT
        for k in range(result.count):
            x0, y0, w, h = (int(v) for v in result.boxes[k])
            for margin in (1, 24, 60):
                yield (result.labels, codes, depth, int(result.label_values[k]), y0 - margin,
                       x0 - margin, h + 2 * margin, w + 2 * margin)


def test_crop_kernel_matches_the_numpy_reference():
    n = 0
    for case in crop_cases():
        args = case + (525.0, 530.0, 320.5, 240.0)
        fast, reference = _crop_kernel(*args), segmentation._crop_reference(*args)
        sums = 3                                      # the camera-frame sums: up to rounding
        for i, (a, b) in enumerate(zip(fast, reference)):
            assert a.shape == b.shape and a.dtype == b.dtype
            if i == sums:
                np.testing.assert_allclose(a, b, rtol=1e-10)
            else:
                assert np.array_equal(a, b, equal_nan=True)
        assert len(fast) == len(reference) == 4
        n += 1
    assert n >= 30


def model_obstacle_reference(crop, intrinsics, extrinsics, params):
    """model_obstacle as the composition of the public stage functions (axis model 'depth')."""
    mask = crop.mask
    skeleton = zhang_suen(mask)
    half_width = cv2.distanceTransform(crop.extent, cv2.DIST_L2, cv2.DIST_MASK_5)
    np.minimum(half_width, np.float32(np.hypot(*half_width.shape)), out=half_width)
    graph = skeleton_chains(skeleton, mask, half_width, params.spur_ratio,
                            params.extend_branch_ends)
    pixels, offsets, nodes = graph.chain_pixels, graph.chain_offsets, graph.branch_nodes
    assert pixels.shape[0] > 0
    surface, widths, points, radii = lift_pixels(crop.depth, pixels, half_width, intrinsics,
                                                 crop.origin, params.depth_window,
                                                 params.radius_model, extrinsics)
    assert np.isfinite(surface).all()
    vertices = douglas_peucker(np.column_stack([pixels, widths]), params.douglas_peucker_tolerance,
                               offsets)
    a, b, r = skeleton_capsules(points, radii, offsets, nodes, vertices,
                                params.capsule_radius_spread, params.capsule_radius_spread_ratio,
                                params.capsule_min_span, params.fit_capsule_axes,
                                MERGE_MAX_EXCESS, MERGE_EXCESS_RATIO)
    box = bounding_box(points, radii, inflation=params.radius_inflation)
    return a, b, r + params.radius_inflation, points, radii, pixels + np.asarray(crop.origin), box


@pytest.mark.parametrize('inflation', [0.0, 0.02])
def test_model_obstacle_matches_the_stage_functions(inflation):
    params = PerceptionParameters.from_dict(dict(REAL_PARAMS, radius_inflation=inflation))
    n = 0
    for intrinsics, depth in real_frames():
        pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(), params)
        result = pipeline.segmenter.segment(depth)
        for k in range(result.count):
            crop = segmentation.extract_component(result.labels, result.label_values[k],
                                                  result.boxes[k], depth, intrinsics,
                                                  result.codes, params.occlusion_margin)
            model = perception_pipeline.model_obstacle(crop, intrinsics, pipeline.extrinsics,
                                                       params)
            a, b, r, points, radii, pixels, box = model_obstacle_reference(
                crop, intrinsics, pipeline.extrinsics, params)
            for fast, reference in ((model.capsule_a, a), (model.capsule_b, b),
                                    (model.capsule_radius, r), (model.skeleton_points, points),
                                    (model.skeleton_radii, radii), (model.skeleton_pixels, pixels),
                                    (model.box.center, box.center),
                                    (model.box.rotation, box.rotation),
                                    (model.box.half_extents, box.half_extents)):
                assert fast.shape == reference.shape and np.array_equal(fast, reference)
            n += 1
    assert n >= 30


@pytest.mark.parametrize('seed', range(4))
def test_small_components_near_the_arm_match_a_dilation(seed):
    """
    Check label_components' box-by-box arm test against a dilation.

    label_components keeps a small component within 3 pixels of the arm: its box-by-box test
    against the plain one, ``cv2.dilate`` of the arm image with a 7x7 square.
    """
    rng = np.random.default_rng(seed)
    h, w = 90, 120
    mask = (cv2.GaussianBlur(rng.random((h, w)), (0, 0), 1.2) > 0.55).astype(np.uint8) * 255
    arm = np.zeros((h, w), dtype=bool)
    arm[rng.integers(0, h - 10):, rng.integers(0, w - 10):][:8, :30] = True
    arm[:3, :5] = True                                         # at the image border
    mask[arm] = 0
    labels, values, _, areas = segmentation.label_components(mask, 0, 40, 10000, arm=arm)
    count = int(labels.max()) + 1
    all_areas = np.bincount(labels.ravel(), minlength=count)[1:]
    near = np.bincount(labels[cv2.dilate(arm.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0],
                       minlength=count)[1:] > 0
    expected = np.flatnonzero((all_areas >= 40) | near) + 1
    assert np.array_equal(values, expected)
    assert np.array_equal(areas, all_areas[expected - 1])
    assert np.any(near & (all_areas < 40)) or seed > 0


@pytest.mark.parametrize('seed', range(5))
def test_chains_of_unpadded_crops_match_the_step_by_step_graph(seed):
    """
    Check skeleton_chains on unpadded crops against the step-by-step graph.

    skeleton_chains traces a skeleton with an empty outer ring as it is (no padded copy):
    the same graph as skeleton_graph (which always pads), its spurs pruned and its ends
    extended by the plain references, with and without skeleton pixels on the border.
    """
    from mvee_avoidance.core.perception.skeleton import (_extend_branch_ends_reference,
                                                         _prune_spurs_reference, skeleton_graph)
    rng = np.random.default_rng(seed)
    blobs = cv2.GaussianBlur(rng.random((70, 90)), (0, 0), 3.0)
    mask = (blobs > np.quantile(blobs, 0.6)).astype(np.uint8)
    for ring in (False, True):
        m = mask.copy()
        if ring:
            m[:, :12] = 1                                      # reaches the border
        else:
            m[0, :], m[-1, :], m[:, 0], m[:, -1] = 0, 0, 0, 0
        skeleton = zhang_suen(m)
        assert skeleton[[0, -1], :].any() or skeleton[:, [0, -1]].any() or not ring
        half_width = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_5)
        fast = skeleton_chains(skeleton, m, half_width, 1.0, True)
        slow = _extend_branch_ends_reference(
            _prune_spurs_reference(skeleton_graph(skeleton), half_width, 1.0), m, half_width)
        assert np.array_equal(fast.chain_pixels, slow.chain_pixels)
        assert np.array_equal(fast.chain_offsets, slow.chain_offsets)
        assert np.array_equal(fast.branch_nodes, slow.branch_nodes)
