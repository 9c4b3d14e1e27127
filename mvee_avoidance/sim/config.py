"""
Simulation settings: load config/sim.yaml, merge user overrides, validate every value.

config/sim.yaml is the one place the defaults live. `load_sim_config()` reads it, merges a user
file and/or a dict of overrides over it (only the keys that change need to be given), checks
every value and returns a frozen `SimConfig`. A bad value raises ValueError naming the key,
e.g. ``sim config: cameras[0].width must be an integer in [1, 8192], got -3``.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from mvee_avoidance import package_file
from mvee_avoidance.sim.config_reader import ConfigSection
from mvee_avoidance.sim.people import validate_scenario_parameters

SCENARIO_NAMES = ('paper', 'reach', 'walk', 'random')
RENDERERS = ('tiny', 'analytic')


def default_config_path() -> Path:
    """Path of the packaged config/sim.yaml (source tree or colcon install)."""
    return package_file('config', 'sim.yaml')


# --------------------------------------------------------------------------------------------
# The typed settings
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PhysicsConfig:
    """pybullet stepping and joint servo settings."""

    rate_hz: float
    gravity: tuple
    solver_iterations: int
    position_gain: float
    velocity_gain: float
    max_joint_acceleration: float


@dataclass(frozen=True)
class StaticBox:
    """A static box obstacle: centre (3,), half extents (3,), roll-pitch-yaw (3,) radians."""

    center: tuple
    half_extents: tuple
    rpy: tuple


@dataclass(frozen=True)
class WorldConfig:
    """Arm, floor, pedestal and static boxes."""

    urdf: str | None
    initial_joint_positions: tuple | None
    floor_z: float
    floor_half_extent: float
    pedestal_top_z: float
    pedestal_half_extents: tuple
    static_boxes: tuple


@dataclass(frozen=True)
class NoiseConfig:
    """Depth sensor error model (see mvee_avoidance.sim.kinect.apply_sensor_model)."""

    enabled: bool
    axial: tuple            # (a, b, z0): sigma(z) = a + b (z - z0)^2, metres
    quantize: bool
    edge_dropout: float
    edge_jump: tuple        # (j0, j2): jump threshold j0 + j2 z^2, metres
    edge_width_px: int
    projector_baseline: float

    @classmethod
    def off(cls) -> 'NoiseConfig':
        """Exact depth: no noise, no dropout, no quantisation beyond the 16UC1 millimetres."""
        return cls(False, (0.0, 0.0, 0.0), False, 0.0, (0.02, 0.01), 1, 0.0)


@dataclass(frozen=True)
class CameraConfig:
    """One depth camera: image geometry, pose of its optical frame, rate and noise."""

    name: str
    frame_id: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near_clip: float
    far_clip: float
    min_range: float
    max_range: float
    rate_hz: float
    position: tuple
    quaternion: tuple       # (x, y, z, w) of the optical frame in the world
    static_cache: bool
    renderer: str           # 'tiny' (pybullet TinyRenderer) or 'analytic' (exact ray casting)
    noise: NoiseConfig


@dataclass(frozen=True)
class ScenarioConfig:
    """Which people move how. Each sub-dict is validated by mvee_avoidance.sim.people.scenarios."""

    names: tuple
    seed: int
    shared_space_radius: float
    body_height: float
    paper: dict
    reach: dict
    walk: dict
    random: dict


@dataclass(frozen=True)
class SimConfig:
    """Every simulation setting."""

    physics: PhysicsConfig
    world: WorldConfig
    cameras: tuple
    scenario: ScenarioConfig


#: Mappings an override replaces instead of merging into.
_REPLACED_WHOLE = ('pose', 'intrinsics')


def _deep_merge(base: dict, override: dict, where: str = '') -> dict:
    """Recursively merge `override` into a copy of `base`; lists are replaced as a whole."""
    merged = copy.deepcopy(base)
    for key, value in override.items():
        # alternative forms ({eye, target, up} or {position, quaternion})
        if key in _REPLACED_WHOLE:
            merged[key] = copy.deepcopy(value)
        elif key == 'cameras' and isinstance(value, list) and not where:
            merged[key] = _merge_cameras(base.get('cameras', []), value)
        elif isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value, f'{where}.{key}' if where else key)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _merge_cameras(base_cameras: list, cameras: list) -> list:
    """Camera i of the override is merged over camera i of the defaults (or over camera 0)."""
    if not base_cameras:
        return copy.deepcopy(cameras)
    merged = []
    for index, camera in enumerate(cameras):
        if not isinstance(camera, dict):
            raise ValueError(f'sim config: cameras[{index}] must be a mapping, got {camera!r}')
        template = base_cameras[index] if index < len(base_cameras) else base_cameras[0]
        merged.append(_deep_merge(template, camera, f'cameras[{index}]'))
    return merged


# --------------------------------------------------------------------------------------------
# Section parsers
# --------------------------------------------------------------------------------------------

def _parse_physics(s: ConfigSection) -> PhysicsConfig:
    config = PhysicsConfig(
        rate_hz=s.number('rate_hz', 10.0, 10000.0),
        gravity=s.vector('gravity', 3, -100.0, 100.0),
        solver_iterations=s.integer('solver_iterations', 1, 1000),
        position_gain=s.number('position_gain', 0.0, 1.0, low_open=True),
        velocity_gain=s.number('velocity_gain', 0.0, 1.0, low_open=True),
        max_joint_acceleration=(math.inf if s.raw('max_joint_acceleration') is None
                                else s.number('max_joint_acceleration', 0.0, 1e6, low_open=True)),
    )
    s.finish()
    return config


def _parse_world(s: ConfigSection) -> WorldConfig:
    urdf = s.raw('urdf')
    if urdf is not None and (not isinstance(urdf, str) or not urdf):
        raise ValueError(f'sim config: world.urdf must be null or a path, got {urdf!r}')
    q0 = s.raw('initial_joint_positions')
    if q0 is not None:
        q0 = s.vector('initial_joint_positions', 7, -100.0, 100.0)
    floor_z = s.number('floor_z', -100.0, 0.0)
    top = s.number('pedestal_top_z', -100.0, 100.0)
    if top <= floor_z:
        raise ValueError(f'sim config: world.pedestal_top_z ({top}) must be above world.floor_z '
                         f'({floor_z})')
    boxes = []
    raw_boxes = s.raw('static_boxes')
    if not isinstance(raw_boxes, list):
        raise ValueError(f'sim config: world.static_boxes must be a list, got {raw_boxes!r}')
    for index, raw in enumerate(raw_boxes):
        box = ConfigSection(raw, f'world.static_boxes[{index}]')
        boxes.append(StaticBox(box.vector('center', 3), box.vector('half_extents', 3, 1e-4, 100.0),
                               box.vector('rpy', 3, -10.0, 10.0)))
        box.finish()
    config = WorldConfig(
        urdf=urdf,
        initial_joint_positions=q0,
        floor_z=floor_z,
        floor_half_extent=s.number('floor_half_extent', 0.5, 1000.0),
        pedestal_top_z=top,
        pedestal_half_extents=s.vector('pedestal_half_extents', 2, 0.01, 10.0),
        static_boxes=tuple(boxes),
    )
    s.finish()
    return config


def _parse_noise(s: ConfigSection) -> NoiseConfig:
    config = NoiseConfig(
        enabled=s.boolean('enabled'),
        axial=s.vector('axial', 3, 0.0, 10.0),
        quantize=s.boolean('quantize'),
        edge_dropout=s.number('edge_dropout', 0.0, 1.0),
        edge_jump=s.vector('edge_jump', 2, 0.0, 10.0),
        edge_width_px=s.integer('edge_width_px', 1, 10),
        projector_baseline=s.number('projector_baseline', -1.0, 1.0),
    )
    if config.edge_jump[0] <= 0.0:
        raise ValueError('sim config: edge_jump[0] must be > 0 (a zero threshold marks every '
                         'pixel)')
    s.finish()
    return config


def _parse_camera(s: ConfigSection) -> CameraConfig:
    width = s.integer('width', 1, 8192)
    height = s.integer('height', 1, 8192)
    fov = s.vector('fov_deg', 2, 1.0, 170.0)
    intrinsics = s.raw('intrinsics')
    if intrinsics is None:
        fx = (width / 2.0) / math.tan(math.radians(fov[0]) / 2.0)
        fy = (height / 2.0) / math.tan(math.radians(fov[1]) / 2.0)
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    else:
        k = s.section('intrinsics')
        fx, fy = k.number('fx', 0.0, 1e6, low_open=True), k.number('fy', 0.0, 1e6, low_open=True)
        cx, cy = k.number('cx', -1e6, 1e6), k.number('cy', -1e6, 1e6)
        k.finish()
    near, far = s.vector('clip', 2, 1e-3, 1000.0)
    low, high = s.vector('range', 2, 0.0, 1000.0)
    where = s.where
    if not near < far:
        raise ValueError(f'sim config: {where}.clip must be [near, far] with near < far, got '
                         f'{[near, far]}')
    if not low < high:
        raise ValueError(f'sim config: {where}.range must be [min, max] with min < max, got '
                         f'{[low, high]}')
    if low < near or high > far:
        raise ValueError(f'sim config: {where}.range {[low, high]} must lie inside clip '
                         f'{[near, far]}')
    pose = s.section('pose')
    if 'eye' in pose.data:
        from mvee_avoidance.core.geometry.transforms import look_at_rotation, matrix_to_quaternion
        try:
            position = pose.vector('eye', 3)
            quaternion = matrix_to_quaternion(look_at_rotation(position, pose.vector('target', 3),
                                                               pose.vector('up', 3)))
        except ValueError as error:
            raise ValueError(f'sim config: {where}.pose: {error}') from None
    else:
        position = pose.vector('position', 3)
        quaternion = pose.vector('quaternion', 4, -1.0, 1.0)
        norm = math.sqrt(sum(q * q for q in quaternion))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f'sim config: {where}.pose.quaternion must be unit length (x, y, z, '
                             'w), '
                             f'got norm {norm:.6g}')
        quaternion = tuple(q / norm for q in quaternion)
    pose.finish()
    config = CameraConfig(
        name=s.text('name'), frame_id=s.text('frame_id'), width=width, height=height,
        fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy),
        near_clip=near, far_clip=far, min_range=low, max_range=high,
        rate_hz=s.number('rate_hz', 0.0, 1000.0, low_open=True),
        position=tuple(float(v) for v in position), quaternion=tuple(float(v) for v in quaternion),
        static_cache=s.boolean('static_cache'),
        renderer=s.text('renderer', RENDERERS),
        noise=_parse_noise(s.section('noise')),
    )
    s.finish()
    return config


def _parse_scenario(s: ConfigSection) -> ScenarioConfig:
    names = s.raw('name')
    names = [names] if isinstance(names, str) else names
    if not isinstance(names, list) or not names or any(n not in SCENARIO_NAMES for n in names):
        raise ValueError(f'sim config: scenario.name must be one of {list(SCENARIO_NAMES)} or a '
                         f'non-empty list of them, got {s.raw("name")!r}')
    sections = {}
    for name in SCENARIO_NAMES:
        sections[name] = s.raw(name)
        if not isinstance(sections[name], dict):
            raise ValueError(f'sim config: scenario.{name} must be a mapping')
    config = ScenarioConfig(
        names=tuple(names),
        seed=s.integer('seed', 0, 2**63 - 1),
        shared_space_radius=s.number('shared_space_radius', 0.1, 100.0),
        body_height=s.number('body_height', 1.2, 2.2),
        paper=copy.deepcopy(sections['paper']), reach=copy.deepcopy(sections['reach']),
        walk=copy.deepcopy(sections['walk']), random=copy.deepcopy(sections['random']),
    )
    s.finish()
    # Validate the motion parameters now, so a bad value fails at load time, not mid-run.
    validate_scenario_parameters(config)
    return config


def parse_sim_config(data: dict) -> SimConfig:
    """Validate a complete settings mapping (all keys present) into a SimConfig."""
    top = ConfigSection(data, '')
    cameras_raw = top.raw('cameras')
    if not isinstance(cameras_raw, list) or not cameras_raw:
        raise ValueError('sim config: cameras must be a non-empty list')
    cameras = tuple(_parse_camera(ConfigSection(c, f'cameras[{i}]'))
                    for i, c in enumerate(cameras_raw))
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f'sim config: camera names must be unique, got {names}')
    config = SimConfig(
        physics=_parse_physics(top.section('physics')),
        world=_parse_world(top.section('world')),
        cameras=cameras,
        scenario=_parse_scenario(top.section('scenario')),
    )
    top.finish()
    return config


def default_camera() -> CameraConfig:
    """
    Return the simulator's default camera (config/sim.yaml ``cameras[0]``), parsed and validated.

    The one source of the default camera pose: sim_node renders from it, mvee_bringup gives
    it to perception_node, and perception_node's own defaults (``camera_position``,
    ``camera_orientation``, ``camera_frame``) are taken from it. Reads only that section (no
    pybullet, no scenario), so a standalone perception_node can afford it.
    """
    with open(default_config_path(), encoding='utf-8') as stream:
        data = yaml.safe_load(stream)
    cameras = data.get('cameras') if isinstance(data, dict) else None
    if not isinstance(cameras, list) or not cameras or not isinstance(cameras[0], dict):
        raise ValueError(f'sim config: {default_config_path()} has no cameras[0]')
    return _parse_camera(ConfigSection(cameras[0], 'cameras[0]'))


def load_sim_config(path=None, overrides: dict | None = None) -> SimConfig:
    """
    Load the packaged defaults, merge a user YAML file and a dict over them, validate.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        A YAML file holding only the settings that differ from config/sim.yaml.
    overrides : dict, optional
        Nested settings merged last, e.g. ``{'physics': {'rate_hz': 480.0}}``.
        ``cameras`` entries are merged camera by camera over the defaults' cameras.

    Returns
    -------
    SimConfig

    """
    with open(default_config_path(), encoding='utf-8') as stream:
        data = yaml.safe_load(stream)
    if path is not None:
        with open(path, encoding='utf-8') as stream:
            user = yaml.safe_load(stream) or {}
        if not isinstance(user, dict):
            raise ValueError(f'sim config: {path} must hold a mapping at the top level')
        data = _deep_merge(data, user)
    if overrides:
        if not isinstance(overrides, dict):
            raise ValueError('sim config: overrides must be a dict')
        data = _deep_merge(data, overrides)
    return parse_sim_config(data)


def node_overrides(scenario: str = '', seed: int = -1, urdf: str = '',
                   physics_rate: float = 0.0) -> dict:
    """
    sim_node's parameters as :func:`load_sim_config` overrides (each unset value: the config's).

    Parameters
    ----------
    scenario : str
        A scenario name or a comma list of them (one person each); '' = unset.
    seed : int
        Seed of the scenario and the camera noise; -1 = unset.
    urdf : str
        Path of the arm's URDF; '' = unset.
    physics_rate : float
        Physics step rate, Hz; 0 = unset.

    """
    overrides = {}
    if scenario:
        overrides.setdefault('scenario',
                             {})['name'] = [name.strip() for name in scenario.split(',')]
    if seed >= 0:
        overrides.setdefault('scenario', {})['seed'] = int(seed)
    if urdf:
        overrides.setdefault('world', {})['urdf'] = urdf
    if physics_rate > 0:
        overrides.setdefault('physics', {})['rate_hz'] = float(physics_rate)
    return overrides
