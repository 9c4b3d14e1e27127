"""
The perception pipeline: one depth frame in, obstacle primitives out (METHOD.md sections 1-4).

    depth (H, W) metres
      -> segmentation (range, background, depth edges, workspace box, robot self-filter,
         opening, 8-connected components, A_min)                     core/perception/segmentation
      -> per obstacle: Zhang-Suen skeleton of its mask               core/perception/thinning
      -> skeleton graph, spur pruning, branch ends, Douglas-Peucker  core/perception/skeleton
      -> lift to 3-D with radii (median depth, distance transform)   core/perception/skeleton
      -> capsules per polyline segment (split where the radius spreads,
         axes fitted to their spans), bounding box                   core/perception/primitives
      -> ids and velocities across frames                            core/perception/tracking
      -> occlusion shadows: what each obstacle may hide behind itself  core/perception/occlusion

No ROS here: perception_node wraps :class:`PerceptionPipeline` (and feeds ``robot_segments``
from the joint state nearest the image stamp, see core/perception/joint_history).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry.distance import PrimitiveSet
from mvee_avoidance.core.perception.occlusion import (robot_occlusion_depth, robot_samples,
                                                      shadow_capsules)
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.core.perception._primitives_kernels import (_bounding_box_kernel,
                                                                _capsules_kernel)
from mvee_avoidance.core.perception._skeleton_kernels import (_chains_kernel,
                                                              _douglas_peucker_kernel,
                                                              _lift_depth_kernel)
from mvee_avoidance.core.perception.primitives import (MERGE_EXCESS_RATIO, MERGE_MAX_EXCESS,
                                                       MERGE_SUMMARY_TOLERANCE, BoundingBox,
                                                       _merge_limits, assemble_primitives)
from mvee_avoidance.core.perception.segmentation import (BackgroundModel, ComponentCrop,
                                                         KeepOutZone, ObstacleSegmenter,
                                                         SegmentationResult, as_robot_segments,
                                                         extract_component)
from mvee_avoidance.core.perception.skeleton import lift_skeleton
from mvee_avoidance.core.perception.thinning import zhang_suen
from mvee_avoidance.core.perception.tracking import ObstacleTracker

__all__ = ['ObstacleModel', 'PerceptionPipeline', 'PerceptionResult', 'PerceptionParameters',
           'STAGES', 'model_obstacle']

#: Keys of :attr:`PerceptionResult.timings`, in pipeline order (plus 'total').
STAGES = ('segmentation', 'thinning', 'graph', 'lift', 'primitives', 'tracking')


@dataclass
class ObstacleModel:
    """
    The 3-D model of one obstacle, in the world frame.

    Attributes
    ----------
    capsule_a, capsule_b : numpy.ndarray, shape (n, 3)
        Capsule axis endpoints (= the 3-D skeleton polyline segments), metres.
    capsule_radius : numpy.ndarray, shape (n,)
        Radii including the safety inflation, metres.
    skeleton_points : numpy.ndarray, shape (P, 3)
        Every lifted skeleton pixel's axis point, metres.
    skeleton_radii : numpy.ndarray, shape (P,)
        r_s of each, metres (no inflation).
    skeleton_pixels : numpy.ndarray, shape (P, 2), int
        (row, col) image pixel of each.
    box : BoundingBox
        Inflated by the safety inflation.

    """

    capsule_a: np.ndarray
    capsule_b: np.ndarray
    capsule_radius: np.ndarray
    skeleton_points: np.ndarray
    skeleton_radii: np.ndarray
    skeleton_pixels: np.ndarray
    box: BoundingBox


@dataclass
class PerceptionResult:
    """
    Everything perception found in one frame.

    Attributes
    ----------
    stamp : float
        The image stamp, seconds.
    primitives : PrimitiveSet
        Every obstacle's capsules, then the capsules of what the arm may hide of each
        (``occlusion_fill``) and the rungs of their occlusion shadows
        (core/perception/occlusion.py), both
        marked ``capsule_assumed``, then (``emit_bounding_boxes``) one box per obstacle;
        ``obstacle_id`` holds the track ids.
    obstacle_ids : numpy.ndarray, shape (K,), int64
        Track id of each obstacle (stable across frames; -1 in an out-of-order frame for an
        obstacle matching no track).
    centroids : numpy.ndarray, shape (K, 3)
        World-frame mean of each obstacle's visible surface points, metres.
    velocities : numpy.ndarray, shape (K, 3)
        Filtered centroid velocity, m/s.
    obstacles : list of ObstacleModel
        Per obstacle, in the order of ``obstacle_ids``.
    segmentation : SegmentationResult
        Pixel classes and component labels (for the debug image).
    timings : dict
        Seconds spent per stage (:data:`STAGES`) and 'total'.
    background_ready : bool
        False while the background model is learning (then there are no obstacles, and the
        result must not be taken for free space).
    tracking_updated : bool
        False when the frame was out of order (tracks untouched).
    notes : list of str
        Warnings found with this frame (e.g. the workspace was not empty while the background
        was learned); each is reported once.
    hidden_pixels : int
        Pixels added to obstacles where the robot may hide them (occlusion fill).

    """

    stamp: float
    primitives: PrimitiveSet
    obstacle_ids: np.ndarray
    centroids: np.ndarray
    velocities: np.ndarray
    obstacles: list
    segmentation: SegmentationResult
    timings: dict = field(default_factory=dict)
    background_ready: bool = True
    tracking_updated: bool = True
    notes: list = field(default_factory=list)
    hidden_pixels: int = 0

    @property
    def skeleton_segments(self) -> np.ndarray:
        """3-D skeleton line segments for display, shape (M, 2, 3), metres."""
        if not self.obstacles:
            return np.zeros((0, 2, 3))
        a = np.concatenate([o.capsule_a for o in self.obstacles])
        b = np.concatenate([o.capsule_b for o in self.obstacles])
        return np.stack([a, b], axis=1)

    @property
    def skeleton_segment_ids(self) -> np.ndarray:
        """Obstacle id of each :attr:`skeleton_segments` row, shape (M,)."""
        if not self.obstacles:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate([np.full(o.capsule_a.shape[0], i, dtype=np.int64)
                               for i, o in zip(self.obstacle_ids, self.obstacles)])

    @property
    def capsules(self) -> PrimitiveSet:
        """
        The obstacles' own capsules.

        :attr:`primitives` without the occlusion-shadow rungs and the bounding boxes (what
        perception sees, not what it assumes hidden).
        """
        if not self.obstacles:
            return PrimitiveSet.empty()
        return PrimitiveSet(capsule_a=np.concatenate([o.capsule_a for o in self.obstacles]),
                            capsule_b=np.concatenate([o.capsule_b for o in self.obstacles]),
                            capsule_radius=np.concatenate(
                                [o.capsule_radius for o in self.obstacles]),
                            obstacle_id=self.skeleton_segment_ids)

    def skeleton_image(self) -> np.ndarray:
        """(H, W) bool image of every obstacle's skeleton pixels (for the debug image)."""
        image = np.zeros(self.segmentation.labels.shape, dtype=bool)
        for obstacle in self.obstacles:
            image[obstacle.skeleton_pixels[:, 0], obstacle.skeleton_pixels[:, 1]] = True
        return image


