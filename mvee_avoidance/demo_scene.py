"""
The demo's task placed for any 7-DOF arm: a goal in its workspace, the person's reach target.

The paper scenario (METHOD.md section 8) is written for the package arm: its goal
(0, -0.65, 0.45) m is 92 % of that arm's stretched reach from the shoulder, and the person's hand
comes to the elbow of the posture the arm takes at that goal (config/sim.yaml
``scenario.paper.reach_target``). For another arm both follow from its model:

- :func:`demo_goal`: the paper's goal when the arm reaches it with some margin, else the point
  on the line from the arm's fixed shoulder to it at the package arm's fraction of the reach;
- :func:`goal_posture`: the posture the controller itself settles in at that goal (no
  obstacles), which also shows that the goal is reachable within the joint limits;
- :func:`elbow_point`: joint 4's origin there, the middle joint of a 7-joint arm (the package
  arm's elbow; the default reach_target is it to within 1 cm).

Pure numpy on the core (no ROS); lengths in metres.
"""
from __future__ import annotations

import numpy as np

from mvee_avoidance import package_file
from mvee_avoidance.core.parameter_schema import load_schema


def _controller_goal() -> tuple:
    # the goal's one home: controller_node's ``goal`` parameter (config/controller.yaml)
    spec = next(s
                for s in load_schema(package_file('config', 'controller.yaml'), 'controller_node')
                if s.name == 'goal')
    return tuple(float(v) for v in spec.default)


#: The paper's tool goal (0, -0.65, 0.45) m, as controller_node's ``goal`` default gives it.
PAPER_GOAL = _controller_goal()
# The package arm's goal margin: (0.799 - 0.738) / 0.799 of its reach (docs/method_choices.md).
GOAL_REACH_FRACTION = 0.92
# A preferred goal is kept when at least this fraction of the reach lies beyond it.
MIN_MARGIN_FRACTION = 0.05

__all__ = ['PAPER_GOAL', 'demo_goal', 'goal_posture', 'elbow_point', 'paper_scene_overrides']


def demo_goal(model, preferred=PAPER_GOAL) -> np.ndarray:
    """
    Return a tool goal (3,) in the arm's workspace: ``preferred`` if in reach, else pulled in.

    ``preferred`` is kept when ``model.reach_margin(preferred)`` is at least
    MIN_MARGIN_FRACTION of the arm's reach; otherwise the goal is the point on the line from the
    reach sphere's centre (the fixed shoulder) through ``preferred`` at GOAL_REACH_FRACTION of
    the reach (straight above the shoulder when ``preferred`` is the centre itself).
    """
    preferred = np.asarray(preferred, dtype=np.float64)
    if preferred.shape != (3,) or not np.isfinite(preferred).all():
        raise ValueError(f'preferred goal must be 3 finite numbers, got {preferred}')
    centre, reach = model.reach_sphere()
    if model.reach_margin(preferred) >= MIN_MARGIN_FRACTION * reach:
        return preferred.copy()
    direction = preferred - centre
    norm = np.linalg.norm(direction)
    direction = np.array([0.0, 0.0, 1.0]) if norm < 1e-9 else direction / norm
    return centre + GOAL_REACH_FRACTION * reach * direction


def goal_posture(model, goal, params=None, max_seconds: float = 20.0) -> np.ndarray:
    """
    Return the joint positions with which the controller reaches ``goal`` from q = 0.

    The joint positions (7,) rad the controller reaches ``goal`` (3,) with, from q = 0, no
    obstacles.

    Runs the configured control law (``params``: ControllerParameters, default the schema's)
    step by step as the controller node would, until the tool is within goal_tolerance and the
    arm is still. Raises ValueError when it does not get there within ``max_seconds`` of
    simulated control (the goal is out of this arm's workspace or its joint limits).
    """
    from mvee_avoidance.core.control.parameters import ControllerParameters
    from mvee_avoidance.core.geometry import PrimitiveSet
    from mvee_avoidance.core.control import controller_for
    from mvee_avoidance.core.control.safety import RUNNING
    params = ControllerParameters() if params is None else params
    controller = controller_for(model, params)
    goal = np.asarray(goal, dtype=np.float64)
    dt = params.control_period
    q, qdot, state = np.zeros(7), np.zeros(7), RUNNING
    empty = PrimitiveSet.empty()
    distance = np.inf
    for _ in range(int(max_seconds / dt)):
        q_next, diagnostics, state = controller.step(q, qdot, goal, empty, None, 0.0, state)
        qdot, q = (q_next - q) / dt, q_next
        distance = float(diagnostics.goal_distance)
        if distance <= params.goal_tolerance and np.abs(qdot).max() <= params.still_velocity:
            return q
    raise ValueError(f'the arm does not reach the goal {goal.tolist()} (still {distance:.3f} m '
                     'away after '
                     f'{max_seconds:g} s of control from q = 0): choose a goal in its workspace')


def elbow_point(model, q) -> np.ndarray:
    """Joint 4's origin (3,) at configuration q: the elbow of a 7-joint arm."""
    return np.array(model.joint_positions(q)[3])


def paper_scene_overrides(model, goal, params=None) -> dict:
    """
    Sim config keys (a dict to merge over config/sim.yaml) placing the paper person for this arm.

    The hand's closest point ``scenario.paper.reach_target`` becomes the elbow of
    :func:`goal_posture` at ``goal``; the rest of the scenario (timing, approach side) is kept.
    """
    target = elbow_point(model, goal_posture(model, goal, params))
    return {'scenario': {'paper': {'reach_target': [round(float(v), 4) for v in target]}}}
