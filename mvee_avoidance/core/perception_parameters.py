"""The perception parameters: a typed, validated object read from config/perception.yaml.

config/perception.yaml is the single place where every perception threshold has its default,
unit, description and valid range. :class:`PerceptionParameters` holds one validated set of
values; :func:`parameter_schema` exposes the schema so that a ROS node can declare every
parameter with its description and range.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from mvee_avoidance import package_file

__all__ = ['ParameterSpec', 'PerceptionParameters', 'default_config_path', 'parameter_schema']

_TYPES = ('double', 'int', 'bool', 'double_array', 'string')


def default_config_path() -> Path:
    """Path of the package's config/perception.yaml, from a source tree or a colcon install."""
    return package_file('config', 'perception.yaml')


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter of the schema.

    Attributes
    ----------
    name : str
    type : str
        'double', 'int', 'bool', 'double_array' or 'string'.
    default : float, int, bool, tuple of float or str
    unit : str
    low, high : float
        Inclusive bounds (of every element for arrays; unused for strings).
    description : str
    length : int or None
        Number of elements of a 'double_array'.
    choices : tuple of str or None
        The allowed values of a 'string'.
    """

    name: str
    type: str
    default: object
    unit: str
    low: float
    high: float
    description: str
    length: int | None = None
    choices: tuple | None = None

    def validate(self, value):
        """Return ``value`` converted to this parameter's type, or raise ValueError naming it."""
        name = self.name
        if self.type == 'string':
            if not isinstance(value, str) or value not in self.choices:
                raise ValueError(f'parameter {name!r} must be one of {list(self.choices)}, got {value!r}')
            return value
        if self.type == 'bool':
            if isinstance(value, (bool, np.bool_)):
                return bool(value)
            raise ValueError(f'parameter {name!r} must be a bool, got {value!r}')
        if self.type == 'int':
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
                if isinstance(value, numbers.Real) and float(value).is_integer():
                    value = int(value)
                else:
                    raise ValueError(f'parameter {name!r} must be an integer, got {value!r}')
            value = int(value)
            if not self.low <= value <= self.high:
                raise ValueError(f'parameter {name!r} = {value} is outside its range '
                                 f'[{self.low:g}, {self.high:g}] {self.unit}')
            return value
        if self.type == 'double':
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise ValueError(f'parameter {name!r} must be a number, got {value!r}')
            value = float(value)
            if not math.isfinite(value) or not self.low <= value <= self.high:
                raise ValueError(f'parameter {name!r} = {value} is outside its range '
                                 f'[{self.low:g}, {self.high:g}] {self.unit}')
            return value
        # double_array
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            raise ValueError(f'parameter {name!r} must be a list of {self.length} numbers, got {value!r}')
        items = list(value)
        if len(items) != self.length or any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real)
                                            for v in items):
            raise ValueError(f'parameter {name!r} must be a list of {self.length} numbers, got {value!r}')
        items = tuple(float(v) for v in items)
        if not all(math.isfinite(v) and self.low <= v <= self.high for v in items):
            raise ValueError(f'parameter {name!r} = {list(items)} has an element outside its range '
                             f'[{self.low:g}, {self.high:g}] {self.unit}')
        return items


def _spec_from_entry(name, entry) -> ParameterSpec:
    kind = entry.get('type')
    if kind not in _TYPES:
        raise ValueError(f'schema entry {name!r} has unknown type {kind!r}; expected one of {_TYPES}')
    for key in ('default', 'unit', 'description', 'choices' if kind == 'string' else 'range'):
        if key not in entry:
            raise ValueError(f'schema entry {name!r} lacks {key!r}')
    if kind == 'string':
        choices = tuple(str(c) for c in entry['choices'])
        spec = ParameterSpec(name, kind, None, str(entry['unit']), math.nan, math.nan,
                             str(entry['description']).strip(), None, choices)
        return dataclasses.replace(spec, default=spec.validate(entry['default']))
    bounds = entry['range']
    if len(bounds) != 2 or not bounds[0] <= bounds[1]:
        raise ValueError(f'schema entry {name!r} needs range [low, high] with low <= high, got {bounds}')
    length = entry.get('length')
    if kind == 'double_array' and (not isinstance(length, int) or length < 1):
        raise ValueError(f'schema entry {name!r} (double_array) needs a positive integer length')
    spec = ParameterSpec(name, kind, None, str(entry['unit']), float(bounds[0]), float(bounds[1]),
                         str(entry['description']).strip(), length)
    return dataclasses.replace(spec, default=spec.validate(entry['default']))


def _read_yaml(path):
    import yaml  # PyYAML: only needed when reading files
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    if not isinstance(document, Mapping):
        raise ValueError(f'{path}: expected a mapping at the top level')
    return document


def _schema_entries(document, path):
    if len(document) == 1:
        (only,) = document.values()
        if isinstance(only, Mapping) and all(isinstance(v, Mapping) and 'default' in v
                                             for v in only.values()):
            return only
    raise ValueError(f'{path}: not a parameter schema (expected one top-level key holding '
                     'entries with type/default/unit/range/description)')


@lru_cache(maxsize=8)
def _load_schema(path: str) -> tuple[ParameterSpec, ...]:
    entries = _schema_entries(_read_yaml(path), path)
    return tuple(_spec_from_entry(name, entry) for name, entry in entries.items())


def parameter_schema(path=None) -> tuple[ParameterSpec, ...]:
    """Every perception parameter's spec, in file order (default: config/perception.yaml)."""
    return _load_schema(str(Path(path) if path is not None else default_config_path()))


@dataclass(frozen=True)
class PerceptionParameters:
    """One validated set of perception parameters; see config/perception.yaml for each meaning.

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
        """The defaults of config/perception.yaml (or of the schema at ``schema_path``)."""
        return cls.from_dict({}, schema_path=schema_path)

    @classmethod
    def from_dict(cls, values: Mapping, schema_path=None) -> 'PerceptionParameters':
        """Defaults overridden by ``values`` (name -> value), every value validated.

        Raises
        ------
        ValueError
            Naming the parameter: unknown name, wrong type, out of range, or inconsistent
            with another one (min_depth >= max_depth, workspace_min >= workspace_max).
        """
        if not isinstance(values, Mapping):
            raise ValueError(f'parameters must be a mapping of name -> value, got {type(values).__name__}')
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
        if not all(lo < hi for lo, hi in zip(resolved['workspace_min'], resolved['workspace_max'])):
            raise ValueError(f"parameter 'workspace_max' = {list(resolved['workspace_max'])} must exceed "
                             f"workspace_min = {list(resolved['workspace_min'])} in every element")
        return cls(**resolved)

    @classmethod
    def from_yaml(cls, path) -> 'PerceptionParameters':
        """Read a YAML file: a full schema (like config/perception.yaml) whose defaults are used,
        or plain ``name: value`` overrides of the package defaults, optionally nested as
        ``<node name>: ros__parameters: {...}`` (a ROS 2 parameter file)."""
        path = str(path)
        document = _read_yaml(path)
        try:
            _schema_entries(document, path)
        except ValueError:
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
        """A copy with some values changed, validated like :meth:`from_dict`."""
        values = dataclasses.asdict(self)
        values.update(changes)
        return type(self).from_dict(values)

    def as_dict(self) -> dict:
        """name -> value (arrays as lists), e.g. to declare them as ROS parameters."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in dataclasses.asdict(self).items()}
