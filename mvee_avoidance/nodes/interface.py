"""
What a node offers a user: its topics (direction, type, QoS) and its parameter schema.

Each node module defines one :class:`NodeInterface` (``INTERFACE``) next to the code that
creates the publishers and subscriptions, with the same QoS profiles. ``--help``
(:func:`help_text`) and the README's parameter tables (``nodes/reference.py``) are generated
from it, so what a user reads is what the node does.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass, field, replace

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mvee_avoidance.ros.parameters import schema_specs


@dataclass(frozen=True)
class Topic:
    """
    One topic of a node.

    Attributes
    ----------
    direction : str
        'in' (subscribed) or 'out' (published).
    name : str
        As the node uses it (relative names are remappable: ``-r
        joint_states:=/arm/joint_states``).
    type : str
        e.g. 'sensor_msgs/Image'.
    qos : rclpy.qos.QoSProfile
    note : str
        When it is used, what it carries (short).

    """

    direction: str
    name: str
    type: str
    qos: QoSProfile
    note: str = ''


@dataclass(frozen=True)
class NodeInterface:
    """
    A node's name, what it does, its topics and its schema sources ((file, namespace) pairs).

    ``defaults``, when given, is a callable returning {parameter name: default} for defaults
    that have another source than the schema file (perception_node's camera pose: the
    simulator's camera, config/sim.yaml); each is checked against its spec's rules.
    """

    name: str
    summary: str
    topics: tuple
    schema: tuple = field(default_factory=tuple)
    defaults: object = None

    def specs(self) -> list:
        """Every parameter's ParameterSpec, in schema order (with the ``defaults`` applied)."""
        specs = schema_specs(*self.schema)
        if self.defaults is None:
            return specs
        derived = self.defaults()
        unknown = set(derived) - {spec.name for spec in specs}
        if unknown:
            raise ValueError(f'{self.name}: derived defaults for unknown parameters '
                             f'{sorted(unknown)}')
        return [replace(spec, default=spec.validate(derived[spec.name])) if spec.name in derived
                else spec
                for spec in specs]


def qos_text(profile: QoSProfile) -> str:
    """'reliable, volatile, keep last 10': a QoS profile in words."""
    reliability = {ReliabilityPolicy.RELIABLE: 'reliable',
                   ReliabilityPolicy.BEST_EFFORT: 'best effort'}.get(profile.reliability,
                                                                     'system default')
    durability = {DurabilityPolicy.VOLATILE: 'volatile',
                  DurabilityPolicy.TRANSIENT_LOCAL: 'transient local'}.get(profile.durability,
                                                                           'volatile')
    history = (f'keep last {profile.depth}' if profile.history == HistoryPolicy.KEEP_LAST
               else 'keep all' if profile.history == HistoryPolicy.KEEP_ALL
               else f'depth {profile.depth}')
    return f'{reliability}, {durability}, {history}'


def value_text(value) -> str:
    """Write a parameter value as a user would (``""`` for an empty string, lists in brackets)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (tuple, list)):
        return '[' + ', '.join(value_text(v) for v in value) + ']'
    if isinstance(value, str):
        return value if value else '""'
    return repr(value)


def wants_help(args=None) -> bool:
    """Whether the command line (``sys.argv`` when None) asks for --help before any --ros-args."""
    import sys
    argv = list(sys.argv[1:] if args is None else args)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    return '-h' in argv or '--help' in argv


def help_text(interface: NodeInterface, width: int = 100) -> str:
    """Return the ``--help``: what the node does, usage, topics with types and QoS, parameters."""
    name = interface.name
    lines = [textwrap.fill(' '.join(interface.summary.split()), width), '',
             f'usage: {name} [-h] [--ros-args [-r FROM:=TO ...] [-p NAME:=VALUE ...] '
             '[--params-file FILE]]', '', 'topics (relative names are remappable with -r):']
    for topic in interface.topics:
        lines.append(f'  {topic.direction:<4} {topic.name:<30} {topic.type:<32} '
                     f'{qos_text(topic.qos)}')
        if topic.note:
            lines.append(textwrap.fill(topic.note, width, initial_indent=' ' * 7,
                                       subsequent_indent=' ' * 7))
    lines += ['', f'parameters (-p NAME:=VALUE, or a params file "{name}: ros__parameters: '
                  f'{{NAME: VALUE}}"):']
    for spec in interface.specs():
        unit = f' {spec.unit_text}' if spec.unit_text else ''
        rules = f'; {spec.rules_text()}' if spec.validation else ''
        fixed = '; read-only' if spec.read_only else ''
        lines.append(f'  {spec.name} ({spec.type}, default '
                     f'{value_text(spec.default)}{unit}{rules}{fixed})')
        lines.append(textwrap.fill(spec.description, width, initial_indent=' ' * 6,
                                   subsequent_indent=' ' * 6))
    return '\n'.join(lines)
