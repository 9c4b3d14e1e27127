"""
Tests of core.thinning against an independent, literal implementation of METHOD.md section 3.

The reference below is written straight from the definition: whole-image neighbour arrays,
B and A computed as defined, the conditions of each sub-iteration, marking on the image as it
was at the start of the sub-iteration, then deleting; outermost rows and columns untouched.
It works on a stack of images (..., H, W), so that every 4x4 image can be checked at once.

OpenCV contrib's ximgproc.thinning is not in the test environment (its package clashes with
opencv-python-headless); the comparison with it is in benchmarks/bench_thinning.py.
"""
import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest
from skimage import data, filters, measure

from mvee_avoidance.core.perception.thinning import zhang_suen

DEPTH_FOREGROUND_MM = (0, 2500)       # foreground of a real depth frame: 0 < depth < 2500 mm


def reference_zhang_suen(mask):
    """Zhang-Suen thinning exactly as METHOD.md section 3 words it, on (..., H, W) masks."""
    img = (np.asarray(mask) != 0).astype(np.int64)
    if img.shape[-1] < 3 or img.shape[-2] < 3:
        return img.astype(bool)               # every pixel is in an outermost row or column
    while True:
        deleted_any = False
        for sub_iteration in (1, 2):
            p1 = img[..., 1:-1, 1:-1]
            p2 = img[..., :-2, 1:-1]
            p3 = img[..., :-2, 2:]
            p4 = img[..., 1:-1, 2:]
            p5 = img[..., 2:, 2:]
            p6 = img[..., 2:, 1:-1]
            p7 = img[..., 2:, :-2]
            p8 = img[..., 1:-1, :-2]
            p9 = img[..., :-2, :-2]
            b = p2 + p3 + p4 + p5 + p6 + p7 + p8 + p9
            cycle = [p2, p3, p4, p5, p6, p7, p8, p9, p2]
            a = sum((cycle[k] == 0) & (cycle[k + 1] == 1) for k in range(8))
            if sub_iteration == 1:
                c = p2 * p4 * p6 == 0
                d = p4 * p6 * p8 == 0
            else:
                c = p2 * p4 * p8 == 0
                d = p2 * p6 * p8 == 0
            marked = (p1 == 1) & (2 <= b) & (b <= 6) & (a == 1) & c & d   # a new array
            p1[marked] = 0                                                # p1 is a view of img
            deleted_any |= bool(marked.any())
        if not deleted_any:
            return img.astype(bool)


# ---------------------------------------------------------------------------- shapes


def grid(h, w):
    """Row and column coordinates of pixel centres, (h, w) each."""
    return np.mgrid[0:h, 0:w].astype(float)


def bar(h, w, width, angle_deg, center=None):
    """Return a straight bar of the given width (px) through the image at an angle."""
    rows, cols = grid(h, w)
    cy, cx = ((h - 1) / 2, (w - 1) / 2) if center is None else center
    t = np.radians(angle_deg)
    across = -(cols - cx) * np.sin(t) + (rows - cy) * np.cos(t)
    along = (cols - cx) * np.cos(t) + (rows - cy) * np.sin(t)
    return (np.abs(across) <= width / 2) & (np.abs(along) <= 0.35 * min(h, w))


def disc(h, w, radius, center=None):
    rows, cols = grid(h, w)
    cy, cx = ((h - 1) / 2, (w - 1) / 2) if center is None else center
    return (rows - cy) ** 2 + (cols - cx) ** 2 <= radius ** 2


def ring(h, w, outer, thickness):
    return disc(h, w, outer) & ~disc(h, w, outer - thickness)


def letter(kind, size, thickness):
    """Return an L, T or X shape of ``thickness`` px in a (size, size) image with a margin."""
    m = np.zeros((size, size), dtype=bool)
    lo, hi = 3, size - 3
    mid = size // 2 - thickness // 2
    if kind == 'L':
        m[lo:hi, lo:lo + thickness] = True
        m[hi - thickness:hi, lo:hi] = True
    elif kind == 'T':
        m[lo:lo + thickness, lo:hi] = True
        m[lo:hi, mid:mid + thickness] = True
    elif kind == 'X':
        m = bar(size, size, thickness, 45) | bar(size, size, thickness, 135)
    return m


