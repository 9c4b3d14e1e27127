"""core/validation: the package's one set of input checks."""
import numpy as np
import pytest

from mvee_avoidance.core.validation import finite_array, nonnegative, positive, shape_text


def test_shape_text_writes_free_axes_as_letters():
    assert shape_text((None, 3)) == '(N, 3)'
    assert shape_text((7,)) == '(7,)'
    assert shape_text((None, None, 3)) == '(N, M, 3)'
    assert shape_text(()) == '()'


def test_finite_array_accepts_the_shape_and_free_axes():
    values = [[1, 2, 3], [4, 5, 6]]
    array = finite_array(values, 'points', (None, 3))
    assert array.dtype == np.float64 and array.shape == (2, 3)
    np.testing.assert_array_equal(array, np.array(values, dtype=float))
    assert finite_array(np.zeros((0, 3)), 'points', (None, 3)).shape == (0, 3)


@pytest.mark.parametrize('value, shape, message', [
    ([1.0, 2.0], (3,), r'q must have shape \(3,\), got \(2,\)'),
    ([[1.0, 2.0, 3.0]], (3,), r'q must have shape \(3,\), got \(1, 3\)'),
    ([1.0, np.nan, 0.0], (3,), 'q must be finite'),
    ([1.0, np.inf, 0.0], (3,), 'q must be finite'),
    (['a', 'b', 'c'], (3,), r'q must be a numeric array of shape \(3,\)'),
    (np.zeros((2, 4)), (None, 3), r'q must have shape \(N, 3\), got \(2, 4\)'),
])
def test_finite_array_names_what_is_wrong(value, shape, message):
    with pytest.raises(ValueError, match=message):
        finite_array(value, 'q', shape)


def test_allow_inf_takes_plus_infinity_only():
    array = finite_array([0.1, np.inf], 'clearance', (2,), allow_inf=True)
    assert array[1] == np.inf
    for bad in ([0.1, -np.inf], [0.1, np.nan]):
        with pytest.raises(ValueError, match='NaN or -inf'):
            finite_array(bad, 'clearance', (2,), allow_inf=True)


def test_copy_gives_a_writable_c_contiguous_array_independent_of_the_input():
    source = np.arange(14.0).reshape(2, 7)[:, ::2]     # a strided view
    assert not source.flags.c_contiguous
    copied = finite_array(source, 'x', (2, 4), copy=True)
    assert copied.flags.c_contiguous and copied.flags.writeable
    copied[0, 0] = -1.0
    assert source[0, 0] == 0.0
    same = np.zeros(3)
    assert finite_array(same, 'x', (3,)) is same           # no copy unless asked


def test_positive_and_nonnegative():
    assert positive(0.5, 'r') == 0.5 and positive(np.float64(2), 'r') == 2.0
    assert nonnegative(0, 'margin') == 0.0 and nonnegative(np.array(0.25), 'margin') == 0.25
    with pytest.raises(ValueError, match='r must be > 0, got 0.0'):
        positive(0.0, 'r')
    with pytest.raises(ValueError, match='margin must be >= 0'):
        nonnegative(-1e-9, 'margin')
    with pytest.raises(ValueError, match='must be finite'):
        positive(np.nan, 'r')
    with pytest.raises(ValueError, match=r'must have shape \(\)'):
        positive([1.0, 2.0], 'r')
