"""Binned Parzen mutual information between observed and synthesised CIELab pixels (numba), with the
exact Parzen estimate as its reference.

Per channel, the joint density of (observed, synthesised) values is a Parzen window estimate with
Gaussian kernels of fixed widths in Lab units, evaluated on a grid over each side's own range
(``make_grid``: two grid steps per kernel width, at most 40 cells): samples are spread onto the grid
by linear interpolation (``_spread``) and the grid smoothed by the kernel; MI is computed from the
entropies. ``mutual_information`` is the batched kernel (particles x pixels), with the observed cells
found once per call and the pixels every particle shares (the uncovered background) spread once
(``_shared_histograms``); ``mi_parzen_reference`` is the exact O(N^2) estimate it is tested against
(whole images from the pixels each particle covers: ``track.mi_covered``).
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from recon.arrays import checked


# --- binned Parzen mutual information -------------------------------------------------------
class Grid(NamedTuple):
    """A density grid per channel: ``lo (3,)``, step ``h (3,)`` and ``n (3,)`` points."""
    lo: np.ndarray
    h: np.ndarray
    n: np.ndarray


def make_grid(lo, hi, sigma, *, steps_per_sigma: float = 2.0, max_points: int = 40) -> Grid:
    """Grid over ``[lo, hi] (3,)`` per channel with ``steps_per_sigma`` points per kernel width
    ``sigma (3,)`` (fewer when that would exceed ``max_points``), plus 3 sigma either side."""
    lo, hi, sigma = (np.asarray(v, float) for v in (lo, hi, sigma))
    lo, hi = lo - 3 * sigma, hi + 3 * sigma
    h = np.maximum(sigma / steps_per_sigma, (hi - lo) / (max_points - 1))
    n = (np.floor((hi - lo) / h) + 2).astype(np.int64)
    return Grid(lo, h, n)


def _kernels(sigma: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian kernels per channel on the grid (3, 2R+1) and their radii (3,)."""
    s = np.asarray(sigma, float) / np.asarray(h, float)                  # sigma in grid steps
    R = np.maximum(1, np.ceil(3 * s)).astype(np.int64)
    k = np.zeros((3, 2 * R.max() + 1))
    for ch in range(3):
        x = np.arange(-R[ch], R[ch] + 1)
        g = np.exp(-0.5 * (x / s[ch]) ** 2)
        k[ch, R.max() - R[ch]:R.max() + R[ch] + 1] = g / g.sum()
    return k, R


@nb.njit(cache=True, inline="always")
def _spread(x, lo, h, n):
    """Grid cell ``i`` and the weight ``1 - f`` of cell ``i`` (cell ``i + 1`` gets ``f``)."""
    t = (x - lo) / h
    if t < 0.0:
        t = 0.0
    if t > n - 1.000001:
        t = n - 1.000001
    i = int(t)
    return i, t - i


@nb.njit(cache=True)
def _observed_cells(obs, lo, h, n, cell, frac):
    """Each observed value's grid cell and weight of the next cell (``_spread``), per channel:
    the same for every particle, so found once per call."""
    for k in range(obs.shape[0]):
        for ch in range(3):
            cell[k, ch], frac[k, ch] = _spread(obs[k, ch], lo[ch], h[ch], n[ch])


@nb.njit(cache=True, inline="always")
def _add_sample(hst, i, fi, x, lo, h, n):
    """Spread one (observed cell ``i`` + ``fi``, synthesised value ``x`` on a grid of ``n`` points
    from ``lo`` in steps ``h``) pair onto ``hst``."""
    j, fj = _spread(x, lo, h, n)
    hst[i, j] += (1.0 - fi) * (1.0 - fj)
    hst[i + 1, j] += fi * (1.0 - fj)
    hst[i, j + 1] += (1.0 - fi) * fj
    hst[i + 1, j + 1] += fi * fj


