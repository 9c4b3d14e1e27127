"""
The README's demo: the paper's scenario (METHOD.md section 8) end to end over ROS 2.

Starts sim_node, perception_node and controller_node as separate processes (mvee_bringup),
watches the episode from this process (a live line: sim time, distance to goal, minimum
clearance), and writes a results folder:

- ``summary.json``: goal reached, time to goal, minimum true and perceived clearance,
  protective stops, the run's settings and timings;
- ``figures/``: the paper's Figure 12 (a)-(g) as PNG plots from the recorded diagnostics;
- ``episode.gif``: the episode re-rendered from the simulator;
- ``episode.npz``: every recorded stream (analysis.episode.EpisodeRecord);
- ``logs/``: each node's log; ``bag/`` (with ``--record``): depth, camera info and joint
  states as a rosbag2 (mcap) for replay.

``--no-avoidance`` runs the same scenario with the avoidance switched off (attraction only, no
speed and separation monitoring) to show that the person then touches the arm.

``--urdf PATH`` runs another 7-DOF arm (all three nodes get it as ``urdf_path``). The goal is
then chosen in that arm's workspace and the paper person reaches for that arm's elbow
(demo_scene.py; ``--goal X Y Z`` chooses the goal); the simulation settings used are written to
``sim_config.yaml`` in the results folder. Without either option the run is the paper's.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import yaml

from mvee_avoidance.demo_scene import PAPER_GOAL as GOAL


def parse_args(args=None):
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out',
                        help='results folder (default: results/<UTC time>[-no-avoidance])')
    parser.add_argument('--duration', type=float, default=34.0,
                        help='simulated seconds (default 34)')
    parser.add_argument('--no-avoidance', action='store_true',
                        help='switch the avoidance off (attraction only, no speed/separation '
                             'monitoring)')
    parser.add_argument('--scenario', default='paper', help='paper | reach | walk | random')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--real-time', action='store_true',
                        help='run against the wall clock instead of in lock-step (the result then '
                             'depends on '
                             'whether this machine keeps up with the camera and control rates)')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='with --real-time: simulation speed (1 = real time)')
    parser.add_argument('--record', action='store_true',
                        help='record depth, camera info and joint states to bag/')
    parser.add_argument('--no-animation', action='store_true', help='skip the GIF')
    parser.add_argument('--sim-config', help='simulation YAML merged over config/sim.yaml')
    parser.add_argument('--urdf', metavar='PATH',
                        help='URDF of another 7-DOF arm (default: the package arm); '
                        'the goal and the person are then placed for it')
    parser.add_argument('--goal', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                        help='tool goal in the arm base frame, m (default: the paper\'s (0, '
                             '-0.65, 0.45) when the arm reaches it, else one in its workspace)')
    parser.add_argument('--stall-timeout', type=float, default=60.0,
                        help='give up when simulated time has not advanced for this many wall '
                             'seconds (default 60); a slow machine only makes the run longer')
    options = parser.parse_args(args)
    if options.urdf and not Path(options.urdf).expanduser().is_file():
        parser.error(f'--urdf: file not found: {options.urdf}')
    return options


def _merged(base: dict, over: dict) -> dict:
    result = dict(base)
    for key, value in over.items():
        result[key] = _merged(result[key], value) if isinstance(value, dict) \
            and isinstance(result.get(key), dict) \
            else value
    return result


def place_task(options, out: Path) -> tuple[tuple, str | None]:
    """
    (goal, sim config path) of the run: the paper's as given, or placed for --urdf / --goal.

    With either option the goal comes from demo_scene.demo_goal (or --goal) and, for the paper
    scenario, the person's reach target from the arm's goal posture; those keys are merged
    over --sim-config into ``out/sim_config.yaml``, which sim_node and the animation read.
    """
    if not options.urdf and options.goal is None:
        return GOAL, options.sim_config
    from mvee_avoidance import default_urdf_path
    from mvee_avoidance import demo_scene
    from mvee_avoidance.core.geometry.kinematics import ArmModel
    model = ArmModel.from_urdf(options.urdf or default_urdf_path())
    goal = demo_scene.demo_goal(model) if options.goal is None \
        else np.asarray(options.goal, dtype=float)
    user = yaml.safe_load(Path(options.sim_config).read_text()) if options.sim_config else {}
    overrides = demo_scene.paper_scene_overrides(model, goal) if options.scenario == 'paper' \
        else {}
    path = out / 'sim_config.yaml'
    path.write_text(yaml.safe_dump(_merged(user or {}, overrides), sort_keys=False))
    return tuple(round(float(v), 4) for v in goal), str(path)


class Progress:
    """One live line on a terminal, a line every few seconds otherwise."""

    def __init__(self, stream=sys.stdout):
        self.stream = stream
        self.tty = stream.isatty()
        self._last = 0.0

    def show(self, text: str, force: bool = False):
        now = time.monotonic()
        if self.tty:
            if force or now - self._last > 0.2:
                self.stream.write('\r' + text.ljust(110)[:110])
                self.stream.flush()
                self._last = now
        elif force or now - self._last > 3.0:
            self.stream.write(text + '\n')
            self.stream.flush()
            self._last = now

    def done(self):
        if self.tty:
            self.stream.write('\n')


def _fmt(value, unit='m'):
    return '   -   ' if value is None or not math.isfinite(value) else f'{value:6.3f} {unit}'


def _monitor_executor(context):
    """
    Return the monitor's executor.

    rclpy's EventsExecutor where this rclpy has it (Jazzy's rclpy.experimental), else a
    SingleThreadedExecutor. The monitor takes every joint state, diagnostics sample and frame the
    nodes publish (over a thousand messages a second); the SingleThreadedExecutor rebuilds its wait
    set for each, which took half a core of the two this demo shares with the three nodes, 15 %
    with the EventsExecutor (free-running, measured with the nodes beside it).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def run(options) -> dict:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    stamp = datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')
    out = Path(options.out
               or Path('results') / (stamp + ('-no-avoidance' if options.no_avoidance else '')))
    out.mkdir(parents=True, exist_ok=True)

    from mvee_avoidance import bringup
    from mvee_avoidance.nodes.demo_monitor import DemoMonitor
    import rclpy

    try:
        goal, sim_config = place_task(options, out)
    except ValueError as error:     # a goal this arm cannot reach: one line, no traceback
        raise SystemExit(f'demo: {error}') from None
    urdf = str(Path(options.urdf).expanduser().resolve()) if options.urdf else None
    controller = {'goal': list(goal)}
    sim = {'duration': options.duration + 0.5, 'lock_step': not options.real_time}
    extra = {'sim_node': sim, 'controller_node': controller}
    nodes = bringup.system_parameters(sim_config, options.scenario, options.seed,
                                      not options.no_avoidance, options.real_time_factor,
                                      extra=extra, urdf_path=urdf)
    print(f'mvee_avoidance demo: scenario {options.scenario!r}, avoidance '
          f'{"OFF" if options.no_avoidance else "on"}, {options.duration:g} s simulated '
          f'({"against the wall clock" if options.real_time else "in lock-step"}); results in '
          f'{out}/')
    if urdf or options.goal is not None:
        print(f'arm {urdf or "the package arm"}, goal {list(goal)} m, sim settings {sim_config}')
    wall_start = time.monotonic()
    group = bringup.ProcessGroup(nodes, env=bringup.loopback_environment(), log_dir=out / 'logs')
    context = rclpy.Context()
    rclpy.init(context=context)
    monitor = DemoMonitor(goal, bag_path=(out / 'bag') if options.record else None, urdf_path=urdf,
                          context=context, parameter_overrides=[])
    executor = _monitor_executor(context)
    executor.add_node(monitor)
    progress = Progress()
    failure = None
    last_progress, last_sim_time = time.monotonic(), -math.inf
    next_check = 0.0
    try:
        while True:
            executor.spin_once(timeout_sec=0.05)
            # a callback per message (joint states at 500 Hz): the rest ten times a second
            if time.monotonic() < next_check:
                continue
            next_check = time.monotonic() + 0.1
            sim_time = monitor.sim_time
            if sim_time > last_sim_time:
                last_progress, last_sim_time = time.monotonic(), sim_time
            progress.show(f'sim {sim_time:5.1f}/{options.duration:g} s | to goal '
                          f'{_fmt(monitor.goal_distance)} | '
                          f'clearance true {_fmt(monitor.true_clearance)} perceived '
                          f'{_fmt(monitor.perceived_clearance)} | stops {monitor.stops}')
            if sim_time >= options.duration:
                break
            exited = group.poll()
            if exited:
                failure = f'node(s) exited early: {exited}'
                break
            if time.monotonic() - last_progress > options.stall_timeout:
                failure = (f'the simulation stopped advancing (at {sim_time:.2f} s simulated, '
                           'nothing for '
                           f'{options.stall_timeout:g} s wall time)')
                break
    except KeyboardInterrupt:
        failure = 'interrupted'
    finally:
        progress.done()
        episode_wall = time.monotonic() - wall_start
        codes = group.stop()
        monitor.close()
        executor.shutdown()
        monitor.destroy_node()
        context.try_shutdown()
    if failure:
        print(f'demo: {failure}; node logs in {out / "logs"}', file=sys.stderr)
        for name in codes:
            tail = (out / 'logs' / f'{name}.log')
            if tail.exists():
                print(f'--- {name} (last lines)\n' + '\n'.join(tail.read_text().splitlines()[-5:]),
                      file=sys.stderr)

    record = monitor.record
    record.save(out / 'episode.npz')
    summary = record.summary()
    summary.update(avoidance=not options.no_avoidance, scenario=options.scenario,
                   seed=options.seed, timing='real time' if options.real_time else 'lock-step',
                   goal=list(goal), urdf=urdf, episode_wall_time=round(episode_wall, 2),
                   achieved_real_time_factor=round(monitor.sim_time / max(episode_wall, 1e-9), 3),
                   contact=bool(summary.get('min_true_clearance') is not None
                                and summary['min_true_clearance'] <= 0.0),
                   bag=str(out / 'bag') if options.record else None, failure=failure,
                   timing_measured=monitor.timing())
    from mvee_avoidance.analysis.figures import figure12
    figures = figure12(record, out / 'figures', protective_distance=record.protective_distance)
    summary['figures'] = [str(p.relative_to(out)) for p in figures]
    if not options.no_animation and len(record.t_joint) > 1:
        from mvee_avoidance.analysis.animation import render_record
        from mvee_avoidance.sim.config import load_sim_config
        overrides = {'scenario': {'name': [options.scenario], 'seed': options.seed}}
        gif = render_record(record, out / 'episode.gif',
                            config=load_sim_config(sim_config, overrides))
        summary['animation'] = str(gif.relative_to(out))
    summary['total_wall_time'] = round(time.monotonic() - wall_start, 2)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, allow_nan=False))
    return {'out': out, 'summary': summary, 'failure': failure}


