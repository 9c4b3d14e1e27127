"""
Which controller a parameter set names: MVEE, the APF baseline or attraction only.

Apart from both controller modules so that neither imports the other: the APF baseline builds on
the MVEE controller (core/control/apf.py), and this is the one place that knows them both.
"""
from __future__ import annotations

from mvee_avoidance.core.control.apf import ApfController
from mvee_avoidance.core.control.mvee import MveeController
from mvee_avoidance.core.control.parameters import ControllerParameters

__all__ = ['controller_for']


def controller_for(model, params: ControllerParameters):
    """Build the controller ``params.method`` names: MVEE, the APF baseline, or attraction only."""
    if not isinstance(params, ControllerParameters):
        raise ValueError(f'params must be ControllerParameters, got {type(params).__name__}')
    if params.method == 'apf':
        return ApfController(model, params)
    return MveeController(model, params, repulsion=params.method != 'attraction_only')
