"""
Moved to :mod:`mvee_avoidance.core.geometry.transforms`.

this alias keeps the old import path for this release. It is the moved module itself, so every name
(and every patch of one) is shared.
"""
import sys

from mvee_avoidance.core.geometry import transforms as _moved

sys.modules[__name__] = _moved
