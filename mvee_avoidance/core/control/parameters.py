"""
Parameters of the reactive controller (MVEE, the APF baseline, speed and separation).

One typed, immutable object, :class:`ControllerParameters`, validated on construction by the
shared rule engine (core/parameter_schema.py): a bad value raises ``ValueError`` naming the
parameter, the value and the rule. Every field carries its type, unit and
validation rule as metadata, in the vocabulary of generate_parameter_library
(``gt<>``, ``gt_eq<>``, ``lt_eq<>``, ``bounds<>``, ``one_of<>``, ``fixed_size<>``).
``config/controller.yaml`` is the same schema with a description for each parameter (the node
declares its ROS parameters from it); a test keeps the two identical.

Units: metres, seconds, radians; forces are virtual newtons (N) and torques N m, so a gain's
unit follows from its equation in METHOD.md section 7.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from mvee_avoidance import package_file
from mvee_avoidance.core.parameter_schema import check_value

__all__ = ['ControllerParameters', 'METHODS', 'default_schema_path', 'load_schema']

METHODS = ('mvee', 'apf', 'attraction_only')
SCHEMA_NAMESPACE = 'mvee_controller'


def _param(default, type_, unit, validation=None):
    """Return a dataclass field with its schema metadata (type, unit, validation rules)."""
    factory = (lambda: tuple(default)) if isinstance(default, (list, tuple)) else None
    metadata = {'type': type_, 'unit': unit, 'validation': dict(validation or {})}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class ControllerParameters:
    """
    Every parameter of the control law, with its default.

    See ``config/controller.yaml`` for each parameter's description; the symbols refer to
    METHOD.md section 7. Build with keyword arguments, :meth:`from_dict` or :meth:`from_yaml`;
    change with :func:`dataclasses.replace` (which validates again).

    Raises
    ------
    ValueError
        On construction, naming the first invalid parameter (wrong type, out of range, or an
        inconsistent pair such as ``ssm_stop_distance >= ssm_slow_distance``).

    """

    method: str = _param('mvee', 'string', '', {'one_of<>': [list(METHODS)]})
    control_rate: float = _param(500.0, 'double', 'Hz', {'gt<>': [0.0]})
    # --- repulsion (MVEE) -------------------------------------------------------------------
    safety_index: float = _param(0.25, 'double', 'm', {'gt<>': [0.0]})
    repulsion_max: float = _param(60.0, 'double', 'N', {'gt_eq<>': [0.0]})
    repulsion_steepness: float = _param(6.0, 'double', '1', {'bounds<>': [0.1, 50.0]})
    tangential_gain: float = _param(1.0, 'double', '1', {'gt_eq<>': [0.0]})
    tangential_bias: float = _param(0.05, 'double', '1', {'bounds<>': [0.0, 1.0]})
    tangential_smoothing: float = _param(0.25, 'double', '1', {'bounds<>': [0.0, 1.0]})
    reaction_damping: float = _param(0.3, 'double', 'N s/m', {'gt_eq<>': [0.0]})
    weight_mobility_reference: float = _param(0.1, 'double', 'm/rad', {'gt_eq<>': [0.0]})
    # --- moving obstacles -------------------------------------------------------------------
    prediction_max_age: float = _param(0.1, 'double', 's', {'gt_eq<>': [0.0]})
    approach_horizon: float = _param(0.3, 'double', 's', {'gt_eq<>': [0.0]})
    approach_speed_max: float = _param(2.0, 'double', 'm/s', {'gt_eq<>': [0.0]})
    recede_speed_max: float = _param(0.25, 'double', 'm/s', {'gt_eq<>': [0.0]})
    approach_frames: int = _param(4, 'int', 'frames', {'bounds<>': [2, 30]})
    # --- task -------------------------------------------------------------------------------
    attraction_gain: float = _param(400.0, 'double', 'N/m', {'gt_eq<>': [0.0]})
    attraction_max: float = _param(20.0, 'double', 'N', {'gt<>': [0.0]})
    task_damping: float = _param(0.2, 'double', 'N s/m', {'gt_eq<>': [0.0]})
    posture_gain: float = _param(2.0, 'double', 'N m/rad', {'gt_eq<>': [0.0]})
    posture: tuple = _param((0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0), 'double_array', 'rad',
                            {'fixed_size<>': [7]})
    posture_damping: float = _param(0.01, 'double', 'm', {'gt<>': [0.0]})
    # --- torque iteration -------------------------------------------------------------------
    step_gain: float = _param(1.0e-3, 'double', 'rad/(N m)', {'gt<>': [0.0]})
    velocity_limit_scale: float = _param(1.0, 'double', '1', {'gt<>': [0.0], 'lt_eq<>': [1.0]})
    joint_limit_margin: float = _param(0.01, 'double', 'rad', {'gt_eq<>': [0.0]})
    goal_tolerance: float = _param(0.01, 'double', 'm', {'gt<>': [0.0]})
    still_velocity: float = _param(0.05, 'double', 'rad/s', {'gt<>': [0.0]})
    # --- speed and separation monitoring ----------------------------------------------------
    ssm_enabled: bool = _param(True, 'bool', '')
    ssm_slow_distance: float = _param(0.15, 'double', 'm', {'gt<>': [0.0]})
    ssm_stop_distance: float = _param(0.03, 'double', 'm', {'gt_eq<>': [0.0]})
    ssm_hysteresis: float = _param(0.02, 'double', 'm', {'gt_eq<>': [0.0]})
    ssm_stop_mode: str = _param('evade', 'string', '', {'one_of<>': [['evade', 'hold']]})
    ssm_stop_dwell: float = _param(0.5, 'double', 's', {'gt_eq<>': [0.0]})
    ssm_min_mobility: float = _param(0.02, 'double', 'm/rad', {'gt_eq<>': [0.0]})
    # --- APF baseline -----------------------------------------------------------------------
    apf_repulsion_gain: float = _param(0.1, 'double', 'N m^3', {'gt_eq<>': [0.0]})
    # --- node -------------------------------------------------------------------------------
    input_timeout: float = _param(0.1, 'double', 's', {'gt<>': [0.0]})

    def __post_init__(self):
        for spec in dataclasses.fields(self):
            value = check_value(spec.name, getattr(self, spec.name), spec.metadata['type'],
                                spec.metadata['validation'])
            object.__setattr__(self, spec.name, value)
        if self.ssm_stop_distance >= self.ssm_slow_distance:
            raise ValueError(f'ssm_stop_distance ({self.ssm_stop_distance} m) must be smaller '
                             'than '
                             f'ssm_slow_distance ({self.ssm_slow_distance} m)')

    # ------------------------------------------------------------------ derived values
    @property
    def control_period(self) -> float:
        """Control period dt = 1 / control_rate, seconds."""
        return 1.0 / self.control_rate

    # ------------------------------------------------------------------ construction
    @classmethod
    def names(cls) -> tuple:
        """Every parameter name, in declaration order."""
        return tuple(spec.name for spec in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping) -> 'ControllerParameters':
        """Defaults overridden by ``values`` (name -> value); unknown names are an error."""
        if not isinstance(values, Mapping):
            raise ValueError('controller parameters must be a mapping, got '
                             f'{type(values).__name__}')
        known = set(cls.names())
        unknown = sorted(str(name) for name in values if name not in known)
        if unknown:
            raise ValueError(f'unknown controller parameter(s) {unknown}; known: {sorted(known)}')
        return cls(**dict(values))

    @classmethod
    def from_yaml(cls, path, node_name: str | None = None) -> 'ControllerParameters':
        """
        Load from a YAML file.

        Accepted layouts: a ROS 2 parameter file (``<node>: {ros__parameters: {...}}``; pass
        ``node_name`` when it holds several nodes), the schema itself (``config/controller.yaml``:
        its defaults), or a flat mapping name -> value.
        """
        document = _read_yaml(path)
        return cls.from_dict(_parameter_values(document, node_name, str(path)))

    def to_dict(self) -> dict:
        """Name -> value (``posture`` as a list), ready for YAML or ROS parameters."""
        values = dataclasses.asdict(self)
        values['posture'] = list(self.posture)
        return values

    @classmethod
    def schema(cls) -> dict:
        """Name -> {'type', 'default_value', 'unit', 'validation'} from the field metadata."""
        result = {}
        for spec in dataclasses.fields(cls):
            default = spec.default if spec.default is not dataclasses.MISSING \
                else spec.default_factory()
            result[spec.name] = {'type': spec.metadata['type'],
                                 'default_value': list(default) if isinstance(default,
                                                                              tuple) else default,
                                 'unit': spec.metadata['unit'],
                                 'validation': spec.metadata['validation']}
        return result


# ---------------------------------------------------------------------------------------------
# YAML
# ---------------------------------------------------------------------------------------------

def default_schema_path() -> Path:
    """Path of config/controller.yaml, from a source tree or a colcon install."""
    return package_file('config', 'controller.yaml')


def _read_yaml(path):
    import yaml
    path = Path(path)
    if not path.is_file():
        raise ValueError(f'controller parameter file not found: {str(path)!r}')
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except yaml.YAMLError as error:
        raise ValueError(
            f'cannot parse controller parameter file {str(path)!r}: {error}') from error
    if not isinstance(document, Mapping):
        raise ValueError(f'controller parameter file {str(path)!r} must hold a mapping')
    return document


def load_schema(path=None) -> dict:
    """
    Return the schema in config/controller.yaml.

    name -> {type, default_value, unit, description, validation}.
    """
    document = _read_yaml(default_schema_path() if path is None else path)
    if SCHEMA_NAMESPACE not in document or not isinstance(document[SCHEMA_NAMESPACE], Mapping):
        raise ValueError(f'controller schema must have a top-level {SCHEMA_NAMESPACE!r} mapping')
    return {str(name): dict(entry) for name, entry in document[SCHEMA_NAMESPACE].items()}


def _is_schema(mapping) -> bool:
    return bool(mapping) and all(isinstance(entry, Mapping) and 'default_value' in entry
                                 for entry in mapping.values())


def _parameter_values(document, node_name, source):
    ros_nodes = {name: entry for name, entry in document.items()
                 if isinstance(entry, Mapping) and 'ros__parameters' in entry}
    if ros_nodes:
        if node_name is None:
            if len(ros_nodes) > 1:
                raise ValueError(f'{source} holds parameters for several nodes '
                                 f'{sorted(ros_nodes)}: '
                                 'pass node_name')
            node_name = next(iter(ros_nodes))
        if node_name not in ros_nodes:
            raise ValueError(f'{source} has no ros__parameters for node {node_name!r}')
        values = ros_nodes[node_name]['ros__parameters'] or {}
        if not isinstance(values, Mapping):
            raise ValueError(f'{source}: ros__parameters of {node_name!r} must be a mapping')
        return dict(values)
    if SCHEMA_NAMESPACE in document and _is_schema(document[SCHEMA_NAMESPACE]):
        return {name: entry['default_value'] for name, entry in document[SCHEMA_NAMESPACE].items()}
    return dict(document)
