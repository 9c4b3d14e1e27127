"""
The method, pure numpy (no ROS).

``geometry`` (shared: distances, transforms, kinematics, camera), ``perception`` (METHOD.md
sections 1-4: depth image to tracked obstacle primitives) and ``control`` (section 7: the MVEE
reaction motion, the APF baseline, speed and separation monitoring). Each sub-package re-exports
its public API; ``parameter_schema`` reads the parameter files both parameter sets are declared in.

The modules that used to live here directly (``mvee_avoidance.core.kinematics``,
``mvee_avoidance.core.mvee``, ...) are aliases of their new homes for this release.
"""
