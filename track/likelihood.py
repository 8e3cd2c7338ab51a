"""Likelihoods: the energy of each particle given one frame, behind one interface.

Each likelihood has ``set_frame(observed (C, H, W, 3) RGB, backgrounds)`` and
``view_energy(c, syn_lab (P, K, 3), syn_mask (P, K), pixels (K,))`` -> (P,) energies of view ``c``,
lower is better, where ``pixels`` are the flat indices evaluated (all of them, or gradual
sampling's choice) and ``syn_*`` the synthesised CIELab colours and silhouette there.

* ``MutualInformation`` — the paper's eq. (3): per CIELab channel, the mutual information between
  observed and synthesised pixels, densities by a Parzen window. The kernel density is computed
  as a joint histogram smoothed by a Gaussian (binned Parzen estimation; ``mi_parzen_reference``
  is the exact Parzen estimate it is tested against). Energy = mean over views of
  1 / (kL I_L + ka I_a + kb I_b).
* ``SilhouetteOverlap`` — the HumanEva baseline's two-way silhouette energy: observed silhouette by
  background subtraction, energy per view 0.5 (|S_o \\ S_m| / |S_o| + |S_m \\ S_o| / |S_m|).

``make_likelihood(name, ...)`` builds one by name; an unknown name is a ValueError.
"""
from __future__ import annotations


import cv2
import numpy as np

# CIELab ranges of OpenCV's float conversion: L 0..100, a and b about -127..127
_LAB_LO = np.array([0.0, -110.0, -110.0])
_LAB_HI = np.array([100.0, 110.0, 110.0])


def to_lab(rgb: np.ndarray) -> np.ndarray:
    """RGB 0..255 (..., 3) -> CIELab (..., 3) float32."""
    a = np.asarray(rgb, np.float32)
    shp = a.shape
    return cv2.cvtColor((a.reshape(-1, 1, 3) / 255.0).astype(np.float32), cv2.COLOR_RGB2Lab).reshape(shp)


_LUT_SIZE = 4096


