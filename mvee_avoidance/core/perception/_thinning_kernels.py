"""
numba kernels of :mod:`mvee_avoidance.core.perception.thinning`; inputs are trusted.

The wrappers, their input checks, the algorithms' descriptions and the plain-numpy references
are in that module.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline='always')
def _neighbour_code(img, i, w):
    """Pack the 8 neighbours of flat index ``i`` (uint64) of a 0/1 image of row length ``w``."""
    one = np.uint64(1)
    return (img[i - w] | (img[i - w + one] << 1) | (img[i + one] << 2)
            | (img[i + w + one] << 3) | (img[i + w] << 4) | (img[i + w - one] << 5)
            | (img[i - one] << 6) | (img[i - w - one] << 7))


@njit(cache=True)
def _foreground_bounds(fg):
    """
    Bounding box (r0, r1, c0, c1), inclusive, of the non-zero pixels of (H, W) ``fg``.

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
    """
    Zhang-Suen thinning of a C-contiguous (H, W) uint8 image (non-zero = foreground).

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


@njit(cache=True, inline='always')
def _requeue(j, forget, codes, queued, verdict, img, list0, list1, len0, len1):
    """
    Forget a deleted neighbour in pixel j's code; list j for each type that now deletes it.

    Returns the new list lengths (the appends are unconditional writes, see _thin_crop).
    """
    code = codes[j] & forget
    codes[j] = code
    q = queued[j]
    add = verdict[code] & ~q & (img[j] * np.uint8(3))
    list0[len0] = j
    list1[len1] = j
    queued[j] = q | add
    return len0 + np.uint64(add & 1), len1 + np.uint64(add >> 1)


@njit(cache=True)
def _thin_crop(img, ch, cw, tables):
    """
    Thin, in place, a flat (ch * cw) 0/1 uint8 image whose outer ring is kept (ch, cw >= 3).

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
    o0, o1, o2, o3 = offsets[0], offsets[1], offsets[2], offsets[3]
    o4, o5, o6, o7 = offsets[4], offsets[5], offsets[6], offsets[7]
    f0, f1, f2, f3 = forget[0], forget[1], forget[2], forget[3]
    f4, f5, f6, f7 = forget[4], forget[5], forget[6], forget[7]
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
        # (unrolled over the 8 neighbours, offsets and masks in registers: about 6% faster)
        for k in range(n_deleted):
            i = deleted[k]
            len0, len1 = _requeue(i + o0, f0, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o1, f1, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o2, f2, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o3, f3, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o4, f4, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o5, f5, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o6, f6, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
            len0, len1 = _requeue(i + o7, f7, codes, queued, verdict, img, list0, list1,
                                  len0, len1)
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
