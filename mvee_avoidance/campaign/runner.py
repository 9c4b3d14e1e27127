"""
``mvee_campaign``: the adversarial campaign (seeded scenes, every controller, one table).

Each episode is one scene (campaign/scenes.py) run in one process by the closed loop
(campaign/closed_loop.py), no DDS, once per controller on the same seed:

- ``mvee``: the package's controller with its defaults;
- ``apf``: the APF baseline (repulsion at the tool only), same speed and separation monitoring;
- ``none``: no avoidance (``attraction_only``, no speed and separation monitoring): the arm's
  nominal motion, which each scene is aimed at, so it shows the scenes are threats;
- ``oracle`` (diagnostic, not in the default set): MVEE fed the people's true capsules and
  velocities at every step, no perception and no latency: what the control law can do;
- ``oracle_camera`` (diagnostic): the same truth sampled at the camera's frame rate and
  delivered after perception's latency: when it avoids a contact that ``mvee`` has, the
  perceived geometry (not the timing) made it.

Episodes are spread over worker processes (``--jobs``). The output folder gets
``episodes.json`` (every episode), ``summary.json`` and ``table.md`` (per controller: contacts,
minimum true clearance distribution, perceived-minus-true clearance percentiles, time to goal,
protective stops) and ``clearance.png`` (the distribution of each episode's minimum true
clearance per controller).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

from mvee_avoidance.core.control.parameters import ControllerParameters

__all__ = ['METHODS', 'episode', 'main', 'nominal_motion', 'run_campaign', 'summarise']

#: Controller label -> ControllerParameters overrides.
METHODS = {
    'mvee': {'method': 'mvee'},
    'apf': {'method': 'apf'},
    'none': {'method': 'attraction_only', 'ssm_enabled': False},
    'oracle': {'method': 'mvee'},     # MVEE fed the true capsules, no latency (diagnostic)
    'oracle_camera': {'method': 'mvee'},   # ... at the camera's rate and latency (diagnostic)
}
#: The physics rate: one physics step per control tick, at the controller's default rate.
CONTROL_RATE = ControllerParameters().control_rate


def _sim_config(noise: bool):
    from mvee_avoidance.sim.config import load_sim_config
    overrides = {'physics': {'rate_hz': CONTROL_RATE}}
    if not noise:
        overrides['cameras'] = [{'noise': {'enabled': False}}]
    return load_sim_config(None, overrides)


def nominal_motion(start_q, goal, config=None, duration: float = 10.0):
    """
    Return the arm's motion from ``start_q`` to ``goal`` with no avoidance, sampled every 10 ms.

    It starts when perception would be ready, as every controller of an episode does.
    """
    from mvee_avoidance.campaign.closed_loop import ClosedLoop
    from mvee_avoidance.campaign.scenes import Nominal
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.sim.world import SimWorld
    config = config or _sim_config(noise=False)
    with SimWorld(config, people=[]) as world:
        world.set_joint_positions(start_q)
        loop = ClosedLoop(world, goal, ControllerParameters(**METHODS['none']))
        outcome = loop.run(duration, trace_every=5, camera=False, hold_until=loop.startup_time)
        skeletons = [loop.model.skeleton(q) for q in outcome.trace_q]
        tools = np.array([loop.model.tool_point(q) for q in outcome.trace_q])
    within = np.flatnonzero(np.linalg.norm(tools - np.asarray(goal), axis=1) <= 0.01)
    arrival = float(outcome.trace_time[within[0]]) if within.size else math.nan
    return Nominal(np.array(outcome.trace_time), np.array([k.start for k in skeletons]),
                   np.array([k.end for k in skeletons]), arrival,
                   np.asarray(loop.model.segment_radii))


def build_scene(seed: int, kind: str | None = None, config=None, model=None):
    """Return the scene of ``seed`` for the package arm and the configured camera."""
    from mvee_avoidance import default_urdf_path
    from mvee_avoidance.campaign.scenes import make_scene
    from mvee_avoidance.core.geometry.kinematics import ArmModel
    from mvee_avoidance.sim.kinect import DepthCamera
    config = config or _sim_config(noise=True)
    model = model or ArmModel.from_urdf(config.world.urdf or default_urdf_path())
    camera = DepthCamera(config.cameras[0])
    return make_scene(seed, model, lambda q, g: nominal_motion(q, g, config), camera,
                      config.world.floor_z, kind)


def episode(scene, method: str, config=None, perception_params=None,
            controller_overrides=None) -> dict:
    """Run one scene with one controller; the episode's outcome as a dict."""
    from mvee_avoidance.campaign.closed_loop import ClosedLoop
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.sim.world import SimWorld
    config = config or _sim_config(noise=True)
    params = ControllerParameters(**{**METHODS[method], **(controller_overrides or {})})
    with SimWorld(config, people=list(scene.people), seed=scene.seed) as world:
        world.set_joint_positions(scene.start_q)
        loop = ClosedLoop(world, scene.goal, params, perception_params)
        blind = method in ('none', 'oracle', 'oracle_camera')
        oracle = {'oracle': True, 'oracle_camera': 'camera'}.get(method, False)
        outcome = loop.run(scene.duration, camera=not blind, oracle=oracle,
                           hold_until=loop.startup_time if blind else 0.0)
    result = outcome.to_dict()
    result.update(seed=scene.seed, kind=scene.kind, method=method,
                  present_at_start=scene.present_at_start,
                  description=scene.description, goal=np.asarray(scene.goal).tolist(),
                  start_q=np.asarray(scene.start_q).tolist())
    return result


