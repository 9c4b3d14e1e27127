"""Obstacle segmentation of a depth image (METHOD.md section 2).

Per pixel, cheapest test first, one fused pass (numba) that back-projects only the pixels that
survive the tests before it:

1. a reading inside [min_depth, max_depth];
2. foreground: d < B - delta_bg for the background depth B (no background reading, or no
   background model at all, counts as foreground);
3. not just behind a depth edge (a much nearer 8-neighbour; **choice**, see below);
4. Pw inside the world-frame workspace box;
5. not the robot: Pw farther than r_i + delta_self from every robot segment i.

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
frames (or loads it from an .npz written by :meth:`BackgroundModel.save`); call
:meth:`BackgroundModel.relearn` to learn it again from the next N frames (e.g. after the scene
changed or the camera moved).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numba import njit

from mvee_avoidance.core.camera import CameraExtrinsics, CameraIntrinsics

__all__ = ['BackgroundModel', 'ComponentCrop', 'ObstacleSegmenter', 'SegmentationResult',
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


def as_robot_segments(robot_segments):
    """Normalise the robot's capsules to arrays.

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
    start = np.asarray(start, dtype=np.float64).reshape(-1, 3) if np.size(start) else np.zeros((0, 3))
    end = np.asarray(end, dtype=np.float64).reshape(-1, 3) if np.size(end) else np.zeros((0, 3))
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    if not start.shape == end.shape or radius.shape != (start.shape[0],):
        raise ValueError(f'robot segments need start (S, 3), end (S, 3), radius (S,); got '
                         f'{start.shape}, {end.shape}, {radius.shape}')
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end)) and np.all(np.isfinite(radius))):
        raise ValueError('robot segments contain NaN or inf')
    if np.any(radius < 0):
        raise ValueError('robot segment radii must be >= 0')
    return start, end, radius


@njit(cache=True)
def _classify_kernel(depth, background, use_background, background_margin, min_depth, max_depth,
                     edge_threshold, fx, fy, cx, cy, rotation, translation, box_min, box_max,
                     seg_start, seg_axis, seg_inv_len2, seg_reach2, reach_min, reach_max,
                     codes, mask):
    h, w = depth.shape
    n_segments = seg_start.shape[0]
    for v in range(h):
        ray_y = (v - cy) / fy
        for u in range(w):
            d = depth[v, u]
            mask[v, u] = 0
            if not (d >= min_depth and d <= max_depth):    # NaN fails both
                codes[v, u] = 0
                continue
            if use_background:
                b = background[v, u]
                if b == b and d >= b - background_margin:  # b == b: b has a reading
                    codes[v, u] = 2
                    continue
            if edge_threshold > 0.0:
                # Clamped neighbour indices: at the border the pixel itself stands in, and it is
                # never nearer than itself. NaN neighbours compare False.
                nearer = d * (1.0 - edge_threshold)
                vm, vp = max(v - 1, 0), min(v + 1, h - 1)
                um, up = max(u - 1, 0), min(u + 1, w - 1)
                if ((depth[vm, um] < nearer) | (depth[vm, u] < nearer) | (depth[vm, up] < nearer)
                        | (depth[v, um] < nearer) | (depth[v, up] < nearer)
                        | (depth[vp, um] < nearer) | (depth[vp, u] < nearer) | (depth[vp, up] < nearer)):
                    codes[v, u] = 1
                    continue
            xc = (u - cx) / fx * d
            yc = ray_y * d
            px = rotation[0, 0] * xc + rotation[0, 1] * yc + rotation[0, 2] * d + translation[0]
            py = rotation[1, 0] * xc + rotation[1, 1] * yc + rotation[1, 2] * d + translation[1]
            pz = rotation[2, 0] * xc + rotation[2, 1] * yc + rotation[2, 2] * d + translation[2]
            if (px < box_min[0] or px > box_max[0] or py < box_min[1] or py > box_max[1]
                    or pz < box_min[2] or pz > box_max[2]):
                codes[v, u] = 3
                continue
            robot = False
            if (n_segments > 0 and reach_min[0] <= px <= reach_max[0] and reach_min[1] <= py <= reach_max[1]
                    and reach_min[2] <= pz <= reach_max[2]):
                for i in range(n_segments):
                    rx = px - seg_start[i, 0]
                    ry = py - seg_start[i, 1]
                    rz = pz - seg_start[i, 2]
                    t = (rx * seg_axis[i, 0] + ry * seg_axis[i, 1] + rz * seg_axis[i, 2]) * seg_inv_len2[i]
                    t = min(max(t, 0.0), 1.0)
                    ex = rx - t * seg_axis[i, 0]
                    ey = ry - t * seg_axis[i, 1]
                    ez = rz - t * seg_axis[i, 2]
                    if ex * ex + ey * ey + ez * ez <= seg_reach2[i]:
                        robot = True
                        break
            if robot:
                codes[v, u] = 4
                continue
            codes[v, u] = 5
            mask[v, u] = 255