def model_obstacle(crop: ComponentCrop, intrinsics: CameraIntrinsics,
                   extrinsics: CameraExtrinsics, params: PerceptionParameters, timings=None):
    """
    Skeleton, 3-D lift and primitives of one obstacle (METHOD.md sections 3-4).

    Parameters
    ----------
    crop : ComponentCrop
        The obstacle's masks and depth
        (:func:`~mvee_avoidance.core.perception.segmentation.extract_component`).
        ``crop.mask`` is thinned; the half-widths w_s are the distance transform of
        ``crop.extent`` (**choice**: occluders and the image border must not make the obstacle
        thinner than it is); d_s comes from ``crop.depth``.
    intrinsics, extrinsics : CameraIntrinsics, CameraExtrinsics
        The camera's intrinsics and pose.
    params : PerceptionParameters
        The perception parameters.
    timings : dict, optional
        Seconds are added to its 'thinning', 'graph' (distance transform, graph, spurs, branch
        ends), 'lift' and 'primitives' (simplification, capsules, merging, box) entries.

    Returns
    -------
    ObstacleModel or None
        None when no skeleton pixel has a depth in its window.

    """
    mask, depth, origin = crop.mask, crop.depth, crop.origin
    clock = time.perf_counter
    t0 = clock()
    skeleton = zhang_suen(mask)
    t1 = clock()
    mask = np.ascontiguousarray(mask, dtype=np.uint8)
    half_width = cv2.distanceTransform(crop.extent, cv2.DIST_L2, cv2.DIST_MASK_5)
    # An extent without a single pixel outside it (an obstacle filling the view: the border is
    # repeated) has no distance to anything (FLT_MAX): bound it by the crop, what can be seen.
    # (Tested first: the maximum is a read-only pass, np.minimum with a scalar is 9x slower.)
    bound = np.float32(math.hypot(*half_width.shape))
    if half_width.max() > bound:
        np.minimum(half_width, bound, out=half_width)
    # The kernels of skeleton_chains, lift_pixels, douglas_peucker, skeleton_capsules and
    # bounding_box, called directly (the same numbers: their wrappers' checks and conversions
    # hold by construction here, and they cost a third of the stages on small obstacles).
    _, pixels, offsets, nodes = _chains_kernel(skeleton.view(np.uint8), mask, half_width,
                                               np.float32(params.spur_ratio),
                                               bool(params.extend_branch_ends))
    if pixels.shape[0] == 0:
        # Thinning can erase a tiny blob completely: fall back on its widest pixel.
        peak = np.unravel_index(int(np.argmax(np.where(mask > 0, half_width, -1.0))), mask.shape)
        pixels, offsets, nodes = np.array([peak]), np.array([0, 1]), np.full((1, 2), -1)
    t2 = clock()
    rotation, translation = _frame_arrays(extrinsics)
    surface, widths, points, radii = _lift_depth_kernel(
        np.ascontiguousarray(depth, dtype=np.float32),
        np.ascontiguousarray(pixels, dtype=np.int64),
        half_width, int(params.depth_window), 0.5 * (intrinsics.fx + intrinsics.fy),
        float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy),
        int(origin[0]), int(origin[1]), params.radius_model == 'paper', rotation, translation)
    valid = np.isfinite(surface)
    if not valid.all():
        # A skeleton pixel without depth in its window (not expected: skeleton pixels are
        # mask pixels, which have depth): drop it, its chain continues on both sides.
        counts = np.add.reduceat(valid.astype(np.int64), offsets[:-1])
        offsets = np.concatenate([[0], np.cumsum(counts[counts > 0])])
        nodes = nodes[counts > 0]
        pixels, surface, widths, points, radii = (pixels[valid], surface[valid], widths[valid],
                                                  points[valid], radii[valid])
        if pixels.shape[0] == 0:
            if timings is not None:
                _add_times(timings, t0, t1, t2, clock(), clock())
            return None
    if params.axis_model != 'depth':
        points_camera, radii = lift_skeleton(pixels[:, 0], pixels[:, 1], surface, widths,
                                             intrinsics, origin, params.radius_model, offsets,
                                             params.axis_model)
        points = extrinsics.to_world(points_camera)
    t3 = clock()
    # **choice**: simplify in (row, col, w_s), not (row, col) only. A capsule takes the largest
    # radius along its segment, so a segment leaving a wide junction (shoulder) along a thin
    # limb would carry the junction's radius along the whole limb, far outside the silhouette;
    # with the width as a third coordinate a segment also ends where the width changes by more
    # than the tolerance.
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    simplify = np.empty((pixels.shape[0], 3))
    simplify[:, :2] = pixels
    simplify[:, 2] = widths
    vertex = _douglas_peucker_kernel(simplify, offsets, float(params.douglas_peucker_tolerance))
    vertex[offsets[:-1]] = True                 # (it keeps them anyway)
    vertex[offsets[1:] - 1] = True
    # **choice**: a capsule takes the largest radius of its span, which the (row, col, w_s)
    # tolerance does not bound (a taper, or the wide bend of an elbow at the end of a forearm
    # span, stays within it): split spans whose metric radii spread too much, and fit each
    # capsule's axis to its span (METHOD.md section 4 takes the vertices). Then merge
    # neighbouring capsules while every lifted sphere stays inside a capsule and each merged
    # capsule (radius R) stays within max(MERGE_MAX_EXCESS, MERGE_EXCESS_RATIO R) of the ones it
    # replaces, absorbing contained capsules on the way (**choice**: a person is a few tens of
    # capsules instead of up to a hundred); see core/perception/primitives.merge_capsules.
    points = np.ascontiguousarray(points, dtype=np.float64)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    capsule_a, capsule_b, capsule_r, _ = _capsules_kernel(
        points, radii, offsets, np.ascontiguousarray(nodes, dtype=np.int64).reshape(-1, 2), vertex,
        float(params.capsule_radius_spread), float(params.capsule_radius_spread_ratio),
        int(params.capsule_min_span), bool(params.fit_capsule_axes), *_MERGE_LIMITS,
        MERGE_SUMMARY_TOLERANCE, 1e-9)
    ok, center, box_rotation, half = _bounding_box_kernel(points, radii, True)
    if not ok:
        raise ValueError('bounding_box points and radii must be finite, radii >= 0')
    box = BoundingBox(center, box_rotation, half + float(params.radius_inflation))
    model = ObstacleModel(capsule_a, capsule_b, capsule_r + params.radius_inflation, points, radii,
                          pixels + np.asarray(origin), box)
    if timings is not None:
        _add_times(timings, t0, t1, t2, t3, clock())
    return model


