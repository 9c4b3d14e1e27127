"""
The executables as a user runs them.

--help, invalid and unknown parameters, parameter files, a clean start and stop of mvee_bringup;
plus the schema rule engine and the README's tables.

Real processes (the console scripts in this environment's bin/), DDS on loopback in this test
session's ROS_DOMAIN_ID (conftest.py sets both in os.environ, which the children inherit).
Every wait is on an event (a line in the output, an exit) with a generous deadline.
"""
import argparse
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mvee_avoidance.core.parameter_schema import (ParameterError, check_value, closest_name,
                                                  numeric_range, spec_from_entry)
from mvee_avoidance.nodes import reference
from mvee_avoidance.nodes.controller_node import ControllerNode
from mvee_avoidance.nodes.perception_node import PerceptionNode
from mvee_avoidance.nodes.sim_node import SimNode

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
FAST_SIM = ROOT / 'test' / 'data' / 'sim_fast.yaml'
NODES = {'controller_node': ControllerNode, 'perception_node': PerceptionNode, 'sim_node': SimNode}


def console_scripts() -> dict:
    """Map executable -> 'module:function', from setup.py's entry points (each one tested)."""
    text = (ROOT / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = ([\w.]+:\w+)'", text))


def child_env() -> dict:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    return env


class Running:
    """A child process whose merged stdout/stderr lines are collected by a thread."""

    def __init__(self, command, sigint_ignored: bool = False):
        # sigint_ignored: start it as `command &` in a script does (SIGINT inherited as ignored)
        ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
        self.process = subprocess.Popen([str(c) for c in command], env=child_env(),
                                        stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        text=True, preexec_fn=ignore)
        self.lines = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.process.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, predicate, timeout_s: float) -> bool:
        """Until ``predicate(lines)`` holds or the process exits or the deadline passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(list(self.lines)):
                return True
            if self.process.poll() is not None:
                self._reader.join(5.0)
                return bool(predicate(list(self.lines)))
            time.sleep(0.1)
        return bool(predicate(list(self.lines)))

    def finish(self, timeout_s: float = 90.0) -> int:
        try:
            code = self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            # every thread's stack (mvee_bringup and the nodes register faulthandler on SIGUSR1)
            self.process.send_signal(signal.SIGUSR1)
            time.sleep(2.0)
            self.process.kill()
            self._reader.join(10.0)
            raise AssertionError(f'still running {timeout_s} s after the signal; last lines:\n'
                                 + '\n'.join(self.lines[-80:])) from None
        self._reader.join(10.0)
        return code

    def kill(self):
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(30)


def run(command, timeout_s: float = 120.0) -> tuple[int, list]:
    """Run to completion: (exit code, non-empty output lines)."""
    done = subprocess.run([str(c) for c in command], env=child_env(), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                          timeout=timeout_s)
    return done.returncode, [line for line in done.stdout.splitlines() if line.strip()]


def problems(lines) -> list:
    """Lines that must not appear in a normal start and stop."""
    return [line for line in lines
            if re.search(r'ERROR|Traceback|never retrieved|context is invalid', line)]


# ------------------------------------------------------------------------------ the rule engine

@pytest.mark.parametrize('value, type_, rules, message', [
    (-1.0, 'double', {'gt<>': [0.0]}, "parameter 'p' = -1.0 violates gt<>: [0.0] (must be > 0.0)"),
    (0.0, 'double', {'gt<>': [0.0]}, "violates gt<>: [0.0]"),
    (2.0, 'double', {'bounds<>': [0.0, 1.0]}, "parameter 'p' = 2.0 violates bounds<>: [0.0, 1.0]"),
    (1.5, 'double', {'gt<>': [0.0], 'lt_eq<>': [1.0]}, "violates lt_eq<>: [1.0] (must be <= 1.0)"),
    (-0.1, 'double', {'gt_eq<>': [0.0]}, "violates gt_eq<>: [0.0] (must be >= 0.0)"),
    (1.0, 'double', {'lt<>': [1.0]}, "violates lt<>: [1.0] (must be < 1.0)"),
    (math.nan, 'double', {}, "parameter 'p' = nan violates type: double (must be finite)"),
    ('x', 'double', {}, "parameter 'p' = 'x' violates type: double (must be a number)"),
    (True, 'double', {}, "violates type: double"),
    (2.5, 'int', {}, "parameter 'p' = 2.5 violates type: int (must be an integer)"),
    (1, 'bool', {}, "parameter 'p' = 1 violates type: bool"),
    (3, 'string', {}, "violates type: string"),
    ('c', 'string', {'one_of<>': [['a', 'b']]}, "parameter 'p' = 'c' violates one_of<>: [[a, b]]"),
    ([1.0, 2.0], 'double_array', {'fixed_size<>': [3]},
     "violates fixed_size<>: [3] (must have 3 elements, has 2)"),
    ([0.0, 5.0], 'double_array', {'element_bounds<>': [-1.0, 1.0]},
     "violates element_bounds<>: [-1.0, 1.0]"),
    ([0.0, math.inf], 'double_array', {}, "must be finite"),
    ([], 'double_array', {'not_empty<>': []}, "violates not_empty<>: []"),
    ('ab', 'double_array', {}, "violates type: double_array (must be a list)"),
])
def test_a_broken_rule_names_parameter_value_and_rule_on_one_line(value, type_, rules, message):
    with pytest.raises(ParameterError) as raised:
        check_value('p', value, type_, rules)
    assert message in str(raised.value) and '\n' not in str(raised.value)
    assert raised.value.name == 'p'


def test_valid_values_are_converted_to_their_type():
    assert check_value('p', 3, 'double', {'gt<>': [0.0]}) == 3.0 \
        and isinstance(check_value('p', 3, 'double'), float)
    assert check_value('p', 4.0, 'int', {'bounds<>': [2, 30]}) == 4
    assert check_value('p', [0, 1, 2], 'double_array', {'fixed_size<>': [3]}) == (0.0, 1.0, 2.0)
    assert check_value('p', 'b', 'string', {'one_of<>': [['a', 'b']]}) == 'b'
    assert check_value('p', 1.0, 'double', {'bounds<>': [0.0, 1.0]}) == 1.0      # inclusive


def test_schema_entries_are_checked_and_give_ranges():
    spec = spec_from_entry('rho', {'type': 'double', 'default_value': 0.25, 'unit': 'm',
                                   'description': 'x', 'validation': {'gt<>': [0.0]}})
    assert spec.default == 0.25 and numeric_range(spec) == (0.0, math.inf) \
        and spec.rules_text() == 'gt<>: [0.0]'
    with pytest.raises(ValueError, match="unknown validation rule 'between<>'"):
        spec_from_entry('a', {'type': 'double', 'default_value': 1.0, 'description': 'x',
                              'validation': {'between<>': [0, 1]}})
    with pytest.raises(ValueError, match="'a': its default_value breaks its own rules"):
        spec_from_entry('a', {'type': 'double', 'default_value': -1.0, 'description': 'x',
                              'validation': {'gt<>': [0.0]}})
    with pytest.raises(ValueError, match='does not apply to type string'):
        spec_from_entry('a', {'type': 'string', 'default_value': 'x', 'description': 'x',
                              'validation': {'bounds<>': [0, 1]}})
    with pytest.raises(ValueError, match="unknown key\\(s\\) \\['default'\\]"):
        spec_from_entry(
            'a', {'type': 'double', 'default_value': 1.0, 'default': 1.0, 'description': 'x'})
    assert closest_name('radius_infaltion',
                        ['radius_inflation', 'safety_index']) == 'radius_inflation'
    assert closest_name('zzz', ['radius_inflation']) is None


def test_every_node_parameter_has_a_description_a_unit_key_and_a_valid_default():
    for name, node_class in NODES.items():
        specs = node_class.INTERFACE.specs()
        assert len({spec.name for spec in specs}) == len(specs), name
        for spec in specs:
            assert len(spec.description) > 10, (name, spec.name)
            assert spec.validate(spec.default) == spec.default
            if spec.type in ('double', 'int'):
                assert spec.validation, (name, spec.name, 'a number without a rule')


def test_descriptors_carry_description_unit_rules_and_range(ros_context):
    from rclpy.parameter import Parameter
    node = ControllerNode(context=ros_context,
                          parameter_overrides=[Parameter('repulsion_max', value=80.0)])
    try:
        descriptor = node.describe_parameter('safety_index')
        assert descriptor.description.endswith('[m]') \
            and 'Safety index rho' in descriptor.description
        assert descriptor.additional_constraints == 'gt<>: [0.0]'
        assert descriptor.floating_point_range[0].from_value == 0.0
        steepness = node.describe_parameter('repulsion_steepness').floating_point_range[0]
        assert (steepness.from_value, steepness.to_value) == (0.1, 50.0)
        frames = node.describe_parameter('approach_frames').integer_range[0]
        assert (frames.from_value, frames.to_value) == (2, 30)
        assert node.get_parameter('repulsion_max').value == 80.0 \
            and node.settings.law.repulsion_max == 80.0
        # a change at run time is validated as at start-up and rejected with the rule
        result = node.set_parameters([Parameter('method', value='rrt')])[0]
        assert not result.successful \
            and "'method' = 'rrt' violates one_of<>: [[mvee, apf, attraction_only]]" \
            in result.reason
        assert node.settings.law.method == 'mvee'
        # a value the rules allow but this arm does not (the controller refuses it): rejected,
        # still running
        result = node.set_parameters(
            [Parameter('posture', value=[0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0])])[0]
        assert not result.successful and 'posture is outside the joint limits' in result.reason
        assert node.settings.law.posture == (0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0)
        # what is read only at start-up is read-only
        assert node.describe_parameter('obstacle_source').read_only
        assert not node.set_parameters(
            [Parameter('obstacle_source', value='markers')])[0].successful
    finally:
        node.destroy_node()


# ------------------------------------------------------------------------------ README

def test_the_readme_parameter_tables_are_the_generated_ones():
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    generated = reference.generated_sections()
    assert set(generated) == set(NODES)
    assert reference.readme_sections(text) == generated
    for name, node_class in NODES.items():   # every parameter is in its node's table
        assert all(f'| `{spec.name}` |' in generated[name]
                   for spec in node_class.INTERFACE.specs())
    # the Quick start keeps its one code block, and the robot section walks through the four steps
    quick = text.split('## Quick start', 1)[1].split('\n## ', 1)[0]
    assert quick.count('```') == 2 and '```\n./scripts/demo\n./scripts/test\n```' in quick
    robot = text.split('## Use it with your robot', 1)[1].split('\n## ', 1)[0]
    steps = [robot.index(f'**{k}. ') for k in range(1, 5)]
    assert steps == sorted(steps)
    assert [robot[i:].split('**')[1] for i in steps] == ['1. The URDF.', '2. The camera pose.',
                                                         '3. The topics.',
                                                         '4. The command interface.']


# ------------------------------------------------------------------------------ --help

@pytest.fixture(scope='module')
def help_outputs():
    """Return executable -> (exit code, output) of ``<executable> --help``, all run at once."""
    running = {name: subprocess.Popen([str(BIN / name), '--help'], env=child_env(),
                                      stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      text=True)
               for name in console_scripts()}
    return {name: (p.wait(120), p.communicate()[0]) for name, p in running.items()}


def _tool_parser(target: str, monkeypatch) -> argparse.ArgumentParser:
    """Return the argparse parser a tool's main builds (captured when it parses ``--help``)."""
    import importlib
    module_name, function = target.split(':')
    captured = []
    original = argparse.ArgumentParser.parse_known_args

    def capture(self, *args, **kwargs):
        captured.append(self)
        return original(self, *args, **kwargs)
    monkeypatch.setattr(argparse.ArgumentParser, 'parse_known_args', capture)
    with pytest.raises(SystemExit) as exited:
        getattr(importlib.import_module(module_name), function)(['--help'])
    assert exited.value.code == 0
    return captured[0]


