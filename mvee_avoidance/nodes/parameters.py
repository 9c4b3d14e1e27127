"""Declare a node's ROS parameters from a YAML schema and keep a typed, validated copy.

Each config/*.yaml schema entry (type, default, unit, range, description) becomes a declared
parameter with a ParameterDescriptor (description with unit, range) so ``ros2 param describe``
tells users what it means. Values are read once into the subsystem's typed parameters object;
later changes go through a set-parameters callback that rebuilds (and so validates) it, and
rejects the change with the validation message when it is invalid.
"""
from __future__ import annotations

from typing import Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node

_ROS_TYPES = {
    'double': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'string': ParameterType.PARAMETER_STRING,
}


def _descriptor(spec) -> ParameterDescriptor:
    unit = f' [{spec.unit}]' if getattr(spec, 'unit', '') not in ('', '1') else ''
    descriptor = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.type],
                                     description=f'{spec.description}{unit}')
    low, high = getattr(spec, 'low', None), getattr(spec, 'high', None)
    if spec.type == 'double' and low is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high), step=0.0)]
    elif spec.type == 'int' and low is not None:
        descriptor.integer_range = [IntegerRange(from_value=int(max(low, -2**63)),
                                                 to_value=int(min(high, 2**63 - 1)), step=1)]
    return descriptor


def _to_ros(value):
    return list(value) if isinstance(value, tuple) else value


class TypedParameters:
    """Declares ``specs`` on ``node`` and holds ``build(values)``'s result in ``.value``.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of schema specs
        Objects with name, type, default, unit, low, high, description.
    build : callable
        name -> value dict to the typed parameters object; raises ValueError when invalid.
    overrides : dict, optional
        Defaults that replace the schema's (e.g. from the constructor), still overridable by
        ``--ros-args -p``.
    on_change : callable, optional
        Called with the new typed object after an accepted change.
    """

    def __init__(self, node: Node, specs, build: Callable, overrides: dict | None = None,
                 on_change: Callable | None = None):
        self._node = node
        self._build = build
        self._on_change = on_change
        self._names = [spec.name for spec in specs]
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self._names))
        if unknown:
            raise ValueError(f'unknown parameter(s) {unknown}')
        for spec in specs:
            default = overrides.get(spec.name, spec.default)
            node.declare_parameter(spec.name, _to_ros(default), _descriptor(spec))
        values = {name: self._read(name) for name in self._names}
        try:
            self.value = build(values)
        except ValueError as error:
            # A bad value given at start-up (params file or -p): say which, fall back to defaults.
            node.get_logger().error(f'invalid parameters ({error}); using the defaults instead')
            defaults = {spec.name: overrides.get(spec.name, spec.default) for spec in specs}
            self.value = build(defaults)
            node.set_parameters([rclpy_parameter(name, defaults[name]) for name in self._names])
        node.add_on_set_parameters_callback(self._validate)

    def _read(self, name):
        value = self._node.get_parameter(name).value
        return tuple(value) if isinstance(value, (list,)) or type(value).__name__ == 'array' else value

    def _validate(self, parameters) -> SetParametersResult:
        values = {name: self._read(name) for name in self._names}
        for parameter in parameters:
            if parameter.name in values:
                value = parameter.value
                values[parameter.name] = tuple(value) if not isinstance(value, (str, bool, int, float)) \
                    and value is not None else value
        try:
            typed = self._build(values)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.value = typed
        if self._on_change is not None:
            self._on_change(typed)
        return SetParametersResult(successful=True)


def rclpy_parameter(name, value):
    from rclpy.parameter import Parameter
    return Parameter(name, value=_to_ros(value))
