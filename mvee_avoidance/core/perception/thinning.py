"""
Zhang-Suen thinning (METHOD.md section 3): bit-identical to the definition, and fast.

The definition is a sequence of parallel sub-iterations over the whole image. This module
computes exactly the same sequence, but does far less work per sub-iteration:

* The image is cropped to the bounding box of its foreground, grown by one pixel where the
  image allows. Every pixel on the crop's outer ring is then either background or on the
  image's own outer ring, which the definition never deletes, so the crop changes nothing.
* A pixel's fate in a sub-iteration depends only on its 8 neighbours, packed into one byte
  and looked up in a 256-entry table per sub-iteration type (conditions (a)-(d), resp.
  (a), (b), (c'), (d')).
* Only pixels that can be deleted are looked at: each sub-iteration type t keeps a work
  list, with the invariant that a foreground pixel not on type t's list is not deletable by
  type t in the current image. The lists start from one scan of the image; after that a
  pixel's verdict can only change when a neighbour is deleted, so only the neighbours of
  deleted pixels are judged again (their neighbour bytes are updated in place) and join the
  list of each type that would delete them. A listed pixel is judged once more, on the image
  of the time, when its type runs.
* All decisions of a sub-iteration are taken on the image as it was at its start and only
  then applied, which keeps the parallel semantics.
* It stops when both lists are empty: the image is then a fixed point of both sub-iterations,
  which is where the definition's "repeat until an iteration deletes nothing" stops too.
"""
import numpy as np
from mvee_avoidance.core.perception._thinning_kernels import (_zhang_suen_kernel)

__all__ = ['zhang_suen']

# Neighbour bit k (0..7) holds p2..p9 of METHOD.md's window, clockwise from north:
#     p9 p2 p3        bit 7  bit 0  bit 1
#     p8 p1 p4   ->   bit 6   --    bit 2
#     p7 p6 p5        bit 5  bit 4  bit 3


def _deletion_tables():
    """
    Tabulate the deletion rule of both sub-iterations for every neighbourhood.

    Returns
    -------
    tables : (2, 256) uint8 array
        ``tables[t, code]`` is 1 when a foreground pixel whose neighbours p2..p9 are the bits
        0..7 of ``code`` is deleted by sub-iteration ``t + 1``, else 0.

    """
    tables = np.zeros((2, 256), dtype=np.uint8)
    for code in range(256):
        p2, p3, p4, p5, p6, p7, p8, p9 = ((code >> k) & 1 for k in range(8))
        ring = (p2, p3, p4, p5, p6, p7, p8, p9, p2)
        b = p2 + p3 + p4 + p5 + p6 + p7 + p8 + p9
        a = sum(1 for k in range(8) if ring[k] == 0 and ring[k + 1] == 1)
        common = 2 <= b <= 6 and a == 1
        tables[0, code] = common and p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
        tables[1, code] = common and p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return tables


_DELETION_TABLES = _deletion_tables()


# Index arithmetic in the kernels is done in uint64: numba adds a negative-index wraparound
# test to every access with a signed index, which costs about 2x in these loops. Mixing
# uint64 with a signed integer would promote to float64, hence the explicit np.uint64().


def zhang_suen(mask):
    """
    Thin a binary mask to its Zhang-Suen skeleton (METHOD.md section 3).

    Bit-identical to the definition: two parallel sub-iterations per iteration, deletion by
    conditions (a)-(d) resp. (a), (b), (c'), (d'), repeated until an iteration deletes
    nothing; pixels in the outermost image rows and columns are never deleted.

    Parameters
    ----------
    mask : (H, W) array_like of bool, integer or float
        Non-zero pixels are foreground. H, W >= 1. Not modified.

    Returns
    -------
    skeleton : (H, W) ndarray of bool
        The thinned foreground; a subset of ``mask != 0``.

    Raises
    ------
    ValueError
        If ``mask`` is not 2-D, is empty, has a non-numeric dtype, or contains NaN.

    Notes
    -----
    The first call in a fresh environment compiles the kernel with numba (a few seconds);
    the result is cached on disk (``cache=True``), so later processes only load it.

    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f'mask must be 2-D, got {mask.ndim}-D with shape {mask.shape}')
    if mask.size == 0:
        raise ValueError(f'mask must not be empty, got shape {mask.shape}')
    kind = mask.dtype.kind
    if kind in 'bu' and mask.dtype.itemsize == 1:
        fg = np.ascontiguousarray(mask).view(np.uint8)     # no copy for the usual masks
    elif kind in 'iuf':
        if kind == 'f' and np.isnan(mask).any():
            raise ValueError('mask contains NaN')
        fg = np.ascontiguousarray(mask != 0).view(np.uint8)
    else:
        raise ValueError(f'mask must be a bool, integer or float array, got dtype {mask.dtype}')
    return _zhang_suen_kernel(fg, _DELETION_TABLES).view(np.bool_)
