"""Zhang-Suen thinning (METHOD.md section 3): bit-identical to the definition, and fast.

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
from numba import njit

__all__ = ['zhang_suen']

# Neighbour bit k (0..7) holds p2..p9 of METHOD.md's window, clockwise from north:
#     p9 p2 p3        bit 7  bit 0  bit 1
#     p8 p1 p4   ->   bit 6   --    bit 2
#     p7 p6 p5        bit 5  bit 4  bit 3


def _deletion_tables():
    """Tabulate the deletion rule of both sub-iterations for every neighbourhood.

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


@njit(cache=True, inline='always')
def _neighbour_code(img, i, w):
    """Pack the 8 neighbours of flat index ``i`` (uint64) of a 0/1 image of row length ``w``."""
    one = np.uint64(1)
    return (img[i - w] | (img[i - w + one] << 1) | (img[i + one] << 2)
            | (img[i + w + one] << 3) | (img[i + w] << 4) | (img[i + w - one] << 5)
            | (img[i - one] << 6) | (img[i - w - one] << 7))


@njit(cache=True)
def _foreground_bounds(fg):
    """Bounding box (r0, r1, c0, c1), inclusive, of the non-zero pixels of (H, W) ``fg``.

    r1 < 0 when there are none.
    """
    h, w = fg.shape
    r0, r1 = h, -1
    for r in range(h):
        row = fg[r]
        acc = np.uint8(0)
        for c in range(w):          # branch-free OR: vectorised by LLVM
            acc |= row[c]
        if acc != 0:
            if r0 == h:
                r0 = r
            r1 = r
    if r1 < 0:
        return 0, -1, 0, -1
    cols = np.zeros(w, dtype=np.uint8)
    for r in range(r0, r1 + 1):
        row = fg[r]
        for c in range(w):
            cols[c] |= row[c]
    c0 = 0
    while cols[c0] == 0:
        c0 += 1
    c1 = w - 1
    while cols[c1] == 0:
        c1 -= 1
    return r0, r1, c0, c1


@njit(cache=True)
def _zhang_suen_kernel(fg, tables):
    """Zhang-Suen thinning of a C-contiguous (H, W) uint8 image (non-zero = foreground).

    Returns the (H, W) skeleton as uint8 0/1. ``tables`` is ``_DELETION_TABLES``.
    """
    h, w = fg.shape
    out = np.zeros((h, w), dtype=np.uint8)
    r0, r1, c0, c1 = _foreground_bounds(fg)
    if r1 < 0:
        return out
    # Crop grown by one pixel, clipped to the image (see the module docstring).
    top, bottom = max(r0 - 1, 0), min(r1 + 1, h - 1)
    left, right = max(c0 - 1, 0), min(c1 + 1, w - 1)
    ch, cw = bottom - top + 1, right - left + 1
    img = np.empty(ch * cw, dtype=np.uint8)
    for r in range(ch):             # row slices keep these loops vectorised
        src = fg[top + r, left:left + cw]
        dst = img[r * cw:(r + 1) * cw]
        for c in range(cw):
            dst[c] = src[c] != 0

    if ch >= 3 and cw >= 3:
        _thin_crop(img, ch, cw, tables)

    for r in range(ch):
        src = img[r * cw:(r + 1) * cw]
        dst = out[top + r, left:left + cw]
        for c in range(cw):
            dst[c] = src[c]
    return out


@njit(cache=True)
def _thin_crop(img, ch, cw, tables):
    """Thin, in place, a flat (ch * cw) 0/1 uint8 image whose outer ring is kept (ch, cw >= 3).

    The inner loops are branch-free (a conditional append writes unconditionally and advances
    the length by the condition): the verdicts are data-dependent, and mispredicted branches
    would cost more than the work.
    """
    n = ch * cw
    w = np.uint64(cw)
    # verdict[code] bit t: deletable by sub-iteration type t.
    verdict = tables[0] | (tables[1] << 1)
    # Offsets of the 8 neighbours (two's complement in uint64), and for each the mask that
    # clears, in that neighbour's code, the bit pointing back at the centre (the neighbour
    # north of i has i as its p6).
    offsets = np.array([-cw, -cw + 1, 1, cw + 1, cw, cw - 1, -1, -cw - 1],
                       dtype=np.int64).view(np.uint64)
    forget = np.array([~(1 << 4), ~(1 << 5), ~(1 << 6), ~(1 << 7),
                       ~(1 << 0), ~(1 << 1), ~(1 << 2), ~(1 << 3)], dtype=np.uint8)
    # codes[i]: neighbour byte of foreground pixel i, kept up to date as pixels are deleted
    # (undefined for background pixels, whose verdict is masked by img).
    # queued[i] bit t: i is on type t's list. The outer ring is marked as on both lists, so
    # it is never put on one, i.e. never deleted.
    codes = np.empty(n, dtype=np.uint8)
    queued = np.zeros(n, dtype=np.uint8)
    queued[:cw] = 3
    queued[n - cw:] = 3
    for r in range(ch):
        queued[r * cw] = 3
        queued[r * cw + cw - 1] = 3
    list0 = np.empty(n, dtype=np.uint64)
    list1 = np.empty(n, dtype=np.uint64)
    deleted = np.empty(n, dtype=np.uint64)
    len0 = np.uint64(0)
    len1 = np.uint64(0)
    n_deleted = np.uint64(0)

    # The first sub-iteration (type 0) is decided directly on the initial image; type 1's
    # list starts with the pixels deletable by type 1 in that image.
    for r in range(1, ch - 1):
        row = img[r * cw:(r + 1) * cw]
        base = np.uint64(r * cw)
        for c in range(1, cw - 1):
            if row[c] == 0:         # long background runs: a well-predicted branch
                continue
            i = base + np.uint64(c)
            code = _neighbour_code(img, i, w)
            codes[i] = code
            v = verdict[code]
            deleted[n_deleted] = i
            n_deleted += np.uint64(v & 1)
            list1[len1] = i
            len1 += np.uint64(v >> 1)
            queued[i] = v & 2
    t = 0
    while True:
        # Apply the deletions decided by sub-iteration t, then re-judge their neighbours,
        # the only pixels whose verdict can have changed. A neighbour already listed for a
        # type stays listed: it is judged again, on the image of the time, when that type runs.
        for k in range(n_deleted):
            img[deleted[k]] = 0
        for k in range(n_deleted):
            i = deleted[k]
            for d in range(8):
                j = i + offsets[d]
                code = codes[j] & forget[d]
                codes[j] = code
                q = queued[j]
                add = verdict[code] & ~q & (img[j] * np.uint8(3))
                list0[len0] = j
                len0 += np.uint64(add & 1)
                list1[len1] = j
                len1 += np.uint64(add >> 1)
                queued[j] = q | add
        if len0 == 0 and len1 == 0:
            break
        # Sub-iteration of the other type: decide every listed pixel on the current image
        # (all decisions before any deletion: the parallel semantics).
        t = 1 - t
        n_deleted = np.uint64(0)
        if t == 0:
            for k in range(len0):
                i = list0[k]
                queued[i] &= np.uint8(2)
                deleted[n_deleted] = i
                n_deleted += np.uint64(verdict[codes[i]] & img[i] & np.uint8(1))
            len0 = np.uint64(0)
        else:
            for k in range(len1):
                i = list1[k]
                queued[i] &= np.uint8(1)
                deleted[n_deleted] = i
                n_deleted += np.uint64((verdict[codes[i]] >> 1) & img[i])
            len1 = np.uint64(0)


def zhang_suen(mask):
    """Thin a binary mask to its Zhang-Suen skeleton (METHOD.md section 3).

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
