"""
The controller cache of the pure step functions: one controller per (class, model, parameters).

So that :func:`~mvee_avoidance.core.control.mvee.mvee_step` and
:func:`~mvee_avoidance.core.control.apf.apf_step`
do not rebuild it on every call.
"""
from __future__ import annotations

__all__ = ['cached_controller']

_CACHE_SIZE = 8
_cache: dict = {}


def cached_controller(cls, model, params):
    """
    Return a controller per (class, model, params), so the pure step functions do not rebuild it.

    Looked up by identity first (no hashing of the parameters in the loop), then by equal
    parameters, so a caller passing equal but new parameter objects still hits the cache.
    """
    key = (cls, id(model), id(params))
    controller = _cache.get(key)
    if controller is not None and controller.model is model and controller.params is params:
        return controller
    by_value = (cls, id(model), params)
    controller = _cache.get(by_value)
    if controller is None or controller.model is not model:
        if len(_cache) >= _CACHE_SIZE:
            _cache.clear()
        controller = cls(model, params)
        _cache[by_value] = controller
    if controller.params is params:
        _cache[key] = controller
    return controller
