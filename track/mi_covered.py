"""Whole-image MI from the pixels each particle covers: the rest of its view is the background.

A particle's synthesised view differs from the mean background only where its surface falls
(a few thousand pixels of a view's 80,000 at 328x245), so the joint histogram of a whole view is
the bare background's, made once per frame and view (``full_image``), with the covered pixels'
background samples taken out and their synthesised ones put in (``mutual_information_covered``):
the cost follows the body, not the image. The same binned Parzen estimate as
``track.mi.mutual_information`` on every pixel (its reference, tested against it).
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from recon.arrays import checked

from .mi import Grid, _add_sample, _kernels, _observed_cells, _shared_histograms, _smoothed_mi, _spread


class FullImage(NamedTuple):
    """One view's observed image and mean background prepared once for whole-image MI
    (``full_image``): each pixel's observed cell ``cell, frac (K, 3)`` and background cell on the
    synthesised grid ``bg_cell, bg_frac (K, 3)``, and the histogram of the view drawn as the bare
    background ``base (3, G0, G1)``, its rows ``base_rows (3, G0)``; ``valid (K,)`` bool: the view's
    own pixels when it is padded (``track.padding``: the others are in no histogram), else None."""
    cell: np.ndarray
    frac: np.ndarray
    bg_cell: np.ndarray
    bg_frac: np.ndarray
    base: np.ndarray
    base_rows: np.ndarray
    valid: np.ndarray | None = None


def full_image(observed_lab: np.ndarray, background_lab: np.ndarray, *, grid_obs: Grid, grid_syn: Grid,
               valid: np.ndarray | None = None) -> FullImage:
    """``FullImage`` of a view's observed ``(K, 3)`` and background ``(K, 3)`` CIELab (all its pixels,
    or those ``valid (K,)`` marks: a padded view's own)."""
    dims: dict = {}
    o = checked("observed", observed_lab, ("K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    bg = checked("background", background_lab, ("K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    K = len(o)
    cell, frac = np.empty((K, 3), np.int64), np.empty((K, 3))
    bg_cell, bg_frac = np.empty((K, 3), np.int64), np.empty((K, 3))
    _observed_cells(o, grid_obs.lo, grid_obs.h, grid_obs.n, cell, frac)
    _observed_cells(bg, grid_syn.lo, grid_syn.h, grid_syn.n, bg_cell, bg_frac)
    G0, G1 = int(grid_obs.n.max()), int(grid_syn.n.max())
    base, base_rows = np.zeros((3, G0, G1)), np.zeros((3, G0), np.bool_)
    own = np.ones(K, np.bool_) if valid is None else checked("valid", valid, (K,), dtype=np.bool_, contiguous=True)
    _shared_histograms(cell, frac, bg[None], own, grid_syn.lo, grid_syn.h, grid_syn.n,
                       np.empty(K, np.int64), base, base_rows)
    return FullImage(cell, frac, bg_cell, bg_frac, base, base_rows, None if valid is None else own)


def mutual_information_covered(full: FullImage, count: np.ndarray, start: np.ndarray, pixel: np.ndarray,
                               lab: np.ndarray, *, sigma_lab, grid_obs: Grid, grid_syn: Grid) -> np.ndarray:
    """``mutual_information`` over every pixel of a view (``full``) for ``P`` particles whose
    synthesised view is the background except at their covered pixels: particle ``p`` covers
    ``pixel[start[p]:start[p] + count[p]]`` (flat indices, distinct) with CIELab ``lab`` there
    (``recon.raster_points.Covered``'s layout; each particle's pixels in increasing order, as the
    rasteriser lists them) -> ``(P, 3)``. The cost follows the covered
    pixels, not the image (the background's histogram is made once, in ``full``)."""
    count = np.ascontiguousarray(count, np.int64)
    start = np.ascontiguousarray(start, np.int64)
    pixel = np.ascontiguousarray(pixel, np.int64)
    lab = checked("lab", lab, (len(pixel), 3), dtype=np.float32, contiguous=True)
    if count.shape != start.shape or (len(count) and (np.any(count < 0) or np.any(start + count > len(pixel)))):
        raise ValueError("count and start must give each particle a range of the covered pixels")
    if len(pixel) and (pixel.min() < 0 or pixel.max() >= len(full.cell)):
        raise ValueError(f"covered pixels must index the view's {len(full.cell)} pixels")
    if full.valid is not None and not full.valid[pixel].all():
        raise ValueError("covered pixels must be the view's own, not its padding (track.padding.keep_covered)")
    if not np.isfinite(lab).all():
        raise ValueError("Lab values must be finite")
    for a, n in zip(start, count, strict=True):      # each particle's pixels once each (as the rasteriser lists them)
        if n > 1 and not np.all(np.diff(pixel[a:a + n]) > 0):
            raise ValueError("each particle's covered pixels must be distinct and in increasing order")
    sig = np.asarray(sigma_lab, float)
    if sig.shape != (3,) or np.any(sig <= 0):
        raise ValueError(f"sigma_lab must be 3 positive widths, got {sigma_lab}")
    k_o, R_o = _kernels(sig, grid_obs.h)
    k_s, R_s = _kernels(sig, grid_syn.h)
    out = np.zeros((len(count), 3))
    if len(count):
        _mi_covered_kernel(full.cell, full.frac, full.bg_cell, full.bg_frac, full.base, full.base_rows, count, start,
                           pixel, lab, grid_syn.lo, grid_syn.h, grid_obs.n, grid_syn.n, k_o, R_o, k_s, R_s, out)
    return out


@nb.njit(parallel=True, cache=True)
def _mi_covered_kernel(cell, frac, bg_cell, bg_frac, base, base_rows, count, start, pixel, lab, lo_s, h_s, n_o, n_s,
                       k_o, R_o, k_s, R_s, out):
    """``_mi_kernel`` for whole images whose synthesised side is the background except at each
    particle's covered pixels (``pixel[start[p]:start[p] + count[p]]``, colours ``lab`` there):
    each particle's histogram is the background's ``base`` with those pixels' background samples
    taken out and their synthesised ones put in."""
    P = count.shape[0]
    G0, G1 = n_o.max(), n_s.max()
    Co, Cs = (k_o.shape[1] - 1) // 2, (k_s.shape[1] - 1) // 2
    for p in nb.prange(P):
        hst = np.zeros((G0, G1))
        tmp = np.zeros((G0, G1))
        rows = np.zeros(G0, np.bool_)
        pa = np.zeros(G0)
        pb = np.zeros(G1)
        for ch in range(3):
            a, b = n_o[ch], n_s[ch]
            hst[:a, :b] = base[ch, :a, :b]
            rows[:a] = base_rows[ch, :a]      # every observed pixel is in the base: no new rows
            for q in range(start[p], start[p] + count[p]):
                k = pixel[q]
                i, fi = cell[k, ch], frac[k, ch]
                j, fj = bg_cell[k, ch], bg_frac[k, ch]
                hst[i, j] -= (1.0 - fi) * (1.0 - fj)
                hst[i + 1, j] -= fi * (1.0 - fj)
                hst[i, j + 1] -= (1.0 - fi) * fj
                hst[i + 1, j + 1] -= fi * fj
                _add_sample(hst, i, fi, lab[q, ch], lo_s[ch], h_s[ch], b)
            out[p, ch] = _smoothed_mi(hst, tmp, rows, pa, pb, a, b, k_o[ch], R_o[ch], Co, k_s[ch], R_s[ch], Cs)


@nb.njit(cache=True)
def _swap(hst, i, fi, j, fj, sign):
    """Add (``sign`` 1) or take out (-1) one sample: observed cell ``i`` + ``fi``, synthesised ``j`` + ``fj``."""
    hst[i, j] += sign * (1.0 - fi) * (1.0 - fj)
    hst[i + 1, j] += sign * fi * (1.0 - fj)
    hst[i, j + 1] += sign * (1.0 - fi) * fj
    hst[i + 1, j + 1] += sign * fi * fj


@nb.njit(cache=True)
def _base_histogram(cell, frac, bg_cell, bg_frac, base, pixel, lab, lo_s, h_s, n_s, out):
    """``base`` (the bare background's histogram) with the base pose's covered ``pixel`` swapped to ``lab``."""
    out[:] = base
    for ch in range(3):
        for q in range(pixel.shape[0]):
            k = pixel[q]
            _swap(out[ch], cell[k, ch], frac[k, ch], bg_cell[k, ch], bg_frac[k, ch], -1.0)
            j, fj = _spread(lab[q, ch], lo_s[ch], h_s[ch], n_s[ch])
            _swap(out[ch], cell[k, ch], frac[k, ch], j, fj, 1.0)


@nb.njit(parallel=True, cache=True)
def _mi_changes_kernel(cell, frac, bg_cell, bg_frac, hist, rows0, base_hit, base_lab, valid, count, start, pixel, hit,
                       lab, lo_s, h_s, n_o, n_s, k_o, R_o, k_s, R_s, out):
    P = count.shape[0]
    G0, G1 = n_o.max(), n_s.max()
    Co, Cs = (k_o.shape[1] - 1) // 2, (k_s.shape[1] - 1) // 2
    for p in nb.prange(P):
        hst, tmp = np.zeros((G0, G1)), np.zeros((G0, G1))
        rows, pa, pb = np.zeros(G0, np.bool_), np.zeros(G0), np.zeros(G1)
        for ch in range(3):
            a, b = n_o[ch], n_s[ch]
            hst[:a, :b] = hist[ch, :a, :b]
            rows[:a] = rows0[ch, :a]
            for q in range(start[p], start[p] + count[p]):
                k = pixel[q]
                if not valid[k]:
                    continue
                i, fi = cell[k, ch], frac[k, ch]
                if base_hit[k]:             # the base's sample out
                    j, fj = _spread(base_lab[k, ch], lo_s[ch], h_s[ch], b)
                else:
                    j, fj = bg_cell[k, ch], bg_frac[k, ch]
                _swap(hst, i, fi, j, fj, -1.0)
                if hit[q]:                  # the candidate's in
                    j, fj = _spread(lab[q, ch], lo_s[ch], h_s[ch], b)
                else:
                    j, fj = bg_cell[k, ch], bg_frac[k, ch]
                _swap(hst, i, fi, j, fj, 1.0)
            out[p, ch] = _smoothed_mi(hst, tmp, rows, pa, pb, a, b, k_o[ch], R_o[ch], Co, k_s[ch], R_s[ch], Cs)


class MovedBase(NamedTuple):
    """A base pose's view prepared once for ``mutual_information_moved`` (``moved_base``): the
    view (``full``), the base's joint histograms ``hist (3, G0, G1)``, where it covers ``hit (K,)``
    and with what CIELab ``lab (K, 3)``, and the view's own pixels ``valid (K,)``."""
    full: FullImage
    hist: np.ndarray
    hit: np.ndarray
    lab: np.ndarray
    valid: np.ndarray


def moved_base(full: FullImage, base_pixel: np.ndarray, base_lab: np.ndarray, *, grid_syn: Grid) -> MovedBase:
    """The ``MovedBase`` of a base pose that covers ``base_pixel (n,)`` (flat, distinct) of the view
    ``full`` with CIELab ``base_lab (n, 3)``; padding pixels (``full.valid`` False) are left out."""
    K = len(full.cell)
    base_pixel = np.ascontiguousarray(base_pixel, np.int64)
    if len(base_pixel) and (base_pixel.min() < 0 or base_pixel.max() >= K):
        raise ValueError(f"base pixels must index the view's {K} pixels")
    base_lab = checked("base_lab", base_lab, (len(base_pixel), 3), dtype=np.float32, contiguous=True)
    if not np.isfinite(base_lab).all():
        raise ValueError("Lab values must be finite")
    valid = np.ones(K, np.bool_) if full.valid is None else full.valid
    keep = valid[base_pixel]
    hist = np.empty_like(full.base)
    _base_histogram(full.cell, full.frac, full.bg_cell, full.bg_frac, full.base, base_pixel[keep], base_lab[keep],
                    grid_syn.lo, grid_syn.h, grid_syn.n, hist)
    hit, dense = np.zeros(K, np.bool_), np.zeros((K, 3), np.float32)
    hit[base_pixel[keep]], dense[base_pixel[keep]] = True, base_lab[keep]
    return MovedBase(full, hist, hit, dense, valid)


def mutual_information_moved(base: MovedBase, count: np.ndarray, start: np.ndarray, pixel: np.ndarray, hit: np.ndarray,
                             lab: np.ndarray, *, sigma_lab, grid_obs: Grid, grid_syn: Grid) -> np.ndarray:
    """``mutual_information_covered`` of ``P`` candidates given as changes to a base pose
    (``base``, from ``moved_base``, made once for any number of calls): candidate ``p`` differs at
    ``pixel[start[p]:start[p] + count[p]]`` (distinct), covered there where ``hit``, with CIELab
    ``lab`` (``recon.raster_moved.Changes``) -> ``(P, 3)``. Each candidate swaps only its changed
    pixels into the base's histograms (the same sums in another order: equal to
    ``mutual_information_covered`` of the candidates' covered lists to rounding). Padding pixels
    are left out."""
    full = base.full
    K = len(full.cell)
    pixel = np.ascontiguousarray(pixel, np.int64)
    count, start = np.ascontiguousarray(count, np.int64), np.ascontiguousarray(start, np.int64)
    if count.shape != start.shape or (len(count) and (np.any(count < 0) or np.any(start < 0)
                                                      or np.any(start + count > len(pixel)))):
        raise ValueError("count and start must give each candidate a range of the changed pixels")
    if len(pixel) and (pixel.min() < 0 or pixel.max() >= K):
        raise ValueError(f"changed pixels must index the view's {K} pixels")
    lab = checked("lab", lab, (len(pixel), 3), dtype=np.float32, contiguous=True)
    if not np.isfinite(lab).all():
        raise ValueError("Lab values must be finite")
    sig = np.asarray(sigma_lab, float)
    k_o, R_o = _kernels(sig, grid_obs.h)
    k_s, R_s = _kernels(sig, grid_syn.h)
    out = np.zeros((len(count), 3))
    if len(count):
        _mi_changes_kernel(full.cell, full.frac, full.bg_cell, full.bg_frac, base.hist, full.base_rows, base.hit,
                           base.lab, base.valid, count, start, pixel, np.ascontiguousarray(hit, np.bool_), lab,
                           grid_syn.lo, grid_syn.h, grid_obs.n, grid_syn.n, k_o, R_o, k_s, R_s, out)
    return out
