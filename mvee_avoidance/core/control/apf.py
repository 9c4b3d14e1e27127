"""
Baseline: the classic single-point artificial potential field (Khatib 1986).

Attraction plus repulsion at the end effector only, behind the same interface as the MVEE step
(core/control/mvee.py) so that the two compare on equal terms: the same task force, posture term,
torque iteration, joint limits, obstacle prediction and speed and separation monitoring; only the
avoidance differs. The tool is a sphere of the last segment's radius; with d its clearance to
the nearest primitive and n the normal from it,

    F_rep = eta_r (1/d - 1/rho) / d^2 n      for d < rho (d floored at 1 mm, |F_rep| <= F_max)
    tau   = s (J_e^T F_a + tau_posture) + J_e^T F_rep

No other point of the arm is repelled, so links other than the tool can run into obstacles:
that is the weakness the MVEEs remove. The diagnostics' per-segment distances are filled (for
monitoring and the speed and separation monitoring); its per-segment forces, weights and
Jacobians are zero, and F_rep is reported as both ``resultant_force`` and ``reaction_force``.
"""
from __future__ import annotations

from mvee_avoidance.core.control import _mvee_kernels as kernels
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.control.cache import cached_controller
from mvee_avoidance.core.control.mvee import MveeController

__all__ = ['ApfController', 'apf_step']


class ApfController(MveeController):
    """The single-point APF for one arm and parameter set; same methods as MveeController."""

    _kernel = staticmethod(kernels.apf_kernel)
    _tool_row = True

    def __init__(self, model, params: ControllerParameters):
        super().__init__(model, params, repulsion=True)


def apf_step(model, q, qdot, goal, obstacles, obstacle_velocity, params, state, obstacle_age=0.0):
    """
    One APF control step.

    arguments and results as :func:`mvee_avoidance.core.control.mvee.mvee_step`.
    """
    if not isinstance(params, ControllerParameters):
        raise ValueError(f'params must be ControllerParameters, got {type(params).__name__}')
    return cached_controller(ApfController, model, params).step(q, qdot, goal, obstacles,
                                                                obstacle_velocity,
                                                                obstacle_age, state)