def quantise(lab: np.ndarray, bins: int, edges: np.ndarray | None = None) -> np.ndarray:
    """Bin indices (..., 3): uniform bins over the Lab range, or ``edges`` (3, bins + 1) per channel
    (looked up through a fine table of the Lab range, ~0.03 units a step: no search per value)."""
    lab = np.asarray(lab)
    fine = np.clip(((lab - _LAB_LO) / (_LAB_HI - _LAB_LO) * _LUT_SIZE).astype(np.int32), 0, _LUT_SIZE - 1)
    if edges is None:
        return (fine * bins // _LUT_SIZE).astype(np.int32)
    lut = bin_table(edges, bins)
    return np.take_along_axis(lut, fine.reshape(-1, 3).T, axis=1).T.reshape(lab.shape)


def bin_table(edges: np.ndarray, bins: int) -> np.ndarray:
    """(3, _LUT_SIZE) bin of each fine step of the Lab range, for ``edges`` (3, bins + 1)."""
    key = (edges.tobytes(), bins)
    hit = _lut_cache.get(key)
    if hit is None:
        centres = _LAB_LO[:, None] + (np.arange(_LUT_SIZE)[None] + 0.5) / _LUT_SIZE * (_LAB_HI - _LAB_LO)[:, None]
        hit = np.stack([np.clip(np.searchsorted(edges[ch], centres[ch], side="right") - 1, 0, bins - 1)
                        for ch in range(3)]).astype(np.int32)
        if len(_lut_cache) > 256:
            _lut_cache.clear()
        _lut_cache[key] = hit
    return hit


_lut_cache: dict = {}


def equal_count_edges(lab: np.ndarray, bins: int) -> np.ndarray:
    """(3, bins + 1) edges holding equal numbers of the samples ``lab`` (N, 3) per bin.

    Binning by rank makes the estimate invariant to any increasing change of the values (a gain,
    an offset, a tone curve), as mutual information itself is."""
    q = np.linspace(0, 1, bins + 1)
    e = np.quantile(np.asarray(lab, np.float64), q, axis=0).T.copy()
    e[:, 0], e[:, -1] = -np.inf, np.inf
    return e


_mi_kernel = None


def _kernel():
    global _mi_kernel
    if _mi_kernel is not None:
        return _mi_kernel
    import numba as nb

    @nb.njit(cache=True)
    def smooth_axis(src, dst, kernel, axis):
        """dst = src convolved with ``kernel`` along ``axis`` (0 or 1), zero outside."""
        n = src.shape[0]
        R = kernel.shape[0] // 2
        dst[:, :] = 0.0
        for i in range(n):
            for j in range(n):
                v = src[i, j]
                if v == 0.0:
                    continue
                for d in range(-R, R + 1):
                    if axis == 0:
                        if 0 <= i + d < n:
                            dst[i + d, j] += v * kernel[d + R]
                    elif 0 <= j + d < n:
                        dst[i, j + d] += v * kernel[d + R]

    @nb.njit(parallel=True, cache=True)
    def mi_batch(qo, qs, bins, kernel, out):
        """qo (K, 3) observed bins, qs (P, K, 3) synthesised bins -> out (P, 3) MI in nats."""
        P, K = qs.shape[0], qs.shape[1]
        for p in nb.prange(P):
            h = np.zeros((bins, bins))
            t = np.zeros((bins, bins))
            for ch in range(3):
                h[:, :] = 0.0
                for k in range(K):
                    h[qo[k, ch], qs[p, k, ch]] += 1.0
                # separable Gaussian smoothing of the joint histogram = binned Parzen window
                smooth_axis(h, t, kernel, 0)
                smooth_axis(t, h, kernel, 1)
                total = h.sum()
                if total <= 0:
                    out[p, ch] = 0.0
                    continue
                pa = h.sum(axis=1) / total
                pb = h.sum(axis=0) / total
                mi = 0.0
                for i in range(bins):
                    if pa[i] <= 0:
                        continue
                    for j in range(bins):
                        pij = h[i, j] / total
                        if pij > 1e-12 and pb[j] > 0:
                            mi += pij * np.log(pij / (pa[i] * pb[j]))
                out[p, ch] = mi

    _mi_kernel = mi_batch
    return mi_batch


def mutual_information(observed_lab: np.ndarray, synth_lab: np.ndarray, *, bins: int = 32,
                       sigma_bins: float = 1.0, edges_obs=None, edges_syn=None) -> np.ndarray:
    """MI per channel: observed (K, 3) Lab, synthesised (P, K, 3) Lab -> (P, 3) nats.

    ``edges_*`` (3, bins + 1) give each side's bins (default uniform over the Lab range)."""
    qo = quantise(np.asarray(observed_lab), bins, edges_obs)
    qs = quantise(np.asarray(synth_lab), bins, edges_syn)
    R = max(1, int(np.ceil(3 * sigma_bins)))
    x = np.arange(-R, R + 1)
    kernel = np.exp(-0.5 * (x / sigma_bins) ** 2)
    kernel /= kernel.sum()
    out = np.zeros((qs.shape[0], 3))
    _kernel()(np.ascontiguousarray(qo), np.ascontiguousarray(qs), bins, kernel, out)
    return out


def mi_parzen_reference(a: np.ndarray, b: np.ndarray, *, sigma: float, grid: int = 64) -> float:
    """Exact Parzen-window MI of two 1-D samples (N,) with Gaussian kernels of std ``sigma``,
    the densities evaluated on a ``grid`` x ``grid`` lattice over the data range (slow; for tests)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ga = np.linspace(a.min() - 3 * sigma, a.max() + 3 * sigma, grid)
    gb = np.linspace(b.min() - 3 * sigma, b.max() + 3 * sigma, grid)
    ka = np.exp(-0.5 * ((ga[:, None] - a[None]) / sigma) ** 2)     # (G, N)
    kb = np.exp(-0.5 * ((gb[:, None] - b[None]) / sigma) ** 2)
    joint = ka @ kb.T                                               # (G, G): sum_i k(a - a_i) k(b - b_i)
    joint /= joint.sum()
    pa, pb = joint.sum(1), joint.sum(0)
    nz = joint > 1e-15
    return float((joint[nz] * np.log(joint[nz] / np.outer(pa, pb)[nz])).sum())


class MutualInformation:
    name = "mi"

    def __init__(self, *, kL: float = 0.1, ka: float = 1.0, kb: float = 1.0, bins: int = 32, sigma_bins: float = 1.0):
        self.k = np.array([kL, ka, kb], float)
        if np.any(self.k < 0) or self.k.sum() <= 0:
            raise ValueError("kL, ka, kb must be non-negative and not all zero")
        self.bins, self.sigma_bins = bins, sigma_bins
        self._obs: list[np.ndarray] = []

    def set_frame(self, observed: np.ndarray, backgrounds: np.ndarray) -> None:
        """observed (C, H, W, 3) RGB of this frame at the working level.

        Bins hold equal numbers of pixels: the observed image's own distribution for the observed
        side, the background's for the synthesised side (the same for every particle)."""
        self._obs = [to_lab(o).reshape(-1, 3) for o in observed]
        self._edges_obs = [equal_count_edges(o[::7], self.bins) for o in self._obs]
        key = id(backgrounds)
        if getattr(self, "_bg_key", None) != key:
            self._edges_syn = [equal_count_edges(to_lab(b).reshape(-1, 3)[::7], self.bins) for b in backgrounds]
            self._bg_key = key

    def view_energy(self, c: int, syn_lab: np.ndarray, syn_mask: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(P,) 1 / (kL I_L + ka I_a + kb I_b) of view ``c``."""
        I = mutual_information(self._obs[c][pixels], syn_lab, bins=self.bins, sigma_bins=self.sigma_bins,
                               edges_obs=self._edges_obs[c], edges_syn=self._edges_syn[c])
        return 1.0 / np.maximum(I @ self.k, 1e-6)


class SilhouetteOverlap:
    name = "silhouette"

    def __init__(self, *, threshold: float = 14.0):
        self.threshold = threshold
        self._sil: list[np.ndarray] = []

    def set_frame(self, observed: np.ndarray, backgrounds: np.ndarray) -> None:
        from recon.silhouette import subtract_background

        self._sil = [subtract_background(o, b, threshold=self.threshold, min_area_frac=0.0002).ravel()
                     for o, b in zip(np.asarray(observed, np.uint8), np.asarray(backgrounds, np.uint8))]

    def view_energy(self, c: int, syn_lab: np.ndarray, syn_mask: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        m = syn_mask
        o = self._sil[c][pixels]
        so = max(o.sum(), 1)
        sm = np.maximum(m.sum(1), 1)
        miss = (o[None] & ~m).sum(1) / so
        extra = (m & ~o[None]).sum(1) / sm
        return 0.5 * (miss + extra)


def make_likelihood(name: str, **kw):
    if name == "mi":
        return MutualInformation(**kw)
    if name == "silhouette":
        return SilhouetteOverlap(**kw)
    raise ValueError(f"unknown likelihood {name!r} (use 'mi' or 'silhouette')")
