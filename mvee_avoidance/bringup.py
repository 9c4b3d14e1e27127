"""
Bringup: start sim_node, perception_node and controller_node together, stop them cleanly.

Two ways, for two needs:

- ``processes`` (default): one OS process per node, like ``ros2 launch`` would do. The nodes
  run in parallel on separate cores and one crashing does not take the others down.
- ``single``: all nodes in this process on one executor (DESIGN.md convention 5); handy for a
  debugger, and what the in-process tests use.

``mvee_bringup`` (console script) runs either until Ctrl-C or SIGTERM, which stop every node
(exit code 0). In ``processes`` mode each node's output goes to ``<log folder>/<node>.log``
(kept; the folder is printed at start) and to the console with the node's name in front.
The parameters of each node come from config/ (the nodes read their own schemas) plus what
:func:`system_parameters` derives from the simulation config so that the nodes agree (camera
pose, frames, sim time).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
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
    """Return this process's environment with DDS kept on loopback and (optionally) a domain id."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    return env


def system_parameters(sim_config_path: str | None = None, scenario: str | None = None,
                      seed: int | None = None, avoidance: bool = True,
                      real_time_factor: float = 1.0, use_sim_time: bool = True,
                      extra: dict | None = None, urdf_path: str | None = None) -> list[NodeLaunch]:
    """
    Return the three nodes with the parameters that must agree between them.

    The simulator's physics rate is the controller's ``control_rate`` (one physics step per
    control tick), whatever the sim config says.

    The camera pose perception needs is the one the simulator renders from, so it is read
    from the same simulation config here rather than duplicated in two files. ``urdf_path``
    (a 7-DOF arm's URDF; None = the sim config's, the package arm by default) goes to every
    node as its ``urdf_path``, made absolute since the nodes may run in another folder.
    """
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.sim.config import load_sim_config
    config = load_sim_config(sim_config_path)
    camera = config.cameras[0]
    # one physics step per control tick (the lock-step simulator steps once per command): the
    # physics rate follows the controller's control_rate, its one home
    control_rate = (extra or {}).get('controller_node', {}).get(
        'control_rate', ControllerParameters().control_rate)
    position, quaternion = camera.position, camera.quaternion
    sim = {'use_sim_time': False, 'real_time_factor': float(real_time_factor),
           'physics_rate': float(control_rate)}
    if sim_config_path:
        sim['config_file'] = str(sim_config_path)
    if scenario:
        sim['scenario'] = scenario
    if seed is not None:
        sim['seed'] = int(seed)
    perception = {'use_sim_time': use_sim_time, 'camera_position': list(map(float, position)),
                  'camera_orientation': list(map(float, quaternion)),
                  'camera_frame': camera.frame_id, 'image_reliability': 'reliable'}
    controller = {'use_sim_time': use_sim_time}
    if urdf_path:
        urdf = str(Path(urdf_path).expanduser().resolve())
        for parameters in (sim, perception, controller):
            parameters['urdf_path'] = urdf
    elif config.world.urdf:     # the sim config's arm is the one perception and control must model
        perception['urdf_path'] = controller['urdf_path'] = str(
            Path(config.world.urdf).expanduser().resolve())
    if not avoidance:   # the same task motion with no avoidance at all: shows what it prevents
        controller.update(method='attraction_only', ssm_enabled=False)
    nodes = [NodeLaunch('sim_node', NODE_MODULES['sim_node'], sim),
             NodeLaunch('perception_node', NODE_MODULES['perception_node'], perception),
             NodeLaunch('controller_node', NODE_MODULES['controller_node'], controller)]
    for node in nodes:
        given = (extra or {}).get(node.name, {})
        if given.get('camera_pose'):      # one pose form only (perception_node refuses both)
            node.parameters.pop('camera_position', None)
            node.parameters.pop('camera_orientation', None)
        node.parameters.update(given)
    return nodes