def _worker(task):
    seed, methods, kind, noise, perception_overrides, controller_overrides = task
    import warnings
    warnings.filterwarnings('ignore')
    from mvee_avoidance.core.perception.parameters import PerceptionParameters
    config = _sim_config(noise)
    perception = PerceptionParameters.from_dict(perception_overrides) if perception_overrides \
        else None
    try:
        scene = build_scene(seed, kind, config)
    except RuntimeError as error:
        return [{'seed': seed, 'method': m, 'error': str(error)} for m in methods]
    return [episode(scene, method, config, perception, controller_overrides) for method in methods]


def summarise(episodes: list[dict], near: float = 0.5) -> dict:
    """
    Summarise the episodes per controller.

    Contacts, clearance distribution, perception error percentiles, goal, stops.
    """
    summary = {}
    for method in sorted({e['method'] for e in episodes}):
        runs = [e for e in episodes if e['method'] == method and 'error' not in e]
        if not runs:
            continue
        clearance = np.array([e['min_true_clearance_movable'] for e in runs])
        errors = np.concatenate(
            [np.asarray(e['perception_error_near'], dtype=float) for e in runs]) \
            if runs else np.zeros(0)
        stops = [len(e['stops']) for e in runs]
        stop_lengths = [s for e in runs
                        for s in e['stops'][:len(e['stops']) - bool(e.get('stop_at_end'))]]
        reached = [e['time_to_goal'] for e in runs if math.isfinite(e['time_to_goal'])]
        summary[method] = {
            'episodes': len(runs),
            'contacts': int(sum(e['contact'] for e in runs)),
            'contact_seeds': [e['seed'] for e in runs if e['contact']],
            'unavoidable_contacts': int(sum(any(not c['avoidable'] for c in e['contacts'])
                                            and not e['contact']
                                            for e in runs)),
            'min_clearance': {'min': float(clearance.min()),
                              'p5': float(np.percentile(clearance, 5)),
                              'median': float(np.median(clearance))},
            'frames_near_out_of_view': int(sum(e.get('frames_near_out_of_view', 0) for e in runs)),
            'perception_error': ({'frames': int(errors.size),
                                  'p50': float(np.percentile(errors, 50)),
                                  'p99': float(np.percentile(errors, 99)),
                                  'max': float(errors.max()),
                                  'min': float(errors.min())} if errors.size else {'frames': 0}),
            'goal_reached': len(reached),
            'time_to_goal_median': float(np.median(reached)) if reached else math.nan,
            'stops_per_episode_mean': float(np.mean(stops)),
            'stops_per_episode_max': int(max(stops)),
            'shortest_stop': float(min(stop_lengths)) if stop_lengths else math.nan,
            'hold_seconds_mean': float(np.mean([sum(e['holds'].values()) for e in runs])),
        }
    return summary


def table(summary: dict) -> str:
    """Return the summary as a Markdown table."""
    header = ('| controller | episodes | contacts (links that could move away) | '
              'other contacts (person faster than the link can retreat) | '
              'min true clearance: min / p5 / median (m) | perceived - true, frames < 0.5 m: p50 '
              '/ p99 / max (m) | '
              'goal reached | time to goal median (s) | stops per episode: mean / max | shortest '
              'stop (s) |')
    lines = [header, '|' + '---|' * 10]
    for method, s in summary.items():
        c, e = s['min_clearance'], s['perception_error']
        err = (f"{e['p50']:+.3f} / {e['p99']:+.3f} / {e['max']:+.3f} ({e['frames']} frames)"
               if e.get('frames') else 'n/a')
        lines.append(f"| {method} | {s['episodes']} | {s['contacts']} | "
                     f"{s['unavoidable_contacts']} | "
                     f"{c['min']:.3f} / {c['p5']:.3f} / {c['median']:.3f} | {err} | "
                     f"{s['goal_reached']}/{s['episodes']} | {s['time_to_goal_median']:.2f} | "
                     f"{s['stops_per_episode_mean']:.2f} / {s['stops_per_episode_max']} | "
                     f"{s['shortest_stop']:.3f} |")
    return '\n'.join(lines)


