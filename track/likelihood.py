"""Likelihoods: the energy of each particle given one frame, behind one interface.

A likelihood is built once per frame and image level from an ``Observation`` (the observed
images, their CIELab and the mean backgrounds at that level): ``likelihood.frame(obs)`` returns
an object whose ``view_energy(c, syn_lab (P, K, 3), syn_mask (P, K), pixels (K,), touched=None)`` gives the
``(P,)`` energies of view ``c`` (lower is better); ``pixels`` are the flat indices evaluated
(all of them, or gradual sampling's choice), ``syn_*`` the synthesised CIELab colours and
silhouette there, and ``touched (P, K)`` (optional) where any of each particle's surface falls
(elsewhere its colour is the background's, which spares the MI comparing the particles);
``view_energy_covered(c, covered)`` gives the same on every pixel of the view from the pixels each
particle covers (``recon.raster_points.Covered``, CIELab colours), the rest being the background.

* ``MutualInformation`` — the paper's eq. (3): per CIELab channel, the mutual information between
  observed and synthesised pixels with Parzen-window densities whose Gaussian kernels have fixed
  widths in Lab units (``sigma_lab``: L, a, b). The densities are evaluated on a grid over each
  side's own range (the observed image's, and the template's colours with the background's for
  the synthesised side), two grid steps per kernel width, samples spread onto the grid by linear
  interpolation and the grid smoothed by the kernel (binned Parzen estimation, tested against the
  exact Parzen estimate; the estimator is ``track.mi``). Energy = 1 / (kL I_L + ka I_a + kb I_b).
* ``MISilhouette`` (``"mi+silhouette[:WEIGHT]"``) — the MI energy plus ``WEIGHT`` (default 1) times
  the silhouette energy, per view.
* ``SilhouetteOverlap`` — the HumanEva baseline's two-way silhouette energy: observed silhouette by
  background subtraction, energy per view 0.5 (|S_o \\ S_m| / |S_o| + |S_m \\ S_o| / |S_m|).

``make_likelihood(name, ...)`` builds one by name; an unknown name is a ValueError.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from recon.colour import rgb_to_lab

from .mi import make_grid, mutual_information
from .mi_covered import full_image, moved_base, mutual_information_covered, mutual_information_moved
from .padding import per_view, valid_masks


class Observation(NamedTuple):
    """One frame at one image level (``C`` views of ``H x W``; ``sizes``: each view's own height and
    width when the views differ in size and are padded to ``H x W``, ``track.padding``)."""
    rgb: np.ndarray             # (C, H, W, 3) float32 observed RGB 0..255
    lab: np.ndarray             # (C, H*W, 3) float32 observed CIELab
    background: np.ndarray      # (C, H, W, 3) float32 mean background RGB
    background_lab: np.ndarray  # (C, H*W, 3) float32
    sizes: np.ndarray | None = None   # (C, 2) int, or None: every pixel is its view's own

    def own(self, c: int) -> np.ndarray | None:
        """(H*W,) bool: view ``c``'s own pixels, not its padding (None: all of them)."""
        return None if self.sizes is None else valid_masks(self.sizes[c:c + 1], self.rgb.shape[1:3])[0]


def observation(rgb: np.ndarray, background: np.ndarray) -> Observation:
    """An ``Observation`` of images ``(C, H, W, 3)`` over backgrounds of the same shape."""
    rgb = np.asarray(rgb, np.float32)
    background = np.asarray(background, np.float32)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.shape != background.shape:
        raise ValueError(f"images {rgb.shape} and backgrounds {background.shape} must both be (C, H, W, 3)")
    C = len(rgb)
    return Observation(rgb, rgb_to_lab(rgb).reshape(C, -1, 3), background, rgb_to_lab(background).reshape(C, -1, 3))


class MutualInformation:
    """The paper's MI energy; ``kL, ka, kb`` weigh the channels, ``sigma_lab`` the kernel widths."""
    name = "mi"

    def __init__(self, *, kL: float = 0.1, ka: float = 1.0, kb: float = 1.0, sigma_lab=(6.0, 3.0, 3.0),
                 template_lab: np.ndarray | None = None, max_points: int = 40):
        self.k = np.array([kL, ka, kb], float)
        if self.k.shape != (3,) or np.any(self.k < 0) or self.k.sum() <= 0:
            raise ValueError("kL, ka, kb must be non-negative and not all zero")
        self.sigma_lab = np.asarray(sigma_lab, float)
        if self.sigma_lab.shape != (3,) or np.any(self.sigma_lab <= 0):
            raise ValueError(f"sigma_lab must be 3 positive Lab widths, got {sigma_lab}")
        self.template_lab = None if template_lab is None else np.asarray(template_lab, float).reshape(-1, 3)
        self.max_points = max_points

    def with_template(self, template_lab: np.ndarray) -> "MutualInformation":
        """The same likelihood, its synthesised grid spanning the template's colours ``(V, 3)`` Lab."""
        k = self.k
        return MutualInformation(kL=k[0], ka=k[1], kb=k[2], sigma_lab=self.sigma_lab, template_lab=template_lab,
                                 max_points=self.max_points)

    def frame(self, obs: Observation) -> "_MIFrame":
        """The MI likelihood of one frame at one level (per view, density grids over the observed and synthesised
        colour ranges)."""
        return _MIFrame(self, obs)


