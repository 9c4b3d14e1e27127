"""
Alias of the old import path of :mod:`mvee_avoidance.core.control.mvee` (moved).

Moved to :mod:`mvee_avoidance.core.control.mvee` (and ``controller_for`` to
:mod:`mvee_avoidance.core.control.factory`); this alias keeps the old import path for this
release.
"""
from mvee_avoidance.core.control.factory import controller_for
from mvee_avoidance.core.control.mvee import (MveeController, StepDiagnostics, guarded_columns,
                                              measured_directions, mvee_step, repulsion_magnitude)

__all__ = ['MveeController', 'StepDiagnostics', 'controller_for', 'guarded_columns',
           'measured_directions', 'mvee_step', 'repulsion_magnitude']
