"""
One parameter schema vocabulary, one loader and one rule engine (pure Python, no ROS).

Every parameter of every node is described in a config/*.yaml file in the vocabulary of
generate_parameter_library, plus a ``unit``::

    <namespace>:
      <name>:
        type: double | int | bool | string | double_array | int_array | string_array
        default_value: <value>
        unit: m            # "" or "1" when dimensionless
        description: "what it does"
        validation:        # optional; every rule must hold
          bounds<>: [0.0, 1.0]
        read_only: true    # optional: set at start-up only (ros2 param set is refused)

Rules (generate_parameter_library's names and argument lists): ``bounds<>: [lo, hi]``
(inclusive), ``gt<>: [v]``, ``gt_eq<>: [v]``, ``lt<>: [v]``, ``lt_eq<>: [v]``,
``one_of<>: [[a, b, ...]]``, ``fixed_size<>: [n]``, ``size_gt<>: [n]``, ``size_lt<>: [n]``,
``not_empty<>: []``, ``element_bounds<>: [lo, hi]``, ``lower_element_bounds<>: [lo]``,
``upper_element_bounds<>: [hi]``. A ``double`` (and every element of a ``double_array``) must
also be finite.

:func:`load_schema` reads one namespace of a file into :class:`ParameterSpec` objects;
:meth:`ParameterSpec.validate` converts a value to the parameter's type and checks its rules,
raising :class:`ParameterError` (a ValueError) whose message names the parameter, the value
and the rule broken, on one line.
"""
from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ['ParameterError', 'ParameterSpec', 'TYPES', 'RULES', 'check_value', 'closest_name',
           'load_schema', 'load_namespaces', 'numeric_range', 'rule_text', 'show_value']

TYPES = ('double', 'int', 'bool', 'string', 'double_array', 'int_array', 'string_array')

#: rule -> number of arguments it takes.
RULES = {'bounds<>': 2, 'gt<>': 1, 'gt_eq<>': 1, 'lt<>': 1, 'lt_eq<>': 1, 'one_of<>': 1,
         'fixed_size<>': 1, 'size_gt<>': 1, 'size_lt<>': 1, 'not_empty<>': 0,
         'element_bounds<>': 2, 'lower_element_bounds<>': 1, 'upper_element_bounds<>': 1}

_SCALAR_RULES = ('bounds<>', 'gt<>', 'gt_eq<>', 'lt<>', 'lt_eq<>')
_SIZE_RULES = ('fixed_size<>', 'size_gt<>', 'size_lt<>', 'not_empty<>')
_ELEMENT_RULES = ('element_bounds<>', 'lower_element_bounds<>', 'upper_element_bounds<>')


class ParameterError(ValueError):
    """
    An invalid parameter value: ``name``, ``value`` and the ``rule`` it breaks.

    ``str()`` is one line, e.g. ``parameter 'safety_index' = -1.0 violates gt<>: [0.0]
    (must be > 0.0)``.
    """

    def __init__(self, name: str, value, rule: str, meaning: str = ''):
        self.name, self.value, self.rule = name, value, rule
        text = f'parameter {name!r} = {show_value(value)} violates {rule}'
        super().__init__(text + (f' ({meaning})' if meaning else ''))


def show_value(value) -> str:
    """Return a value on one line as messages show it (tuples as lists)."""
    if isinstance(value, tuple):
        value = list(value)
    return ' '.join(repr(value).split())


def _flow(value) -> str:
    """Return a rule argument in YAML flow style: ``[[a, b]]``, ``[0.0, 1.0]``."""
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_flow(v) for v in value) + ']'
    return str(value) if isinstance(value, str) else repr(value)


def rule_text(rule: str, arguments) -> str:
    """``'gt<>: [0.0]'``: a rule as written in the YAML."""
    return f'{rule}: {_flow(list(arguments))}'


# ---------------------------------------------------------------------------------------------
# types
# ---------------------------------------------------------------------------------------------

def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _as_double(name, value, shown=None):
    if not _is_number(value):
        raise ParameterError(name, shown if shown is not None else value, 'type: double',
                             'must be a number')
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(name, shown if shown is not None else value, 'type: double',
                             'must be finite')
    return value


def _as_int(name, value, shown=None):
    if _is_number(value) and float(value).is_integer():
        return int(value)
    raise ParameterError(name, shown if shown is not None else value, 'type: int',
                         'must be an integer')


def _as_sequence(name, value, type_):
    if isinstance(value, (str, bytes, Mapping)) \
            or not (hasattr(value, '__len__') and hasattr(value, '__iter__')):
        raise ParameterError(name, value, f'type: {type_}', 'must be a list')
    return list(value.tolist() if hasattr(value, 'tolist') else value)