#: merge_capsules' limits as skeleton_capsules passes them (primitives._merge_limits).
_MERGE_LIMITS = _merge_limits(MERGE_MAX_EXCESS, MERGE_EXCESS_RATIO, None)


def _frame_arrays(extrinsics: CameraExtrinsics):
    """Return the extrinsics' rotation (3, 3) and translation (3,), C-contiguous float64."""
    return (np.ascontiguousarray(extrinsics.rotation, dtype=np.float64),
            np.ascontiguousarray(extrinsics.translation, dtype=np.float64).reshape(3))


def _add_times(timings, t0, t1, t2, t3, t4):
    timings['thinning'] = timings.get('thinning', 0.0) + (t1 - t0)
    timings['graph'] = timings.get('graph', 0.0) + (t2 - t1)
    timings['lift'] = timings.get('lift', 0.0) + (t3 - t2)
    timings['primitives'] = timings.get('primitives', 0.0) + (t4 - t3)


class PerceptionPipeline:
    """
    Depth frames of one camera -> obstacle primitives with ids and velocities.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
    extrinsics : CameraExtrinsics
        Camera optical frame in the world (robot base) frame.
    params : PerceptionParameters, optional
        Default: config/perception.yaml.
    background : BackgroundModel, optional
        A loaded background (:meth:`BackgroundModel.load`); default: learned from the first
        ``params.background_frames`` frames (none when that is 0).
    arm : kinematics.ArmModel, optional
        The arm the self-filter removes: its fixed parts (``base_capsules``) are removed from
        every frame and, with ``params.keep_out``, its reach sphere is the keep-out zone
        (:class:`~mvee_avoidance.core.perception.segmentation.KeepOutZone`). None: neither (a
        camera with
        no arm in view).

    Notes
    -----
    Re-learn the background with :meth:`relearn_background`; save it with
    ``pipeline.background.save(path)``.

    """

    def __init__(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics,
                 params: PerceptionParameters | None = None,
                 background: BackgroundModel | None = None, arm=None):
        if not isinstance(intrinsics, CameraIntrinsics):
            raise ValueError('intrinsics must be a CameraIntrinsics, got '
                             f'{type(intrinsics).__name__}')
        if not isinstance(extrinsics, CameraExtrinsics):
            raise ValueError('extrinsics must be a CameraExtrinsics, got '
                             f'{type(extrinsics).__name__}')
        self.params = params if params is not None else PerceptionParameters.defaults()
        self.intrinsics = intrinsics
        self.extrinsics = extrinsics
        keep_out = fixed = None
        if arm is not None:
            fixed = (arm.base_capsules.start, arm.base_capsules.end, arm.base_capsules.radius)
            if self.params.keep_out:
                keep_out = KeepOutZone.around_arm(arm, self.params.keep_out_margin,
                                                  self.params.keep_out_min_z)
        self.keep_out = keep_out
        self.segmenter = ObstacleSegmenter(intrinsics, extrinsics, self.params, background,
                                           keep_out, fixed)
        self.tracker = ObstacleTracker(self.params.track_gate, self.params.velocity_smoothing,
                                       self.params.track_max_gap)

    @property
    def background(self) -> BackgroundModel | None:
        """The background model (None when running without one)."""
        return self.segmenter.background

    def relearn_background(self):
        """
        Learn the background again from the next ``background_frames`` frames.

        Learn the background again from the next ``background_frames`` frames (no obstacles
        are reported meanwhile). Needs ``background_frames`` > 0 or a loaded model.
        """
        if self.segmenter.background is None:
            if self.params.background_frames <= 0:
                raise ValueError('cannot relearn the background: background_frames is 0 and no '
                                 'background model was given')
            self.segmenter.background = BackgroundModel(self.params.background_frames)
        self.segmenter.background.relearn()

    def reset_tracks(self):
        """Forget every obstacle track (e.g. after a jump of the clock)."""
        self.tracker.reset()

    def process(self, depth_m, stamp: float, robot_segments=None) -> PerceptionResult:
        """
        Run the whole pipeline on one frame.

        Parameters
        ----------
        depth_m : numpy.ndarray, shape (H, W)
            Depth in metres, float32 (other float types are converted), NaN = no reading.
        stamp : float
            Image time, seconds.
        robot_segments : optional
            The arm's capsules at the image time for the self-filter: (start (S, 3),
            end (S, 3), radius (S,)) in the world frame, or an object with those attributes
            (kinematics.RobotSkeleton). None: no self-filter.

        Returns
        -------
        PerceptionResult

        """
        clock = time.perf_counter
        t_start = clock()
        depth = np.asarray(depth_m)
        shape = (self.intrinsics.height, self.intrinsics.width)
        if depth.shape != shape:
            raise ValueError(f'depth image is {depth.shape}, the camera gives {shape}')
        if depth.dtype.kind != 'f':
            raise ValueError(f'depth image must be float metres, got dtype {depth.dtype}')
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        stamp = float(stamp)
        if not np.isfinite(stamp):
            raise ValueError(f'stamp must be finite, got {stamp}')
        timings = {stage: 0.0 for stage in STAGES}
        segmentation = self.segmenter.segment(depth, robot_segments)
        notes, self.segmenter.notes = self.segmenter.notes, []
        timings['segmentation'] = clock() - t_start
        starts, ends, radii = as_robot_segments(robot_segments)
        thickness = 2.0 * float(radii.max()) if radii.size else 0.0
        robot_camera = ((self.extrinsics.to_camera(starts), self.extrinsics.to_camera(ends),
                         radii) if radii.size else None)

        models, hidden_models, centroids = [], [], []
        hidden = 0
        for k in range(segmentation.count):
            t0 = clock()
            crop = extract_component(segmentation.labels, segmentation.label_values[k],
                                     segmentation.boxes[k], depth, self.intrinsics,
                                     segmentation.codes, self.params.occlusion_margin,
                                     self.params.occlusion_fill if radii.size else 0.0, thickness,
                                     self.params.occlusion_fill_obstacles, robot_camera,
                                     self.params.occlusion_fill_range)
            hidden += crop.hidden_pixels
            timings['segmentation'] += clock() - t0
            # what is seen and what the arm may hide of it, modelled apart
            # (core/perception/segmentation.py)
            model = model_obstacle(crop.visible(), self.intrinsics, self.extrinsics, self.params,
                                   timings)
            if model is not None:
                models.append(model)
                centroids.append(crop.centroid_camera)
                part = crop.hidden_part()             # (crop, intrinsics) on a coarse grid
                hidden_models.append(None if part is None else model_obstacle(
                    part[0], part[1], self.extrinsics, self.params, timings))

        t0 = clock()
        centroids = (self.extrinsics.to_world(np.array(centroids)) if centroids
                     else np.zeros((0, 3)))
        update = self.tracker.update(stamp, centroids)
        timings['tracking'] = clock() - t0

        t0 = clock()
        center = np.asarray(self.extrinsics.translation, dtype=np.float64).reshape(3)
        shadow_ids = None
        capsules = [(int(i), m.capsule_a, m.capsule_b, m.capsule_radius)
                    for i, m in zip(update.ids, models)]
        n_seen = sum(len(c[3]) for c in capsules)
        capsules += [(int(i), m.capsule_a, m.capsule_b, m.capsule_radius)
                     for i, m in zip(update.ids, hidden_models) if m is not None]
        if models and self.params.occlusion_depth > 0.0:
            # what the obstacles may hide behind themselves (core/perception/occlusion.py), all
            # in one call; the shadow of a capsule hiding part of the arm reaches past it
            own_a = np.concatenate([c[1] for c in capsules])
            own_b = np.concatenate([c[2] for c in capsules])
            own_r = np.concatenate([c[3] for c in capsules])
            owner = np.concatenate([np.full(len(c[3]), c[0], dtype=np.int64) for c in capsules])
            depth = np.full(own_r.shape, self.params.occlusion_depth)
            samples, sample_radius = robot_samples(*as_robot_segments(robot_segments))
            if samples.shape[0]:
                depth = np.maximum(depth, robot_occlusion_depth(own_a, own_b, own_r, center,
                                                                samples, sample_radius))
            sa, sb, sr, source = shadow_capsules(own_a, own_b, own_r, center, depth)
            if sr.size:
                capsules.append((-1, sa, sb, sr))      # the rungs' ids are their capsules', below
                shadow_ids = owner[source]
        n_capsules = sum(len(c[3]) for c in capsules)
        boxes = ([(int(i), m.box) for i, m in zip(update.ids, models)]
                 if self.params.emit_bounding_boxes else [])
        # the extra fields at once (a PrimitiveSet validates and copies on construction)
        capsule_ids = None
        if shadow_ids is not None:
            capsule_ids = np.concatenate([np.full(len(c[3]), c[0], dtype=np.int64)
                                          for c in capsules])
            capsule_ids[n_capsules - shadow_ids.size:n_capsules] = shadow_ids
        box_margin = np.full(len(boxes), self.params.bounding_box_margin) if boxes else None
        assumed = None
        if n_capsules > n_seen:                        # the hidden parts and the shadow rungs
            assumed = np.zeros(n_capsules, dtype=bool)
            assumed[n_seen:] = True
        primitives = assemble_primitives(capsules, boxes, capsule_ids, box_margin, assumed)
        timings['primitives'] += clock() - t0
        timings['total'] = clock() - t_start
        return PerceptionResult(stamp, primitives, update.ids, centroids, update.velocities,
                                models, segmentation, timings, segmentation.background_ready,
                                update.updated, notes, hidden)