def noisy_blobs(h, w, seed, density=0.5, passes=2):
    """Seeded random blobs: noise smoothed by a 3x3 box filter, thresholded."""
    rng = np.random.default_rng(seed)
    field = rng.random((h, w))
    for _ in range(passes):
        padded = np.pad(field, 1, mode='edge')
        field = sum(padded[r:r + h, c:c + w] for r in range(3) for c in range(3)) / 9
    return field > np.quantile(field, 1 - density)


SIMPLE_SHAPES = {                       # shapes whose 8-connected component count thinning keeps
    **{f'bar w{w} {a}deg': bar(48, 56, w, a) for w in (1, 3, 4, 6, 9) for a in range(0, 180, 15)},
    **{f'disc r{r}': disc(45, 45, r) for r in (3, 5, 8, 13, 20)},
    **{f'ring {o}/{t}': ring(49, 49, o, t) for o, t in ((10, 3), (16, 5), (22, 8))},
    **{f'{k} t{t}': letter(k, 40, t) for k in 'LTX' for t in (1, 3, 5, 8)},
    'two discs': disc(40, 60, 8, (20, 15)) | disc(40, 60, 10, (20, 44)),
}

OTHER_SHAPES = {
    **{f'bar w2 {a}deg': bar(48, 56, 2, a) for a in range(0, 180, 15)},   # 2 px: may vanish
    **{f'blobs {s} d{d}': noisy_blobs(60, 70, s, d) for s in range(4) for d in (0.3, 0.5, 0.7)},
    **{f'white noise {s}': np.random.default_rng(100 + s).random((40, 50)) < 0.55
       for s in range(3)},
    'blobs 480x640': noisy_blobs(480, 640, 7, 0.45, passes=3),
    'empty': np.zeros((20, 30), dtype=bool),
    'full': np.ones((20, 30), dtype=bool),
    'single pixel inside': np.pad(np.ones((1, 1), bool), ((7, 4), (3, 9))),
    'single pixel on edge': np.pad(np.ones((1, 1), bool), ((0, 6), (3, 4))),
    'single pixel in corner': np.pad(np.ones((1, 1), bool), ((0, 6), (0, 4))),
    'row 1x40': np.random.default_rng(1).random((1, 40)) < 0.6,
    'column 40x1': np.random.default_rng(2).random((40, 1)) < 0.6,
    '1x1 on': np.ones((1, 1), dtype=bool),
    'rows 2x40': np.ones((2, 40), dtype=bool),
    'rows 3x40': np.ones((3, 40), dtype=bool),
    'columns 40x3': np.ones((40, 3), dtype=bool),
    'disc through every border': disc(30, 34, 20),
    'discs on the four corners': (disc(30, 34, 9, (0, 0)) | disc(30, 34, 9, (0, 33))
                                  | disc(30, 34, 9, (29, 0)) | disc(30, 34, 9, (29, 33))),
    'frame on the border': np.pad(np.zeros((20, 24), bool), 1, constant_values=True),
    'thick frame': np.pad(np.zeros((14, 18), bool), 6, constant_values=True),
    'bar across the image': bar(30, 40, 7, 20) | (grid(30, 40)[0] > 12) & (grid(30, 40)[0] < 19),
}


def check_against_reference(mask):
    """Ours equals the reference, is a subset of the input and is idempotent."""
    ours = zhang_suen(mask)
    expected = reference_zhang_suen(mask)
    assert ours.dtype == np.bool_ and ours.shape == np.shape(mask)
    differ = np.argwhere(ours != expected)
    assert differ.size == 0, f'{len(differ)} pixels differ from the reference, first {differ[:5]}'
    assert not np.any(ours & (np.asarray(mask) == 0)), 'skeleton has pixels outside the mask'
    assert np.array_equal(zhang_suen(ours), ours), 'thinning the skeleton changed it'
    return ours


@pytest.mark.parametrize('name', sorted(SIMPLE_SHAPES))
def test_simple_shapes_match_reference_and_keep_connectivity(name):
    mask = SIMPLE_SHAPES[name]
    skeleton = check_against_reference(mask)
    assert skeleton.any()
    assert (measure.label(skeleton, connectivity=2).max()
            == measure.label(mask, connectivity=2).max())


@pytest.mark.parametrize('name', sorted(OTHER_SHAPES))
def test_other_shapes_match_reference(name):
    check_against_reference(OTHER_SHAPES[name])