def main(args=None) -> int:
    options = parse_args(args)
    result = run(options)
    s = result['summary']
    print(f"goal reached: {s['goal_reached']} (final distance "
          f"{_fmt(s.get('final_goal_distance'))}, time to goal {s.get('time_to_goal')} s)")
    print(f"minimum clearance: true {_fmt(s.get('min_true_clearance'))}, "
          f"perceived {_fmt(s.get('min_perceived_clearance'))}; contact: {s['contact']}; "
          f"protective stops: {s['protective_stops']['count']}")
    t = s['timing_measured']
    latency = t['latency_image_to_first_command'] or {}
    print(f"camera frames {t['camera_frames']}, perception outputs {t['perception_outputs']} "
          f"({t['frames_processed_fraction']}); latency image -> first command median "
          f"{latency.get('median_ms')} ms, p99 {latency.get('p99_ms')} ms; controller held "
          f"{ {k: round(v, 3) for k, v in t['controller_hold_seconds'].items()} }")
    print(f"real-time factor achieved: {s['achieved_real_time_factor']:.3f} "
          f"({s['episode_wall_time']:.0f} s wall for {options.duration:g} s simulated, "
          f"{s['timing']})")
    print(f"results: {result['out']}/ (summary.json, figures/, episode.gif) in "
          f"{s['total_wall_time']:.0f} s")
    return 1 if result['failure'] else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