@nb.njit(cache=True)
def _same_for_all(syn, out):
    """``out (K,)``: whether every particle's synthesised value at each pixel is the first's."""
    P, K = syn.shape[0], syn.shape[1]
    for k in range(K):
        same = True
        for p in range(1, P):
            if syn[p, k, 0] != syn[0, k, 0] or syn[p, k, 1] != syn[0, k, 1] or syn[p, k, 2] != syn[0, k, 2]:
                same = False
                break
        out[k] = same


@nb.njit(cache=True)
def _shared_histograms(cell, frac, syn, shared, lo_s, h_s, n_s, varying, base, base_rows):
    """Pixels marked ``shared (K,)`` (the same value for every particle: the background where no
    particle covers it, most of a pixel set) spread once onto ``base (3, G0, G1)`` (rows used in
    ``base_rows``) with the first particle's value; the others listed in ``varying``, their count
    returned."""
    m = 0
    for k in range(syn.shape[1]):
        if not shared[k]:
            varying[m] = k
            m += 1
            continue
        for ch in range(3):
            i = cell[k, ch]
            _add_sample(base[ch], i, frac[k, ch], syn[0, k, ch], lo_s[ch], h_s[ch], n_s[ch])
            base_rows[ch, i] = True
            base_rows[ch, i + 1] = True
    return m


@nb.njit(cache=True, inline="always")
def _smoothed_mi(hst, tmp, rows, pa, pb, a, b, k_o, R_o, Co, k_s, R_s, Cs):
    """MI (nats) of one channel's joint histogram ``hst[:a, :b]`` (rows holding samples flagged in
    ``rows``): smoothed by the kernels along each axis (zero outside), then the entropies;
    ``tmp``, ``pa``, ``pb`` are scratch. ``hst`` is overwritten by the smoothed joint."""
    # along the observed axis, whole rows at a time (only rows that hold samples spread)
    tmp[:a, :b] = 0.0
    for i in range(a):
        if not rows[i]:
            continue
        for d in range(-R_o, R_o + 1):
            r = i + d
            if 0 <= r < a:
                w = k_o[Co + d]
                for j in range(b):
                    tmp[r, j] += w * hst[i, j]
    # along the synthesised axis, with the marginals and the total on the way
    pb[:b] = 0.0
    total = 0.0
    for i in range(a):
        hst[i, :b] = 0.0
        for d in range(-R_s, R_s + 1):
            w = k_s[Cs + d]
            for j in range(max(0, d), min(b, b + d)):
                hst[i, j] += w * tmp[i, j - d]
        row = 0.0
        for j in range(b):
            row += hst[i, j]
            pb[j] += hst[i, j]
        pa[i] = row
        total += row
    if total <= 0.0:
        return 0.0
    # MI = (sum v ln v - sum pa ln pa - sum pb ln pb) / T + ln T over the unnormalised joint
    eps = 1e-12 * total
    mi = 0.0
    for i in range(a):
        if pa[i] <= eps:
            continue
        for j in range(b):
            v = hst[i, j]
            if v > eps:
                mi += v * np.log(v)
        mi -= pa[i] * np.log(pa[i])
    for j in range(b):
        if pb[j] > eps:
            mi -= pb[j] * np.log(pb[j])
    return max(mi / total + np.log(total), 0.0)


@nb.njit(parallel=True, cache=True)
def _mi_kernel(cell, frac, syn, varying, base, base_rows, lo_s, h_s, n_o, n_s, k_o, R_o, k_s, R_s, out):
    """Observed cells ``cell, frac (K, 3)`` and synthesised ``syn (P, K, 3)`` Lab -> out (P, 3) MI
    in nats per channel (binned Parzen: linear spreading onto the grid, the grid smoothed by the
    kernels along each axis, zero outside), each particle's histogram the shared pixels' ``base``
    plus its own ``varying`` pixels."""
    P = syn.shape[0]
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
            rows[:a] = base_rows[ch, :a]
            for k in varying:
                i = cell[k, ch]
                _add_sample(hst, i, frac[k, ch], syn[p, k, ch], lo_s[ch], h_s[ch], b)
                rows[i] = True
                rows[i + 1] = True
            out[p, ch] = _smoothed_mi(hst, tmp, rows, pa, pb, a, b, k_o[ch], R_o[ch], Co, k_s[ch], R_s[ch], Cs)


