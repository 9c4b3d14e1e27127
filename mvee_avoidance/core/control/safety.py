"""
Speed and separation monitoring (ISO/TS 15066 style) and the controller's explicit state.

Besides the repulsion, the controller slows the arm as the minimum clearance d_min between any
robot segment and any obstacle primitive shrinks, and stops it below a protective distance:

    protective stop  starts when d_min < d_stop, ends only when d_min > d_stop + hysteresis
                     and it has lasted at least the dwell time (noise cannot make it chatter)
    speed scale s    = 0 during a stop, else clip((d_min - d_stop) / (d_slow - d_stop), 0, 1)

s multiplies the goal-directed part of the torque (task attraction and posture); the avoidance
part is not scaled, since it moves the threatened links away from the obstacle. During a stop
no goal-directed motion is made: with ``ssm_stop_mode`` 'evade' (default) only the reaction
force still moves the threatened links away (a person reaching into a frozen arm would collide
with it; the arm yields instead), with 'hold' the arm holds its position exactly (q_next = q).
d_stop should cover the distance a person can travel
during the controller's reaction and the arm's stopping time (ISO/TS 15066's S_h + S_r + S_s).

The only state the controller carries between steps is whether a protective stop is active and
for how long (:class:`ControllerState`), passed in and returned explicitly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mvee_avoidance.core.control import _mvee_kernels as kernels
from mvee_avoidance.core.control.parameters import ControllerParameters

__all__ = ['ControllerState', 'RUNNING', 'STOPPED', 'speed_separation']


@dataclass(frozen=True)
class ControllerState:
    """
    What the control law remembers between steps (hysteresis of the protective stop).

    Attributes
    ----------
    protective_stop : bool
        True while a protective stop is active.
    stop_elapsed : float
        How long the active stop has lasted, seconds (0 when running). A stop ends only once
        this reaches ``ssm_stop_dwell``.

    """

    protective_stop: bool = False
    stop_elapsed: float = 0.0

    def __post_init__(self):
        if not isinstance(self.protective_stop, bool):
            raise ValueError(f'protective_stop must be a bool, got {self.protective_stop!r}')
        if not (isinstance(self.stop_elapsed, (int, float)) and math.isfinite(self.stop_elapsed)
                and self.stop_elapsed >= 0.0):
            raise ValueError('stop_elapsed must be a finite number of seconds >= 0, got '
                             f'{self.stop_elapsed!r}')
        object.__setattr__(self, 'stop_elapsed', float(self.stop_elapsed))


RUNNING = ControllerState(False)
STOPPED = ControllerState(True)


def speed_separation(min_clearance: float, state: ControllerState, params: ControllerParameters):
    """
    Speed scale and protective stop for a minimum clearance (see the module docstring).

    Parameters
    ----------
    min_clearance : float
        Minimum clearance over all robot segments and obstacle primitives, metres (+inf when
        there are no obstacles; negative when penetrating).
    state : ControllerState
        The state returned by the previous step (one control period earlier).
    params : ControllerParameters
        The control law's parameters.

    Returns
    -------
    scale : float
        In [0, 1]; 1 when speed and separation monitoring is disabled.
    state_next : ControllerState

    """
    try:
        value = float(min_clearance)
    except (TypeError, ValueError):
        raise ValueError(
            f'min_clearance must be a number of metres, got {min_clearance!r}') from None
    if math.isnan(value):
        raise ValueError('min_clearance must not be NaN')
    if not isinstance(state, ControllerState):
        raise ValueError(f'state must be a ControllerState, got {type(state).__name__}')
    if not isinstance(params, ControllerParameters):
        raise ValueError(f'params must be ControllerParameters, got {type(params).__name__}')
    scale, stop = kernels.speed_separation(value, state.protective_stop, state.stop_elapsed,
                                           1.0 if params.ssm_enabled else 0.0,
                                           params.ssm_slow_distance, params.ssm_stop_distance,
                                           params.ssm_hysteresis, params.ssm_stop_dwell)
    if not stop:
        return float(scale), RUNNING
    elapsed = state.stop_elapsed + params.control_period if state.protective_stop \
        else params.control_period
    return float(scale), ControllerState(True, elapsed)
