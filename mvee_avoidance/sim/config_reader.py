"""
Typed reading of the simulator's settings: one mapping at a time, every error naming its key.

Shared by the settings file (sim/config.py) and the people's scenarios (sim/people/scenarios.py),
which
validate their own sections with it.
"""
from __future__ import annotations

import math

__all__ = ['ConfigSection', 'config_vector']


class ConfigSection:
    """Reads typed values out of one mapping, naming the key in every error."""

    def __init__(self, data, where: str):
        if not isinstance(data, dict):
            raise ValueError(f'sim config: {where} must be a mapping, got {type(data).__name__}')
        self.data = data
        self.where = where
        self.used = set()

    def _name(self, key: str) -> str:
        return f'{self.where}.{key}' if self.where else key

    def raw(self, key: str):
        if key not in self.data:
            raise ValueError(f'sim config: {self._name(key)} is missing')
        self.used.add(key)
        return self.data[key]

    def number(self, key: str, low=-math.inf, high=math.inf, low_open=False) -> float:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ValueError(f'sim config: {self._name(key)} must be a finite number, got '
                             f'{value!r}')
        if value < low or value > high or (low_open and value == low):
            bound = '(' if low_open else '['
            raise ValueError(f'sim config: {self._name(key)} must be in {bound}{low}, {high}], '
                             f'got {value!r}')
        return float(value)

    def integer(self, key: str, low: int, high: int) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise ValueError(f'sim config: {self._name(key)} must be an integer in [{low}, '
                             f'{high}], got {value!r}')
        return int(value)

    def boolean(self, key: str) -> bool:
        value = self.raw(key)
        if not isinstance(value, bool):
            raise ValueError(f'sim config: {self._name(key)} must be true or false, got {value!r}')
        return value

    def text(self, key: str, choices=None) -> str:
        value = self.raw(key)
        if not isinstance(value, str) or not value:
            raise ValueError(f'sim config: {self._name(key)} must be a non-empty string, got '
                             f'{value!r}')
        if choices is not None and value not in choices:
            raise ValueError(f'sim config: {self._name(key)} must be one of {list(choices)}, got '
                             f'{value!r}')
        return value

    def vector(self, key: str, size: int, low=-math.inf, high=math.inf, value=None) -> tuple:
        value = self.raw(key) if value is None else value
        return config_vector(value, size, self._name(key), low, high)

    def section(self, key: str) -> 'ConfigSection':
        return ConfigSection(self.raw(key), self._name(key))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ValueError(f'sim config: unknown key(s) {unknown} in '
                             f'{self.where or "the top level"}')


def config_vector(value, size: int, name: str, low=-math.inf, high=math.inf) -> tuple:
    """
    Return ``value`` as a tuple of ``size`` finite floats in [low, high].

    ``value`` as a tuple of ``size`` finite floats in [low, high], else ValueError naming
    ``name``.
    """
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ValueError(f'sim config: {name} must be a list of {size} numbers, got {value!r}')
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
            raise ValueError(f'sim config: {name} must hold finite numbers, got {value!r}')
        if not low <= item <= high:
            raise ValueError(
                f'sim config: {name} values must be in [{low}, {high}], got {value!r}')
    return tuple(float(v) for v in value)
