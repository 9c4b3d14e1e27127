"""
Input checks shared by the whole package.

finite float arrays of a given shape, positive and non-negative numbers. Each raises ValueError
naming the argument, the shape it must have and what it got, so that a bad input is reported where
it enters, never as a NaN further on.
"""
from __future__ import annotations

import numpy as np

__all__ = ['finite_array', 'nonnegative', 'positive', 'shape_text']


def shape_text(shape: tuple) -> str:
    """``shape`` as the docstrings write it: (N, 3) for (None, 3), (7,) for (7,)."""
    names = iter('NMK')
    return '(' + ', '.join(next(names) if n is None else str(n) for n in shape) + (
        ',)' if len(shape) == 1 else ')')


def finite_array(value, name: str, shape: tuple, *, copy: bool = False,
                 allow_inf: bool = False) -> np.ndarray:
    """
    ``value`` as a float64 array of ``shape`` with finite values, else ValueError.

    Parameters
    ----------
    value : array_like
        The value to check.
    name : str
        The argument's name, for the error message.
    shape : tuple of int or None
        The shape it must have; None = any size on that axis.
    copy : bool
        Return a writable C-contiguous copy (the numba kernels' argument type) instead of a
        view of ``value`` where it already is a float64 array.
    allow_inf : bool
        Accept +inf (e.g. "no obstacle" clearances); NaN and -inf are always refused.

    """
    try:
        array = np.array(value, dtype=np.float64, order='C', copy=True) if copy else \
            np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric array of shape {shape_text(shape)}') from exc
    if array.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(array.shape, shape)):
        raise ValueError(f'{name} must have shape {shape_text(shape)}, got {array.shape}')
    if allow_inf:
        if np.isnan(array).any() or (array == -np.inf).any():
            raise ValueError(f'{name} must not hold NaN or -inf (+inf is allowed), got {array}')
    elif not np.isfinite(array).all():
        raise ValueError(f'{name} must be finite, got NaN or infinity in {array}')
    return array


def nonnegative(value, name: str) -> float:
    """``value`` (a number or a 0-d array) as a float >= 0, else ValueError."""
    number = float(finite_array(value, name, ()))
    if number < 0.0:
        raise ValueError(f'{name} must be >= 0, got {number}')
    return number


def positive(value, name: str) -> float:
    """``value`` (a number or a 0-d array) as a float > 0, else ValueError."""
    number = float(finite_array(value, name, ()))
    if number <= 0.0:
        raise ValueError(f'{name} must be > 0, got {number}')
    return number
