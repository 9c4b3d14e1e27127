"""
--urdf on mvee_bringup and the demo.

one URDF for all three nodes, the task placed for that arm, and the KUKA iiwa doing that task
closed loop.

No ROS is started: the launch descriptions and the demo's placement are checked, and the iiwa's
episode runs in one process (campaign/closed_loop.py). References: the URDF's own joint origins
(link lengths), the package arm's configured paper scenario, pybullet's closest points.
"""
from __future__ import annotations

import faulthandler
import os
import signal
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import yaml

from mvee_avoidance import bringup, default_urdf_path, demo, demo_scene
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.sim.config import load_sim_config

KUKA_PATH = os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'model.urdf')
NODES = ('sim_node', 'perception_node', 'controller_node')


def test_system_parameters_give_every_node_the_same_absolute_urdf(tmp_path, monkeypatch):
    monkeypatch.chdir(Path(KUKA_PATH).parent)
    nodes = bringup.system_parameters(urdf_path='model.urdf')
    assert [n.name for n in nodes] == list(NODES)
    assert {n.name: n.parameters['urdf_path'] for n in nodes} == {name: str(
        Path(KUKA_PATH).resolve())
                                                                  for name in NODES}
    # without it nothing changes: every node keeps its own default (the package arm)
    assert all('urdf_path' not in n.parameters for n in bringup.system_parameters())
    # a sim config naming an arm gives perception and control the same one
    config = tmp_path / 'sim.yaml'
    config.write_text(yaml.safe_dump({'world': {'urdf': KUKA_PATH}}))
    from_config = {
        n.name: n.parameters.get('urdf_path') for n in bringup.system_parameters(str(config))}
    assert from_config == {'sim_node': None, 'perception_node': str(Path(KUKA_PATH).resolve()),
                           'controller_node': str(Path(KUKA_PATH).resolve())}


def test_bringup_command_line_passes_the_urdf_to_all_nodes(monkeypatch, capsys):
    launched = []
    monkeypatch.setattr(bringup, '_run_processes',
                        lambda nodes, log_dir: launched.append(nodes) or 0)
    monkeypatch.setattr(signal, 'signal', lambda *args: None)    # main() installs handlers
    monkeypatch.setattr(faulthandler, 'register', lambda *args, **kwargs: None)
    assert bringup.main(['--urdf', KUKA_PATH]) == 0
    assert [n.parameters['urdf_path'] for n in launched[0]] == [str(Path(KUKA_PATH).resolve())] * 3
    with pytest.raises(SystemExit) as exit_info:
        bringup.main(['--urdf', '/nonexistent/arm.urdf'])
    assert exit_info.value.code == 2 and 'file not found' in capsys.readouterr().err


def test_demo_places_goal_and_person_for_the_iiwa(tmp_path):
    options = demo.parse_args(['--urdf', KUKA_PATH, '--seed', '3'])
    goal, sim_config = demo.place_task(options, tmp_path)
    model = ArmModel.from_urdf(KUKA_PATH)
    centre, reach = model.reach_sphere()
    assert model.reach_margin(goal) >= demo_scene.MIN_MARGIN_FRACTION * reach
    written = yaml.safe_load(Path(sim_config).read_text())
    target = np.array(written['scenario']['paper']['reach_target'])
    # the target is the iiwa's elbow (joint 4): on the sphere about the shoulder (joint 2) whose
    # radius is the URDF's joint 2 -> joint 4 distance (0.2045 + 0.2155 m), not the package arm's
    np.testing.assert_allclose(centre, [0.0, 0.0, 0.36], atol=1e-9)
    assert np.linalg.norm(target - centre) == pytest.approx(0.2045 + 0.2155, abs=2e-4)
    config = load_sim_config(sim_config)
    np.testing.assert_allclose(config.scenario.paper['reach_target'], target)
    assert config.scenario.paper['t_closest'] == load_sim_config().scenario.paper['t_closest']
    # the nodes the demo starts all get the URDF
    nodes = bringup.system_parameters(sim_config, urdf_path=KUKA_PATH)
    assert {n.parameters['urdf_path'] for n in nodes} == {str(Path(KUKA_PATH).resolve())}
    assert nodes[0].parameters['config_file'] == sim_config


def test_demo_without_options_is_the_papers():
    goal, sim_config = demo.place_task(demo.parse_args([]), Path('/nonexistent'))
    assert goal == (0.0, -0.65, 0.45) and sim_config is None
    # the configured paper target is the package arm's elbow at that goal, the rule used for others
    model = ArmModel.from_urdf(default_urdf_path())
    elbow = demo_scene.elbow_point(model, demo_scene.goal_posture(model, goal))
    np.testing.assert_allclose(load_sim_config().scenario.paper['reach_target'], elbow, atol=0.012)


def test_demo_goal_keeps_a_reachable_goal_and_pulls_an_unreachable_one_in():
    model = ArmModel.from_urdf(default_urdf_path())
    centre, reach = model.reach_sphere()
    np.testing.assert_array_equal(demo_scene.demo_goal(model), demo_scene.PAPER_GOAL)
    far = demo_scene.demo_goal(model, preferred=[0.0, -1.5, 0.45])
    assert np.linalg.norm(far - centre) == pytest.approx(demo_scene.GOAL_REACH_FRACTION * reach)
    direction = (np.array([0.0, -1.5, 0.45]) - centre)
    np.testing.assert_allclose(np.cross(far - centre, direction), 0.0, atol=1e-12)
    q = demo_scene.goal_posture(model, far)
    assert np.linalg.norm(model.tool_point(q) - far) <= 0.01
    with pytest.raises(ValueError, match='does not reach the goal'):
        demo_scene.goal_posture(model, [0.0, -1.5, 0.45], max_seconds=1.0)