@pytest.mark.parametrize('executable', sorted(console_scripts()))
def test_help_exits_0_without_starting_ros_and_lists_every_parameter(executable, help_outputs,
                                                                     monkeypatch, capsys):
    code, output = help_outputs[executable]
    assert code == 0, output
    assert '[INFO]' not in output and '[WARN]' not in output, 'a node started'
    if executable in NODES:
        interface = NODES[executable].INTERFACE
        assert output.startswith(interface.summary.split()[0])
        for topic in interface.topics:
            assert re.search(rf'^  {topic.direction} +{re.escape(topic.name)} '
                             rf'+{re.escape(topic.type)} +\w', output, re.MULTILINE), topic.name
        for spec in interface.specs():
            assert f'\n  {spec.name} ({spec.type}, default ' in output, spec.name
            if spec.validation:
                assert spec.rules_text() in output, spec.name
        assert 'reliable, volatile, keep last' in output          # QoS in words
    else:
        parser = _tool_parser(console_scripts()[executable], monkeypatch)
        capsys.readouterr()
        assert output.startswith('usage: ' + executable)
        for action in parser._actions:
            shown = action.option_strings[-1] if action.option_strings else action.dest
            assert shown in output, shown


# ----------------------------------------------------------------------------- start-up parameters

BAD_VALUES = [
    ('controller_node', ['-p', 'safety_index:=-1.0', '-p', 'repulsion_max:=80.0'],
     "controller_node: parameter 'safety_index' = -1.0 violates gt<>: [0.0] (must be > 0.0)"),
    ('controller_node', ['-p', 'joint_limit_margin:=3.0'],
     "controller_node: parameters 'posture' = [0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0], "
     "'joint_limit_margin' = 3.0 "
     "violate this arm's joint limits (joint_limit_margin 3.0 rad leaves no range for joint(s) "
     "[0, 1, 2, 3, 4, 5])"),
    ('perception_node', ['--params-file', '{params}'],
     "perception_node: parameter 'radius_inflation' = -0.1 violates bounds<>: [0.0, 1.0] (must be "
     "in [0.0, 1.0])"),
    ('perception_node', ['-p', 'camera_pose:=[1.6,1.2,1.1,0.5,0.5,0.5,0.9]'],
     "perception_node: parameter 'camera_pose' = [1.6, 1.2, 1.1, 0.5, 0.5, 0.5, 0.9] violates "
     "unit quaternion "
     "(norm 1 +- 0.01) (quaternion (x, y, z, w) must be unit length to 0.01, got norm 1.249)"),
    ('controller_node', ['-p', 'segment_radii:=[0.1,0.1]'],
     "controller_node: parameter 'segment_radii' = [0.1, 0.1] violates one radius per skeleton "
     "segment of this arm "
     "(0 = the URDF's) (radii must have shape (4,) (one per skeleton segment), got (2,))"),
    ('sim_node', ['-p', 'urdf_path:=/nonexistent/arm.urdf'],
     "sim_node: parameter 'urdf_path' = '/nonexistent/arm.urdf' violates a readable URDF of a "
     "7-joint serial arm (URDF not found: /nonexistent/arm.urdf)"),
    ('sim_node', ['-p', 'depth_encoding:=rgb8'],
     "sim_node: parameter 'depth_encoding' = 'rgb8' violates one_of<>: [[16UC1, 32FC1]] "
     "(must be one of ['16UC1', '32FC1'])"),
]


