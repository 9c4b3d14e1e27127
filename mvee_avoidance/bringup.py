"""Bringup: start sim_node, perception_node and controller_node together, stop them cleanly.

Two ways, for two needs:

- ``processes`` (default): one OS process per node, like ``ros2 launch`` would do. The nodes
  run in parallel on separate cores and one crashing does not take the others down.
- ``single``: all nodes in this process on one executor (DESIGN.md convention 5); handy for a
  debugger, and what the in-process tests use.

``mvee_bringup`` (console script) runs either until Ctrl-C. The parameters of each node come
from config/ (the nodes read their own schemas) plus what :func:`system_parameters` derives
from the simulation config so that the nodes agree (camera pose, frames, sim time).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

NODE_MODULES = {
    'sim_node': 'mvee_avoidance.nodes.sim_node',
    'perception_node': 'mvee_avoidance.nodes.perception_node',
    'controller_node': 'mvee_avoidance.nodes.controller_node',
}


@dataclass
class NodeLaunch:
    """One node to start: its executable module and ROS parameters."""

    name: str
    module: str
    parameters: dict = field(default_factory=dict)


def loopback_environment(domain_id: int | None = None) -> dict:
    """This process's environment with DDS kept on loopback and (optionally) a domain id."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    return env


def system_parameters(sim_config_path: str | None = None, scenario: str | None = None,
                      seed: int | None = None, avoidance: bool = True,
                      real_time_factor: float = 1.0, use_sim_time: bool = True,
                      extra: dict | None = None) -> list[NodeLaunch]:
    """The three nodes with the parameters that must agree between them.

    The camera pose perception needs is the one the simulator renders from, so it is read
    from the same simulation config here rather than duplicated in two files.
    """
    from mvee_avoidance.sim.config import load_sim_config
    config = load_sim_config(sim_config_path)
    camera = config.cameras[0]
    position, quaternion = camera.position, camera.quaternion
    sim = {'use_sim_time': False, 'real_time_factor': float(real_time_factor)}
    if sim_config_path:
        sim['config_file'] = str(sim_config_path)
    if scenario:
        sim['scenario'] = scenario
    if seed is not None:
        sim['seed'] = int(seed)
    perception = {'use_sim_time': use_sim_time, 'camera_position': list(map(float, position)),
                  'camera_orientation': list(map(float, quaternion)), 'image_reliability': 'reliable'}
    controller = {'use_sim_time': use_sim_time}
    if not avoidance:   # the same task motion with no avoidance at all: shows what it prevents
        controller.update(method='attraction_only', ssm_enabled=False)
    nodes = [NodeLaunch('sim_node', NODE_MODULES['sim_node'], sim),
             NodeLaunch('perception_node', NODE_MODULES['perception_node'], perception),
             NodeLaunch('controller_node', NODE_MODULES['controller_node'], controller)]
    for node in nodes:
        node.parameters.update((extra or {}).get(node.name, {}))
    return nodes


def write_params_file(nodes: list[NodeLaunch], folder: Path) -> Path:
    """A standard ROS 2 parameters file (``<node>: ros__parameters: {...}``) for all nodes."""
    path = Path(folder) / 'mvee_params.yaml'
    document = {node.name: {'ros__parameters': node.parameters} for node in nodes}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


class ProcessGroup:
    """The nodes as child processes; ``stop()`` sends SIGINT, then SIGTERM, then SIGKILL."""

    def __init__(self, nodes: list[NodeLaunch], env: dict | None = None, log_dir: Path | None = None):
        self._tmp = tempfile.TemporaryDirectory(prefix='mvee_bringup_')
        params = write_params_file(nodes, Path(self._tmp.name))
        self.log_dir = Path(log_dir) if log_dir else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs = []
        for node in nodes:
            log = open(self.log_dir / f'{node.name}.log', 'w')
            self._logs.append(log)
            command = [sys.executable, '-u', '-m', node.module, '--ros-args', '--params-file', str(params)]
            self.processes[node.name] = subprocess.Popen(
                command, env=env or loopback_environment(), stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True)

    def poll(self) -> dict:
        """{name: exit code} of the nodes that have exited."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def stop(self, timeout_s: float = 10.0) -> dict:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [p for p in self.processes.values() if p.poll() is None]
            if not alive:
                break
            if sig == signal.SIGKILL:
                # ask for every thread's stack in the node's log first (nodes.common.run_node
                # registers it), so a node that ignored SIGINT and SIGTERM shows where it hung
                for p in alive:
                    try:
                        os.kill(p.pid, signal.SIGUSR1)
                    except ProcessLookupError:
                        pass
                time.sleep(0.5)
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and any(p.poll() is None for p in alive):
                time.sleep(0.05)
        for log in self._logs:
            log.close()
        codes = {name: p.returncode for name, p in self.processes.items()}
        self._tmp.cleanup()
        return codes

    def log_tail(self, name: str, lines: int = 20) -> str:
        path = self.log_dir / f'{name}.log'
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:]) if path.exists() else ''


def build_nodes_in_process(nodes: list[NodeLaunch], context=None) -> list:
    """Instantiate the nodes in this process (for the single-process mode and tests)."""
    import importlib

    from rclpy.parameter import Parameter
    built = []
    for node in nodes:
        module = importlib.import_module(node.module)
        overrides = [Parameter(k, value=v) for k, v in node.parameters.items()]
        built.append(module.create_node(context=context, parameter_overrides=overrides))
    return built


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog='mvee_bringup', description=__doc__.splitlines()[0])
    parser.add_argument('--mode', choices=('processes', 'single'), default='processes')
    parser.add_argument('--sim-config', help='simulation YAML merged over config/sim.yaml')
    parser.add_argument('--scenario', help='paper | reach | walk | random')
    parser.add_argument('--seed', type=int)
    parser.add_argument('--no-avoidance', action='store_true', help='task force only (shows contact)')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='sim speed: 1 = real time, 2 = twice as fast, 0 = as fast as possible')
    options = parser.parse_args(args)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    nodes = system_parameters(options.sim_config, options.scenario, options.seed,
                              not options.no_avoidance, options.real_time_factor)
    if options.mode == 'processes':
        group = ProcessGroup(nodes)
        print(f'mvee_bringup: started {", ".join(group.processes)}; logs in {group.log_dir}; Ctrl-C stops')
        try:
            while not group.poll():
                time.sleep(0.2)
            print(f'mvee_bringup: a node exited: {group.poll()}', file=sys.stderr)
        except KeyboardInterrupt:
            pass
        codes = group.stop()
        return 0 if all(code in (0, -signal.SIGINT) for code in codes.values()) else 1
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    rclpy.init()
    built = build_nodes_in_process(nodes)
    executor = MultiThreadedExecutor()
    for node in built:
        executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in built:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