def test_demo_rejects_a_missing_urdf(capsys):
    with pytest.raises(SystemExit):
        demo.parse_args(['--urdf', '/nonexistent/arm.urdf'])
    assert 'file not found' in capsys.readouterr().err


def test_demo_stops_with_one_line_for_a_goal_out_of_reach(tmp_path):
    options = demo.parse_args(['--goal', '0', '-3', '0.4', '--out', str(tmp_path / 'run')])
    with pytest.raises(SystemExit,
                       match=r'demo: the arm does not reach the goal \[0.0, -3.0, 0.4\]'):
        demo.run(options)


@pytest.mark.integration
def test_the_iiwa_reaches_its_goal_past_the_paper_person_without_being_touched(tmp_path):
    """
    Check that the iiwa reaches its goal past the paper's person without being touched.

    The demo's task for the KUKA iiwa (mesh collision geometry; capsules fitted to its meshes)
    run closed loop in one process: the simulator's camera (320x240, noise on), perception and
    the controller as the nodes run them, without DDS (test_full_stack.py runs the package arm
    over DDS). Judged by the simulator's own truth: pybullet's closest points between the
    person's capsules and the iiwa's collision meshes, which neither perception nor the
    controller reads. Without avoidance the same person's forearm goes 8.8 cm into the iiwa's
    link 4 (measured with the 'none' method, camera off).
    """
    from mvee_avoidance.campaign.closed_loop import ClosedLoop
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.sim.world import SimWorld
    fast_sim = Path(__file__).resolve().parent / 'data' / 'sim_fast.yaml'
    options = demo.parse_args(['--urdf', KUKA_PATH, '--sim-config', str(fast_sim)])
    goal, sim_config = demo.place_task(options, tmp_path)
    params = ControllerParameters()
    config = load_sim_config(sim_config, {'physics': {'rate_hz': params.control_rate}})
    with SimWorld(config, urdf_path=KUKA_PATH) as world:
        loop = ClosedLoop(world, goal, params)
        assert loop.model.n_segments == ArmModel.from_urdf(KUKA_PATH).n_segments
        outcome = loop.run(options.duration)
    print({'time_to_goal': outcome.time_to_goal, 'min_true_clearance': outcome.min_true_clearance,
           'min_perceived_clearance': outcome.min_perceived_clearance, 'stops': len(outcome.stops),
           'frames': outcome.frames, 'wall_time': outcome.wall_time})
    assert np.isfinite(outcome.time_to_goal) \
        and outcome.final_goal_distance <= params.goal_tolerance
    # the person came close (the scenario is a threat to this arm too) and never touched it
    assert not outcome.contacts and 0.0 < outcome.min_true_clearance < 0.3
    assert outcome.min_perceived_clearance < params.safety_index


def test_the_truth_for_mesh_links_agrees_with_the_exact_capsules_where_both_apply():
    """
    Check that the truth for mesh links agrees with the exact capsules where both apply.

    The closed loop's truth for arms whose links are not capsules (pybullet's closest points
    on the links' shapes, ClosedLoop._true_clearance_of_shapes) against its exact capsule
    distances, on the package arm, whose links are capsules (pybullet measures them through
    exact capsule bodies): per link the same clearance, person point, normal, and arm point
    (pybullet's on the surface, the capsule path's on the axis one radius behind it).
    """
    from mvee_avoidance.campaign.closed_loop import ClosedLoop
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.sim.world import SimWorld
    model = ArmModel.from_urdf(default_urdf_path())
    q_goal = demo_scene.goal_posture(model, demo_scene.PAPER_GOAL)
    config = load_sim_config(None, {'physics': {'rate_hz': 500.0}})
    nearest = np.inf
    with SimWorld(config, start_time=27.0) as world:
        world.set_joint_positions(q_goal)
        loop = ClosedLoop(world, demo_scene.PAPER_GOAL, ControllerParameters())
        assert loop._exact_capsules
        capsules = world.arm_capsule_links()
        radius = np.array([capsules[link][2] for link in loop._links[1]])
        for _ in range(8):
            world.step(100)
            clearance, axis_point, person_point, normal, part = loop._true_clearance(detail=True)
            c2, surface_point, p2, n2, part2 = loop._true_clearance_of_shapes(detail=True)
            np.testing.assert_allclose(c2, clearance, atol=1e-5)
            near = clearance < 0.5          # unique closest points (far away several parts tie)
            assert near.any()
            np.testing.assert_array_equal(part2[near], part[near])
            np.testing.assert_allclose(p2[near], person_point[near], atol=1e-4)
            np.testing.assert_allclose(n2[near], normal[near], atol=1e-3)
            np.testing.assert_allclose(surface_point[near],
                                       (axis_point - radius[:, None] * normal)[near], atol=1e-4)
            nearest = min(nearest, clearance.min())
    assert nearest < 0.2                    # the person's hand came near the arm
