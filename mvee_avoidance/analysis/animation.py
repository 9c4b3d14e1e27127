"""
An animation of an episode, re-rendered from the simulator (headless, GIF).

The recorded joint positions are replayed kinematically in a fresh :class:`SimWorld` (pybullet
DIRECT, nothing is simulated): at each frame time the arm is set to the recorded configuration
(linearly interpolated between joint states) and every person to its scripted pose at that time,
and an RGB view is rendered with pybullet's TinyRenderer from a fixed viewpoint that shows the
arm, its goal (a red dot) and the people. A caption band at the top gives the sim time, the
distance to the goal and, if given, the minimum clearance.

The GIF shares one palette over all frames (built from frames sampled across the whole episode,
so colours that appear late, such as the person, are in it), without dithering: the flat
rendered colours then compress well, and Pillow stores only the changed region of each frame.
A 40 s episode at 480 x 360 and 10 fps takes ~15 s and about 1-3 MB.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
from PIL import Image

from mvee_avoidance.sim.config import SimConfig, load_sim_config
from mvee_avoidance.sim.world import SimWorld, segment_poses

#: Height of the caption band at the top of every frame, pixels.
CAPTION_HEIGHT = 22
MAX_FPS = 30.0
_GOAL_COLOR = (0.9, 0.1, 0.1, 1.0)
_LIGHT_DIRECTION = (1.0, -1.0, 2.0)
_PALETTE_SAMPLES = 16


@dataclass(frozen=True)
class View:
    """
    A fixed viewpoint.

    eye and target points (m), up vector, vertical field of view (deg), clip (m).

    The default looks at the shared space from the arm's front left, above the goal side, so
    the arm's motion towards the goal and a person approaching from +x are both in view.
    """

    eye: tuple = (-1.35, -2.35, 1.2)
    target: tuple = (0.15, -0.3, 0.2)
    up: tuple = (0.0, 0.0, 1.0)
    fov_deg: float = 48.0
    near: float = 0.1
    far: float = 12.0

    def matrices(self, size: tuple[int, int]) -> tuple[list, list]:
        """
        Return pybullet's view and projection matrices for an image size (w, h).

        Column-major, 16 floats each.
        """
        width, height = size
        view = p.computeViewMatrix(list(self.eye), list(self.target), list(self.up))
        projection = p.computeProjectionMatrixFOV(self.fov_deg, width / height, self.near,
                                                  self.far)
        return list(view), list(projection)

    def project(self, points, size: tuple[int, int]) -> np.ndarray:
        """
        Project world points to pixel coordinates in an image of size (w, h).

        Pixel coordinates (N, 2) (u right, v down) of world points (N, 3) in an image of size
        (w, h).
        """
        width, height = size
        view, projection = self.matrices(size)
        transform = np.array(projection).reshape(4, 4).T @ np.array(view).reshape(4, 4).T
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        clip = np.c_[points, np.ones(len(points))] @ transform.T
        ndc = clip[:, :3] / clip[:, 3:4]
        return np.column_stack([(ndc[:, 0] + 1.0) * width / 2.0, (1.0 - ndc[:, 1]) * height / 2.0])


def frame_times(t_start: float, t_end: float, fps: float) -> np.ndarray:
    """Frame times t_start, t_start + 1/fps, ... up to t_end (inclusive), shape (F,), s."""
    count = int(math.floor((t_end - t_start) * fps + 1e-9)) + 1
    return t_start + np.arange(count) / fps


def interpolate_joints(t: np.ndarray, q: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Joint positions (F, 7) at `times` (F,), linear between the samples (t (T,), q (T, 7))."""
    return np.column_stack([np.interp(times, t, q[:, j]) for j in range(q.shape[1])])