class _MIFrame:
    def __init__(self, mi: MutualInformation, obs: Observation):
        self.mi, self.obs = mi, obs
        self.grid_obs, self.grid_syn = [], []
        self._full: dict = {}                   # per view, the whole image prepared on first use
        self._own = [obs.own(c) for c in range(len(obs.lab))]     # a padded view's own pixels, or None
        for c, own in enumerate(self._own):
            o = (obs.lab[c] if own is None else obs.lab[c][own])[::3]
            self.grid_obs.append(make_grid(np.quantile(o, 0.002, axis=0), np.quantile(o, 0.998, axis=0),
                                           mi.sigma_lab, max_points=mi.max_points))
            s = (obs.background_lab[c] if own is None else obs.background_lab[c][own])[::3]
            lo, hi = s.min(0), s.max(0)
            if mi.template_lab is not None:
                lo, hi = np.minimum(lo, mi.template_lab.min(0)), np.maximum(hi, mi.template_lab.max(0))
            self.grid_syn.append(make_grid(lo, hi, mi.sigma_lab, max_points=mi.max_points))

    def _full_image(self, c: int):
        if c not in self._full:
            self._full[c] = full_image(self.obs.lab[c], self.obs.background_lab[c], grid_obs=self.grid_obs[c],
                                       grid_syn=self.grid_syn[c], valid=self._own[c])
        return self._full[c]

    def view_energy_covered(self, c: int, covered) -> np.ndarray:
        """(P,) the energy of view ``c`` over all its pixels, from what each particle covers
        (``recon.raster_points.Covered`` with CIELab colours; the background elsewhere)."""
        mi = mutual_information_covered(self._full_image(c), covered.count, covered.start, covered.pixel,
                                        covered.colour, sigma_lab=self.mi.sigma_lab, grid_obs=self.grid_obs[c],
                                        grid_syn=self.grid_syn[c])
        return 1.0 / np.maximum(mi @ self.mi.k, 1e-6)

    def moved_base(self, c: int, base_pixel: np.ndarray, base_lab: np.ndarray, *, pixels: np.ndarray | None = None):
        """View ``c`` with a base pose that covers ``base_pixel`` with CIELab ``base_lab``, prepared
        once for ``view_energy_moved`` (``track.mi_covered.moved_base``); with ``pixels`` (flat, of
        a view of the frame's size) only those pixels, ``base_pixel`` then indices into them."""
        full = self._full_image(c) if pixels is None else full_image(
            self.obs.lab[c][pixels], self.obs.background_lab[c][pixels], grid_obs=self.grid_obs[c],
            grid_syn=self.grid_syn[c])
        return moved_base(full, base_pixel, base_lab, grid_syn=self.grid_syn[c])

    def view_energy_moved(self, c: int, base, changes) -> np.ndarray:
        """(P,) ``view_energy_covered`` (or ``view_energy`` on the base's pixels) of candidates given
        as ``changes`` (``recon.raster_moved.Changes`` with CIELab colours, pixels as in ``base``) to
        the base ``moved_base`` prepared."""
        mi = mutual_information_moved(base, changes.count, changes.start, changes.pixel, changes.hit, changes.colour,
                                      sigma_lab=self.mi.sigma_lab, grid_obs=self.grid_obs[c], grid_syn=self.grid_syn[c])
        return 1.0 / np.maximum(mi @ self.mi.k, 1e-6)

    def view_mi(self, c: int, syn_lab: np.ndarray, pixels: np.ndarray, touched: np.ndarray | None = None) -> np.ndarray:
        """(P, 3) MI per channel of view ``c`` (``touched``: see ``track.mi.mutual_information``)."""
        return mutual_information(self.obs.lab[c][pixels], syn_lab, sigma_lab=self.mi.sigma_lab,
                                  grid_obs=self.grid_obs[c], grid_syn=self.grid_syn[c], touched=touched)

    def view_energy(self, c: int, syn_lab: np.ndarray, syn_mask: np.ndarray, pixels: np.ndarray, *,
                    touched: np.ndarray | None = None) -> np.ndarray:
        """(P,) 1 / (kL I_L + ka I_a + kb I_b) of view ``c``."""
        return 1.0 / np.maximum(self.view_mi(c, syn_lab, pixels, touched) @ self.mi.k, 1e-6)


