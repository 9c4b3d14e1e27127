"""
sim_node's SimWorld from its start-up parameters.

``config_file`` (merged over config/sim.yaml), then ``scenario``, ``seed``, ``urdf_path`` and
``physics_rate`` over that (each unset value: the config's; see
:func:`mvee_avoidance.sim.config.node_overrides`). A value the world cannot use raises
InvalidParameters naming it and the rule it breaks, like a schema violation.

pybullet (imported by sim.world) prints a line when imported: it is imported once the config is
valid and the URDF exists, so --help and a parameter error print only their own text.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

from mvee_avoidance.ros.parameters import parameter_guard
from mvee_avoidance.sim.config import load_sim_config, node_overrides

CONFIG_RULE = 'a valid simulation YAML (config/sim.yaml keys)'
URDF_RULE = 'a readable URDF of a 7-joint serial arm'


def world_from_parameters(settings):
    """
    Build a new SimWorld from sim_node's settings.

    A new SimWorld from sim_node's settings (``config_file``, ``scenario``, ``seed``,
    ``urdf_path``, ``physics_rate``); raises InvalidParameters.
    """
    s = settings
    with parameter_guard(CONFIG_RULE, config_file=s.config_file):
        config = load_sim_config(s.config_file or None,
                                 node_overrides(s.scenario, s.seed, s.urdf_path, s.physics_rate))
    if s.urdf_path:
        with parameter_guard(URDF_RULE, urdf_path=s.urdf_path):
            if not Path(s.urdf_path).is_file():     # before pybullet prints its banner
                raise ValueError(f'URDF not found: {s.urdf_path}')
    from mvee_avoidance.sim.world import SimWorld
    with parameter_guard(URDF_RULE, urdf_path=s.urdf_path) if s.urdf_path \
            else contextlib.nullcontext():
        return SimWorld(config)