def write_params_file(nodes: list[NodeLaunch], folder: Path) -> Path:
    """Write a ROS 2 parameters file (``<node>: ros__parameters: {...}``) for all nodes."""
    path = Path(folder) / 'mvee_params.yaml'
    document = {node.name: {'ros__parameters': node.parameters} for node in nodes}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def default_log_dir() -> Path:
    """
    Return a new folder for one bringup's logs.

    ``$ROS_LOG_DIR`` (else ``$ROS_HOME/log``, else ``~/.ros/log``) /
    ``mvee_bringup_<YYYY-mm-dd-HH-MM-SS>_<pid>``, as ROS 2 names its log folders.
    """
    base = os.environ.get('ROS_LOG_DIR') or (Path(os.environ['ROS_HOME']) / 'log'
                                             if os.environ.get('ROS_HOME')
                                             else Path.home() / '.ros' / 'log')
    return Path(base) / f'mvee_bringup_{time.strftime("%Y-%m-%d-%H-%M-%S")}_{os.getpid()}'


def _die_with_parent():
    """In a child before exec: SIGTERM it when bringup dies (even by SIGKILL); Linux only."""
    if _LIBC is not None:
        _LIBC.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG


try:
    import ctypes
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith('linux') else None
except OSError:   # pragma: no cover
    _LIBC = None


class ProcessGroup:
    """
    The nodes as child processes, their output in ``log_dir/<node>.log`` (kept).

    Parameters
    ----------
    nodes : list of NodeLaunch
    env : dict, optional
        The children's environment (default: :func:`loopback_environment`).
    log_dir : path, optional
        Folder for the logs and the parameters file (created; default :func:`default_log_dir`).
    echo : bool
        Also print every line of every node on this process's stdout, prefixed ``[<node>] ``.

    ``stop()`` sends SIGINT, then SIGTERM, then SIGKILL, each after a timeout; the children also
    get SIGTERM when this process dies.

    """

    def __init__(self, nodes: list[NodeLaunch], env: dict | None = None,
                 log_dir: Path | None = None, echo: bool = False):
        self.log_dir = Path(log_dir) if log_dir else default_log_dir()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.params_file = write_params_file(nodes, self.log_dir)
        self.processes: dict[str, subprocess.Popen] = {}
        self._echo = echo
        self._print_lock = threading.Lock()
        self._readers = []
        for node in nodes:
            command = [sys.executable, '-u', '-m', node.module, '--ros-args', '--params-file',
                       str(self.params_file)]
            process = subprocess.Popen(
                command, env=env or loopback_environment(), stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=_die_with_parent)
            self.processes[node.name] = process
            reader = threading.Thread(target=self._copy_output, args=(node.name, process),
                                      daemon=True, name=f'log {node.name}')
            reader.start()
            self._readers.append(reader)

    def _copy_output(self, name: str, process: subprocess.Popen) -> None:
        """Every line of one child to its log file (and, with echo, to stdout with its name)."""
        with open(self.log_dir / f'{name}.log', 'w', encoding='utf-8') as log:
            for raw in process.stdout:
                line = raw.decode('utf-8', errors='replace').rstrip('\n')
                log.write(line + '\n')
                log.flush()
                if self._echo:
                    with self._print_lock:
                        print(f'[{name}] {line}', flush=True)
        process.stdout.close()

    def poll(self) -> dict:
        """{name: exit code} of the nodes that have exited."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def stop(self, timeout_s: float = 10.0) -> dict:
        """Stop every node (SIGINT, then SIGTERM, then SIGKILL) and return {name: exit code}."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [p for p in self.processes.values() if p.poll() is None]
            if not alive:
                break
            if sig == signal.SIGKILL:
                # ask for every thread's stack in the node's log first (nodes.run.run_node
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
        for reader in self._readers:
            reader.join(timeout=5.0)
        return {name: p.returncode for name, p in self.processes.items()}

    def log_tail(self, name: str, lines: int = 20) -> str:
        path = self.log_dir / f'{name}.log'
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:]) if path.exists() \
            else ''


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


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _run_processes(nodes: list[NodeLaunch], log_dir) -> int:
    group = ProcessGroup(nodes, log_dir=log_dir, echo=True)
    pids = ', '.join(f'{name} (pid {p.pid})' for name, p in group.processes.items())
    print(f'mvee_bringup: started {pids}; logs in {group.log_dir}; Ctrl-C or SIGTERM stops',
          flush=True)
    exited = {}
    try:
        while not exited:
            time.sleep(0.2)
            exited = group.poll()
    except KeyboardInterrupt:
        pass
    # the stop escalates by itself (SIGINT, SIGTERM, SIGKILL): further requests are not needed
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if exited:
        print('mvee_bringup: '
              f'{", ".join(f"{n} exited with code {c}" for n, c in exited.items())}; '
              'stopping the others', file=sys.stderr, flush=True)
    codes = group.stop()
    failed = {name: code for name, code in codes.items() if code != 0}
    if failed:
        print(f'mvee_bringup: exit codes {failed}; logs in {group.log_dir}', file=sys.stderr,
              flush=True)
        # where each one ended, on the console too (a CI log keeps nothing else)
        for name in failed:
            for line in group.log_tail(name, 15).splitlines():
                print(f'mvee_bringup: {name} log: {line}', file=sys.stderr, flush=True)
        return 1
    print(f'mvee_bringup: every node stopped; logs in {group.log_dir}', flush=True)
    return 0