class SilhouetteOverlap:
    """The two-way silhouette energy against background subtraction (``threshold`` Delta E)."""
    name = "silhouette"

    def __init__(self, *, threshold: float = 14.0):
        if not threshold > 0:
            raise ValueError("threshold must be > 0")
        self.threshold = threshold

    def with_template(self, template_lab: np.ndarray) -> "SilhouetteOverlap":
        """Itself: the silhouette energy does not depend on the template's colours."""
        return self

    def frame(self, obs: Observation) -> "_SilhouetteFrame":
        """The silhouette likelihood of one frame: each view's observed silhouette by background subtraction."""
        from recon.silhouette import subtract_background

        masks = per_view(lambda o, b: subtract_background(o, b, threshold=self.threshold, min_area_frac=0.0002),
                         obs.rgb, obs.background, obs.sizes)      # a padded view's padding never foreground
        return _SilhouetteFrame(list(masks.reshape(len(masks), -1)))


class _SilhouetteFrame:
    def __init__(self, sil: list[np.ndarray]):
        self.sil = sil

    def terms(self, c: int, syn_mask: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(miss, extra), each (P,): the observed silhouette's share the model misses, and the
        model's share outside the observed silhouette."""
        m = np.asarray(syn_mask, bool)
        o = self.sil[c][pixels]
        miss = (o[None] & ~m).sum(1) / max(o.sum(), 1)
        extra = (m & ~o[None]).sum(1) / np.maximum(m.sum(1), 1)
        return miss, extra

    def view_energy_covered(self, c: int, covered) -> np.ndarray:
        """(P,) ``view_energy`` on every pixel of view ``c`` from the pixels each particle covers."""
        sil = self.sil[c]
        n_o = int(sil.sum())
        out = np.empty(len(covered.count))
        for p in range(len(out)):
            px, _ = covered.of(p)
            both = int(sil[px].sum())
            out[p] = 0.5 * ((n_o - both) / max(n_o, 1) + (len(px) - both) / max(len(px), 1))
        return out

    def view_energy(self, c: int, syn_lab: np.ndarray, syn_mask: np.ndarray, pixels: np.ndarray, *,
                    touched: np.ndarray | None = None) -> np.ndarray:
        miss, extra = self.terms(c, syn_mask, pixels)
        return 0.5 * (miss + extra)


class MISilhouette:
    """MI plus ``weight`` times the silhouette energy, per view: the MI of a whole view barely
    changes when a forearm is misplaced (its pixels are a small share of the body's), while the
    silhouette's two-way overlap does (a lost wrist on the tall body: MI energy +0.2-0.4 %,
    silhouette energy +23-40 % over the truth's)."""

    def __init__(self, *, weight: float = 1.0, mi: MutualInformation | None = None,
                 silhouette: SilhouetteOverlap | None = None):
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"the silhouette weight must be >= 0, got {weight}")
        self.weight = weight
        self.mi, self.silhouette = mi or MutualInformation(), silhouette or SilhouetteOverlap()
        self.name = f"mi+silhouette:{weight:g}"

    def with_template(self, template_lab: np.ndarray) -> "MISilhouette":
        """The same sum, its MI part's synthesised grid spanning the template's colours ``(V, 3)`` Lab."""
        return MISilhouette(weight=self.weight, mi=self.mi.with_template(template_lab), silhouette=self.silhouette)

    def frame(self, obs: Observation) -> "_SumFrame":
        """The likelihood of one frame: per view, the MI energy plus ``weight`` times the silhouette energy."""
        return _SumFrame(self.mi.frame(obs), self.silhouette.frame(obs), self.weight)


class _SumFrame:
    def __init__(self, a, b, weight: float):
        self.a, self.b, self.weight = a, b, weight

    def view_energy_covered(self, c: int, covered) -> np.ndarray:
        return self.a.view_energy_covered(c, covered) + self.weight * self.b.view_energy_covered(c, covered)

    def view_energy(self, c: int, syn_lab: np.ndarray, syn_mask: np.ndarray, pixels: np.ndarray, *,
                    touched: np.ndarray | None = None) -> np.ndarray:
        return (self.a.view_energy(c, syn_lab, syn_mask, pixels, touched=touched)
                + self.weight * self.b.view_energy(c, syn_lab, syn_mask, pixels, touched=touched))


LIKELIHOODS = ("mi", "silhouette", "mi+silhouette")


def make_likelihood(name: str, **kw):
    """``"mi"``, ``"silhouette"`` or ``"mi+silhouette[:WEIGHT]"`` (default weight 1) with its
    keyword settings; ValueError for another name."""
    if name == "mi+silhouette" or name.startswith("mi+silhouette:"):
        _, _, w = name.partition(":")
        try:
            weight = float(w) if w else 1.0
        except ValueError:
            raise ValueError(f"the silhouette weight in {name!r} must be a number") from None
        return MISilhouette(weight=weight, **kw)
    if name == "mi":
        return MutualInformation(**kw)
    if name == "silhouette":
        return SilhouetteOverlap(**kw)
    raise ValueError(f"unknown likelihood {name!r} (use 'mi', 'silhouette' or 'mi+silhouette[:WEIGHT]')")
