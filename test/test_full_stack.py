"""
Full stack: sim_node, perception_node and controller_node as separate processes over real DDS.

The paper scenario (METHOD.md section 8) runs in lock-step (the simulation waits for every
command and for every frame's obstacles), so its outcome does not depend on how loaded this
machine is; the camera is 320x240 (test/data/sim_fast.yaml) to keep the run short. The true
clearance comes from the simulator's ground truth (pybullet getClosestPoints), which no node
under test reads.
"""
import json
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from mvee_avoidance import bringup, demo
from mvee_avoidance.ros import conversions
from mvee_avoidance.ros.qos import STATE_QOS

FAST_SIM = Path(__file__).resolve().parent / 'data' / 'sim_fast.yaml'

pytestmark = pytest.mark.integration


def run_demo(tmp_path, *extra):
    options = demo.parse_args(['--out', str(tmp_path / 'run'), '--no-animation', '--sim-config',
                               str(FAST_SIM), *extra])
    result = demo.run(options)
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    print({k: summary[k] for k in ('goal_reached', 'time_to_goal', 'min_true_clearance',
                                   'min_perceived_clearance', 'achieved_real_time_factor',
                                   'episode_wall_time')})
    return result, summary


def test_paper_scenario_reaches_the_goal_with_clearance_throughout(tmp_path):
    result, summary = run_demo(tmp_path)
    assert result['failure'] is None, result['failure']
    assert summary['goal_reached'] and summary['final_goal_distance'] <= 0.01
    # the person did come close (the scenario tests avoidance) and never touched the arm
    assert summary['min_true_clearance'] is not None and 0.0 < summary['min_true_clearance'] < 0.3
    assert summary['samples']['truth'] > 500 and summary['samples']['control'] > 1000
    # perception saw the person: the controller's perceived clearance came within the safety index
    assert summary['min_perceived_clearance'] is not None \
        and summary['min_perceived_clearance'] < 0.25
    figures = sorted(p.name for p in (tmp_path / 'run' / 'figures').glob('*.png'))
    assert len(figures) == 8 and 'figure12.png' in figures


def test_without_avoidance_the_person_touches_the_arm(tmp_path):
    result, summary = run_demo(tmp_path, '--no-avoidance', '--duration', '29')
    assert result['failure'] is None, result['failure']
    assert summary['contact'] and summary['min_true_clearance'] <= 0.0
    assert summary['min_true_clearance_segment'] in ('CP2', 'CP3')  # at the elbow, as in the paper


def test_controller_holds_while_perception_is_silent(tmp_path):
    """No perception_node: the controller never gets obstacles, so the arm must not move."""
    import rclpy
    nodes = [n for n in bringup.system_parameters(str(FAST_SIM),
                                                  extra={'sim_node': {'physics_rate': 500.0}})
             if n.name != 'perception_node']
    group = bringup.ProcessGroup(nodes, env=bringup.loopback_environment(),
                                 log_dir=tmp_path / 'logs')
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('silent_perception_probe', context=context)
    positions, stamps = [], []

    def on_joints(msg: JointState):
        positions.append(np.array(msg.position))
        stamps.append(conversions.stamp_to_seconds(msg.header.stamp))
    node.create_subscription(JointState, 'joint_states', on_joints, STATE_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 60.0
    try:
        while time.monotonic() < deadline and (not stamps or stamps[-1] < 4.0):
            executor.spin_once(timeout_sec=0.05)
            assert not group.poll(), group.poll()
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
        codes = group.stop()
    assert stamps and stamps[-1] >= 4.0, 'the simulation did not run'
    # the arm would have moved 0.8 m towards the goal in 4 s; it stayed in its start pose
    assert np.max(np.abs(np.array(positions))) < 1e-3
    log = (tmp_path / 'logs' / 'controller_node.log').read_text()
    assert 'holding position: no mvee/obstacle_primitives yet' in log
    assert log.count('holding position: no mvee/obstacle_primitives yet') == 1, \
        'the hold must be logged once'
    assert all(code in (0, -2) for code in codes.values()), (codes, {
        name: group.log_tail(name, 40) for name, code in codes.items() if code not in (0, -2)})
