"""Energies of many poses against one frame: poses + frame level + pixel sets -> ``EnergyResult``.

``ParticleEnergy`` holds the template, the cameras and mean backgrounds at the *working level*
(full resolution x ``scale``), and a likelihood (``track.likelihood``). Pixels are chosen at the
working level. The synthesised views are compared in CIELab: with ``colour_space="rgb"``
(the default) the rasteriser interpolates RGB, levels average RGB and each particle's pixels are
converted; with ``"lab"`` the vertex colours, the texture and the backgrounds are converted once
and the rasteriser interpolates Lab (no conversion per particle, ~7 % faster, but it lost the
tall body's left wrist on 3 seeds of 3 where RGB lost it on none: docs/tracking.md). A frame is compared at a ``Level``: ``level(images, factor=, blur=)`` takes the
working-level images in RGB and Lab, blurred by ``blur`` px (the paper's form), and, for
``factor`` > 1, averages them over the pixels of a pyramid level ``factor`` times coarser
(``LevelMap``: each level pixel is the area of the working pixels whose centres fall in it), and
builds the likelihood for them, once per frame and level. ``__call__(poses (P, 25), level,
pixels)`` maps the working-level pixels to the level's, synthesises each particle's views at the
working pixels those cover (over the mean backgrounds), averages them over the same areas, and
returns:

* ``energies (P,)`` — the mean over views of each view's energy (the paper's eq. 3);
* ``per_view (P, C)``;
* ``pixel_errors`` — per view ``(K_c,)`` at the working-level pixels given, the mean over particles
  of the CIELab distance between synthesised and observed colour at the level pixel each maps to
  (gradual sampling's error statistics).

A coarse level is thus a box-filtered comparison, observed and synthesised sides filtered alike,
with fewer, less noisy pixels for the likelihood. The views are synthesised by
``track.views.ViewSynthesiser`` (its ``path``: only the sampled pixels, or whole images) and the
levels prepared by ``track.levels.FrameLevels``; this module scores them. Cameras of different
image sizes are padded to the largest (``track.padding``): each view is scored on its own pixels.
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import numba as nb
import numpy as np

from recon.arrays import checked
from recon.camera import Camera
from recon.colour import rgb_to_lab
from recon.raster_points import PointRaster
from recon.template import Template

from .clock import StageClock
from .levels import FrameLevels, Level, group_means, working_images
from .moved import moved_energies
from .padding import own_pixels, padded_shape, restore, sizes_of
from .views import ViewSynthesiser, covered_views, whole_image_views


class EnergyResult(NamedTuple):
    """The energies of P poses: ``energies`` (P,) the mean over views, ``per_view`` (P, C), and ``pixel_errors`` C
    arrays (K_c,) of mean CIELab distance at the working-level pixels given."""
    energies: np.ndarray          # (P,)
    per_view: np.ndarray          # (P, C)
    pixel_errors: list            # C arrays (K_c,), at the working-level pixels


@nb.njit(parallel=True, cache=True)
def _distance_sums(lab, obs, out):
    K = lab.shape[1]
    for blk in nb.prange((K + 511) // 512):        # blocks of pixels, each particle's row in order
        a, b = blk * 512, min(blk * 512 + 512, K)
        for p in range(lab.shape[0]):
            for k in range(a, b):
                d0 = lab[p, k, 0] - obs[k, 0]
                d1 = lab[p, k, 1] - obs[k, 1]
                d2 = lab[p, k, 2] - obs[k, 2]
                out[k] += np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


def lab_distance_sums(lab: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(K,) the sum over particles of the CIELab distance (Delta E 76) between synthesised
    ``lab (n, K, 3)`` and ``observed (K, 3)``: gradual sampling's pixel errors, before the mean."""
    dims: dict = {}
    observed = checked("observed", observed, ("K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    lab = checked("lab", lab, ("n", "K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    out = np.zeros(lab.shape[1])
    _distance_sums(lab, observed, out)
    return out


class ParticleEnergy:
    """The energy of poses of ``template`` seen by ``cameras`` (full resolution) over
    ``backgrounds`` (full resolution: ``(C, H0, W0, 3)``, or C of their cameras' own sizes), at the
    working level ``scale``: ``views`` (a ``ViewSynthesiser``) draws them, ``levels``
    (``FrameLevels``) prepares the frames, and the likelihood compares the two."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds, likelihood, *,
                 scale: float = 0.5, chunk: int = 25, backend: str = "numba", path: str = "sampled",
                 appearance: str = "auto", colour_space: str = "rgb", moved: bool = True):
        if not (0 < scale <= 1 and chunk >= 1):
            raise ValueError(f"scale must be in (0, 1] and chunk >= 1, got scale {scale}, chunk {chunk}")
        self.scale, self.chunk, self.path, self.colour_space = scale, chunk, path, colour_space
        self.moved = moved      # full-image energies of one-limb moves from their moved faces (track.moved)
        self.clock = StageClock()
        working, sizes = working_backgrounds(cameras, backgrounds, scale)
        self.views = ViewSynthesiser(template, [c.scaled(scale) for c in cameras], working, backend=backend,
                                     path=path, appearance=appearance, colour_space=colour_space, clock=self.clock)
        self.likelihood = likelihood.with_template(rgb_to_lab(self.views.palette))
        self.levels = FrameLevels(scale, working, self.views.synth_backgrounds, self.likelihood, sizes=sizes,
                                  colour_space=colour_space, blur_ok=path == "images", clock=self.clock)
        self.template, self.cameras, self.backgrounds = template, self.views.cameras, working
        # (C, H, W) at the working level; each view's own (h, w) when they differ (padded: track.padding), else None
        self.shape, self.view_sizes = self.views.shape, sizes
        self.project, self.posed_vertices, self.synthesise = self.views.project, self.views.posed_vertices, self.views.synthesise
        self.level, self.level_map, self.working_images = self.levels.level, self.levels.level_map, self.levels.working_images

    def all_pixels(self) -> list[np.ndarray]:
        """Every working-level pixel of every view (flat indices): each view's own, not its padding."""
        C, H, W = self.shape
        return [np.arange(H * W) for _ in range(C)] if self.view_sizes is None else list(map(np.flatnonzero, self.levels.valid))

    def __call__(self, poses: np.ndarray, level: Level, pixels: list[np.ndarray], *, errors: bool = True) -> EnergyResult:
        """``errors=False`` skips the per-pixel errors (``pixel_errors`` then all zero; a batch that
        turns a few limbs of one pose is then scored from its moved faces, ``track.moved``, when
        ``moved``). Padded pixels in ``pixels`` (views of different sizes) are dropped: not scored,
        their errors zero."""
        poses = np.atleast_2d(np.asarray(poses, float))
        if not errors and self.moved and self.path == "sampled" and level.factor == 1.0 and len(pixels) == self.shape[0]:
            per_view = moved_energies(self, poses, level, lambda e, p, lv: e._sampled(p, lv, pixels, False).per_view,
                                      pixels=pixels)
            if per_view is not None:
                return EnergyResult(per_view.mean(1), per_view, [np.zeros(len(px)) for px in pixels])
        return self._sampled(poses, level, pixels, errors)

    def _sampled(self, poses: np.ndarray, level: Level, pixels: list[np.ndarray], errors: bool) -> EnergyResult:
        C, H, W = self.shape
        if len(pixels) != C:
            raise ValueError(f"need a pixel set per view ({C}), got {len(pixels)}")
        pixels, kept = own_pixels(pixels, self.levels.valid)
        lpix, inverse, work, members = self.levels.pixel_groups(level.factor, pixels)
        P = len(poses)
        per_view = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in lpix]
        if self.path == "sampled":
            targets = self.views.targets(work)
            K = int(targets.sizes.max()) if C else 0
            n = min(self.chunk, P) * C
            buffers = PointRaster(np.empty((n, K, 3), np.float32), np.empty((n, K), bool), np.empty((n, K), np.float32))
            synth = lambda x, blur, work: self.views.sampled(x, targets, buffers)     # noqa: E731
            empty = untouched_colours(targets, members, self.colour_space)
        else:
            synth = functools.partial(whole_image_views, self.views)
            empty = [None] * C    # blurred views differ off the body too: no shortcut
        for s in range(0, P, self.chunk):
            for c, (lab, mask) in enumerate(synth(poses[s:s + self.chunk], level.blur, work)):
                if len(lpix[c]) == 0:
                    continue
                touched = mask
                if members is not None:     # area means over each level pixel's working pixels
                    lab, mask, touched = group_means(lab, mask, members[c][1], touched=True)
                per_view[s:s + len(lab), c], e = _score(self, level, c, lab, mask, lpix[c], errors,
                                                             None if empty[c] is None else (touched, empty[c]))
                err[c] += e
        return EnergyResult(per_view.mean(1), per_view, restore([e[i] / P for e, i in zip(err, inverse, strict=True)], kept))

    def full(self, poses: np.ndarray, level: Level) -> EnergyResult:
        """Energies on every pixel of every view (no sampling; no pixel errors): ``full_energies``."""
        return full_energies(self, poses, level)


def _score(energy: ParticleEnergy, level: Level, c: int, lab: np.ndarray, mask: np.ndarray, px: np.ndarray,
           errors: bool = True, untouched=None) -> tuple[np.ndarray, np.ndarray | float]:
    """(n,) energies and (K,) summed Lab errors (0 when not ``errors``) of view ``c`` from
    synthesised colours ``(n, K, 3)`` (CIELab, or RGB in the "rgb" colour space); ``untouched``
    (touched (n, K), Lab (K, 3)): where each pose's surface falls, and the colour elsewhere."""
    touched = None if untouched is None else untouched[0]
    with energy.clock("likelihood"):
        if energy.colour_space == "rgb":
            lab = rgb_to_lab(lab) if untouched is None else touched_to_lab(lab, *untouched)
        e = level.likelihood.view_energy(c, lab, mask, px, touched=touched)
        return e, (lab_distance_sums(lab, level.obs.lab[c][px]) if errors else 0.0)


def working_backgrounds(cameras: Sequence[Camera], backgrounds, scale: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The backgrounds ``(C, H0, W0, 3)`` (or C of their cameras' own sizes) at the working level
    ``scale`` as ``(C, H, W, 3)`` float32, and each view's own working size ``(C, 2)`` when the
    cameras differ in size (each view then padded to the largest: ``track.padding``), else None."""
    sizes = sizes_of(cameras)
    if sizes is None:
        return working_images(checked("backgrounds", backgrounds, (len(cameras), "H", "W", 3)), scale), None
    if len(backgrounds) != len(cameras):
        raise ValueError(f"need a background per camera ({len(cameras)}), got {len(backgrounds)}")
    bgs = [checked(f"the background of camera {c.name!r}", b, (c.height, c.width, 3))
           for c, b in zip(cameras, backgrounds, strict=True)]
    work = [c.scaled(scale) for c in cameras]
    sizes = sizes_of(work)
    return working_images(bgs, scale, padded_shape(work), sizes), sizes


def untouched_colours(targets, members, colour_space: str) -> list[np.ndarray]:
    """Per view, the synthesised colour ``(K_c, 3)`` of each level pixel that no surface covers
    (the background's, or its mean over the level pixel's working pixels ``members``, computed
    as the particles' are), in CIELab."""
    out = []
    for c in range(len(targets.sizes)):
        bg = targets.background[targets.starts[c]:targets.starts[c + 1]]
        if members is not None:
            bg = group_means(bg[None], np.zeros((1, len(bg)), bool), members[c][1])[0][0]
        out.append(rgb_to_lab(bg) if colour_space == "rgb" else bg)
    return out


@nb.njit(parallel=True, cache=True)
def _gather_touched(rgb, touched, first, out):
    for p in nb.prange(rgb.shape[0]):
        m = first[p]
        for k in range(rgb.shape[1]):
            if touched[p, k]:
                out[m, 0], out[m, 1], out[m, 2] = rgb[p, k, 0], rgb[p, k, 1], rgb[p, k, 2]
                m += 1


@nb.njit(parallel=True, cache=True)
def _scatter_touched(lab, touched, first, untouched, out):
    for p in nb.prange(out.shape[0]):
        m = first[p]
        for k in range(out.shape[1]):
            src, i = (lab, m) if touched[p, k] else (untouched, k)
            out[p, k, 0], out[p, k, 1], out[p, k, 2] = src[i, 0], src[i, 1], src[i, 2]
            m += touched[p, k]


def touched_to_lab(rgb: np.ndarray, touched: np.ndarray, untouched_lab: np.ndarray) -> np.ndarray:
    """``rgb (n, K, 3)`` in CIELab, converting only where ``touched (n, K)``; elsewhere the colour
    is the background's, whose CIELab ``untouched_lab (K, 3)`` is known (the same values:
    the conversion is per pixel). The touched pixels are gathered, converted and scattered back
    by two parallel kernels (NumPy's boolean indexing took 85 % of the time;
    ``touched_to_lab_reference`` is that form, the tests' reference)."""
    dims: dict = {}
    rgb = checked("rgb", rgb, ("n", "K", 3), dtype=np.float32, sizes=dims)         # strided views welcome:
    touched = checked("touched", touched, ("n", "K"), dtype=np.bool_, sizes=dims)  # the kernels index them
    untouched_lab = checked("untouched_lab", untouched_lab, ("K", 3), dtype=np.float32, contiguous=True, sizes=dims)
    first = np.r_[0, np.cumsum(touched.sum(1))].astype(np.int64)
    picked = np.empty((int(first[-1]), 3), np.float32)
    _gather_touched(rgb, touched, first, picked)
    lab = np.empty(rgb.shape, np.float32)
    _scatter_touched(rgb_to_lab(picked), touched, first, untouched_lab, lab)
    return lab


def touched_to_lab_reference(rgb: np.ndarray, touched: np.ndarray, untouched_lab: np.ndarray) -> np.ndarray:
    """``touched_to_lab`` by NumPy's boolean indexing (slow; tests)."""
    lab = np.empty_like(rgb)
    lab[:] = untouched_lab
    lab[touched] = rgb_to_lab(rgb[touched])
    return lab


def full_energies(energy: ParticleEnergy, poses: np.ndarray, level: Level) -> EnergyResult:
    """``energy.full``: on the sampled path at the working level, from the pixels each pose
    covers (``track.mi_covered``; the cost follows the body, not the image), the poses that turn a
    few limbs of the batch's common pose drawn by their moved faces only (``track.moved``, when
    ``energy.moved``), else as ``energy(poses, level, every pixel)`` (its reference). No pixel
    errors (zeros)."""
    if energy.path != "sampled" or level.factor != 1.0 or not hasattr(level.likelihood, "view_energy_covered"):
        return energy(poses, level, energy.all_pixels())
    poses = np.atleast_2d(np.asarray(poses, float))
    C, H, W = energy.shape
    per_view = moved_energies(energy, poses, level, covered_energies) if energy.moved else None
    if per_view is None:
        per_view = covered_energies(energy, poses, level)
    return EnergyResult(per_view.mean(1), per_view, [np.zeros(H * W) for _ in range(C)])


def covered_energies(energy: ParticleEnergy, poses: np.ndarray, level: Level) -> np.ndarray:
    """(P, C) whole-view energies of ``poses`` from the pixels each covers, every face drawn."""
    per_view = np.zeros((len(poses), energy.shape[0]))
    for s in range(0, len(poses), energy.chunk):
        for c, cov in enumerate(covered_views(energy.views, poses[s:s + energy.chunk])):
            with energy.clock("likelihood"):
                lab = rgb_to_lab(cov.colour) if energy.colour_space == "rgb" else cov.colour
                per_view[s:s + len(cov.count), c] = level.likelihood.view_energy_covered(c, cov._replace(colour=lab))
    return per_view