def _hold_previous(t: np.ndarray, values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Value of the latest sample at or before each time (NaN before the first)."""
    index = np.searchsorted(t, times, side='right') - 1
    out = np.full(len(times), np.nan)
    valid = index >= 0
    out[valid] = values[index[valid]]
    return out


def _check_inputs(t, q, fps, size, goal, clearance_t, clearance):
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if t.ndim != 1 or len(t) < 1:
        raise ValueError(f't must have shape (T,) with T >= 1, got {t.shape}')
    if q.shape != (len(t), 7):
        raise ValueError(f'q must have shape (T, 7) = ({len(t)}, 7), got {q.shape}')
    if not np.isfinite(t).all() or not np.isfinite(q).all():
        raise ValueError('t and q must be finite (no NaN or inf)')
    if np.any(np.diff(t) < 0):
        raise ValueError('t must not decrease')
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= MAX_FPS:
        raise ValueError(f'fps must be a number in (0, {MAX_FPS:g}], got {fps!r}')
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(v, (int, np.integer)) and 64 <= v <= 1920 for v in size)):
        raise ValueError(f'size must be (width, height) integers in [64, 1920], got {size!r}')
    if goal is not None:
        goal = np.asarray(goal, dtype=np.float64)
        if goal.shape != (3,) or not np.isfinite(goal).all():
            raise ValueError(f'goal must be a finite (3,) point, got {goal}')
    if (clearance_t is None) != (clearance is None):
        raise ValueError('clearance_t and clearance must be given together')
    if clearance is not None:
        clearance_t = np.asarray(clearance_t, dtype=np.float64)
        clearance = np.asarray(clearance, dtype=np.float64)
        if clearance_t.ndim != 1 or clearance.shape != clearance_t.shape:
            raise ValueError(f'clearance_t and clearance must both have shape (N,), got '
                             f'{clearance_t.shape} and {clearance.shape}')
        if np.isnan(clearance_t).any() or np.isnan(clearance).any() \
                or np.any(np.diff(clearance_t) < 0):
            raise ValueError('clearance_t must be non-decreasing and neither array may hold NaN')
    return t, q, goal, clearance_t, clearance


def _caption(image: np.ndarray, t: float, goal_distance: float | None,
             clearance: float | None) -> None:
    """Draw the caption band onto an RGB image (in place)."""
    band = image[:CAPTION_HEIGHT]
    band[:] = (band * 0.25 + 10).astype(np.uint8)
    parts = [f't = {t:6.2f} s']
    if goal_distance is not None:
        parts.append(f'goal {goal_distance * 100:5.1f} cm')
    color = (255, 255, 255)
    if clearance is not None and not math.isnan(clearance):
        parts.append('min clearance '
                     + ('  -  ' if math.isinf(clearance) else f'{clearance * 100:5.1f} cm'))
        if clearance <= 0:
            color = (255, 80, 80)
    scale = 0.45 * image.shape[1] / 480.0
    cv2.putText(image, '   '.join(parts), (6, CAPTION_HEIGHT - 7), cv2.FONT_HERSHEY_SIMPLEX, scale,
                color, 1, cv2.LINE_AA)


def _place_people(world: SimWorld, t: float) -> None:
    for index, person in enumerate(world.people):
        capsules = person.capsules_at(t)
        middle, quaternion = segment_poses(capsules.a, capsules.b)
        for body, position, orientation in zip(world.person_bodies(index), middle.tolist(),
                                               quaternion.tolist()):
            p.resetBasePositionAndOrientation(body, position, orientation,
                                              physicsClientId=world.client)


def _palette(samples: list[np.ndarray], max_colors: int) -> Image.Image:
    """One adaptive palette for sample RGB frames, with the caption and goal colours kept."""
    half = [frame[::2, ::2] for frame in samples]
    width = half[0].shape[1]
    swatch = np.zeros((8, width, 3), np.uint8)
    keys = [(255, 255, 255), (255, 80, 80), (10, 10, 10),
            tuple(int(c * 255) for c in _GOAL_COLOR[:3])]
    for index, color in enumerate(keys):
        swatch[:, index * width // len(keys):(index + 1) * width // len(keys)] = color
    stacked = np.ascontiguousarray(np.vstack(half + [swatch]))
    return Image.fromarray(stacked, 'RGB').quantize(colors=max_colors,
                                                    method=Image.Quantize.MEDIANCUT)


def render_episode(t, q, config: SimConfig | None = None, out_path='episode.gif', fps: float = 10,
                   size: tuple[int, int] = (480, 360), goal=None, clearance_t=None, clearance=None,
                   people=None, urdf_path=None, view: View | None = None,
                   max_colors: int = 128) -> Path:
    """
    Re-render an episode from the simulator as a GIF.

    Parameters
    ----------
    t : array_like, shape (T,)
        Joint state stamps, sim seconds (non-decreasing).
    q : array_like, shape (T, 7)
        Joint positions, rad (clamped into the joint limits for display).
    config : SimConfig, optional
        The scenario's simulation settings (default: config/sim.yaml); the people come from
        its scenario unless `people` is given.
    out_path : str or pathlib.Path
        Output file; must end in .gif (no MP4 writer is installed).
    fps : float
        Frames per second of sim time, in (0, 30]; frames at t[0], t[0] + 1/fps, ... <= t[-1].
    size : (int, int)
        Frame width and height, pixels.
    goal : array_like, shape (3,), optional
        The tool's goal (m): drawn as a red dot, its distance shown in the caption.
    clearance_t, clearance : array_like, shape (N,), optional
        A minimum clearance series (s, m; +inf = nothing near) shown in the caption (latest
        sample at or before each frame).
    people : list of Person, optional
        Override the scenario's people ([] for none).
    urdf_path : str or pathlib.Path, optional
        The arm's URDF (default: config.world.urdf or the package's arm).
    view : View, optional
        Viewpoint (default: View()).
    max_colors : int
        Palette size, 16..256.

    Returns
    -------
    pathlib.Path
        The GIF written.

    """
    t, q, goal, clearance_t, clearance = _check_inputs(t, q, fps, size, goal, clearance_t,
                                                       clearance)
    out_path = Path(out_path)
    if out_path.suffix.lower() != '.gif':
        raise ValueError(f'out_path must end in .gif (no MP4 writer is installed), got {out_path}')
    if isinstance(max_colors, bool) or not isinstance(max_colors, int) \
            or not 16 <= max_colors <= 256:
        raise ValueError(f'max_colors must be an integer in [16, 256], got {max_colors!r}')
    config = config if config is not None else load_sim_config()
    view = view if view is not None else View()
    size = (int(size[0]), int(size[1]))
    times = frame_times(float(t[0]), float(t[-1]), float(fps))
    joints = interpolate_joints(t, q, times)
    shown_clearance = None if clearance is None else _hold_previous(clearance_t, clearance, times)

    with SimWorld(config, urdf_path=urdf_path, people=people) as world:
        model = None
        if goal is not None:
            from mvee_avoidance.core.geometry.kinematics import ArmModel
            model = ArmModel.from_urdf(world.urdf_path)
            marker = p.createVisualShape(p.GEOM_SPHERE, radius=0.025, rgbaColor=list(_GOAL_COLOR),
                                         physicsClientId=world.client)
            p.createMultiBody(0.0, -1, marker, basePosition=goal.tolist(),
                              physicsClientId=world.client)
        view_matrix, projection_matrix = view.matrices(size)

        def render(index: int) -> np.ndarray:
            world.set_joint_positions(world.clamp_to_limits(joints[index]))
            _place_people(world, float(times[index]))
            _, _, rgba, _, _ = p.getCameraImage(size[0], size[1], view_matrix, projection_matrix,
                                                renderer=p.ER_TINY_RENDERER,
                                                lightDirection=list(_LIGHT_DIRECTION),
                                                shadow=0, flags=p.ER_NO_SEGMENTATION_MASK,
                                                physicsClientId=world.client)
            image = np.ascontiguousarray(
                np.asarray(rgba, dtype=np.uint8).reshape(size[1], size[0], 4)[:, :, :3])
            distance = None if model is None \
                else float(np.linalg.norm(model.tool_point(joints[index]) - goal))
            _caption(image, float(times[index]), distance,
                     None if shown_clearance is None else float(shown_clearance[index]))
            return image

        sample_indices = np.unique(
            np.linspace(0, len(times) - 1, min(_PALETTE_SAMPLES, len(times))).astype(int))
        palette = _palette([render(int(i)) for i in sample_indices], max_colors)
        frames = [Image.fromarray(render(i), 'RGB').quantize(palette=palette,
                                                             dither=Image.Dither.NONE)
                  for i in range(len(times))]

    out_path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out_path, save_all=True, append_images=frames[1:],
                   duration=int(round(1000.0 / fps)), loop=0, optimize=False)
    return out_path


def render_record(record, out_path, config: SimConfig | None = None, fps: float = 10,
                  size: tuple[int, int] = (480, 360), clearance: str = 'true', **kwargs) -> Path:
    """
    :func:`render_episode` of an EpisodeRecord's joint stream, goal and minimum clearance.

    Parameters
    ----------
    record : EpisodeRecord
        The episode to render.
    clearance : {'true', 'perceived', 'none'}
        Which minimum clearance the caption shows ('true' falls back to 'perceived' when the
        record has no ground truth).
    **kwargs
        Passed on to render_episode (people, view, max_colors).
    out_path : str or pathlib.Path
        As in :func:`render_episode`.
    config : SimConfig, optional
        As in :func:`render_episode`.
    fps : float
        As in :func:`render_episode`.
    size : (int, int)
        As in :func:`render_episode`.

    """
    if clearance not in ('true', 'perceived', 'none'):
        raise ValueError(f"clearance must be 'true', 'perceived' or 'none', got {clearance!r}")
    if not len(record.t_joint):
        raise ValueError('the record has no joint states to animate')
    series = (None, None)
    if clearance == 'true' and len(record.t_truth):
        series = record.min_clearance_series('true')
    elif clearance != 'none' and len(record.t_ctrl):
        series = record.min_clearance_series('perceived')
    kwargs.setdefault('urdf_path', record.urdf_path)
    return render_episode(record.t_joint, record.q, config, out_path, fps=fps, size=size,
                          goal=record.goal, clearance_t=series[0], clearance=series[1], **kwargs)
