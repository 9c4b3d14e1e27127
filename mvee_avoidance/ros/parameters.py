"""
Declare a node's ROS parameters from its YAML schema and keep a typed, validated copy.

Every node's parameters are :class:`~mvee_avoidance.core.parameter_schema.ParameterSpec`
objects read from config/*.yaml (one vocabulary, one rule engine). :class:`TypedParameters`

- checks every value given at start-up (``-p name:=value``, ``--params-file``, constructor
  overrides) against its spec *before* declaring it, then builds the node's typed settings
  object (which checks the relations between values); the first invalid value raises
  :class:`InvalidParameters`, whose one-line message names the parameter, the value and the
  rule. ``run_node`` prints that line and exits with code 2: a node never runs on a partial
  fall-back to its defaults;
- declares each parameter with a ParameterDescriptor carrying its description (with unit), its
  rules (``additional_constraints``) and its numeric range, so ``ros2 param describe`` says
  what it means;
- warns once per unknown name given to the node, naming the closest known one;
- validates later changes (``ros2 param set``) in a set-parameters callback and rejects an
  invalid one with the rule's message.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from mvee_avoidance.core.parameter_schema import (ParameterError, closest_name, load_schema,
                                                  numeric_range, show_value)

_ROS_TYPES = {
    'double': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'string': ParameterType.PARAMETER_STRING,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'int_array': ParameterType.PARAMETER_INTEGER_ARRAY,
    'string_array': ParameterType.PARAMETER_STRING_ARRAY,
}
_INT64 = 2**63 - 1

#: Exit code of a node started with an invalid parameter.
EXIT_INVALID_PARAMETERS = 2


class InvalidParameters(Exception):
    """
    A node's start-up parameters are invalid.

    ``str()`` is one line naming parameter, value, rule.
    """


def schema_specs(*sources) -> list:
    """
    Return the specs of several (config file name, namespace) pairs.

    The specs of several (config file name, namespace) pairs, e.g. ``('controller.yaml',
    'controller_node')``.
    """
    from mvee_avoidance import package_file
    specs = []
    for file_name, namespace in sources:
        specs.extend(load_schema(package_file('config', file_name), namespace))
    return specs


def descriptor(spec) -> ParameterDescriptor:
    """Return the ROS ParameterDescriptor of ``spec``: description [unit], rules, numeric range."""
    unit = f' [{spec.unit_text}]' if spec.unit_text else ''
    result = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.type],
                                 description=f'{spec.description}{unit}',
                                 additional_constraints=spec.rules_text(),
                                 read_only=spec.read_only)
    bounds = numeric_range(spec)
    if bounds is not None and spec.type == 'double':
        low = max(bounds[0], -sys.float_info.max)
        high = min(bounds[1], sys.float_info.max)
        result.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif bounds is not None and spec.type == 'int':
        low = -_INT64 if bounds[0] == -float('inf') else int(max(bounds[0], -_INT64))
        high = _INT64 if bounds[1] == float('inf') else int(min(bounds[1], _INT64))
        result.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return result


def _to_ros(value):
    return list(value) if isinstance(value, tuple) else value


def _from_ros(value):
    return tuple(value) if isinstance(value, list) or type(value).__name__ == 'array' else value


@contextmanager
def parameter_guard(rule: str, **values):
    """
    Turn a ValueError or OSError raised while *using* parameter values into InvalidParameters.

    For what only the values' consumer can check (a URDF path, a config file, a posture
    inside this arm's joint limits): ``with parameter_guard('a readable URDF',
    urdf_path=path): ArmModel.from_urdf(path)`` raises ``InvalidParameters("parameter
    'urdf_path' = '/x.urdf' violates a readable URDF (URDF file not found: '/x.urdf')")``.
    """
    try:
        yield
    except ParameterError as error:
        raise InvalidParameters(str(error)) from None
    except (ValueError, OSError) as error:
        reason = ' '.join(str(error).split())
        if len(values) == 1:
            ((name, value),) = values.items()
            raise InvalidParameters(str(ParameterError(name, value, rule, reason))) from None
        shown = ', '.join(f'{name!r} = {show_value(value)}' for name, value in values.items())
        raise InvalidParameters(f'parameters {shown} violate {rule} ({reason})') from None


def _given_values(node: Node, names) -> dict:
    """
    Return the values given at start-up, by name, for the names that were given.

    name -> the value given at start-up (command line, parameter file or the node's
    ``parameter_overrides``), for the names that were given, read through rclpy's public API:
    a dynamically typed declaration without a default takes the given value (or none), it is
    read, and undeclared again for the typed declaration that follows.
    """
    given = {}
    for name in names:
        node.declare_parameter(name, descriptor=ParameterDescriptor(dynamic_typing=True))
        parameter = node.get_parameter(name)
        if parameter.type_ != Parameter.Type.NOT_SET:
            given[name] = parameter.value
        node.undeclare_parameter(name)
    return given


# what rclpy declares on every node itself
_RCLPY_OWN = frozenset({'use_sim_time', 'start_type_description_service'})


class TypedParameters:
    """
    Declares ``specs`` on ``node`` and holds ``build(values)``'s result in ``.value``.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of ParameterSpec
    build : callable
        name -> value dict (every value already valid on its own) to the typed settings
        object; raises ValueError when values do not fit together.
    on_change : callable, optional
        Called with the new typed object after an accepted change.

    Raises
    ------
    InvalidParameters
        A value given at start-up breaks its rule, or the values do not fit together.

    """

    def __init__(self, node: Node, specs, build: Callable, on_change: Callable | None = None):
        self._node = node
        self._build = build
        self._on_change = on_change
        self._specs = {spec.name: spec for spec in specs}
        # A node built with automatically_declare_parameters_from_overrides (ours are) has
        # every name given at start-up declared already: what was given, misspelled names too,
        # is public then. Other nodes: each spec's given value through a declaration of its own.
        started_with = [name
                        for name in node.list_parameters([], 0).names if name not in _RCLPY_OWN]
        given = {
            name: node.get_parameter(name).value for name in started_with if name in self._specs}
        for name in started_with:
            if name in self._specs:
                node.undeclare_parameter(name)
        given.update(_given_values(node, [name for name in self._specs if name not in given]))
        values = {}
        for spec in specs:
            value = spec.default
            if spec.name in given:
                try:
                    value = spec.validate(_from_ros(given[spec.name]))
                except ParameterError as error:
                    raise InvalidParameters(str(error)) from None
            values[spec.name] = value
        try:
            self.value = build(dict(values))
        except ParameterError as error:
            raise InvalidParameters(str(error)) from None
        except ValueError as error:
            raise InvalidParameters(
                f'invalid parameters: {" ".join(str(error).split())}') from None
        for spec in specs:
            node.declare_parameter(spec.name, _to_ros(values[spec.name]), descriptor(spec),
                                   ignore_override=True)
        self._warn_unknown([name for name in started_with if name not in self._specs])
        node.add_on_set_parameters_callback(self._validate)

    def _warn_unknown(self, names) -> None:
        """
        One warning per name given at start-up that no spec has, naming the closest known one.

        the name is undeclared again (qos_overrides.* are rclpy's own and stay).
        """
        known = list(self._specs) + sorted(_RCLPY_OWN)
        for name in names:
            if name.startswith('qos_overrides.'):
                continue
            near = closest_name(name, known)
            hint = f"did you mean '{near}'?" if near else f'see {self._node.get_name()} --help'
            self._node.get_logger().warning(f"unknown parameter '{name}' ignored; {hint}")
            self._node.undeclare_parameter(name)

    def _read(self, name):
        return _from_ros(self._node.get_parameter(name).value)

    def _validate(self, parameters) -> SetParametersResult:
        values = {name: self._read(name) for name in self._specs}
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue
            try:
                values[parameter.name] = spec.validate(_from_ros(parameter.value))
            except ParameterError as error:
                return SetParametersResult(successful=False, reason=str(error))
        try:
            typed = self._build(values)
            if self._on_change is not None:  # e.g. a new controller for the new law: may refuse it
                self._on_change(typed)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=' '.join(str(error).split()))
        self.value = typed
        return SetParametersResult(successful=True)