def test_every_4x4_image_matches_reference():
    """All 65536 binary 4x4 images: every neighbourhood of the 2x2 interior, both borders."""
    bits = np.array(list(itertools.product((0, 1), repeat=16)), dtype=np.uint8)
    images = bits.reshape(-1, 4, 4)
    expected = reference_zhang_suen(images)
    ours = np.array([zhang_suen(img) for img in images])
    assert np.array_equal(ours, expected)


def test_random_small_images_match_reference():
    rng = np.random.default_rng(5)
    for shape in ((5, 5), (6, 7), (9, 8), (12, 16)):
        images = rng.random((3000,) + shape) < rng.uniform(0.2, 0.9, size=(3000, 1, 1))
        expected = reference_zhang_suen(images)
        ours = np.array([zhang_suen(img) for img in images])
        assert np.array_equal(ours, expected), f'mismatch for shape {shape}'


# ------------------------------------------------------------------------ real images


def test_horse():
    horse = ~data.horse()                    # the horse is black on white
    assert 0.2 < horse.mean() < 0.5
    check_against_reference(horse)


@pytest.mark.parametrize('image', ['camera', 'coins'])
@pytest.mark.parametrize('invert', [False, True])
def test_thresholded_photo(image, invert):
    photo = getattr(data, image)()
    mask = photo > filters.threshold_otsu(photo)
    check_against_reference(~mask if invert else mask)


#: Real sensor frames of people kept with the tests (README and licences there).
REAL_DEPTH = Path(__file__).resolve().parent / 'data' / 'real_depth'


def real_depth_frames():
    return sorted(REAL_DEPTH.glob('*/*.png'))


@pytest.mark.parametrize('path', real_depth_frames() or [None],
                         ids=lambda p: 'missing' if p is None else f'{p.parent.name}/{p.stem}')
def test_real_depth_frames(path):
    if path is None:
        pytest.fail(f'real depth frames not found: expected {REAL_DEPTH}/*/*.png')
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert depth is not None and depth.dtype == np.uint16 and depth.ndim == 2, path
    mask = (depth > DEPTH_FOREGROUND_MM[0]) & (depth < DEPTH_FOREGROUND_MM[1])
    assert mask.any()
    check_against_reference(mask)


# ------------------------------------------------------------------------ input handling


def test_dtypes_and_layouts_give_the_same_result():
    mask = noisy_blobs(50, 64, seed=11)
    expected = reference_zhang_suen(mask)
    rng = np.random.default_rng(12)
    values = rng.integers(1, 200, size=mask.shape)
    variants = {
        'bool': mask,
        'uint8 0/255': mask.astype(np.uint8) * 255,
        'int8 negative': np.where(mask, -3, 0).astype(np.int8),
        'int16 values': np.where(mask, values, 0).astype(np.int16),
        'int64 negative': np.where(mask, -values, 0),
        'uint16': np.where(mask, values, 0).astype(np.uint16),
        'float32 fractions': np.where(mask, 0.25, 0.0).astype(np.float32),
        'float64 with inf': np.where(mask, np.inf, 0.0),
        'fortran order': np.asfortranarray(mask),
        'strided view': np.repeat(np.repeat(mask, 2, axis=0), 3, axis=1)[::2, ::3],
        'transposed twice': mask.T.copy().T,
        'list of lists': mask.tolist(),
    }
    for name, variant in variants.items():
        before = np.array(variant, copy=True)
        result = zhang_suen(variant)
        assert result.dtype == np.bool_ and result.shape == mask.shape, name
        assert np.array_equal(result, expected), name
        assert np.array_equal(np.asarray(variant), before), f'{name}: input modified'


def test_result_is_a_new_array():
    mask = np.ones((8, 8), dtype=bool)
    result = zhang_suen(mask)
    result[:] = False
    assert mask.all()


@pytest.mark.parametrize('bad, match', [
    (np.ones(5, dtype=bool), '2-D'),
    (np.ones((3, 4, 5), dtype=bool), '2-D'),
    (np.array(True), '2-D'),
    (np.zeros((0, 5), dtype=bool), 'empty'),
    (np.zeros((5, 0), dtype=np.uint8), 'empty'),
    (np.array([[0.0, 1.0], [np.nan, 1.0]]), 'NaN'),
    (np.ones((4, 4), dtype=complex), 'dtype'),
    (np.array([['a', 'b'], ['c', 'd']]), 'dtype'),
    (np.ones((3, 3), dtype=object), 'dtype'),
])
def test_bad_input_raises(bad, match):
    with pytest.raises(ValueError, match=match):
        zhang_suen(bad)