def mutual_information(observed_lab: np.ndarray, synth_lab: np.ndarray, *, sigma_lab, grid_obs: Grid,
                       grid_syn: Grid, touched: np.ndarray | None = None) -> np.ndarray:
    """Parzen MI per channel (nats): observed ``(K, 3)`` and synthesised ``(P, K, 3)`` Lab -> ``(P, 3)``.

    ``sigma_lab (3,)`` kernel widths (Lab units); ``grid_*`` the density grids of each side
    (``make_grid``); values outside a grid count at its edge. ``touched (P, K)`` (optional): where
    each particle's surface covers the pixel; elsewhere its value must be the same for every
    particle (the background), which is then found without comparing the particles' values."""
    dims: dict = {}
    o = checked("observed", observed_lab, ("K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    s = checked("synthesised", synth_lab, ("P", "K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    if not (np.isfinite(o).all() and np.isfinite(s).all()):
        raise ValueError("Lab values must be finite")
    sig = np.asarray(sigma_lab, float)
    if sig.shape != (3,) or np.any(sig <= 0):
        raise ValueError(f"sigma_lab must be 3 positive widths, got {sigma_lab}")
    k_o, R_o = _kernels(sig, grid_obs.h)
    k_s, R_s = _kernels(sig, grid_syn.h)
    out = np.zeros((s.shape[0], 3))
    if o.shape[0] == 0 or s.shape[0] == 0:
        return out
    cell, frac = np.empty((len(o), 3), np.int64), np.empty((len(o), 3))
    _observed_cells(o, grid_obs.lo, grid_obs.h, grid_obs.n, cell, frac)
    G0, G1 = int(grid_obs.n.max()), int(grid_syn.n.max())
    base, base_rows, varying = np.zeros((3, G0, G1)), np.zeros((3, G0), np.bool_), np.empty(len(o), np.int64)
    if touched is None:                 # found by comparing the particles' values
        shared = np.empty(len(o), np.bool_)
        _same_for_all(s, shared)
    else:                               # the pixels no particle's surface covers
        shared = ~checked("touched", touched, ("P", "K"), dtype=np.bool_, sizes=dims).any(0)
    m = _shared_histograms(cell, frac, s, shared, grid_syn.lo, grid_syn.h, grid_syn.n, varying, base, base_rows)
    _mi_kernel(cell, frac, s, varying[:m], base, base_rows, grid_syn.lo, grid_syn.h, grid_obs.n, grid_syn.n,
               k_o, R_o, k_s, R_s, out)
    return out


def mi_parzen_reference(a: np.ndarray, b: np.ndarray, *, sigma_a: float, sigma_b: float | None = None,
                        grid: int = 160) -> float:
    """Exact Parzen-window MI (nats) of two 1-D samples ``(N,)``, Gaussian kernels of widths
    ``sigma_a``, ``sigma_b``, the densities integrated on a fine ``grid x grid`` lattice (slow; tests)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    sigma_b = sigma_a if sigma_b is None else sigma_b
    ga = np.linspace(a.min() - 4 * sigma_a, a.max() + 4 * sigma_a, grid)
    gb = np.linspace(b.min() - 4 * sigma_b, b.max() + 4 * sigma_b, grid)
    ka = np.exp(-0.5 * ((ga[:, None] - a[None]) / sigma_a) ** 2)     # (G, N)
    kb = np.exp(-0.5 * ((gb[:, None] - b[None]) / sigma_b) ** 2)
    joint = ka @ kb.T                                               # sum_i k(a - a_i) k(b - b_i)
    joint /= joint.sum()
    pa, pb = joint.sum(1), joint.sum(0)
    nz = joint > 1e-15
    return float((joint[nz] * np.log(joint[nz] / np.outer(pa, pb)[nz])).sum())
