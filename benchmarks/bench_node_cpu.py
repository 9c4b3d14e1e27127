"""
CPU per node process and real-time factor of the demo, against a baseline tree.

CPU per node process and real-time factor of the demo, against a baseline tree in the same run
(issue "Real time on real sensor data": free-running is not real time).

Runs ``python -m mvee_avoidance.demo`` (the README's ``./scripts/demo``: sim_node,
perception_node and controller_node as three processes plus the demo's monitor) in lock-step
and with ``--real-time``, alternately from this source tree and from a baseline tree (default: a
temporary detached git worktree of ``main``), and samples every process's CPU time
(``/proc/<pid>/stat`` utime + stime) while the episode runs. Printed per run and as medians over
the runs, with the ratio this tree / baseline:

- **CPU seconds per simulated second** of each process (sim_node, perception_node,
  controller_node, demo = the monitor), over the episode window: from the first progress line
  at >= 1 s simulated to the last one, so start-up (imports, numba, pybullet) and the figures
  after the run are left out; ``total`` is their sum. On 2 cores the demo can keep up with
  real time only when ``total`` is below 2 (and no single process is above 1). This is much
  less sensitive to the machine's load than wall-clock figures.
- **Real-time factor**: over the same window (``rtf``) and the demo's own (``rtf_demo``, from
  the start of the nodes); the fraction of camera frames perception processed and the minimum
  true clearance (m) from the demo's summary.json; the 1-minute load average at the start of
  each run.

Each tree first runs one short untimed demo (numba's cache lives in the tree: a fresh worktree
compiles its kernels once). Every run uses its own ROS_DOMAIN_ID, DDS on loopback.

Usage: .venv/bin/python benchmarks/bench_node_cpu.py [--runs 2] [--modes lockstep,realtime]
       [--duration 34] [--baseline DIR | --baseline-ref main] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NODES = ('sim_node', 'perception_node', 'controller_node', 'demo')
CLOCK_TICK = os.sysconf('SC_CLK_TCK')
PROGRESS = re.compile(r'^sim\s+([0-9.]+)/')
RTF_LINE = re.compile(r'real-time factor achieved: ([0-9.]+)')


def cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICK      # utime, stime


def children(pid: int) -> dict[str, int]:
    """
    Return the pids of ``pid``'s child processes, by node module name.

    Node module name -> pid of ``pid``'s child processes started with ``-m
    mvee_avoidance.nodes.X``.
    """
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            if int(stat.rsplit(')', 1)[1].split()[1]) != pid:
                continue
            argv = (entry / 'cmdline').read_bytes().split(b'\0')
        except (OSError, IndexError, ValueError):
            continue
        if b'-m' in argv:
            module = argv[argv.index(b'-m') + 1].decode()
            found[module.rsplit('.', 1)[-1]] = int(entry.name)
    return found


def run_demo(tree: Path, mode: str, duration: float, domain: int, out: Path) -> dict:
    """One demo from ``tree``; returns the per-process CPU per simulated second and the RTFs."""
    env = dict(os.environ)
    env.update(PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain),
               MPLBACKEND='Agg',
               FASTRTPS_DEFAULT_PROFILES_FILE=str(tree / 'config' / 'fastdds.xml'),
               FASTDDS_DEFAULT_PROFILES_FILE=str(tree / 'config' / 'fastdds.xml'))
    command = [sys.executable, '-m', 'mvee_avoidance.demo', '--no-animation', '--duration',
               str(duration), '--out', str(out)] + (['--real-time'] if mode == 'realtime' else [])
    load = os.getloadavg()[0]
    process = subprocess.Popen(command, cwd=tree, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    samples = []            # (wall, {name: cpu seconds})
    pids = {}
    done = threading.Event()

    def sample():
        while not done.is_set():
            if len(pids) < len(NODES):
                pids.update(children(process.pid))
                pids['demo'] = process.pid
            cpu = {name: cpu_seconds(pid) for name, pid in pids.items()}
            samples.append((time.monotonic(), {k: v for k, v in cpu.items() if v is not None}))
            done.wait(0.1)
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    progress, lines, rtf_demo = [], [], None
    for line in process.stdout:
        lines.append(line)
        match = PROGRESS.match(line)
        if match:
            progress.append((time.monotonic(), float(match.group(1))))
        match = RTF_LINE.search(line)
        if match:
            rtf_demo = float(match.group(1))
    code = process.wait()
    done.set()
    sampler.join()
    window = [p for p in progress if p[1] >= 1.0]
    if code != 0 or len(window) < 2:
        why = f'exit {code}' if code \
            else 'fewer than 2 progress lines past 1 s simulated: --duration too short?'
        raise RuntimeError(f'demo from {tree} ({mode}) failed ({why}):\n' + ''.join(lines[-15:]))
    (w0, s0), (w1, s1) = window[0], window[-1]

    def cpu_at(wall, name):
        before = [c[name] for t, c in samples if t <= wall and name in c]
        return before[-1] if before else 0.0
    result = {name: (cpu_at(w1, name) - cpu_at(w0, name)) / (s1 - s0) for name in NODES}
    result['total'] = sum(result[name] for name in NODES)
    result.update(rtf=(s1 - s0) / (w1 - w0), rtf_demo=rtf_demo, load=load, sim_window=s1 - s0)
    try:
        summary = json.loads((out / 'summary.json').read_text())
        result.update(frames=summary['timing_measured']['frames_processed_fraction'],
                      clearance=summary.get('min_true_clearance'))
    except (OSError, KeyError, ValueError):
        pass
    return result


def median(runs, key):
    values = [r[key] for r in runs if r.get(key) is not None]
    return statistics.median(values) if values else float('nan')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--runs', type=int, default=2, help='runs per tree and mode (default 2)')
    parser.add_argument('--modes', default='lockstep,realtime',
                        help='lockstep, realtime or both (default)')
    parser.add_argument('--duration', type=float, default=34.0,
                        help='simulated seconds per run (default 34)')
    parser.add_argument('--baseline', type=Path,
                        help='source tree of the baseline (a git worktree)')
    parser.add_argument('--baseline-ref', default='main',
                        help='without --baseline: a temporary worktree of this git ref (default '
                             'main)')
    parser.add_argument('--no-warmup', action='store_true',
                        help='skip the short untimed run per tree')
    parser.add_argument('--json', type=Path, help='write every run and the medians here')
    options = parser.parse_args(argv)
    modes = [m.strip() for m in options.modes.split(',') if m.strip()]
    scratch = Path(tempfile.mkdtemp(prefix='bench_node_cpu_'))
    temporary = None
    baseline = options.baseline
    if baseline is None:
        temporary = scratch / 'baseline'
        subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '--detach', str(temporary),
                        options.baseline_ref], check=True, capture_output=True)
        baseline = temporary
    trees = {'this': ROOT, 'baseline': baseline.resolve()}
    print(f'this tree {ROOT}; baseline {trees["baseline"]}'
          + (f' ({options.baseline_ref})' if temporary else ''), flush=True)
    domain = 100 + os.getpid() % 60
    runs = {(tree, mode): [] for tree in trees for mode in modes}
    try:
        if not options.no_warmup:
            for name, tree in trees.items():
                domain += 1
                try:
                    run_demo(tree, 'lockstep', 2.5, domain, scratch / f'warmup_{name}')
                except RuntimeError as error:
                    print(f'warm-up of {name}: {error}', flush=True)
        for k in range(options.runs):
            for mode in modes:
                for name in ('baseline', 'this') if k % 2 == 0 else ('this', 'baseline'):
                    domain += 1
                    r = run_demo(trees[name], mode, options.duration, domain,
                                 scratch / f'{name}_{mode}_{k}')
                    runs[(name, mode)].append(r)
                    print(f'run {k + 1} {mode:8s} {name:8s} load {r["load"]:4.1f}  CPU s / sim s: '
                          + ' '.join(f'{n} {r[n]:.3f}' for n in NODES + ('total',))
                          + f'  rtf {r["rtf"]:.3f} (demo {r["rtf_demo"]}); frames processed '
                          f'{r.get("frames")}, min true clearance {r.get("clearance")}',
                          flush=True)
    finally:
        if temporary is not None:
            subprocess.run(['git', '-C', str(ROOT), 'worktree', 'remove', '--force',
                            str(temporary)],
                           capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    print(f'\nmedians of {options.runs} runs: CPU seconds per simulated second (this / baseline = '
          'ratio), RTF')
    table = {}
    for mode in modes:
        this, base = runs[('this', mode)], runs[('baseline', mode)]
        print(f'{mode}:')
        for key in NODES + ('total', 'rtf', 'rtf_demo', 'frames', 'clearance', 'load'):
            a, b = median(this, key), median(base, key)
            table[f'{mode}/{key}'] = {'this': a, 'baseline': b}
            ratio = f' = {a / b:5.2f}x' if b \
                and key in NODES + ('total', 'rtf', 'rtf_demo') else ''
            print(f'  {key:16s} {a:7.3f} / {b:7.3f}' + ratio)
    if options.json:
        options.json.write_text(json.dumps({'runs': {f'{t}/{m}': v for (t, m), v in runs.items()},
                                            'medians': table}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
