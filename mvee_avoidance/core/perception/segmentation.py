"""
Obstacle segmentation of a depth image (METHOD.md section 2).

Per pixel, cheapest test first, one fused pass (numba) that back-projects only the pixels that
survive the tests before it:

1. a reading inside [min_depth, max_depth];
2. foreground: d < B - delta_bg for the background depth B (no background reading, or no
   background model at all, counts as foreground);
3. not just behind a depth edge (a much nearer 8-neighbour; **choice**, see below);
4. Pw inside the world-frame workspace box;
5. not the robot (**choice**, a depth test on top of METHOD.md's 3-D margin): Pw farther than
   r_i + delta_self from every robot segment i, *and* the reading not within the robot's own
   surface along its ray: the pixel is robot when the stretch of the ray within
   +/- delta_depth of the reading meets the capsule of radius r_i. So a hand a few centimetres
   in front of a link (the camera sees it, not the link) is kept, where a 3-D margin large
   enough to cover the sensor's depth noise (5 cm) stripped it; delta_self stays small
   (calibration and kinematic error, 1.5 cm).

Inside the **keep-out zone** (the arm's reach sphere plus a margin, above its mounting plane;
see :class:`KeepOutZone`) no reading is ever background: anything the arm can touch that is not
the arm is an obstacle, whether it was there while the background was learned or not (**choice**:
a person standing still in view during learning, or an object behind where the arm stood, would
otherwise be background for good). Outside the zone nothing the controller does depends on the
obstacles, and the background model only keeps them out of the work.

Then a morphological opening (cv2), 8-connected components (cv2.connectedComponents, with
areas and boxes from one numba pass, which is quicker than cv2.connectedComponentsWithStats)
and components under A_min pixels dropped: each remaining component is one obstacle mask M_k.
:func:`extract_component` crops one M_k for the skeleton, with its *extent*: M_k plus what may
hide part of it (robot pixels, nearer obstacles, depth-edge pixels) and, at the image border,
what lies beyond it. **choice**: the half-widths w_s are measured on the extent, so that the
arm passing in front of a person does not make the person thinner exactly where it is close.

**choice** (depth edges): connected components alone merge a person with whatever touches
them in the image at another depth (a second person behind, a table). Dropping the pixels that
lie just *behind* a depth jump cuts such contacts while the nearer object keeps its full
silhouette (its half-width feeds the radii), and removes the flying pixels real sensors produce
between the two. ``depth_edge_threshold = 0`` switches it off.

Background model: :class:`BackgroundModel` learns B as the per-pixel median of the first N
frames with the robot's pixels masked out (what the arm hides at start-up is filled in from
its surroundings, not learned as the arm), or loads it from an .npz written by
:meth:`BackgroundModel.save`; call :meth:`BackgroundModel.relearn` to learn it again from the
next N frames (e.g. after the scene changed or the camera moved). While it learns, the
segmentation reports ``background_ready`` False and no obstacles: perception then tells the
controller that it cannot vouch for free space, and the controller holds.

Occlusion (**choice**, after Flacco et al.'s depth-space view): where the arm, or another
obstacle, is nearer to the camera than an obstacle right next to it in the image, the obstacle
may continue behind it. :func:`extract_component` marks the occluder's pixels (and the missing
readings around them) next to the obstacle, up to ``occlusion_fill`` metres from it, as its
*hidden* part: a hidden limb may lie anywhere within that reach of the last point seen, so a
hidden pixel D metres aside gets the nearest depth the reach L allows, ds - sqrt(L^2 - D^2) (ds
the depth seen beside the occluder), never in front of the arm's back, of the other
obstacle's seen surface or, on a missing reading, of the nearest reading around it. The
hidden part is an assumption, found and modelled on a grid of ``HIDDEN_PART_BLOCK`` pixel
blocks, and only where a ray could come within
``occlusion_fill_range`` of the arm (farther, nothing it may hide can touch the arm): so a
forearm's length of fill behind every person in a crowd costs a few milliseconds, not a
hundred. **choice**: the hidden part is
modelled apart from what is seen (its own capsules, marked assumed,
core/perception/pipeline.py). Thinned together, the skeleton of a forearm
seen beside the arm ran across the arm's silhouette at the depth behind it and took the arm's
width for its own: a capsule swallowing the arm whose normals pointed anywhere, and in the
campaign the arm evaded into the real forearm (seeds 10, 39, 54 of mvee_campaign).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.perception._segmentation_kernels import (_classify_kernel,
                                                                  _coarse_fill_grid,
                                                                  _component_stats, _crop_kernel,
                                                                  _near_arm, _nearest_reading,
                                                                  _occlusion_fill)

__all__ = ['BackgroundModel', 'ComponentCrop', 'KeepOutZone', 'ObstacleSegmenter',
           'SegmentationResult',
           'as_robot_segments',
           'classify_pixels', 'extract_component', 'label_components',
           'PIXEL_NO_READING', 'PIXEL_DEPTH_EDGE', 'PIXEL_BACKGROUND', 'PIXEL_OUTSIDE_WORKSPACE',
           'PIXEL_ROBOT', 'PIXEL_OBSTACLE']

#: Pixel classes of :func:`classify_pixels`.
PIXEL_NO_READING = 0          # NaN, or outside [min_depth, max_depth]
PIXEL_DEPTH_EDGE = 1          # just behind a depth edge (tested after the background)
PIXEL_BACKGROUND = 2          # not nearer than the background by delta_bg
PIXEL_OUTSIDE_WORKSPACE = 3   # Pw outside the workspace box
PIXEL_ROBOT = 4               # within r_i + delta_self of a robot segment
PIXEL_OBSTACLE = 5            # foreground obstacle pixel (before opening / area filter)

#: An obstacle's hidden part (what the arm or a nearer obstacle may hide of it) is an
#: assumption: it is found and modelled on a grid of 4 x 4 pixel blocks (16 times fewer pixels
#: to fill and thin, a quarter of the capsules), see :func:`extract_component`.
HIDDEN_PART_BLOCK = 4


def as_robot_segments(robot_segments):
    """
    Normalise the robot's capsules to arrays.

    Parameters
    ----------
    robot_segments : None, (start, end, radius) or an object with ``start``, ``end``, ``radius``
        start, end (S, 3) segment endpoints in the world frame, metres; radius (S,) metres.
        A kinematics.RobotSkeleton qualifies.

    Returns
    -------
    (start, end, radius) : float64 arrays of shapes (S, 3), (S, 3), (S,); S = 0 for None.

    """
    if robot_segments is None:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    if all(hasattr(robot_segments, name) for name in ('start', 'end', 'radius')):
        start, end, radius = robot_segments.start, robot_segments.end, robot_segments.radius
    else:
        try:
            start, end, radius = robot_segments
        except (TypeError, ValueError):
            raise ValueError('robot_segments must be (start, end, radius) or have .start, .end, '
                             '.radius') from None
    start = (np.asarray(start, dtype=np.float64).reshape(-1, 3) if np.size(start)
             else np.zeros((0, 3)))
    end = np.asarray(end, dtype=np.float64).reshape(-1, 3) if np.size(end) else np.zeros((0, 3))
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    if not start.shape == end.shape or radius.shape != (start.shape[0],):
        raise ValueError(f'robot segments need start (S, 3), end (S, 3), radius (S,); got '
                         f'{start.shape}, {end.shape}, {radius.shape}')
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))
            and np.all(np.isfinite(radius))):
        raise ValueError('robot segments contain NaN or inf')
    if np.any(radius < 0):
        raise ValueError('robot segment radii must be >= 0')
    return start, end, radius


@dataclass(frozen=True)
class KeepOutZone:
    """
    Where no reading is background: a sphere above a plane, world frame.

    Attributes
    ----------
    center : tuple of 3 float
        Sphere centre, metres (the arm's shoulder: the fixed joint origin it reaches around).
    radius : float
        Sphere radius, metres (the arm's reach + its thickest link + a margin).
    min_z : float
        Points below this height (the arm's mounting plane: pedestal, table top, floor) are
        outside the zone, metres.

    """

    center: tuple
    radius: float
    min_z: float

    def __post_init__(self):
        center = tuple(float(v) for v in np.asarray(self.center, dtype=np.float64).reshape(3))
        if not (np.all(np.isfinite(center)) and np.isfinite(self.radius) and self.radius > 0
                and np.isfinite(self.min_z)):
            raise ValueError(f'keep-out zone needs a finite centre, radius > 0 and min_z, got '
                             f'{center}, {self.radius}, {self.min_z}')
        object.__setattr__(self, 'center', center)
        object.__setattr__(self, 'radius', float(self.radius))
        object.__setattr__(self, 'min_z', float(self.min_z))

    @classmethod
    def around_arm(cls, model, margin: float, min_z: float) -> 'KeepOutZone':
        """
        Return the zone of an ArmModel.

        its reach sphere grown by its thickest link and ``margin`` (m).
        """
        center, reach = model.reach_sphere()
        radius = reach + float(np.max(model.segment_radii)) + float(margin)
        return cls(tuple(center), radius, float(min_z))

    def contains(self, points) -> np.ndarray:
        """(N,) bool for world points (N, 3)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        inside = np.sum((p - np.asarray(self.center)) ** 2, axis=1) <= self.radius ** 2
        return inside & (p[:, 2] >= self.min_z)

    def depth_intervals(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics):
        """
        Per pixel, the depths whose back-projection lies in the zone: (lo, hi), (H, W) float32.

        Along pixel (u, v)'s ray P(d) = t + d R (x, y, 1) the zone is one interval of d (a
        sphere and a half-space are convex); lo > hi where the ray misses it.
        """
        # d = 1 steps, world
        rays = intrinsics.rays.reshape(-1, 3) @ np.asarray(extrinsics.rotation).T
        origin = (np.asarray(extrinsics.translation, dtype=np.float64).reshape(3)
                  - np.asarray(self.center))
        a = np.einsum('ij,ij->i', rays, rays)
        b = 2.0 * rays @ origin
        c = float(origin @ origin) - self.radius ** 2
        disc = b * b - 4.0 * a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        lo = np.where(disc >= 0, (-b - root) / (2.0 * a), np.inf)
        hi = np.where(disc >= 0, (-b + root) / (2.0 * a), -np.inf)
        # z(d) = t_z + d r_z >= min_z
        t_z, r_z = float(extrinsics.translation[2]), rays[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            bound = (self.min_z - t_z) / r_z
        lo = np.where(r_z > 1e-12, np.maximum(lo, bound), lo)
        hi = np.where(r_z < -1e-12, np.minimum(hi, bound), hi)
        flat = np.abs(r_z) <= 1e-12
        missed = flat & (t_z < self.min_z)
        lo = np.where(missed, np.inf, np.maximum(lo, 0.0))
        hi = np.where(missed, -np.inf, hi)
        shape = (intrinsics.height, intrinsics.width)
        return lo.astype(np.float32).reshape(shape), hi.astype(np.float32).reshape(shape)


def classify_pixels(depth_m, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics,
                    min_depth: float, max_depth: float, workspace_min, workspace_max,
                    background=None, background_margin: float = 0.05, robot_segments=None,
                    self_filter_margin: float = 0.05, depth_edge_threshold: float = 0.0,
                    self_filter_depth_tolerance: float = 0.0, keep_out=None):
    """
    Classify every pixel of a depth image (the per-pixel tests of METHOD.md section 2).

    Parameters
    ----------
    depth_m : numpy.ndarray, shape (H, W)
        Depth in metres, NaN = no reading. Converted to float32.
    intrinsics, extrinsics : CameraIntrinsics, CameraExtrinsics
        The camera; extrinsics map the optical frame to the world.
    min_depth, max_depth : float
        Valid range, metres.
    workspace_min, workspace_max : array_like, shape (3,)
        World-frame workspace box corners, metres.
    background : numpy.ndarray, shape (H, W), optional
        Background depth B, metres, NaN = no background reading (that pixel is foreground).
        None: every valid pixel is foreground.
    background_margin : float
        delta_bg, metres.
    robot_segments : optional
        See :func:`as_robot_segments`.
    self_filter_margin : float
        delta_self, metres: readings within r_i + delta_self of segment i are the robot.
    depth_edge_threshold : float
        Relative depth jump behind which pixels are dropped; 0 = off.
    self_filter_depth_tolerance : float
        delta_depth, metres: a reading is also the robot when the ray within +/- delta_depth of
        it meets segment i's capsule of radius r_i (0: the 3-D margin alone, METHOD.md's test).
    keep_out : KeepOutZone or (lo, hi) arrays, optional
        Readings inside the zone are never background (:meth:`KeepOutZone.depth_intervals`
        gives the per-pixel depth intervals; pass them to avoid recomputing them every frame).

    Returns
    -------
    codes : numpy.ndarray, shape (H, W), uint8
        PIXEL_* class of every pixel.
    mask : numpy.ndarray, shape (H, W), uint8
        255 where codes == PIXEL_OBSTACLE, else 0.

    """
    depth = np.ascontiguousarray(depth_m, dtype=np.float32)
    shape = (intrinsics.height, intrinsics.width)
    if depth.shape != shape:
        raise ValueError(f'depth image is {depth.shape}, intrinsics expect {shape}')
    if background is None:
        background_image = np.zeros((1, 1), dtype=np.float32)
    else:
        background_image = np.ascontiguousarray(background, dtype=np.float32)
        if background_image.shape != shape:
            raise ValueError(f'background is {background_image.shape}, depth image is {shape}')
    if keep_out is None:
        zone_lo = zone_hi = np.zeros((1, 1), dtype=np.float32)
    else:
        zone_lo, zone_hi = keep_out.depth_intervals(intrinsics, extrinsics) \
            if isinstance(keep_out, KeepOutZone) else keep_out
        zone_lo = np.ascontiguousarray(zone_lo, dtype=np.float32)
        zone_hi = np.ascontiguousarray(zone_hi, dtype=np.float32)
        if zone_lo.shape != shape or zone_hi.shape != shape:
            raise ValueError(f'keep-out intervals are {zone_lo.shape}, depth image is {shape}')
    tolerance = float(self_filter_depth_tolerance)
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError('self_filter_depth_tolerance must be >= 0 m, got '
                         f'{self_filter_depth_tolerance}')
    box_min = np.asarray(workspace_min, dtype=np.float64).reshape(3)
    box_max = np.asarray(workspace_max, dtype=np.float64).reshape(3)
    start, end, radius = as_robot_segments(robot_segments)
    axis = end - start
    length2 = np.einsum('ij,ij->i', axis, axis)
    inv_length2 = np.where(length2 > 0, 1.0 / np.where(length2 > 0, length2, 1.0), 0.0)
    reach = radius + float(self_filter_margin)
    if start.shape[0]:
        grow = max(reach.max(), radius.max() + 1.5 * tolerance)
        reach_min = np.minimum(start, end).min(axis=0) - grow
        reach_max = np.maximum(start, end).max(axis=0) + grow
    else:
        reach_min = reach_max = np.zeros(3)
    codes = np.empty(shape, dtype=np.uint8)
    mask = np.empty(shape, dtype=np.uint8)
    _classify_kernel(depth, background_image, background is not None, float(background_margin),
                     float(min_depth), float(max_depth), float(depth_edge_threshold),
                     float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx),
                     float(intrinsics.cy),
                     np.ascontiguousarray(extrinsics.rotation, dtype=np.float64),
                     np.ascontiguousarray(extrinsics.translation, dtype=np.float64).reshape(3),
                     box_min, box_max, start, axis, inv_length2, reach * reach, radius * radius,
                     tolerance, reach_min, reach_max, zone_lo, zone_hi, keep_out is not None,
                     codes, mask)
    return codes, mask


def _classify_reference(depth_m, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics,
                        min_depth, max_depth, workspace_min, workspace_max, background=None,
                        background_margin=0.05, robot_segments=None, self_filter_margin=0.05,
                        depth_edge_threshold=0.0, self_filter_depth_tolerance=0.0, keep_out=None):
    """
    Classify the pixels as :func:`classify_pixels` does, in plain numpy (the reference).

    The arguments are classify_pixels'; ``keep_out`` as (lo, hi) arrays.

    Each test on the whole image in turn, as the module docstring lists them: the depth edge
    by the eight shifted neighbour images (edge-replicated), the robot by the batched
    segment-capsule distances of core/geometry (the reading as a point against r_i +
    delta_self, its stretch of ray against r_i), the first test that fires setting the class.
    """
    from mvee_avoidance.core.geometry.distance import PrimitiveSet, segments_vs_primitives
    depth = np.asarray(depth_m, dtype=np.float32)
    h, w = depth.shape
    codes = np.full((h, w), PIXEL_OBSTACLE, dtype=np.uint8)
    decided = np.zeros((h, w), dtype=bool)

    def assign(where, code):
        where = where & ~decided
        codes[where] = code
        decided[where] = True

    with np.errstate(invalid='ignore'):
        assign(~((depth >= min_depth) & (depth <= max_depth)), PIXEL_NO_READING)
        if background is not None:
            b = np.asarray(background, dtype=np.float32)
            behind = np.isfinite(b) & (depth >= b - background_margin)
            if keep_out is not None:
                lo, hi = keep_out
                behind &= ~((lo <= depth) & (depth <= hi))
            assign(behind, PIXEL_BACKGROUND)
        if depth_edge_threshold > 0.0:
            padded = np.pad(depth, 1, mode='edge')
            nearer = depth * (1.0 - depth_edge_threshold)
            edge = np.zeros((h, w), dtype=bool)
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    if dr or dc:
                        edge |= padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] < nearer
            assign(edge, PIXEL_DEPTH_EDGE)
    rows, cols = np.mgrid[0:h, 0:w]
    rays_camera = np.stack([(cols - intrinsics.cx) / intrinsics.fx,
                            (rows - intrinsics.cy) / intrinsics.fy, np.ones((h, w))], axis=-1)
    rotation = np.asarray(extrinsics.rotation, dtype=np.float64)
    rays = rays_camera @ rotation.T
    translation = np.asarray(extrinsics.translation, dtype=np.float64).reshape(3)
    points = rays * depth[..., None] + translation
    with np.errstate(invalid='ignore'):
        inside = np.all((points >= np.asarray(workspace_min))
                        & (points <= np.asarray(workspace_max)), axis=-1)
    assign(~inside, PIXEL_OUTSIDE_WORKSPACE)
    start, end, radius = as_robot_segments(robot_segments)
    todo = ~decided
    if start.shape[0] and todo.any():
        p, ray = points[todo], rays[todo]
        zero = np.zeros(p.shape[0])
        grown = PrimitiveSet(capsule_a=start, capsule_b=end,
                             capsule_radius=radius + self_filter_margin)
        robot = (segments_vs_primitives(p, p, zero, grown).clearance <= 0.0).any(axis=1)
        tolerance = float(self_filter_depth_tolerance)
        if tolerance > 0.0:
            own = PrimitiveSet(capsule_a=start, capsule_b=end, capsule_radius=radius)
            robot |= (segments_vs_primitives(p - tolerance * ray, p + tolerance * ray, zero, own)
                      .clearance <= 0.0).any(axis=1)
        where = np.zeros((h, w), dtype=bool)
        where[todo] = robot
        assign(where, PIXEL_ROBOT)
    return codes, np.where(codes == PIXEL_OBSTACLE, 255, 0).astype(np.uint8)


#: "Touches the arm's silhouette": within 3 pixels of it, across the 1-pixel band just behind
#: a depth edge (what lies behind the arm's outline is coded PIXEL_DEPTH_EDGE), a missing mixed
#: pixel and what the opening takes off a component's outline.
_NEAR_ARM = np.ones((7, 7), dtype=np.uint8)


def label_components(mask, opening_kernel: int, min_area: int, max_components: int, arm=None):
    """
    Return opening, 8-connected components, small ones dropped (METHOD.md section 2, step 4).

    **choice**: a component that touches the arm's silhouette (``arm``, within 3 pixels) is
    kept whatever its area. The area filter is for speckle; next to the arm a small component is
    what is left
    of a hand or forearm whose rest the self-filter (or the arm in front of it) cut away: in
    campaign seed 97 the 177 visible pixels of a forearm 0.2 m from the arm, one side of the
    arm's silhouette, were dropped and the arm moved towards it seeing +0.45 m. (Flying pixels
    at the arm's own edges lie behind it and go as depth-edge pixels first.)

    Parameters
    ----------
    mask : numpy.ndarray, shape (H, W), uint8
        Non-zero = candidate obstacle pixel. Not modified.
    opening_kernel : int
        Side of the square structuring element, pixels; <= 1 = no opening.
    min_area : int
        A_min, pixels.
    max_components : int
        Keep only this many of the largest components.
    arm : numpy.ndarray of bool, shape (H, W), optional
        The arm's silhouette (``PIXEL_ROBOT``); components within 3 pixels of it are kept at any
        area.

    Returns
    -------
    labels : numpy.ndarray, shape (H, W), int32
        The connected-component labels of the opened mask, 0 = none; dropped components keep
        their labels (not relabelled, which would cost a pass over the image).
    label_values : numpy.ndarray, shape (K,), int32
        The label of each kept obstacle k (k = 0 .. K-1, in raster order of first pixel).
    boxes : numpy.ndarray, shape (K, 4), int
        Bounding box (x, y, width, height) of each obstacle, pixels (x = column).
    areas : numpy.ndarray, shape (K,), int
        Pixel count of each obstacle.

    """
    mask = np.ascontiguousarray(mask, dtype=np.uint8)
    if opening_kernel > 1:
        kernel = np.ones((int(opening_kernel), int(opening_kernel)), dtype=np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    # connectedComponents without stats, then one pass for area and box: together about a
    # quarter of what connectedComponentsWithStats costs here.
    count, labels = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    stats = _component_stats(labels, count)
    areas = stats[1:, 4]
    large = areas >= min_area
    if arm is not None and count > 1 and not large.all():
        # only the small components' boxes are looked at (the same as testing them against
        # cv2.dilate(arm, _NEAR_ARM), which cost a millisecond per frame with the arm in view)
        small = np.flatnonzero(~large)
        arm = np.ascontiguousarray(arm)
        arm = arm.view(np.uint8) if arm.dtype == np.bool_ else np.asarray(arm != 0, dtype=np.uint8)
        large[small] = _near_arm(labels, arm, stats, small + 1, _NEAR_ARM.shape[0] // 2)
    keep = np.flatnonzero(large)
    if keep.size > max_components:
        keep = np.sort(keep[np.argsort(-areas[keep], kind='stable')[:max_components]])
    boxes = stats[keep + 1, :4].copy()
    return labels, (keep + 1).astype(np.int32), boxes, areas[keep].copy()


@dataclass
class ComponentCrop:
    """
    One obstacle cropped to its bounding box plus a margin on every side.

    See :func:`extract_component`; parts beyond the image are padding.

    Crop pixel (r, c) is image pixel (origin[0] + r, origin[1] + c).

    Attributes
    ----------
    mask : numpy.ndarray, shape (h, w), uint8
        1 on M_k, 0 elsewhere: what is thinned.
    extent : numpy.ndarray, shape (h, w), uint8
        M_k plus the depth-edge pixels next to it and what may hide part of it: robot pixels
        and other obstacles' pixels within the crop nearer than M_k's farthest pixel;
        beyond the image border it repeats the border pixels. Its
        distance transform gives the half-widths w_s, so that occluders (the arm passing in
        front of a person) and the image border do not make the obstacle thinner than it is.
    depth : numpy.ndarray, shape (h, w), float32
        Depth on the mask, NaN elsewhere, metres.
    centroid_camera : numpy.ndarray, shape (3,)
        Mean camera-frame position of M_k's back-projected pixels, metres.
    origin : tuple of int
        Image (row, col) of crop pixel (0, 0).
    hidden_pixels : int
        Pixels where the robot or a nearer obstacle may hide the obstacle (``occlusion_fill``),
        counted in whole blocks of the coarse grid.
    hidden : tuple (ComponentCrop, CameraIntrinsics), optional
        That hidden part on the grid of ``HIDDEN_PART_BLOCK`` x ``HIDDEN_PART_BLOCK`` blocks
        (mask = extent = the hidden blocks, their assumed depth), with the intrinsics of that
        grid; None when nothing is hidden.

    """

    mask: np.ndarray
    extent: np.ndarray
    depth: np.ndarray
    centroid_camera: np.ndarray
    origin: tuple
    hidden_pixels: int = 0
    hidden: tuple | None = None

    def visible(self) -> 'ComponentCrop':
        """Return the crop of what is seen, without the hidden part."""
        if self.hidden is None:
            return self
        return ComponentCrop(self.mask, self.extent, self.depth, self.centroid_camera,
                             self.origin)

    def hidden_part(self) -> 'tuple | None':
        """Return the hidden part and its grid's intrinsics, or None when nothing is hidden."""
        return self.hidden


def _crop_reference(labels, codes, depth, label, top, left, crop_h, crop_w, fx, fy, cx, cy):
    """
    Crop one obstacle as :func:`_crop_kernel` does, in plain numpy (the reference).

    The same outputs; the sums up to rounding.

    The crop's inside is the part within the image; the extent is M_k, the depth-edge pixels
    with a reading and the other obstacles' and the robot's pixels nearer than M_k's farthest
    reading, repeated outwards where the crop leaves the image.
    """
    height, width = labels.shape
    r0, r1 = max(0, -top), min(crop_h, height - top)
    c0, c1 = max(0, -left), min(crop_w, width - left)
    window = (slice(top + r0, top + r1), slice(left + c0, left + c1))
    inside = (slice(r0, r1), slice(c0, c1))
    lab, code, d = labels[window], codes[window], depth[window]
    own = lab == label
    farthest = d[own].max() if own.any() else -np.inf
    with np.errstate(invalid='ignore'):
        occluder = ~own & (code != 1) & ((lab > 0) | (code == 4)) & (d < farthest)
    mask = np.zeros((crop_h, crop_w), np.uint8)
    mask[inside] = own
    crop_depth = np.full((crop_h, crop_w), np.nan, np.float32)
    crop_depth[inside] = np.where(own, d, np.float32(np.nan))
    extent = np.zeros((crop_h, crop_w), np.uint8)
    if r1 > r0 and c1 > c0:
        core = own | (~own & (code == 1) & np.isfinite(d)) | occluder
        extent = np.pad(core.astype(np.uint8), ((r0, crop_h - r1), (c0, crop_w - c1)), mode='edge')
    rows, cols = np.nonzero(own)
    z = d[own].astype(np.float64)
    x = (cols + left + c0 - cx) / fx * z
    y = (rows + top + r0 - cy) / fy * z
    sums = np.array([x.sum(), y.sum(), z.sum(), float(z.size)])
    return mask, crop_depth, extent, sums


#: Stand-in codes (every pixel an obstacle candidate) per image shape, for crops without codes.
_NO_CODES = {}


def extract_component(labels, label: int, box, depth_m, intrinsics: CameraIntrinsics,
                      codes=None, margin: int = 24, occlusion_fill: float = 0.0,
                      robot_thickness: float = 0.14,
                      fill_behind_obstacles: bool = False, robot_camera=None,
                      fill_range: float = np.inf) -> ComponentCrop:
    """
    One obstacle's mask, depth and width mask, cropped to its bounding box plus a margin.

    Parameters
    ----------
    labels : numpy.ndarray, shape (H, W), int32
        The obstacles' labels (0: none).
    label : int
        The obstacle's label value.
    box : array_like, (x, y, width, height)
        Its bounding box, pixels.
    depth_m : numpy.ndarray, shape (H, W), float32
        Depth, metres, NaN = no reading.
    intrinsics : CameraIntrinsics
        The camera's pinhole model.
    codes : numpy.ndarray, shape (H, W), uint8, optional
        The PIXEL_* classes; without them ``extent`` is ``mask`` and nothing is filled.
    margin : int
        Margin of the crop around the bounding box, pixels (>= 1). Occluders count for the
        width up to this far from M_k, so it bounds how much width an occlusion can restore.
    occlusion_fill : float
        How far (m) the obstacle is assumed to continue behind what hides it (0: not at all).
        On a grid of ``HIDDEN_PART_BLOCK`` pixel blocks around the obstacle, out to that far:
        robot blocks (and with ``fill_behind_obstacles`` other obstacles' blocks) nearer than
        the obstacle beside them, the depth-edge blocks between, and missing readings next to
        those occluders (their projector shadow) become its hidden part
        (``ComponentCrop.hidden``), at the nearest depth the reach allows, never in front of
        the robot's back (front + thickness), the other obstacle's seen surface or, on a
        missing reading, the nearest reading around it (``_occlusion_fill``).
    robot_thickness : float
        What the arm measures along a ray, metres (twice its thickest link's radius).
    fill_behind_obstacles : bool
        Other obstacles nearer than this one hide it too (False: only the robot does).
    robot_camera : tuple of numpy.ndarray, optional
        The arm's segments in the camera frame: start (S, 3), end (S, 3), radius (S,), metres.
        With them, pixels other than the robot's are filled only where their ray passes within
        ``fill_range`` of the arm's surface (beyond, a hidden part cannot come near the arm).
    fill_range : float
        That range, metres.

    Returns
    -------
    ComponentCrop

    """
    x0, y0, w, h = (int(value) for value in box)
    m = max(int(margin), 1)
    reach = 0
    if occlusion_fill > 0.0 and codes is not None:
        nearest = float(_nearest_reading(labels, depth_m, int(label), x0, y0, w, h))
        nearest = nearest if np.isfinite(nearest) else 1.0
        reach = int(np.ceil(intrinsics.fx * occlusion_fill / max(nearest, 0.1))) + 2
        # the fill's grid is made only where the robot or another obstacle is within reach:
        # without them nothing can hide the obstacle
        rows = slice(max(y0 - reach, 0), y0 + h + reach)
        cols = slice(max(x0 - reach, 0), x0 + w + reach)
        others = labels[rows, cols]
        hidden_by_others = fill_behind_obstacles and ((others > 0) & (others != label)).any()
        if not (hidden_by_others or (codes[rows, cols] == PIXEL_ROBOT).any()):
            reach = 0
    top, left, crop_h, crop_w = y0 - m, x0 - m, h + 2 * m, w + 2 * m
    codes_image = codes if codes is not None else _NO_CODES.get(labels.shape)
    if codes_image is None:
        codes_image = _NO_CODES.setdefault(labels.shape,
                                           np.full(labels.shape, PIXEL_OBSTACLE, np.uint8))
    mask, crop_depth, extent, sums = _crop_kernel(
        labels, codes_image, depth_m, int(label), top, left, crop_h, crop_w, float(intrinsics.fx),
        float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy))
    centroid = sums[:3] / sums[3] if sums[3] > 0 else np.full(3, np.nan)
    if codes is None:
        return ComponentCrop(mask, mask.copy(), crop_depth, centroid, (top, left))
    hidden, count = None, 0
    if reach:
        hidden, count = _hidden_part(labels, codes, depth_m, int(label), (x0, y0, w, h), reach,
                                     intrinsics, float(occlusion_fill), float(robot_thickness),
                                     fill_behind_obstacles, robot_camera, fill_range, centroid)
    return ComponentCrop(mask, extent, crop_depth, centroid, (top, left), count, hidden)


def _hidden_part(labels, codes, depth_m, label, box, reach, intrinsics, fill_distance,
                 robot_thickness, fill_behind_obstacles, robot_camera, fill_range, centroid):
    """
    Return what may hide of an obstacle on the coarse grid (its crop, intrinsics), and pixels.

    See :func:`extract_component`; (None, 0) when nothing is hidden. The pixel count is the
    blocks' (``HIDDEN_PART_BLOCK`` squared each).
    """
    k = HIDDEN_PART_BLOCK
    x0, y0, w, h = box
    top, left = (y0 - reach) // k, (x0 - reach) // k
    rows, cols = (y0 + h + reach) // k - top + 1, (x0 + w + reach) // k - left + 1
    own, own_depth, robot_depth, other_depth, edge_depth, missing, farthest = _coarse_fill_grid(
        labels, codes, depth_m, label, x0, y0, w, h, k, top, left, rows, cols)
    if not fill_behind_obstacles:
        other_depth[:] = np.nan
    occluders = np.isfinite(robot_depth) | (other_depth < farthest)
    if not occluders.any():
        return None, 0
    near = cv2.dilate(occluders.astype(np.uint8), np.ones((3, 3), np.uint8))
    readings = np.fmin(np.fmin(own_depth, robot_depth), np.fmin(other_depth, edge_depth))
    floor = cv2.erode(np.where(np.isfinite(readings), readings, np.inf).astype(np.float32),
                      np.ones((3, 3), np.uint8))          # the nearest reading around
    coarse = CameraIntrinsics(fx=intrinsics.fx / k, fy=intrinsics.fy / k,
                              cx=(intrinsics.cx - (k - 1) / 2.0) / k,
                              cy=(intrinsics.cy - (k - 1) / 2.0) / k,
                              width=-(-int(intrinsics.width) // k),
                              height=-(-int(intrinsics.height) // k))
    fill_depth = np.full((rows, cols), np.nan, dtype=np.float32)
    seg_a, seg_b, seg_reach2 = _ray_gate(robot_camera, fill_range)
    filled = _occlusion_fill(own, own_depth, robot_depth, other_depth, edge_depth,
                             missing & near, floor, coarse.fx, fill_distance, robot_thickness,
                             0.02, fill_depth, top, left, coarse.fy, coarse.cx, coarse.cy,
                             seg_a, seg_b, seg_reach2)
    if not filled:
        return None, 0
    hidden = np.isfinite(fill_depth).astype(np.uint8)
    return (ComponentCrop(hidden, hidden.copy(), fill_depth, centroid, (top, left)),
            coarse), int(filled) * k * k


def _ray_gate(robot_camera, fill_range: float):
    """
    Return the fill's robot gate: segment starts, ends (S, 3) and (radius + range)^2 (S,).

    Without the robot (or with an infinite range) one segment that every ray reaches.
    """
    if robot_camera is None or not np.isfinite(fill_range):
        return np.zeros((1, 3)), np.zeros((1, 3)), np.full(1, np.inf)
    start, end, radius = (np.ascontiguousarray(a, dtype=np.float64) for a in robot_camera)
    return (start.reshape(-1, 3), end.reshape(-1, 3),
            (radius.reshape(-1) + float(fill_range)) ** 2)


class BackgroundModel:
    """
    Per-pixel background depth B: the median of the first ``n_frames`` frames, or loaded.

    Readings the caller marks as the robot (``exclude``) are left out of the median; a pixel
    whose every reading was the robot (what the arm hides where it stands while the model
    learns) gets B from its surroundings (``cv2.inpaint``), so the arm's start-up silhouette is
    not learned as part of the scene. Pixels without any reading have no background (NaN) and
    always count as foreground. :meth:`relearn` forgets B and learns it again from the next
    frames.

    Parameters
    ----------
    n_frames : int
        Frames to learn from (>= 1).

    """

    def __init__(self, n_frames: int):
        if int(n_frames) < 1:
            raise ValueError(f'background n_frames must be >= 1, got {n_frames}')
        self.n_frames = int(n_frames)
        self._frames = []
        self._seen = None
        self._depth = None
        self.hidden_pixels = 0

    @property
    def ready(self) -> bool:
        """True once B is known (learned or loaded)."""
        return self._depth is not None

    @property
    def depth(self):
        """B, shape (H, W), float32 metres (NaN = no background reading); None while learning."""
        return self._depth

    @property
    def frames_seen(self) -> int:
        """Frames collected so far by the current learning run."""
        return self.n_frames if self.ready and not self._frames else len(self._frames)

    def add(self, depth_m, exclude=None) -> bool:
        """
        Feed one frame (H, W) metres while learning; returns :attr:`ready`. Ignored when ready.

        ``exclude``: (H, W) bool, readings that are not scene (the robot) and must not be learned.
        """
        if self.ready:
            return True
        depth = np.array(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f'depth image must be 2-D, got shape {depth.shape}')
        if self._frames and depth.shape != self._frames[0].shape:
            raise ValueError(f'depth image is {depth.shape}, earlier background frames were '
                             f'{self._frames[0].shape}')
        depth[~(depth > 0) | ~np.isfinite(depth)] = np.nan
        seen = np.isfinite(depth)
        self._seen = seen if self._seen is None else (self._seen | seen)
        if exclude is not None:
            exclude = np.asarray(exclude, dtype=bool)
            if exclude.shape != depth.shape:
                raise ValueError(f'exclude mask is {exclude.shape}, depth image is {depth.shape}')
            depth[exclude] = np.nan
        self._frames.append(depth)
        if len(self._frames) >= self.n_frames:
            stack = np.stack(self._frames)
            with np.errstate(all='ignore'):
                import warnings
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore', RuntimeWarning)   # all-NaN pixels -> NaN
                    median = np.nanmedian(stack, axis=0).astype(np.float32)
            hidden = self._seen & ~np.isfinite(median)
            self.hidden_pixels = int(np.count_nonzero(hidden))
            if self.hidden_pixels and np.isfinite(median).any():
                unknown = ~np.isfinite(median)
                filled = cv2.inpaint(np.where(unknown, 0.0, median).astype(np.float32),
                                     unknown.astype(np.uint8), 5, cv2.INPAINT_TELEA)
                median = np.where(hidden, filled, median).astype(np.float32)
            self._depth = median
            self._frames = []
            self._seen = None
        return self.ready

    def relearn(self):
        """Forget B and learn it again from the next ``n_frames`` frames."""
        self._frames = []
        self._seen = None
        self._depth = None

    reset = relearn

    def set(self, depth_m):
        """Use a given background depth (H, W) metres, NaN or <= 0 = no background reading."""
        depth = np.array(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f'background must be 2-D, got shape {depth.shape}')
        depth[~(depth > 0) | ~np.isfinite(depth)] = np.nan
        self._frames = []
        self._seen = None
        self._depth = depth

    def save(self, path):
        """Write B to an .npz file (key ``depth``, float32 metres)."""
        if not self.ready:
            raise ValueError('background model is not learned yet; nothing to save')
        np.savez_compressed(Path(path), depth=self._depth, n_frames=self.n_frames)

    @classmethod
    def load(cls, path) -> 'BackgroundModel':
        """Read a background written by :meth:`save` (or any .npz with a 2-D ``depth``)."""
        with np.load(Path(path)) as data:
            if 'depth' not in data:
                raise ValueError(f'{path}: no "depth" array in the background file')
            n_frames = int(data['n_frames']) if 'n_frames' in data else 1
            model = cls(max(n_frames, 1))
            model.set(data['depth'])
        return model


@dataclass
class SegmentationResult:
    """
    Obstacle masks of one frame.

    Attributes
    ----------
    codes : numpy.ndarray, shape (H, W), uint8
        PIXEL_* class of every pixel (before opening and the area filter).
    labels : numpy.ndarray, shape (H, W), int32
        Connected-component labels (see :func:`label_components`); obstacle k is
        ``labels == label_values[k]``. :meth:`obstacle_labels` gives 0 / k + 1 instead.
    label_values : numpy.ndarray, shape (K,), int32
    boxes : numpy.ndarray, shape (K, 4), int
        (x, y, width, height) of each obstacle's mask, pixels.
    areas : numpy.ndarray, shape (K,), int
        Pixels of each obstacle mask.
    background_ready : bool
        False while the background model is still learning (then K = 0).

    """

    codes: np.ndarray
    labels: np.ndarray
    label_values: np.ndarray
    boxes: np.ndarray
    areas: np.ndarray
    background_ready: bool = True

    @property
    def count(self) -> int:
        """K, the number of obstacles."""
        return int(self.boxes.shape[0])

    def mask(self, k: int) -> np.ndarray:
        """M_k as an (H, W) bool image."""
        if not 0 <= k < self.count:
            raise ValueError(f'obstacle index {k} out of range 0..{self.count - 1}')
        return self.labels == self.label_values[k]

    def obstacle_labels(self) -> np.ndarray:
        """(H, W) int32 image: 0 = no obstacle, k + 1 = obstacle k (for debug images)."""
        lut = np.zeros(int(self.labels.max(initial=0)) + 1, dtype=np.int32)
        lut[self.label_values] = np.arange(1, self.count + 1, dtype=np.int32)
        return lut[self.labels]

    def component(self, k: int, depth_m, intrinsics: CameraIntrinsics,
                  margin: int = 24) -> 'ComponentCrop':
        """:func:`extract_component` of obstacle k."""
        if not 0 <= k < self.count:
            raise ValueError(f'obstacle index {k} out of range 0..{self.count - 1}')
        return extract_component(self.labels, self.label_values[k], self.boxes[k],
                                 np.ascontiguousarray(depth_m, dtype=np.float32), intrinsics,
                                 self.codes, margin)


class ObstacleSegmenter:
    """
    Segmentation of successive depth frames of one camera, with its background model.

    Parameters
    ----------
    intrinsics, extrinsics : CameraIntrinsics, CameraExtrinsics
    params : PerceptionParameters
        Uses min_depth, max_depth, workspace_min/max, background_frames, background_margin,
        self_filter_margin, self_filter_depth_tolerance, opening_kernel, min_component_area,
        max_obstacles, depth_edge_threshold.
    background : BackgroundModel, optional
        A model to use (e.g. :meth:`BackgroundModel.load`); default: a new one learning from
        the first ``background_frames`` frames, or none when that is 0.
    keep_out : KeepOutZone, optional
        Where nothing is background (see the module docstring); None: no zone.
    fixed_robot : (start (B, 3), end (B, 3), radius (B,)), optional
        Capsules of robot parts that never move (kinematics.ArmModel.base_capsules), removed
        with the moving segments by the self-filter.

    Attributes
    ----------
    notes : list of str
        Things worth a warning found while learning the background (taken by the caller).

    """

    def __init__(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics, params,
                 background: BackgroundModel | None = None, keep_out: KeepOutZone | None = None,
                 fixed_robot=None):
        self.intrinsics = intrinsics
        self.extrinsics = extrinsics
        self.params = params
        if background is None and params.background_frames > 0:
            background = BackgroundModel(params.background_frames)
        if background is not None and background.ready:
            shape = (intrinsics.height, intrinsics.width)
            if background.depth.shape != shape:
                raise ValueError(f'background is {background.depth.shape}, '
                                 f'camera images are {shape}')
        self.background = background
        self.keep_out = keep_out
        self._zone = None if keep_out is None else keep_out.depth_intervals(intrinsics, extrinsics)
        self._fixed = as_robot_segments(fixed_robot)
        self.notes = []

    def _robot(self, robot_segments):
        start, end, radius = as_robot_segments(robot_segments)
        if not self._fixed[2].size:
            return start, end, radius
        return (np.concatenate([start, self._fixed[0]]), np.concatenate([end, self._fixed[1]]),
                np.concatenate([radius, self._fixed[2]]))

    def segment(self, depth_m, robot_segments=None) -> SegmentationResult:
        """
        Segment one frame (H, W) metres, NaN = no reading; see :func:`classify_pixels`.

        ``robot_segments``: the arm's capsules at the image time (None: no self-filter of the
        moving arm; its fixed parts are still removed).
        """
        p = self.params
        learning = self.background is not None and not self.background.ready
        background = None if self.background is None or learning else self.background.depth
        robot = self._robot(robot_segments)
        codes, mask = classify_pixels(depth_m, self.intrinsics, self.extrinsics, p.min_depth,
                                      p.max_depth, p.workspace_min, p.workspace_max, background,
                                      p.background_margin, robot, p.self_filter_margin,
                                      p.depth_edge_threshold, p.self_filter_depth_tolerance,
                                      self._zone)
        if learning:
            if self.background.add(depth_m, exclude=codes == PIXEL_ROBOT):
                self._after_learning()
                # this frame completed it: segment it against the new background
                learning = False
                codes, mask = classify_pixels(
                    depth_m, self.intrinsics, self.extrinsics, p.min_depth, p.max_depth,
                    p.workspace_min, p.workspace_max, self.background.depth, p.background_margin,
                    robot, p.self_filter_margin, p.depth_edge_threshold,
                    p.self_filter_depth_tolerance, self._zone)
            else:
                mask[:] = 0
        # without robot segments no pixel is PIXEL_ROBOT: no arm image to make and dilate
        labels, label_values, boxes, areas = label_components(
            mask, p.opening_kernel, p.min_component_area, p.max_obstacles,
            arm=codes == PIXEL_ROBOT if robot[2].size else None)
        return SegmentationResult(codes, labels, label_values, boxes, areas, not learning)

    def _after_learning(self):
        """Note what the new background holds inside the keep-out zone (it is not used there)."""
        depth = self.background.depth
        if self.background.hidden_pixels:
            self.notes.append(f'background learned; {self.background.hidden_pixels} pixels hidden '
                              'by the arm throughout were filled in from their surroundings')
        if self._zone is None:
            return
        lo, hi = self._zone
        with np.errstate(invalid='ignore'):
            occupied = (depth >= lo) & (depth <= hi)
        count = int(np.count_nonzero(occupied))
        if count >= self.params.min_component_area:
            rows, cols = np.nonzero(occupied)
            self.notes.append(
                f'{count} pixels seen while learning the background lie within the arm\'s reach '
                f'(image rows {rows.min()}-{rows.max()}, columns {cols.min()}-{cols.max()}): '
                'a person or an object in the workspace. They are not background: whatever is '
                'there is treated as an obstacle. Clear the workspace and relearn the background '
                '(or load one) if it is fixed scenery the arm may approach.')
