"""
Achieved rate and period jitter of controller_node at 500 Hz, over real DDS.

controller_node's achieved rate and period jitter at 500 Hz, over real DDS (issue "MVEE
controller").

The node runs in this process on its own executor (wall clock), with 10 capsule primitives
near the arm; a feeder in a child process publishes joint states at 500 Hz and obstacles
(mvee/obstacle_primitives, as perception_node does) at 30 Hz and records when each command
arrives. The run is discarded unless the node actually controlled (not held) in it. Printed:

- the node's own tick periods (median, p99 of |period - 2 ms|) and its achieved rate;
- the same for a no-op 500 Hz rclpy timer in this process (the executor's own floor: the
  baseline);
- the command arrival rate and inter-arrival jitter seen by the other process.

Target: 500 Hz sustained with p99 period error under 1 ms.
Usage: .venv/bin/python benchmarks/bench_controller_node.py [--seconds 10]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))

FEEDER = r'''
import json, sys, time
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray
from sensor_msgs.msg import PointCloud2
from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.ros.qos import COMMAND_QOS, STATE_QOS
seconds = float(sys.argv[1])
rng = np.random.default_rng(0)
a = rng.uniform([0.3, -0.6, 0.0], [0.7, 0.2, 0.9], size=(10, 3))
primitives = PrimitiveSet(capsule_a=a, capsule_b=a + rng.normal(scale=0.1, size=(10, 3)),
                          capsule_radius=rng.uniform(0.05, 0.1, 10))
rclpy.init()
node = rclpy.create_node('bench_feeder')
joints = node.create_publisher(conversions.JointState, 'joint_states', STATE_QOS)
obstacles = node.create_publisher(PointCloud2, 'mvee/obstacle_primitives', STATE_QOS)
arrivals = []
node.create_subscription(Float64MultiArray, 'joint_commands',
                         lambda m: arrivals.append(time.perf_counter()), COMMAND_QOS)
names = [f'joint{i}' for i in range(1, 8)]
q = np.array([0.1, 0.3, 0.0, 0.8, 0.0, 0.4, 0.0])
now = lambda: node.get_clock().now().nanoseconds * 1e-9
node.create_timer(0.002, lambda: joints.publish(
    conversions.joint_state_message(names, q, np.zeros(7), now())))
node.create_timer(1 / float(__import__('os').environ.get('BENCH_OBSTACLE_HZ', '30')),
                  lambda: obstacles.publish(conversions.primitives_cloud_message(
                      primitives, np.zeros((10, 3)), now(), 'world')))
executor = SingleThreadedExecutor()
executor.add_node(node)
end = time.perf_counter() + seconds
while time.perf_counter() < end:
    executor.spin_once(timeout_sec=0.01)
print(json.dumps(arrivals))
'''


def period_stats(stamps, nominal):
    periods = np.diff(np.asarray(stamps))
    error = np.abs(periods - nominal)
    return {'rate_hz': (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0,
            'median_period_ms': float(np.median(periods) * 1e3),
            'p99_error_ms': float(np.percentile(error, 99) * 1e3),
            'max_error_ms': float(np.max(error) * 1e3)}


def run_noop_timer(seconds, rate):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_noop', context=context)
    ticks = []
    node.create_timer(1.0 / rate, lambda: ticks.append(time.perf_counter()))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        executor.spin_once(timeout_sec=0.01)
    node.destroy_node()
    context.try_shutdown()
    return ticks


def make_executor(kind, context):
    from rclpy.executors import SingleThreadedExecutor
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'multi':
        from rclpy.executors import MultiThreadedExecutor
        sys.setswitchinterval(2e-4)
        return MultiThreadedExecutor(num_threads=2, context=context)
    return SingleThreadedExecutor(context=context)


def run_controller(seconds, rate, kind='events'):
    import rclpy
    from rclpy.parameter import Parameter

    from mvee_avoidance.nodes.controller_node import ControllerNode
    context = rclpy.Context()
    rclpy.init(context=context)
    node = ControllerNode(context=context, parameter_overrides=[Parameter('control_rate',
                                                                          value=rate),
                          Parameter('input_timeout',
                                    value=float(os.environ.get('BENCH_INPUT_TIMEOUT', '0.1')))])
    ticks = []
    step_times = []
    original = node._on_timer

    def timed_tick():
        start = time.perf_counter()
        ticks.append(start)
        original()
        step_times.append(time.perf_counter() - start)
    node._timer.callback = timed_tick
    feeder = subprocess.Popen([sys.executable, '-c', FEEDER, str(seconds + 2.0)],
                              stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    executor = make_executor(kind, context)
    executor.add_node(node)
    end = time.perf_counter() + seconds + 2.0
    while time.perf_counter() < end:
        executor.spin_once(timeout_sec=0.01)
    steps = node.steps
    node.destroy_node()
    context.try_shutdown()
    arrivals = json.loads(feeder.communicate(timeout=30)[0] or '[]')
    return ticks, step_times, arrivals, steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate', type=float, default=500.0)
    parser.add_argument('--executor', choices=('events', 'single', 'multi'), default='events',
                        help="the node's executor: rclpy's EventsExecutor (what controller_node's "
                             "main uses) "
                             'or the SingleThreadedExecutor')
    options = parser.parse_args()
    nominal = 1.0 / options.rate
    noop = period_stats(run_noop_timer(options.seconds, options.rate), nominal)
    ticks, step_times, arrivals, steps = run_controller(options.seconds, options.rate,
                                                        options.executor)
    # only the steady part: after the feeder is up and the node is controlling
    if steps < 0.5 * options.rate * options.seconds:
        raise SystemExit(f'the node controlled in only {steps} ticks (it held position): not a '
                         'valid measurement')
    ticks = [t for t in ticks if t > ticks[0] + 1.5]
    node = period_stats(ticks, nominal)
    received = period_stats(arrivals[len(arrivals) // 10:], nominal) if len(arrivals) > 10 \
        else None
    print(f'controller_node at {options.rate:g} Hz for {options.seconds:g} s, {options.executor} '
          'executor (2 cores shared with the feeder process)')
    print(f'{"loop":<40}{"rate Hz":>9}{"median ms":>11}{"p99 err ms":>12}{"max err ms":>12}')
    for name, s in [('no-op rclpy timer (baseline)', noop), ('controller_node ticks', node),
                    ('commands received (other process)', received)]:
        if s:
            print(f'{name:<40}{s["rate_hz"]:>9.1f}{s["median_period_ms"]:>11.3f}'
                  f'{s["p99_error_ms"]:>12.3f}{s["max_error_ms"]:>12.3f}')
    step_us = np.asarray(step_times[len(step_times) // 4:]) * 1e6
    print(f'tick callback (control step + publishing): median {np.median(step_us):.0f} us, '
          f'p99 {np.percentile(step_us, 99):.0f} us; {steps} control steps')
    print(f'p99 period error ratio controller / no-op timer: '
          f'{node["p99_error_ms"] / max(noop["p99_error_ms"], 1e-9):.2f}')
    verdict = 'met' if node['rate_hz'] >= 0.98 * options.rate \
        and node['p99_error_ms'] < 1.0 else 'NOT met'
    print(f'target: {options.rate:g} Hz sustained, p99 period error < 1 ms -> {verdict}')


if __name__ == '__main__':
    main()