def coerce(name: str, value, type_: str):
    """
    ``value`` converted to ``type_`` (an int is a double; arrays become tuples).

    Raises
    ------
    ParameterError
        When the value is not of the type (``rule`` ``'type: <type>'``).

    """
    if type_ == 'double':
        return _as_double(name, value)
    if type_ == 'int':
        return _as_int(name, value)
    if type_ == 'bool':
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise ParameterError(name, value, 'type: bool', 'must be true or false')
    if type_ == 'string':
        if isinstance(value, str):
            return value
        raise ParameterError(name, value, 'type: string', 'must be a string')
    if type_ == 'double_array':
        items = _as_sequence(name, value, type_)
        return tuple(_as_double(name, item, shown=value) for item in items)
    if type_ == 'int_array':
        items = _as_sequence(name, value, type_)
        return tuple(_as_int(name, item, shown=value) for item in items)
    if type_ == 'string_array':
        items = _as_sequence(name, value, type_)
        if not all(isinstance(item, str) for item in items):
            raise ParameterError(name, value, f'type: {type_}', 'must be a list of strings')
        return tuple(items)
    raise ValueError(f'parameter {name!r}: unknown schema type {type_!r}; expected one of '
                     f'{list(TYPES)}')


# ---------------------------------------------------------------------------------------------
# rules
# ---------------------------------------------------------------------------------------------

def _holds(rule: str, args, value) -> tuple[bool, str]:
    """(whether ``value`` satisfies ``rule`` with ``args``, what the rule means)."""
    if rule == 'bounds<>':
        return args[0] <= value <= args[1], f'must be in [{args[0]}, {args[1]}]'
    if rule == 'gt<>':
        return value > args[0], f'must be > {args[0]}'
    if rule == 'gt_eq<>':
        return value >= args[0], f'must be >= {args[0]}'
    if rule == 'lt<>':
        return value < args[0], f'must be < {args[0]}'
    if rule == 'lt_eq<>':
        return value <= args[0], f'must be <= {args[0]}'
    if rule == 'one_of<>':
        return value in args[0], f'must be one of {list(args[0])}'
    if rule == 'fixed_size<>':
        return len(value) == args[0], f'must have {args[0]} elements, has {len(value)}'
    if rule == 'size_gt<>':
        return len(value) > args[0], f'must have more than {args[0]} elements'
    if rule == 'size_lt<>':
        return len(value) < args[0], f'must have fewer than {args[0]} elements'
    if rule == 'not_empty<>':
        return len(value) > 0, 'must not be empty'
    if rule == 'element_bounds<>':
        return all(args[0] <= v <= args[1]
                   for v in value), f'every element must be in [{args[0]}, {args[1]}]'
    if rule == 'lower_element_bounds<>':
        return all(v >= args[0] for v in value), f'every element must be >= {args[0]}'
    if rule == 'upper_element_bounds<>':
        return all(v <= args[0] for v in value), f'every element must be <= {args[0]}'
    raise ValueError(f'unknown validation rule {rule!r}; known: {list(RULES)}')


def check_value(name: str, value, type_: str, validation: Mapping | None = None):
    """
    ``value`` converted to ``type_`` after checking every rule of ``validation``.

    Raises
    ------
    ParameterError
        Naming the parameter, the value and the first rule (or the type) it breaks.

    """
    value = coerce(name, value, type_)
    for rule, args in (validation or {}).items():
        ok, meaning = _holds(rule, list(args or []), value)
        if not ok:
            raise ParameterError(name, value, rule_text(rule, args or []), meaning)
    return value


def _check_rules_fit(name: str, type_: str, validation: Mapping) -> None:
    scalar = type_ in ('double', 'int')
    array = type_.endswith('_array')
    for rule, args in validation.items():
        if rule not in RULES:
            raise ValueError(f'schema entry {name!r}: unknown validation rule {rule!r}; known: '
                             f'{list(RULES)}')
        if len(args or []) != RULES[rule]:
            raise ValueError(f'schema entry {name!r}: {rule} takes {RULES[rule]} argument(s), got '
                             f'{args!r}')
        if rule in _SCALAR_RULES and not scalar or rule in _SIZE_RULES + _ELEMENT_RULES \
                and not array:
            raise ValueError(f'schema entry {name!r}: {rule} does not apply to type {type_}')


