"""The package's default arm, built once per process (tests and examples share it)."""
from __future__ import annotations

from functools import cache

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry import ArmModel

__all__ = ['default_arm_model']


@cache
def default_arm_model() -> ArmModel:
    """Return the ArmModel of urdf/mvee_arm.urdf, parsed on the first call only (~0.1 s)."""
    return ArmModel.from_urdf(default_urdf_path())
