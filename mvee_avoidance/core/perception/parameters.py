"""
The perception parameters: a typed, validated object read from config/perception.yaml.

config/perception.yaml (its ``perception`` namespace) is the single place where every perception
threshold has its default, unit, description and validation rules, in the vocabulary of
core/parameter_schema.py (whose rule engine checks every value). :class:`PerceptionParameters`
holds one validated set of values; :func:`parameter_schema` exposes the schema so that a ROS
node can declare every parameter with its description and range.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from mvee_avoidance import package_file
from mvee_avoidance.core.parameter_schema import ParameterSpec, load_schema

__all__ = ['ParameterSpec', 'PerceptionParameters', 'default_config_path', 'parameter_schema']


def default_config_path() -> Path:
    """Path of the package's config/perception.yaml, from a source tree or a colcon install."""
    return package_file('config', 'perception.yaml')


SCHEMA_NAMESPACE = 'perception'


def _read_yaml(path):
    import yaml  # PyYAML: only needed when reading files
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    if not isinstance(document, Mapping):
        raise ValueError(f'{path}: expected a mapping at the top level')
    return document


def _is_schema(document) -> bool:
    entries = document.get(SCHEMA_NAMESPACE)
    return isinstance(entries, Mapping) and bool(entries) and all(
        isinstance(v, Mapping) and 'default_value' in v for v in entries.values())


def parameter_schema(path=None) -> tuple[ParameterSpec, ...]:
    """
    Return every perception parameter's spec, in file order.

    Every perception parameter's spec, in file order (default: config/perception.yaml's
    ``perception`` namespace; see core/parameter_schema.py for the vocabulary).
    """
    return load_schema(Path(path) if path is not None else default_config_path(), SCHEMA_NAMESPACE)


@dataclass(frozen=True)
class PerceptionParameters:
    """
    One validated set of perception parameters; see config/perception.yaml for each meaning.

    Build it with :meth:`defaults`, :meth:`from_dict` or :meth:`from_yaml`, never by hand
    (those validate every value and the relations between them).
    """

    min_depth: float
    max_depth: float
    workspace_min: tuple
    workspace_max: tuple
    background_frames: int
    background_margin: float
    self_filter_margin: float
    self_filter_depth_tolerance: float
    keep_out: bool
    keep_out_margin: float
    keep_out_min_z: float
    occlusion_fill: float
    occlusion_fill_obstacles: bool
    occlusion_fill_range: float
    opening_kernel: int
    min_component_area: int
    max_obstacles: int
    depth_edge_threshold: float
    occlusion_margin: int
    douglas_peucker_tolerance: float
    spur_ratio: float
    extend_branch_ends: bool
    depth_window: int
    radius_model: str
    axis_model: str
    radius_inflation: float
    fit_capsule_axes: bool
    capsule_radius_spread: float
    capsule_radius_spread_ratio: float
    capsule_min_span: int
    occlusion_depth: float
    emit_bounding_boxes: bool
    bounding_box_margin: float
    track_gate: float
    velocity_smoothing: float
    track_max_gap: float
    joint_history_size: int
    joint_state_tolerance: float

    @classmethod
    def defaults(cls, schema_path=None) -> 'PerceptionParameters':
        """Return the defaults of config/perception.yaml (or of the schema at ``schema_path``)."""
        return cls.from_dict({}, schema_path=schema_path)

    @classmethod
    def from_dict(cls, values: Mapping, schema_path=None) -> 'PerceptionParameters':
        """
        Defaults overridden by ``values`` (name -> value), every value validated.

        Raises
        ------
        ValueError
            Naming the parameter: unknown name, wrong type, out of range, or inconsistent
            with another one (min_depth >= max_depth, workspace_min >= workspace_max).

        """
        if not isinstance(values, Mapping):
            raise ValueError('parameters must be a mapping of name -> value, got '
                             f'{type(values).__name__}')
        specs = {spec.name: spec for spec in parameter_schema(schema_path)}
        fields = {field.name for field in dataclasses.fields(cls)}
        if set(specs) != fields:
            raise ValueError(f'schema and PerceptionParameters disagree: only in schema '
                             f'{sorted(set(specs) - fields)}, only in the class '
                             f'{sorted(fields - set(specs))}')
        unknown = sorted(set(values) - fields)
        if unknown:
            raise ValueError(f'unknown perception parameter(s) {unknown}')
        resolved = {name: spec.default for name, spec in specs.items()}
        for name, value in values.items():
            resolved[name] = specs[name].validate(value)
        if resolved['min_depth'] >= resolved['max_depth']:
            raise ValueError(f"parameter 'max_depth' = {resolved['max_depth']} must exceed "
                             f"min_depth = {resolved['min_depth']}")
        if not all(lo < hi
                   for lo, hi in zip(resolved['workspace_min'], resolved['workspace_max'])):
            raise ValueError(f"parameter 'workspace_max' = {list(resolved['workspace_max'])} must "
                             "exceed "
                             f"workspace_min = {list(resolved['workspace_min'])} in every element")
        return cls(**resolved)

    @classmethod
    def from_yaml(cls, path) -> 'PerceptionParameters':
        """
        Read a YAML file.

        a full schema (like config/perception.yaml) whose defaults are used, or plain ``name:
        value`` overrides of the package defaults, optionally nested as ``<node name>:
        ros__parameters: {...}`` (a ROS 2 parameter file).
        """
        path = str(path)
        document = _read_yaml(path)
        if not _is_schema(document):
            values = document
            if len(document) == 1:
                (only,) = document.values()
                if isinstance(only, Mapping) and 'ros__parameters' in only:
                    values = only['ros__parameters']
            if not isinstance(values, Mapping):
                raise ValueError(f'{path}: expected name: value pairs') from None
            return cls.from_dict(values)
        return cls.from_dict({}, schema_path=path)

    def replace(self, **changes) -> 'PerceptionParameters':
        """Return a copy with some values changed, validated like :meth:`from_dict`."""
        values = dataclasses.asdict(self)
        values.update(changes)
        return type(self).from_dict(values)

    def as_dict(self) -> dict:
        """Name -> value (arrays as lists), e.g. to declare them as ROS parameters."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in dataclasses.asdict(self).items()}
