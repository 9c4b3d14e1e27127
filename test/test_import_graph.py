"""
The package's import graph, read from the source.

The package's import graph, read from the source (every import statement, also those inside
functions, which is how circles used to hide): no circle anywhere, ``core`` free of ROS and of
the layers above it, and the old ``mvee_avoidance.core.<module>`` paths kept as aliases of the
new homes (and used by nothing inside the package).
"""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = 'mvee_avoidance'
ROOT = Path(__file__).resolve().parent.parent / PACKAGE
#: Old module -> new home (issue 12's restructuring); the old paths stay importable.
MOVED = {
    'geometry': 'geometry', '_geometry_kernels': 'geometry._distance_kernels',
    'transforms': 'geometry.transforms', 'kinematics': 'geometry.kinematics',
    'camera': 'geometry.camera', 'capsule_fit': 'geometry.capsule_fit',
    'perception': 'perception', 'perception_parameters': 'perception.parameters',
    'segmentation': 'perception.segmentation', 'thinning': 'perception.thinning',
    'skeleton': 'perception.skeleton', 'primitives': 'perception.primitives',
    'occlusion': 'perception.occlusion', 'tracking': 'perception.tracking',
    'joint_history': 'perception.joint_history',
    'mvee': 'control.mvee', '_controller_kernels': 'control._mvee_kernels', 'apf': 'control.apf',
    'controller_params': 'control.parameters', 'safety': 'control.safety',
    'supervisor': 'control.supervisor',
}
ALIASES = {f'{PACKAGE}.core.{old}' for old, new in MOVED.items() if old != new} | {
    f'{PACKAGE}.{old}' for old in ('sim.human', 'conversions', 'perception_output',
                                   'nodes.parameters', 'nodes.common')}
#: Top-level packages that make a module a ROS module.
ROS_PACKAGES = {'rclpy', 'rosidl_runtime_py', 'builtin_interfaces', 'std_msgs', 'sensor_msgs',
                'geometry_msgs', 'visualization_msgs', 'diagnostic_msgs', 'trajectory_msgs',
                'rosgraph_msgs', 'tf2_ros', 'rosbags', 'ament_index_python'}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


MODULES = {_module_name(path): path for path in sorted(ROOT.rglob('*.py'))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING') or \
        (isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING')


def _imports(name: str, path: Path):
    """Every module ``name`` imports at run time (absolute dotted names), from its source."""
    is_package = path.name == '__init__.py'
    base = name if is_package else name.rpartition('.')[0]
    found = set()
    stack = list(ast.parse(path.read_text()).body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node):
            stack.extend(node.orelse)   # annotations only: not an import at run time
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.split('.')
                anchor = anchor[:len(anchor) - (node.level - 1)]
                module = '.'.join(anchor + ([node.module] if node.module else []))
            else:
                module = node.module
            for alias in node.names:
                child = f'{module}.{alias.name}'
                found.add(child if child in MODULES else module)
        stack.extend(ast.iter_child_nodes(node))
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _internal(targets):
    return {t for t in targets if t in MODULES}


def _cycles(graph):
    """Strongly connected components with more than one module (or a self-import): Tarjan."""
    index, low, on_stack, stack, result = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph[v]:
                result.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return result


def test_the_graph_is_read_from_every_module():
    # the scan must see the package: its layers and the imports that join them
    assert f'{PACKAGE}.core.control.mvee' in MODULES \
        and f'{PACKAGE}.nodes.controller_node' in MODULES
    assert f'{PACKAGE}.core.control' in GRAPH[f'{PACKAGE}.nodes.controller_node']
    assert f'{PACKAGE}.core.control.factory' in GRAPH[f'{PACKAGE}.core.control']
    assert 'rclpy.node' in GRAPH[f'{PACKAGE}.nodes.controller_node']


def test_the_cycle_finder_finds_a_circle_through_a_function_level_import(tmp_path):
    # the detector itself, on a made-up graph: a -> b -> c -> a, and d alone
    graph = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}
    assert _cycles(graph) == [['a', 'b', 'c']]
    # and the source reader sees an import inside a function body
    source = tmp_path / 'mod.py'
    source.write_text('def f():\n    from mvee_avoidance.core.control import mvee\n')
    assert f'{PACKAGE}.core.control.mvee' in _imports(f'{PACKAGE}.mod', source)