@pytest.mark.parametrize('executable, arguments, line', BAD_VALUES,
                         ids=[f'{b[0]}-{k}' for k, b in enumerate(BAD_VALUES)])
def test_an_invalid_value_exits_2_with_one_line_naming_parameter_value_and_rule(executable,
                                                                                arguments, line,
                                                                                tmp_path):
    params = tmp_path / 'params.yaml'     # the usual layout, several nodes in one file
    params.write_text('controller_node:\n  ros__parameters:\n    safety_index: 0.3\n'
                      'perception_node:\n  ros__parameters:\n    self_filter: false\n    '
                      'radius_inflation: -0.1\n')
    arguments = [a.replace('{params}', str(params)) for a in arguments]
    code, lines = run([BIN / executable, '--ros-args', *arguments])
    assert code == 2 and lines == [line], (code, lines)


def test_a_params_file_applies_and_an_unknown_name_gets_one_warning_naming_the_closest(
        tmp_path, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient
    params = tmp_path / 'params.yaml'
    params.write_text('perception_node:\n  ros__parameters:\n    self_filter: false\n    '
                      'radius_inflation: 0.05\n    radius_infaltion: 0.1\n'
                      'controller_node:\n  ros__parameters:\n    safety_index: 0.3\n')
    node = Running([BIN / 'perception_node', '--ros-args', '--params-file', params, '-p',
                    'background_frames:=3'])
    probe = rclpy.create_node('params_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    try:
        assert node.wait_for(lambda lines: any('waiting for camera_info' in line
                                               for line in lines), 120.0), node.lines
        client = AsyncParameterClient(probe, 'perception_node')
        assert client.wait_for_services(timeout_sec=60.0)
        future = client.get_parameters(
            ['self_filter', 'radius_inflation', 'background_frames', 'min_depth'])
        executor.spin_until_future_complete(future, timeout_sec=60.0)
        values = [v for v in future.result().values]
        assert [values[0].bool_value, values[1].double_value, values[2].integer_value,
                values[3].double_value] \
            == [False, 0.05, 3, 0.5]
        node.process.send_signal(signal.SIGINT)
        assert node.finish() == 0
    finally:
        node.kill()
        executor.shutdown()
        probe.destroy_node()
    warnings = [line for line in node.lines if 'WARN' in line]
    assert len(warnings) == 1, node.lines
    assert warnings[0].endswith("unknown parameter 'radius_infaltion' ignored; did you mean "
                                "'radius_inflation'?")
    assert problems(node.lines) == [], node.lines


def test_a_node_asked_to_stop_again_while_it_exits_still_exits_0():
    """
    Check that a node asked to stop again while it exits still exits with status 0.

    A supervisor that escalates (mvee_bringup: SIGTERM to a node still alive 10 s after
    SIGINT, which a loaded machine can reach) must not turn a clean stop into death by the
    default SIGTERM action: after the first stop request every further SIGINT or SIGTERM is
    ignored to the end. SIGTERM every 5 ms from the SIGINT on, until the process is gone.
    """
    node = Running([BIN / 'perception_node', '--ros-args', '-p', 'self_filter:=false'])
    try:
        assert node.wait_for(
            lambda lines: any('waiting for camera_info' in line for line in lines), 120.0), \
            node.lines
        node.process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 30.0
        sent = 0
        while node.process.poll() is None and time.monotonic() < deadline:
            try:
                node.process.send_signal(signal.SIGTERM)
                sent += 1
            except ProcessLookupError:
                break
            time.sleep(0.005)
        code = node.finish()
    finally:
        node.kill()
    assert sent > 0 and code == 0, (sent, code, "\n".join(node.lines[-30:]))
    assert problems(node.lines) == [], node.lines


# ------------------------------------------------------------------------------ mvee_bringup

def _pids(lines) -> dict:
    started = next(line for line in lines if line.startswith('mvee_bringup: started'))
    return {name: int(pid) for name, pid in re.findall(r'(\w+_node) \(pid (\d+)\)', started)}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize('sig, until', [
    # a normal run: every node started, frames flowing through perception to the controller
    (signal.SIGTERM, 'frames processed'),
    # a stop right after the start (Ctrl-C)
    (signal.SIGINT, 'started'),
], ids=['SIGTERM-while-running', 'SIGINT-right-after-start'])
def test_bringup_stops_every_node_on_a_signal_exits_0_and_logs_no_error(sig, until, tmp_path):
    logs = tmp_path / 'logs'
    # SIGINT also when it was started with SIGINT ignored (from a script, in the background)
    bringup = Running([BIN / 'mvee_bringup', '--sim-config', FAST_SIM, '--log-dir', logs],
                      sigint_ignored=sig == signal.SIGINT)
    node_names = ('sim_node', 'perception_node', 'controller_node')
    ready = {
        'started': lambda lines: all(any(line.startswith(f'[{n}] ') for line in lines)
                                     for n in node_names)
        and any('waiting for camera_info' in line for line in lines)
        and any('controller_node: mvee at' in line for line in lines),
        'frames processed': lambda lines: any(line.startswith('[perception_node] ')
                                              and re.search(r' [1-9][0-9]* of [0-9]+ frames '
                                                            r'processed', line)
                                              for line in lines)
        and any(line.startswith('[sim_node] ') and 'sim time' in line for line in lines),
    }
    try:
        assert bringup.wait_for(lambda lines: any(line.startswith('mvee_bringup: started')
                                                  for line in lines)
                                and ready[until](lines), 240.0), bringup.lines[-30:]
        pids = _pids(bringup.lines)
        assert sorted(pids) == sorted(node_names) and all(_alive(pid) for pid in pids.values())
        bringup.process.send_signal(sig)
        code = bringup.finish()
    finally:
        bringup.kill()
    assert code == 0, bringup.lines[-30:]
    assert not [name for name, pid in pids.items() if _alive(pid)], 'a node is still running'
    lines = bringup.lines
    assert f'mvee_bringup: every node stopped; logs in {logs}' in lines
    # every line is bringup's own or a node's, prefixed with its name (pybullet's banner aside)
    stray = [line for line in lines if not re.match(r'\[(sim|perception|controller)_node\] '
                                                    r'|mvee_bringup: '
                                                    r'|pybullet build time', line)]
    assert stray == [], stray
    assert problems(lines) == [], problems(lines)
    for name in node_names:           # the logs are kept, one per node, the same lines
        log = (logs / f'{name}.log').read_text().splitlines()
        assert log \
            and log == [line[len(name) + 3:] for line in lines if line.startswith(f'[{name}] ')]
    assert (logs / 'mvee_params.yaml').is_file()


def test_bringup_in_one_process_stops_on_sigterm_without_error():
    """
    --mode single.

    the three nodes on one executor in one process; no callback may still be running when their
    nodes are destroyed (no "exception was never retrieved", no traceback).
    """
    bringup = Running([BIN / 'mvee_bringup', '--mode', 'single', '--sim-config', FAST_SIM])
    try:
        assert bringup.wait_for(lambda lines: any(re.search(r'\[perception_node\]: [1-9][0-9]* of '
                                                            r'[0-9]+ frames '
                                                            r'processed', line) for line in lines),
                                240.0), \
            bringup.lines[-30:]
        bringup.process.send_signal(signal.SIGTERM)
        code = bringup.finish()
    finally:
        bringup.kill()
    assert code == 0, bringup.lines[-30:]
    # perception's last line, at the stop
    assert any('at shutdown:' in line for line in bringup.lines)
    assert problems(bringup.lines) == [], problems(bringup.lines)