def classify_pixels(depth_m, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics,
                    min_depth: float, max_depth: float, workspace_min, workspace_max,
                    background=None, background_margin: float = 0.05, robot_segments=None,
                    self_filter_margin: float = 0.05, depth_edge_threshold: float = 0.0):
    """Classify every pixel of a depth image (the per-pixel tests of METHOD.md section 2).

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
        delta_self, metres.
    depth_edge_threshold : float
        Relative depth jump behind which pixels are dropped; 0 = off.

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
    box_min = np.asarray(workspace_min, dtype=np.float64).reshape(3)
    box_max = np.asarray(workspace_max, dtype=np.float64).reshape(3)
    start, end, radius = as_robot_segments(robot_segments)
    axis = end - start
    length2 = np.einsum('ij,ij->i', axis, axis)
    inv_length2 = np.where(length2 > 0, 1.0 / np.where(length2 > 0, length2, 1.0), 0.0)
    reach = radius + float(self_filter_margin)
    if start.shape[0]:
        reach_min = np.minimum(start, end).min(axis=0) - reach.max()
        reach_max = np.maximum(start, end).max(axis=0) + reach.max()
    else:
        reach_min = reach_max = np.zeros(3)
    codes = np.empty(shape, dtype=np.uint8)
    mask = np.empty(shape, dtype=np.uint8)
    _classify_kernel(depth, background_image, background is not None, float(background_margin),
                     float(min_depth), float(max_depth), float(depth_edge_threshold),
                     float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy),
                     np.ascontiguousarray(extrinsics.rotation, dtype=np.float64),
                     np.ascontiguousarray(extrinsics.translation, dtype=np.float64).reshape(3),
                     box_min, box_max, start, axis, inv_length2, reach * reach, reach_min, reach_max,
                     codes, mask)
    return codes, mask


def label_components(mask, opening_kernel: int, min_area: int, max_components: int):
    """Opening, 8-connected components, small ones dropped (METHOD.md section 2, step 4).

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
    keep = np.flatnonzero(areas >= min_area)
    if keep.size > max_components:
        keep = np.sort(keep[np.argsort(-areas[keep], kind='stable')[:max_components]])
    boxes = stats[keep + 1, :4].copy()
    return labels, (keep + 1).astype(np.int32), boxes, areas[keep].copy()


@njit(cache=True)
def _component_stats(labels, count):
    """(count, 5) int64: x, y, width, height, area of every label (row 0: background)."""
    h, w = labels.shape
    x0 = np.full(count, w, dtype=np.int64)
    y0 = np.full(count, h, dtype=np.int64)
    x1 = np.full(count, -1, dtype=np.int64)
    y1 = np.full(count, -1, dtype=np.int64)
    area = np.zeros(count, dtype=np.int64)
    for v in range(h):
        for u in range(w):
            k = labels[v, u]
            if k > 0:
                area[k] += 1
                if u < x0[k]:
                    x0[k] = u
                if u > x1[k]:
                    x1[k] = u
                if v < y0[k]:
                    y0[k] = v
                y1[k] = v
    stats = np.zeros((count, 5), dtype=np.int64)
    for k in range(count):
        stats[k, 0] = x0[k]
        stats[k, 1] = y0[k]
        stats[k, 2] = x1[k] - x0[k] + 1
        stats[k, 3] = y1[k] - y0[k] + 1
        stats[k, 4] = area[k]
    return stats