def test_no_import_circle_anywhere():
    graph = {name: _internal(targets) for name, targets in GRAPH.items()}
    assert _cycles(graph) == []


def test_core_knows_nothing_of_ros_or_of_the_layers_above_it():
    offending = []
    for name, targets in GRAPH.items():
        if not name.startswith(f'{PACKAGE}.core'):
            continue
        for target in targets:
            top = target.split('.')[0]
            above = target.startswith(f'{PACKAGE}.') and not target.startswith(f'{PACKAGE}.core')
            if top in ROS_PACKAGES or above:
                offending.append((name, target))
    assert offending == []


def test_geometry_imports_neither_perception_nor_control_and_perception_not_control():
    layers = {'geometry': ('perception', 'control'), 'perception': ('control',)}
    offending = [(name, target)
                 for name, targets in GRAPH.items() for layer, banned in layers.items()
                 if name.startswith(f'{PACKAGE}.core.{layer}') for target in targets
                 if any(target.startswith(f'{PACKAGE}.core.{b}') for b in banned)]
    assert offending == []


def test_nothing_inside_the_package_imports_an_old_path():
    offending = [(name, target) for name, targets in GRAPH.items() if name not in ALIASES
                 for target in targets if target in ALIASES]
    assert offending == []


#: The two old modules whose names became sub-packages: the package re-exports the module.
RENAMED = {'geometry': 'geometry.distance', 'perception': 'perception.pipeline'}


@pytest.mark.parametrize('old', sorted(MOVED))
def test_every_old_core_path_still_gives_the_names_it_gave(old):
    alias = importlib.import_module(f'{PACKAGE}.core.{old}')
    home = importlib.import_module(f'{PACKAGE}.core.{RENAMED.get(old, MOVED[old])}')
    public = getattr(home, '__all__', None) or [n for n in vars(home) if not n.startswith('_')]
    for name in public:
        assert getattr(alias, name) is getattr(home, name), name
    if old == 'mvee':   # controller_for moved to the factory, out of the circle with apf
        from mvee_avoidance.core.control.factory import controller_for
        assert alias.controller_for is controller_for


def test_the_old_people_module_gives_every_name_of_the_new_package():
    import mvee_avoidance.sim.human as old
    import mvee_avoidance.sim.people as people
    assert people.__all__
    for name in people.__all__:
        assert getattr(old, name) is getattr(people, name), name


@pytest.mark.parametrize('old, new', [('conversions', 'ros.conversions'),
                                      ('perception_output', 'ros.perception_output'),
                                      ('nodes.parameters', 'ros.parameters')])
def test_the_moved_ros_modules_are_their_old_paths(old, new):
    assert importlib.import_module(f'{PACKAGE}.{old}') is importlib.import_module(
        f'{PACKAGE}.{new}')


def test_nodes_common_still_gives_every_name_it_gave():
    import mvee_avoidance.nodes.common as common
    from mvee_avoidance.nodes import frame_stats, problems, run
    from mvee_avoidance.ros import qos
    assert common.ProblemLog is problems.ProblemLog and common.FrameStats is frame_stats.FrameStats
    assert common.run_node is run.run_node and common.take_waiting is qos.take_waiting
    for name in ('SENSOR_QOS', 'STATE_QOS', 'COMMAND_QOS', 'IMAGE_QOS', 'LATCHED_QOS',
                 'STATE_INTAKE_QOS',
                 'image_intake_qos', 'use_package_dds_profile', 'SHUTDOWN_GRACE_S'):
        assert hasattr(common, name), name


def node_modules():
    """Return the modules under nodes/ that define an rclpy Node subclass."""
    found = []
    for path in sorted((ROOT / 'nodes').glob('*.py')):
        tree = ast.parse(path.read_text())
        classes = [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]
        if any(getattr(base, 'id', None) == 'Node' for c in classes for base in c.bases):
            found.append(path)
    return found


def test_every_node_module_is_under_200_lines():
    """Check that every node module stays under 200 lines (they read like the talker)."""
    modules = node_modules()
    names = {path.name for path in modules}
    assert {'controller_node.py', 'perception_node.py', 'sim_node.py', 'demo_monitor.py'} <= names
    lengths = {path.name: len(path.read_text().splitlines()) for path in modules}
    assert all(n <= 200 for n in lengths.values()), lengths
