"""
controller_node's typed parameters and what is built from them at start-up.

:func:`build_settings`: the control law's parameters (ControllerParameters, checked for how they
fit together) plus the node's own (frames, topics, rates, the start-up goal); the values come
already valid one by one (config/controller.yaml's rules, checked by
ros/parameters.TypedParameters). :func:`arm_model` and :func:`start_controller` turn what only
the arm can judge (a URDF path, radii, a posture within its limits) into InvalidParameters.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry.kinematics import ArmModel, with_segment_radii
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.ros.parameters import parameter_guard


class ControllerSettings(SimpleNamespace):
    """
    Settings of controller_node: the control law, its parameters and the node-level values.

    ``law`` (ControllerParameters), every law parameter by name too, and the node-level values
    (``goal`` as a (3,) float64 array, m).
    """


def build_settings(values: dict) -> ControllerSettings:
    """
    Name -> value (each valid on its own) to ControllerSettings.

    raises ValueError (or a ParameterError) when the law's values do not fit together.
    """
    law_names = set(ControllerParameters.names())
    law = ControllerParameters.from_dict({k: v for k, v in values.items() if k in law_names})
    node = {k: v for k, v in values.items() if k not in law_names}
    node['goal'] = np.asarray(node['goal'], dtype=np.float64)
    return ControllerSettings(law=law, **node, **{k: getattr(law, k) for k in law_names})


def arm_model(settings) -> ArmModel:
    """
    Return the arm of ``settings.urdf_path`` with ``settings.segment_radii``.

    The arm of ``settings.urdf_path`` (empty: the package's) with ``settings.segment_radii``
    (m, one per skeleton segment; 0 = the URDF's). Raises InvalidParameters.
    """
    with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=settings.urdf_path):
        model = ArmModel.from_urdf(settings.urdf_path or default_urdf_path())
    with parameter_guard('one radius per skeleton segment of this arm (0 = the URDF\'s)',
                         segment_radii=settings.segment_radii):
        return with_segment_radii(model, settings.segment_radii)


def start_controller(model: ArmModel, law: ControllerParameters):
    """
    Return the control law for ``model``, warmed up (compiled).

    InvalidParameters when the law's posture and joint limit margin do not fit this arm's joint
    limits.
    """
    with parameter_guard("this arm's joint limits", posture=law.posture,
                         joint_limit_margin=law.joint_limit_margin):
        controller = controller_for(model, law)
    controller.warm_up()
    return controller