def _run_single(nodes: list[NodeLaunch]) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from mvee_avoidance.ros.parameters import EXIT_INVALID_PARAMETERS, InvalidParameters
    stop = []
    signal.signal(signal.SIGTERM, _raise_interrupt)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    built = []
    executor = None
    code = 0
    try:
        built = build_nodes_in_process(nodes)
        # single-threaded, as each node's own process spins: a callback runs inside spin_once,
        # so none is still running when the loop below ends and the nodes are destroyed
        executor = SingleThreadedExecutor()
        for node in built:
            executor.add_node(node)
        handler = lambda signum, frame: stop.append(signum)  # noqa: E731 (ends the loop below)
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except InvalidParameters as error:
        print(f'mvee_bringup: {error}', file=sys.stderr, flush=True)
        code = EXIT_INVALID_PARAMETERS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if executor is not None:
            executor.shutdown()
        for node in built:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def main(args=None) -> int:
    parser = argparse.ArgumentParser(
        prog='mvee_bringup', formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.strip(),
        epilog='nodes and their topics and parameters: sim_node --help, perception_node --help, '
               'controller_node --help')
    parser.add_argument('--mode', choices=('processes', 'single'), default='processes',
                        help='processes (default): one process per node; single: all in this '
                             'process')
    parser.add_argument('--sim-config', help='simulation YAML merged over config/sim.yaml')
    parser.add_argument('--urdf', metavar='PATH',
                        help='URDF of a 7-DOF arm for all three nodes (their urdf_path; '
                        'default: the package arm)')
    parser.add_argument('--scenario', help='paper | reach | walk | random')
    parser.add_argument('--seed', type=int,
                        help='seed of the people\'s motions and the camera noise')
    parser.add_argument('--no-avoidance', action='store_true',
                        help='task force only (shows contact)')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='sim speed: 1 = real time (default), 2 = twice as fast, 0 = as fast '
                             'as possible')
    parser.add_argument('--log-dir',
                        help='folder for the node logs and the parameters file (kept; default '
                        '$ROS_LOG_DIR or ~/.ros/log /mvee_bringup_<time>_<pid>)')
    options = parser.parse_args(args)
    if options.urdf and not Path(options.urdf).expanduser().is_file():
        parser.error(f'--urdf: file not found: {options.urdf}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # SIGTERM stops like Ctrl-C; SIGINT explicitly too: Python leaves SIGINT ignored when it
    # starts ignored, as in anything started with & from a script (`mvee_bringup & ... kill -INT`)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, _raise_interrupt)
    import faulthandler
    faulthandler.register(signal.SIGUSR1, all_threads=True)   # where a stop hangs, on request
    nodes = system_parameters(options.sim_config, options.scenario, options.seed,
                              not options.no_avoidance, options.real_time_factor,
                              urdf_path=options.urdf)
    if options.mode == 'processes':
        return _run_processes(nodes, options.log_dir)
    return _run_single(nodes)


if __name__ == '__main__':
    sys.exit(main())