# ---------------------------------------------------------------------------------------------
# the schema
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParameterSpec:
    """
    One parameter of a schema.

    Attributes
    ----------
    name : str
    type : str
        One of :data:`TYPES`.
    default : object
        The default value, already validated (arrays as tuples).
    description : str
    unit : str
        e.g. 'm', 's', 'Hz'; '' or '1' when dimensionless.
    validation : dict
        rule -> arguments, as in the YAML.
    read_only : bool
        Cannot be changed once the node runs.

    """

    name: str
    type: str
    default: object
    description: str = ''
    unit: str = ''
    validation: dict = field(default_factory=dict)
    read_only: bool = False

    def validate(self, value):
        """``value`` converted to this parameter's type, or :class:`ParameterError`."""
        return check_value(self.name, value, self.type, self.validation)

    @property
    def unit_text(self) -> str:
        """The unit, '' when dimensionless."""
        return '' if self.unit in ('', '1') else self.unit

    def rules_text(self) -> str:
        """Every rule as in the YAML, '; '-separated ('' when there is none)."""
        return '; '.join(rule_text(rule, args or []) for rule, args in self.validation.items())


def spec_from_entry(name: str, entry: Mapping) -> ParameterSpec:
    """
    One YAML entry (type, default_value, unit, description, validation) as a ParameterSpec.

    Raises
    ------
    ValueError
        A malformed entry (unknown type or rule, missing key, default breaking its own rules).

    """
    if not isinstance(entry, Mapping):
        raise ValueError(f'schema entry {name!r} must be a mapping')
    type_ = entry.get('type')
    if type_ not in TYPES:
        raise ValueError(f'schema entry {name!r} has unknown type {type_!r}; expected one of '
                         f'{list(TYPES)}')
    for key in ('default_value', 'description'):
        if key not in entry:
            raise ValueError(f'schema entry {name!r} lacks {key!r}')
    unknown = sorted(set(entry)
                     - {'type', 'default_value', 'description', 'unit', 'validation', 'read_only'})
    if unknown:
        raise ValueError(f'schema entry {name!r}: unknown key(s) {unknown}')
    validation = dict(entry.get('validation') or {})
    _check_rules_fit(name, type_, validation)
    spec = ParameterSpec(name=str(name), type=type_, default=None,
                         description=' '.join(str(entry['description']).split()),
                         unit=str(entry.get('unit', '') or ''), validation=validation,
                         read_only=bool(entry.get('read_only', False)))
    try:
        default = spec.validate(entry['default_value'])
    except ParameterError as error:
        raise ValueError(
            f'schema entry {name!r}: its default_value breaks its own rules: {error}') from None
    return ParameterSpec(spec.name, spec.type, default, spec.description, spec.unit,
                         spec.validation, spec.read_only)


def _read_yaml(path) -> Mapping:
    import yaml
    path = Path(path)
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'parameter schema {str(path)!r} cannot be read: {error}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'parameter schema {str(path)!r} is not valid YAML: {error}') from None
    if not isinstance(document, Mapping):
        raise ValueError(f'parameter schema {str(path)!r} must hold a mapping of namespaces')
    return document


@lru_cache(maxsize=32)
def _load(path: str) -> dict:
    document = _read_yaml(path)
    namespaces = {}
    for namespace, entries in document.items():
        if not isinstance(entries, Mapping):
            raise ValueError(f'parameter schema {path!r}: {namespace!r} must map names to entries')
        namespaces[str(namespace)] = tuple(spec_from_entry(name, entry)
                                           for name, entry in entries.items())
    return namespaces


def load_namespaces(path) -> dict:
    """Namespace -> tuple of ParameterSpec, for every top-level key of the schema file."""
    return dict(_load(str(Path(path))))


def load_schema(path, namespace: str) -> tuple:
    """Return the ParameterSpecs of one namespace of a schema file, in file order."""
    namespaces = _load(str(Path(path)))
    if namespace not in namespaces:
        raise ValueError(f'parameter schema {str(path)!r} has no namespace {namespace!r} '
                         f'(it has {sorted(namespaces)})')
    return namespaces[namespace]


# ---------------------------------------------------------------------------------------------
# helpers for descriptors and messages
# ---------------------------------------------------------------------------------------------

def numeric_range(spec: ParameterSpec) -> tuple[float, float] | None:
    """
    (low, high) that every valid value of a double/int lies in, or None when unbounded.

    Open ends (``gt<>`` alone) are +-inf; ``gt<>`` / ``lt<>`` give their bound itself (the rule
    engine excludes it).
    """
    if spec.type not in ('double', 'int'):
        return None
    low, high = -math.inf, math.inf
    for rule, args in spec.validation.items():
        if rule == 'bounds<>':
            low, high = max(low, args[0]), min(high, args[1])
        elif rule in ('gt<>', 'gt_eq<>'):
            low = max(low, args[0])
        elif rule in ('lt<>', 'lt_eq<>'):
            high = min(high, args[0])
    if math.isinf(low) and math.isinf(high):
        return None
    return float(low), float(high)


def closest_name(name: str, known) -> str | None:
    """Return the known name most like ``name`` (difflib), or None when none is close."""
    matches = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return matches[0] if matches else None
