"""
Moved to :mod:`mvee_avoidance.core.control.parameters`.

this alias keeps the old import path for this release. It is the moved module itself, so every name
(and every patch of one) is shared.
"""
import sys

from mvee_avoidance.core.control import parameters as _moved

sys.modules[__name__] = _moved