@njit(cache=True)
def _extract_kernel(labels, codes, depth, label, top, left, fx, fy, cx, cy, mask, crop_depth,
                    occluder, edge_depth, mask_depth):
    height, width = labels.shape
    crop_h, crop_w = mask.shape
    sums = np.zeros(5)
    for r in range(max(0, -top), min(crop_h, height - top)):
        v = top + r
        for c in range(max(0, -left), min(crop_w, width - left)):
            u = left + c
            k = labels[v, u]
            d = depth[v, u]
            if k == label:
                mask[r, c] = 1
                crop_depth[r, c] = d
                mask_depth[r, c] = d
                sums[0] += (u - cx) / fx * d
                sums[1] += (v - cy) / fy * d
                sums[2] += d
                sums[3] += 1.0
            elif codes[v, u] == 1:
                edge_depth[r, c] = d
            elif k > 0 or codes[v, u] == 4:
                occluder[r, c] = d
                sums[4] += 1.0
    return sums




@dataclass
class ComponentCrop:
    """One obstacle cropped to its bounding box plus a margin on every side (see
    :func:`extract_component`; parts beyond the image are padding).

    Crop pixel (r, c) is image pixel (origin[0] + r, origin[1] + c).

    Attributes
    ----------
    mask : numpy.ndarray, shape (h, w), uint8
        1 on M_k, 0 elsewhere (the margin is 0): what is thinned.
    extent : numpy.ndarray, shape (h, w), uint8
        M_k plus the depth-edge pixels next to it and what may hide part of it: robot pixels
        and other obstacles' pixels nearer than the farthest M_k pixel within the margin;
        beyond the image border it repeats the border pixels. Its
        distance transform gives the half-widths w_s, so that occluders (the arm passing in
        front of a person) and the image border do not make the obstacle thinner than it is.
    depth : numpy.ndarray, shape (h, w), float32
        Depth on M_k, NaN elsewhere, metres.
    centroid_camera : numpy.ndarray, shape (3,)
        Mean camera-frame position of M_k's back-projected pixels, metres.
    origin : tuple of int
        Image (row, col) of crop pixel (0, 0).
    """

    mask: np.ndarray
    extent: np.ndarray
    depth: np.ndarray
    centroid_camera: np.ndarray
    origin: tuple


def extract_component(labels, label: int, box, depth_m, intrinsics: CameraIntrinsics,
                      codes=None, margin: int = 24) -> ComponentCrop:
    """One obstacle's mask, depth and width mask, cropped to its bounding box plus a margin.

    Parameters
    ----------
    labels : numpy.ndarray, shape (H, W), int32
    label : int
        The obstacle's label value.
    box : array_like, (x, y, width, height)
        Its bounding box, pixels.
    depth_m : numpy.ndarray, shape (H, W), float32
        Depth, metres, NaN = no reading.
    intrinsics : CameraIntrinsics
    codes : numpy.ndarray, shape (H, W), uint8, optional
        The PIXEL_* classes; without them ``extent`` is ``mask``.
    margin : int
        Margin of the crop around the bounding box, pixels (>= 1). Occluders count for the
        width up to this far from M_k, so it bounds how much width an occlusion can restore.

    Returns
    -------
    ComponentCrop
    """
    x0, y0, w, h = (int(value) for value in box)
    m = max(int(margin), 1)
    top, left, crop_h, crop_w = y0 - m, x0 - m, h + 2 * m, w + 2 * m
    mask = np.zeros((crop_h, crop_w), dtype=np.uint8)
    crop_depth = np.full((crop_h, crop_w), np.nan, dtype=np.float32)
    occluder = np.full((crop_h, crop_w), np.nan, dtype=np.float32)
    edge_depth = np.full((crop_h, crop_w), np.nan, dtype=np.float32)
    mask_depth = np.zeros((crop_h, crop_w), dtype=np.float32)
    codes_image = codes if codes is not None else np.zeros(labels.shape, dtype=np.uint8)
    sums = _extract_kernel(labels, codes_image, depth_m, int(label), top, left,
                           float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx),
                           float(intrinsics.cy), mask, crop_depth, occluder, edge_depth, mask_depth)
    centroid = sums[:3] / sums[3] if sums[3] > 0 else np.full(3, np.nan)
    if codes is None:
        return ComponentCrop(mask, mask.copy(), crop_depth, centroid, (top, left))
    extent = mask | np.isfinite(edge_depth).astype(np.uint8)
    if sums[4] > 0:
        farthest = cv2.dilate(mask_depth, np.ones((2 * m + 1,) * 2, np.uint8))
        with np.errstate(invalid='ignore'):
            extent |= (occluder < farthest).astype(np.uint8)   # NaN: not an occluder
    # Where the crop leaves the image, M_k continues out of view: replicate the image's border
    # row or column there (and the distance transform counts beyond its array as inside).
    height, width = labels.shape
    first_row, last_row = max(0, -top), min(crop_h, height - top) - 1
    first_col, last_col = max(0, -left), min(crop_w, width - left) - 1
    extent[:first_row] = extent[first_row]
    extent[last_row + 1:] = extent[last_row]
    extent[:, :first_col] = extent[:, first_col:first_col + 1]
    extent[:, last_col + 1:] = extent[:, last_col:last_col + 1]
    return ComponentCrop(mask, extent, crop_depth, centroid, (top, left))