def plot(episodes: list[dict], path: Path) -> None:
    """Distribution (empirical CDF) of each episode's minimum true clearance, per controller."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for method in sorted({e['method'] for e in episodes}):
        values = np.sort([e['min_true_clearance_movable'] for e in episodes
                          if e['method'] == method and 'error' not in e])
        if values.size:
            ax.step(values, np.arange(1, values.size + 1) / values.size, where='post',
                    label=method)
    ax.axvline(0.0, color='k', lw=0.8)
    ax.set_xlabel('minimum true clearance of the episode (m, links that can move away)')
    ax.set_ylabel('fraction of episodes')
    ax.set_xlim(-0.2, 0.4)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_campaign(episodes: int, first_seed: int = 0, methods=('mvee', 'apf', 'none'),
                 jobs: int | None = None,
                 kind: str | None = None, noise: bool = True, progress=None,
                 perception_overrides=None, controller_overrides=None) -> list[dict]:
    """
    Run ``episodes`` scenes (seeds first_seed ..) with every controller; a list of episode dicts.

    ``perception_overrides`` / ``controller_overrides``: parameter name -> value for every episode
    (the controller's are applied on top of each method's own settings).
    """
    tasks = [(seed, tuple(methods), kind, noise, dict(perception_overrides or {}),
              dict(controller_overrides or {}))
             for seed in range(first_seed, first_seed + episodes)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    results = []
    if jobs == 1:
        iterator = map(_worker, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context('spawn').Pool(jobs)
        iterator = pool.imap_unordered(_worker, tasks)
    try:
        for done, batch in enumerate(iterator, 1):
            results.extend(batch)
            if progress is not None:
                progress(done, len(tasks), batch)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return sorted(results, key=lambda e: (e['seed'], e['method']))


def _assignments(items) -> dict:
    """['name=value', ...] -> {name: YAML-parsed value}."""
    import yaml
    values = {}
    for item in items:
        name, sep, text = item.partition('=')
        if not sep or not name.strip():
            raise ValueError(f'expected NAME=VALUE, got {item!r}')
        values[name.strip()] = yaml.safe_load(text)
    return values


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='mvee_campaign',
                                     description=__doc__.strip().split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog='\n\n'.join(__doc__.strip().split('\n\n')[1:]))
    parser.add_argument('--episodes', type=int, default=30, help='number of scenes (default 30)')
    parser.add_argument('--first-seed', type=int, default=0,
                        help='seed of the first scene (default 0)')
    parser.add_argument('--methods', default='mvee,apf,none', help='comma list of mvee, apf, none')
    parser.add_argument('--kind', default=None,
                        help='only scenes of this kind (reach, pedestal, sweep, tool, multi)')
    parser.add_argument('--jobs', type=int, default=None,
                        help='worker processes (default: one per core)')
    parser.add_argument('--no-noise', action='store_true',
                        help='exact depth (no Kinect noise model)')
    parser.add_argument('--out', default=None, help='output folder (default campaign/<time>)')
    parser.add_argument('--perception-param', action='append', default=[], metavar='NAME=VALUE',
                        help='override a perception parameter (YAML value), repeatable')
    parser.add_argument('--controller-param', action='append', default=[], metavar='NAME=VALUE',
                        help='override a controller parameter (YAML value), repeatable')
    args = parser.parse_args(argv)
    try:
        perception_overrides = _assignments(args.perception_param)
        controller_overrides = _assignments(args.controller_param)
    except ValueError as error:
        parser.error(str(error))
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or args.episodes < 1:
        parser.error(f'unknown method(s) {unknown}' if unknown else '--episodes must be >= 1')
    out = Path(args.out or Path('campaign') / time.strftime('%Y%m%d-%H%M%S'))
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def progress(done, total, batch):
        flags = ' '.join(f"{e['method']}:{'CONTACT' if e.get('contact') else 'ok'}"
                         f"({e.get('min_true_clearance_movable', float('nan')):+.3f})"
                         for e in batch)
        print(f'[{done}/{total}] seed {batch[0]["seed"]} {batch[0].get("kind", "?")}: {flags} '
              f'({time.perf_counter() - started:.0f} s)', flush=True)

    results = run_campaign(args.episodes, args.first_seed, methods, args.jobs, args.kind,
                           not args.no_noise, progress, perception_overrides, controller_overrides)
    summary = summarise(results)
    (out / 'episodes.json').write_text(json.dumps(results, indent=1, default=float))
    (out / 'summary.json').write_text(json.dumps(summary, indent=1, default=float))
    text = table(summary)
    (out / 'table.md').write_text(text + '\n')
    plot(results, out / 'clearance.png')
    print(text)
    print(f'{len(results)} episodes in {time.perf_counter() - started:.0f} s; results in {out}')
    errors = [e for e in results if 'error' in e]
    if errors:
        print(f'{len(errors)} episode(s) could not be built: {errors[0]["error"]}',
              file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
