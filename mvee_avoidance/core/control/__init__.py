"""
Control, METHOD.md section 7.

the MVEE reaction motion (virtual end-effectors, reaction force with damping, torque iteration),
the APF baseline, speed and separation monitoring and the command supervisor.

Modules:

- ``mvee``: The MVEE reaction motion (METHOD.md section 7): one pure, deterministic control step.
- ``apf``: Baseline: the classic single-point artificial potential field (Khatib 1986).
- ``factory``: Which controller a parameter set names: MVEE, the APF baseline or attraction only.
- ``parameters``: Parameters of the reactive controller (MVEE, the APF baseline, speed and
separation).
- ``safety``: Speed and separation monitoring (ISO/TS 15066 style) and the controller's explicit
state.
- ``supervisor``: The controller's command supervisor: each control tick, hold the arm or step the
control law.
- ``cache``: One controller per (class, model, parameters), so that the pure step functions

Every public name of these modules is importable from this package.
"""

from mvee_avoidance.core.control.mvee import (MveeController, StepDiagnostics, guarded_columns,
                                              measured_directions, mvee_step, repulsion_magnitude)
from mvee_avoidance.core.control.apf import (ApfController, apf_step)
from mvee_avoidance.core.control.factory import controller_for
from mvee_avoidance.core.control.parameters import (ControllerParameters, METHODS,
                                                    default_schema_path, load_schema)
from mvee_avoidance.core.control.safety import (ControllerState, RUNNING, STOPPED,
                                                speed_separation)
from mvee_avoidance.core.control.supervisor import (APPROACH_LIMIT, Accepted, CommandSupervisor,
                                                    Tick)
from mvee_avoidance.core.control.cache import cached_controller

__all__ = ['APPROACH_LIMIT', 'Accepted', 'ApfController', 'CommandSupervisor',
           'ControllerParameters', 'ControllerState', 'METHODS', 'MveeController', 'RUNNING',
           'STOPPED', 'StepDiagnostics', 'Tick', 'apf_step', 'cached_controller', 'controller_for',
           'default_schema_path', 'guarded_columns', 'load_schema', 'measured_directions',
           'mvee_step', 'repulsion_magnitude', 'speed_separation']