class BackgroundModel:
    """Per-pixel background depth B: the median of the first ``n_frames`` frames, or loaded.

    Pixels without a reading in every learning frame have no background (NaN) and always count
    as foreground. :meth:`relearn` forgets B and learns it again from the next frames.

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
        self._depth = None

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

    def add(self, depth_m) -> bool:
        """Feed one frame (H, W) metres while learning; returns :attr:`ready`. Ignored when ready."""
        if self.ready:
            return True
        depth = np.array(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f'depth image must be 2-D, got shape {depth.shape}')
        if self._frames and depth.shape != self._frames[0].shape:
            raise ValueError(f'depth image is {depth.shape}, earlier background frames were '
                             f'{self._frames[0].shape}')
        depth[~(depth > 0) | ~np.isfinite(depth)] = np.nan
        self._frames.append(depth)
        if len(self._frames) >= self.n_frames:
            stack = np.stack(self._frames)
            with np.errstate(all='ignore'):
                import warnings
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore', RuntimeWarning)   # all-NaN pixels -> NaN
                    self._depth = np.nanmedian(stack, axis=0).astype(np.float32)
            self._frames = []
        return self.ready

    def relearn(self):
        """Forget B and learn it again from the next ``n_frames`` frames."""
        self._frames = []
        self._depth = None

    reset = relearn

    def set(self, depth_m):
        """Use a given background depth (H, W) metres, NaN or <= 0 = no background reading."""
        depth = np.array(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f'background must be 2-D, got shape {depth.shape}')
        depth[~(depth > 0) | ~np.isfinite(depth)] = np.nan
        self._frames = []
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
    """Obstacle masks of one frame.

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
    """Segmentation of successive depth frames of one camera, with its background model.

    Parameters
    ----------
    intrinsics, extrinsics : CameraIntrinsics, CameraExtrinsics
    params : PerceptionParameters
        Uses min_depth, max_depth, workspace_min/max, background_frames, background_margin,
        self_filter_margin, opening_kernel, min_component_area, max_obstacles,
        depth_edge_threshold.
    background : BackgroundModel, optional
        A model to use (e.g. :meth:`BackgroundModel.load`); default: a new one learning from
        the first ``background_frames`` frames, or none when that is 0.
    """

    def __init__(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics, params,
                 background: BackgroundModel | None = None):
        self.intrinsics = intrinsics
        self.extrinsics = extrinsics
        self.params = params
        if background is None and params.background_frames > 0:
            background = BackgroundModel(params.background_frames)
        if background is not None and background.ready:
            shape = (intrinsics.height, intrinsics.width)
            if background.depth.shape != shape:
                raise ValueError(f'background is {background.depth.shape}, camera images are {shape}')
        self.background = background

    def segment(self, depth_m, robot_segments=None) -> SegmentationResult:
        """Segment one frame (H, W) metres, NaN = no reading; see :func:`classify_pixels`."""
        p = self.params
        background = None
        if self.background is not None:
            if not self.background.ready:
                self.background.add(depth_m)
            if self.background.ready:
                background = self.background.depth
        learning = self.background is not None and background is None
        codes, mask = classify_pixels(depth_m, self.intrinsics, self.extrinsics, p.min_depth,
                                      p.max_depth, p.workspace_min, p.workspace_max, background,
                                      p.background_margin, robot_segments, p.self_filter_margin,
                                      p.depth_edge_threshold)
        if learning:
            mask[:] = 0
        labels, label_values, boxes, areas = label_components(
            mask, p.opening_kernel, p.min_component_area, p.max_obstacles)
        return SegmentationResult(codes, labels, label_values, boxes, areas, not learning)
