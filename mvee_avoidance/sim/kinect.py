"""
A synthetic depth camera: Kinect v1 geometry, pybullet TinyRenderer depth, a sensor error model.

Conventions (METHOD.md section 1): pixel (u, v) is column u, row v, its centre at integer
coordinates; intrinsics K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; the camera optical frame is
REP 103 (x right, y down, z forward); depth is the optical z, metres. A world point Pw appears
at pixel K Pc / z with Pc = R_wc^T (Pw - t_wc).

Rendering: `DepthCamera.render_raw` calls pybullet's getCameraImage with ER_TINY_RENDERER and an
OpenGL projection matrix built from K so that the rendered pixel (u, v) samples exactly the ray
of K^-1 (u, v, 1). TinyRenderer samples pixel centres at integer window coordinates and flips
rows (row r is window y = H - 1 - r); `opengl_projection` accounts for both. Metric depth comes
from linearising the depth buffer d in [0, 1] with the near/far planes: z = f n / (f - d (f - n)).
SimWorld composes frames from a cached scenery layer and a culled render of the moving bodies,
or ray-casts those exactly (camera `renderer: analytic`, mvee_avoidance.sim.raycast).

Sensor model (`apply_sensor_model`), each part switchable:

* axial noise, Gaussian with sigma(z) = a + b (z - z0)^2: the quadratic growth of Kinect v1
  random error with distance (the form fitted by Nguyen, Izadi & Lovell, 3DIMPVT 2012;
  defaults 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2, which gives the ~4 cm at 5 m that Khoshelham &
  Elberink, Sensors 2012, report);
* projector shadows: the IR projector sits `projector_baseline` to the side of the IR camera, so
  background just beside a nearer object receives no pattern and has no reading (the band of
  missing pixels beside every silhouette in real Kinect images), computed with the stereo
  ordering constraint along each row;
* mixed pixels at depth discontinuities go missing with a probability;
* readings outside [min_range, max_range] are missing; 1 mm quantisation (16UC1 in mm, 0 = no
  reading; 32FC1 in m, NaN = no reading).

The normals of the axial noise come from a fixed bank of pre-drawn standard normals
(`normal_bank`), read at an offset drawn per frame; see apply_sensor_model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from mvee_avoidance.core.geometry.camera import CameraIntrinsics
from mvee_avoidance.core.geometry.transforms import (look_at_rotation, matrix_to_quaternion,
                                                     quaternion_to_matrix)
from mvee_avoidance.sim import _kinect_kernels as _kernels
from mvee_avoidance.core.validation import finite_array
from mvee_avoidance.sim.config import CameraConfig, NoiseConfig

#: Per-pixel ground-truth labels.
LABEL_NONE = 0
LABEL_STATIC = 1
LABEL_ROBOT = 2
LABEL_PERSON = 3
LABEL_NAMES = {LABEL_NONE: 'none', LABEL_STATIC: 'static', LABEL_ROBOT: 'robot',
               LABEL_PERSON: 'person'}


def pose_from_look_at(eye, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """
    Pose of an optical frame at `eye` looking at `target` with `up` up in the image.

    Returns
    -------
    position : numpy.ndarray, shape (3,)
    quaternion : numpy.ndarray, shape (4,), (x, y, z, w)

    """
    rotation = look_at_rotation(eye, target, up)
    return np.asarray(eye, dtype=np.float64).copy(), matrix_to_quaternion(rotation)


def opengl_projection(intrinsics: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    """
    (4, 4) OpenGL projection that makes TinyRenderer's pixel (u, v) sample ray K^-1 (u, v, 1).

    Derivation: in the OpenGL eye frame (x right, y up, looking down -z) a point at depth z has
    x_ndc = P00 x / z - P02 and window x = (x_ndc + 1) W / 2; TinyRenderer samples column u at
    window x = u, so P00 = 2 fx / W and P02 = 1 - 2 cx / W. Rows are flipped (row v at window
    y = H - 1 - v) and the optical y axis points down, which gives P11 = 2 fy / H and
    P12 = 2 (cy + 1) / H - 1.
    """
    w, h = intrinsics.width, intrinsics.height
    projection = np.zeros((4, 4))
    projection[0, 0] = 2.0 * intrinsics.fx / w
    projection[0, 2] = 1.0 - 2.0 * intrinsics.cx / w
    projection[1, 1] = 2.0 * intrinsics.fy / h
    projection[1, 2] = 2.0 * (intrinsics.cy + 1.0) / h - 1.0
    projection[2, 2] = -(far + near) / (far - near)
    projection[2, 3] = -2.0 * far * near / (far - near)
    projection[3, 2] = -1.0
    return projection


def opengl_view(rotation_wc: np.ndarray, translation_wc: np.ndarray) -> np.ndarray:
    """(4, 4) world -> OpenGL eye transform for an optical frame with pose (R_wc, t_wc)."""
    # optical (x right, y down, z forward) -> GL (y up, -z forward)
    flip = np.diag([1.0, -1.0, -1.0])
    view = np.eye(4)
    view[:3, :3] = flip @ rotation_wc.T
    view[:3, 3] = -flip @ rotation_wc.T @ translation_wc
    return view


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """
    Metric depth (m, float64) from an OpenGL depth buffer d in [0, 1].

    z = f n / (f - d (f - n)).
    """
    d = np.asarray(buffer, dtype=np.float64)
    return far * near / (far - d * (far - near))


def axial_sigma(z, axial) -> np.ndarray:
    """Return standard deviation (m) of the axial noise at depth z (m): a + b (z - z0)^2."""
    a, b, z0 = axial
    z = np.asarray(z, dtype=np.float64)
    return a + b * (z - z0) ** 2


#: Standard normals in the shared bank the axial noise is read from (float32, 16 MB).
NORMAL_BANK_SIZE = 1 << 22
_NORMAL_BANK_SEED = 20120312
_normal_bank = None


def normal_bank() -> np.ndarray:
    """
    Return the process-wide bank of NORMAL_BANK_SIZE standard normals (float32, read-only).

    Drawn once, on first use, from a fixed seed, so every process holds the same bank; each
    frame reads a window of it at an offset drawn from that frame's generator
    (apply_sensor_model).
    """
    global _normal_bank
    if _normal_bank is None:
        bank = np.random.default_rng(_NORMAL_BANK_SEED).standard_normal(NORMAL_BANK_SIZE,
                                                                        dtype=np.float32)
        bank.flags.writeable = False
        _normal_bank = bank
    return _normal_bank


def apply_sensor_model(true_depth, noise: NoiseConfig, rng: np.random.Generator, fx: float,
                       min_range: float, max_range: float, bank: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """
    Turn exact depth into what the sensor reports.

    In order: projector shadows (no reading where a nearer surface blocks the IR projector,
    which sits `noise.projector_baseline` metres along the optical +x axis: a surface point at
    pixel u and depth z appears in the projector at column u - fx baseline / z, and visible
    surfaces keep the order of columns along a row); mixed pixels at depth discontinuities
    (a 4-neighbour differs by more than j0 + j2 z^2, or has no surface) go missing with
    probability `noise.edge_dropout`; Gaussian axial noise with sigma(z) = a + b (z - z0)^2;
    readings outside [min_range, max_range] go missing; 1 mm quantisation.

    The axial noise of a frame is a window of a fixed bank of independent standard normals,
    read from an offset drawn per frame instead of drawing ~300k normals (3.5 ms at 640x480):
    independent from pixel to pixel, and a pixel's values in two frames come from the same
    bank entry with probability about 1 / bank size. Two frames' windows may overlap, so a
    frame can repeat part of another's noise shifted to other pixels, which no per-pixel or
    neighbourhood statistic sees.

    Parameters
    ----------
    true_depth : array_like, shape (H, W)
        Exact optical-z depth, metres; inf or NaN where no surface is hit.
    noise : NoiseConfig
        With ``noise.enabled`` false the depth is only limited to the range (and rounded to
        millimetres in the 16UC1 output; the 32FC1 output stays exact).
    rng : numpy.random.Generator
        Source of the randomness (draws: when there is dropout, one uniform ``rng.random()``
        per unshadowed discontinuity pixel, row-major; then, when there is axial noise, one
        offset ``rng.integers(bank.size)``: the k-th surface pixel neither shadowed nor
        dropped, row-major, gets the standard normal ``bank[(offset + k) % bank.size]``).
    fx : float
        Horizontal focal length (pixels), for the projector shadow.
    min_range, max_range : float
        Valid reading range, metres.
    bank : numpy.ndarray, shape (N,), float32, optional
        Standard normals the axial noise is read from (default: :func:`normal_bank`).

    Returns
    -------
    depth_mm : numpy.ndarray, shape (H, W), uint16
        16UC1: millimetres, 0 = no reading.
    depth_m : numpy.ndarray, shape (H, W), float32
        32FC1: metres, NaN = no reading.

    """
    # NaN counts as no surface in the kernels
    z = np.ascontiguousarray(true_depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f'true_depth must be a 2-D image, got shape {z.shape}')
    state = np.empty(z.shape, dtype=np.uint8)
    enabled = noise.enabled
    dropout = bool(enabled and noise.edge_dropout > 0.0)
    edges = _kernels.classify(z, float(fx), float(noise.projector_baseline) if enabled else 0.0,
                              float(noise.edge_jump[0]), float(noise.edge_jump[1]),
                              int(noise.edge_width_px), dropout, state)
    uniforms = rng.random(edges) if dropout else np.empty(0)
    a, b, z0 = noise.axial
    offset = 0
    if enabled and (a > 0.0 or b > 0.0):
        normals = normal_bank() if bank is None else np.ascontiguousarray(bank, dtype=np.float32)
        if normals.ndim != 1 or normals.size == 0:
            raise ValueError('the normal bank must be a non-empty 1-D array, got shape '
                             f'{normals.shape}')
        offset = int(rng.integers(normals.size))
    else:
        normals = np.empty(0, dtype=np.float32)
    depth_mm = np.empty(z.shape, dtype=np.uint16)
    depth_m = np.empty(z.shape, dtype=np.float32)
    _kernels.finalize(z, state, uniforms, float(noise.edge_dropout), normals, offset, float(a),
                      float(b), float(z0),
                      float(min_range), float(max_range), bool(enabled and noise.quantize),
                      depth_mm, depth_m)
    return depth_mm, depth_m


@dataclass
class DepthFrame:
    """
    One simulated depth image with its ground truth.

    Attributes
    ----------
    stamp : float
        Simulation time of the image, seconds.
    camera : str
        Camera name.
    depth_mm : numpy.ndarray, (H, W) uint16
        16UC1, millimetres, 0 = no reading.
    depth_m : numpy.ndarray, (H, W) float32
        32FC1, metres, NaN = no reading.
    true_depth : numpy.ndarray, (H, W) float32
        Exact rendered depth before the sensor model, metres, inf = no surface (ground truth).
    labels : numpy.ndarray, (H, W) uint8
        Ground-truth class of the surface seen: LABEL_NONE / STATIC / ROBOT / PERSON.
    body_ids : numpy.ndarray, (H, W) int32
        pybullet body unique id of the surface seen, -1 for none (ground truth).
    instances : numpy.ndarray, (H, W) int16
        Person index + 1 on person pixels, 0 elsewhere (ground truth).

    """

    stamp: float
    camera: str
    depth_mm: np.ndarray
    depth_m: np.ndarray
    true_depth: np.ndarray
    labels: np.ndarray
    body_ids: np.ndarray
    instances: np.ndarray


class DepthCamera:
    """
    A pinhole depth camera rendered with pybullet's TinyRenderer.

    Parameters
    ----------
    config : CameraConfig
        Size, intrinsics, clip planes, range, rate, pose and noise (see config/sim.yaml).

    """

    def __init__(self, config: CameraConfig):
        self.config = config
        self.name = config.name
        self.frame_id = config.frame_id
        self.intrinsics = CameraIntrinsics(fx=config.fx, fy=config.fy, cx=config.cx, cy=config.cy,
                                           width=config.width, height=config.height)
        self.near, self.far = config.near_clip, config.far_clip
        self.min_range, self.max_range = config.min_range, config.max_range
        self.rate_hz = config.rate_hz
        self.noise = config.noise
        self.static_cache = config.static_cache
        self.renderer = config.renderer
        self._projection = opengl_projection(self.intrinsics, self.near, self.far)
        self._projection_list = self._projection.T.reshape(-1).tolist()  # pybullet: column-major
        self.pose_version = 0
        self.set_pose(config.position, config.quaternion)

    # -- pose -------------------------------------------------------------------------------
    def set_pose(self, position, quaternion) -> None:
        """Move the optical frame: position (3,) m and quaternion (x, y, z, w) in the world."""
        self.position = finite_array(position, 'camera position', (3,), copy=True)
        self.quaternion = finite_array(quaternion, 'camera quaternion (x, y, z, w)', (4,),
                                       copy=True)
        self.rotation = quaternion_to_matrix(self.quaternion)
        self._view = opengl_view(self.rotation, self.position)
        self._view_list = self._view.T.reshape(-1).tolist()
        self.pose_version += 1

    def look_at(self, eye, target, up=(0.0, 0.0, 1.0)) -> None:
        """Place the camera at `eye` looking at `target`."""
        self.set_pose(*pose_from_look_at(eye, target, up))

    @property
    def K(self) -> np.ndarray:
        return self.intrinsics.K

    @property
    def projection_matrix(self) -> np.ndarray:
        """(4, 4) OpenGL projection used for rendering."""
        return self._projection.copy()

    @property
    def view_matrix(self) -> np.ndarray:
        """(4, 4) world -> OpenGL eye transform used for rendering."""
        return self._view.copy()

    def camera_info(self) -> dict:
        """sensor_msgs/CameraInfo fields (K, D, R, P, size, frame_id)."""
        return self.intrinsics.camera_info(self.frame_id)

    def world_to_pixel(self, points_world) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) (N,) and depth (N,) of world points (N, 3)."""
        points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        camera = (points - self.position) @ self.rotation
        uv = camera @ self.K.T
        return uv[:, :2] / uv[:, 2:3], camera[:, 2]

    # -- rendering --------------------------------------------------------------------------
    def render_raw(self, client: int, window=None) -> tuple[np.ndarray, np.ndarray]:
        """
        Render the scene of a pybullet client.

        Parameters
        ----------
        client : int
            pybullet physicsClientId.
        window : tuple of 4 int, optional
            (u0, v0, width, height): render only this sub-rectangle of the image, with the
            principal point shifted so each of its pixels samples the same ray as in the full
            image (pixels outside it report no surface). Default: the whole image.

        Returns
        -------
        depth : numpy.ndarray, shape (H, W), float64
            Exact optical-z depth (m), inf where nothing is hit.
        body_ids : numpy.ndarray, shape (H, W), int32
            Body unique id seen at each pixel, -1 where nothing is hit.

        """
        full_w, full_h = self.intrinsics.width, self.intrinsics.height
        if window is None:
            u0, v0, width, height = 0, 0, full_w, full_h
            projection = self._projection_list
        else:
            u0, v0, width, height = (int(x) for x in window)
            if not (0 <= u0 and 0 <= v0 and width > 0 and height > 0 and u0 + width <= full_w
                    and v0 + height <= full_h):
                raise ValueError(f'render window {window} must lie inside the {full_w}x{full_h} '
                                 'image')
            sub = CameraIntrinsics(fx=self.intrinsics.fx, fy=self.intrinsics.fy,
                                   cx=self.intrinsics.cx - u0,
                                   cy=self.intrinsics.cy - v0, width=width, height=height)
            projection = opengl_projection(sub, self.near, self.far).T.reshape(-1).tolist()
        _, _, _, buffer, segmentation = p.getCameraImage(
            width, height, viewMatrix=self._view_list, projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER, physicsClientId=client)
        ids = np.asarray(segmentation, dtype=np.int32).reshape(height, width)
        sub_depth = linearize_depth(np.asarray(buffer, dtype=np.float32).reshape(height, width),
                                    self.near, self.far)
        sub_depth[ids < 0] = np.inf
        if window is None:
            return sub_depth, ids
        depth = np.full((full_h, full_w), np.inf)
        body_ids = np.full((full_h, full_w), -1, dtype=np.int32)
        depth[v0:v0 + height, u0:u0 + width] = sub_depth
        body_ids[v0:v0 + height, u0:u0 + width] = ids
        return depth, body_ids

    def pixel_window(self, boxes_min: np.ndarray, boxes_max: np.ndarray, margin_px: int = 2):
        """
        Smallest image window (u0, v0, w, h) holding the projections of axis-aligned boxes.

        Parameters
        ----------
        boxes_min, boxes_max : numpy.ndarray, shape (N, 3)
            World AABB corners, metres.
        margin_px : int
            Pixels added around the projections on every side.

        Returns
        -------
        tuple of 4 int, or None when no box is in front of the camera and in the image, or
        'full' when a box reaches behind the near plane (the whole image must be rendered).

        """
        lo = np.asarray(boxes_min, dtype=np.float64)
        hi = np.asarray(boxes_max, dtype=np.float64)
        if lo.size == 0:
            return None
        corners = np.stack([np.where(np.array(bits, dtype=bool), hi, lo)
                            for bits in np.ndindex(2, 2, 2)], axis=1).reshape(-1, 3)
        camera = (corners - self.position) @ self.rotation
        if np.any(camera[:, 2] <= self.near):
            return 'full'
        u = self.intrinsics.fx * camera[:, 0] / camera[:, 2] + self.intrinsics.cx
        v = self.intrinsics.fy * camera[:, 1] / camera[:, 2] + self.intrinsics.cy
        w, h = self.intrinsics.width, self.intrinsics.height
        u0 = max(0, int(math.floor(u.min())) - margin_px)
        v0 = max(0, int(math.floor(v.min())) - margin_px)
        u1 = min(w, int(math.ceil(u.max())) + margin_px + 1)
        v1 = min(h, int(math.ceil(v.max())) + margin_px + 1)
        if u1 <= u0 or v1 <= v0:
            return None
        return u0, v0, u1 - u0, v1 - v0
