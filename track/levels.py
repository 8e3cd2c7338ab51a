"""A frame at the levels of the coarse-to-fine schedule: ``Level``, ``LevelMap`` and ``FrameLevels``.

The working level is the full-resolution frame times ``scale``. A level ``factor`` times coarser
averages the working level's pixels over its own (``LevelMap``: each level pixel is the area of
the working pixels whose centres fall in it), observed and synthesised sides alike; the paper's
form blurs the working level by ``blur`` px instead. ``FrameLevels.level(images, factor=, blur=)``
prepares one frame once per level, in RGB and CIELab, with the backgrounds alike (once per level)
and the likelihood built for it. Views of different sizes are padded to one (``track.padding``):
each is then blurred and averaged over its own pixels only.
"""
from __future__ import annotations

from typing import NamedTuple

import cv2
import numba as nb
import numpy as np

from recon.colour import rgb_to_lab

from .clock import StageClock
from .likelihood import Observation
from .padding import crop, level_sizes, own_average, own_members, pad_views, valid_masks
from .render import scale_image


class Level(NamedTuple):
    """One frame at a pyramid level ``factor`` times coarser than the working level, blurred by
    ``blur`` px, and the likelihood built for it."""
    factor: float
    blur: float
    obs: Observation
    likelihood: object


class LevelMap(NamedTuple):
    """How the pixels of a level ``factor`` times coarser than the working level (``height x
    width``) cover the working level's: level pixel ``l`` is the area of working pixels
    ``order[starts[l]:starts[l + 1]]`` (those whose centres fall in it), ``of (H*W,)`` the level
    pixel of each working pixel."""
    factor: float
    height: int
    width: int
    of: np.ndarray
    order: np.ndarray
    starts: np.ndarray

    def average(self, values: np.ndarray) -> np.ndarray:
        """Per-pixel values ``(..., H*W, D)`` at the working level -> ``(..., h*w, D)`` area means."""
        v = np.asarray(values, np.float32)[..., self.order, :]
        sums = np.add.reduceat(v, self.starts[:-1], axis=-2)
        return sums / np.diff(self.starts)[:, None].astype(np.float32)

    def members(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The working pixels of level pixels ``(K,)`` (grouped by level pixel, in order) and
        where each group starts ``(K + 1,)``."""
        px = np.asarray(pixels, np.int64)
        a, b = self.starts[px], self.starts[px + 1]
        n = b - a
        first = np.r_[0, np.cumsum(n)]
        idx = np.repeat(a - first[:-1], n) + np.arange(first[-1])
        return self.order[idx], first


@nb.njit(parallel=True, cache=True)
def _group_means(rgb, mask, first, out_rgb, out_mask, out_touched):
    for p in nb.prange(rgb.shape[0]):
        for k in range(len(first) - 1):
            a, b = first[k], first[k + 1]
            r = g = bl = cov = 0.0
            for j in range(a, b):
                r += rgb[p, j, 0]
                g += rgb[p, j, 1]
                bl += rgb[p, j, 2]
                cov += mask[p, j]
            n = b - a
            out_rgb[p, k, 0], out_rgb[p, k, 1], out_rgb[p, k, 2] = r / n, g / n, bl / n
            out_mask[p, k] = cov >= 0.5 * n
            out_touched[p, k] = cov > 0.0


def group_means(rgb: np.ndarray, mask: np.ndarray, first: np.ndarray, *, touched: bool = False):
    """Synthesised ``rgb (n, M, 3)`` and silhouette ``mask (n, M)`` at working pixels grouped by
    level pixel (group ``k`` is ``first[k]:first[k + 1]``) -> the groups' mean colours
    ``(n, K, 3)`` float32 and whether at least half of each group is covered ``(n, K)``; with
    ``touched``, also whether any of it is ``(n, K)`` (a group nothing covers is the background's
    mean, the same for every pose)."""
    rgb = np.asarray(rgb, np.float32)          # a view's strided slice of a batch is read in place
    mask = np.asarray(mask, np.bool_)
    first = np.ascontiguousarray(first, np.int64)
    if np.any(np.diff(first) < 1) or first[0] != 0 or first[-1] != rgb.shape[1]:
        raise ValueError("groups must be non-empty and cover the pixels in order")
    out_rgb = np.empty((rgb.shape[0], len(first) - 1, 3), np.float32)
    out_mask = np.empty((rgb.shape[0], len(first) - 1), np.bool_)
    out_touched = np.empty_like(out_mask)
    _group_means(rgb, mask, first, out_rgb, out_mask, out_touched)
    return (out_rgb, out_mask, out_touched) if touched else (out_rgb, out_mask)


def level_map(height: int, width: int, factor: float) -> LevelMap:
    """The ``LevelMap`` of a level ``factor`` (>= 1) times coarser than a ``height x width`` image."""
    if factor < 1:
        raise ValueError(f"a level is at least as coarse as the working level (factor >= 1), got {factor}")
    ly = ((np.arange(height) + 0.5) / factor).astype(np.int64)
    lx = ((np.arange(width) + 0.5) / factor).astype(np.int64)
    h, w = int(ly[-1]) + 1, int(lx[-1]) + 1
    of = (ly[:, None] * w + lx[None, :]).ravel()
    order = np.argsort(of, kind="stable")
    starts = np.r_[0, np.cumsum(np.bincount(of, minlength=h * w))]
    return LevelMap(factor, h, w, of, order, starts)


def blur_images(images: np.ndarray, blur: float, sizes: np.ndarray | None = None) -> np.ndarray:
    """Gaussian blur of ``(C, H, W, 3)`` images by ``blur`` px (0: unchanged); with ``sizes (C, 2)``
    each view's own top-left ``h x w`` alone (``track.padding``: its padding never blurs into it)."""
    if blur <= 0:
        return images
    if sizes is None:
        return np.stack([cv2.GaussianBlur(im, (0, 0), blur) for im in images])
    return pad_views([cv2.GaussianBlur(crop(im, s), (0, 0), blur) for im, s in zip(images, sizes, strict=True)],
                     images.shape[1:3])


MIN_WORKING_PX = 16


def working_size_problem(cameras, scale: float) -> str | None:
    """Why ``scale`` is too small for these cameras (a working image under ``MIN_WORKING_PX``
    pixels a side, whose silhouettes would be a few pixels), or None."""
    small = [c for c in cameras if min(round(c.width * scale), round(c.height * scale)) < MIN_WORKING_PX]
    if not small:
        return None
    c = small[0]
    return (f"scale {scale:g} makes camera {c.name!r}'s {c.width}x{c.height} images {round(c.width * scale)}x"
            f"{round(c.height * scale)} to track on; give at least {MIN_WORKING_PX / min(c.width, c.height):.3g}")


def working_images(images, scale: float, shape: tuple[int, int] | None = None,
                   sizes: np.ndarray | None = None) -> np.ndarray:
    """Full-resolution images ``(C, H0, W0, 3)`` (or a list of C of their own sizes) -> ``(C, H, W, 3)``
    float32 at the working level ``scale``; with ``shape`` (H, W), each view padded to it at the right
    and bottom (``track.padding.pad_views``; ``sizes (C, 2)``: the working size each must have)."""
    ims = [scale_image(np.asarray(im), scale) for im in images]
    return (np.stack(ims) if shape is None else pad_views(ims, shape, sizes)).astype(np.float32)


class FrameLevels:
    """Frames at the working level ``scale`` over ``backgrounds (C, H, W, 3)`` (RGB, working level)
    and ``synth_backgrounds`` (the same in the colour space the synthesised views are drawn in: RGB,
    or CIELab), compared by ``likelihood``; ``sizes (C, 2)``: each view's own working size when
    the views differ in size and are padded (``track.padding``), else None."""

    def __init__(self, scale: float, backgrounds: np.ndarray, synth_backgrounds: np.ndarray, likelihood, *,
                 colour_space: str = "rgb", blur_ok: bool = False, clock: StageClock | None = None, sizes=None):
        self.scale, self.likelihood, self.colour_space = scale, likelihood, colour_space
        self.shape = backgrounds.shape[:3]                  # (C, H, W) at the working level
        self.sizes, self.valid = sizes, None if sizes is None else valid_masks(sizes, self.shape[1:])   # (C, H*W)
        self.backgrounds, self.synth_backgrounds = backgrounds, synth_backgrounds
        self.blur_ok = blur_ok
        self.clock = clock or StageClock()
        self._maps: dict[float, LevelMap] = {}
        self._background_levels: dict = {}

    def level_map(self, factor: float) -> LevelMap:
        """The (cached) ``LevelMap`` of the level ``factor``."""
        if factor not in self._maps:
            _, H, W = self.shape
            self._maps[factor] = level_map(H, W, factor)
        return self._maps[factor]

    def working_images(self, images) -> np.ndarray:
        """Full-resolution frame ``(C, H0, W0, 3)`` (or C images of their own sizes) -> ``(C, H, W, 3)``
        float32 at the working level (each view padded to ``H x W`` when the views differ in size)."""
        return working_images(images, self.scale, None if self.sizes is None else self.shape[1:], self.sizes)

    def pixel_groups(self, factor: float, pixels: list[np.ndarray]):
        """Working-level ``pixels`` (per view) seen at the level ``factor``: per view the level
        pixels they fall in ``(L_c,)``, each working pixel's index among those ``(K_c,)``, the
        working pixels those level pixels cover (grouped by level pixel), and the groups' starts
        ``(L_c + 1,)`` (None at the working level, where each pixel is its own group; padding in none)."""
        pixels = [np.asarray(p, np.int64) for p in pixels]
        if factor == 1.0:
            return pixels, [np.arange(len(p)) for p in pixels], pixels, None
        m = self.level_map(factor)
        lpix, inverse = zip(*(np.unique(m.of[p], return_inverse=True) for p in pixels), strict=True)
        members = [m.members(lp) for lp in lpix]
        if self.valid is not None:
            members = [own_members(mb, v) for mb, v in zip(members, self.valid, strict=True)]
        return list(lpix), list(inverse), [mb[0] for mb in members], members

    def _at_level(self, images: np.ndarray, factor: float, blur: float) -> np.ndarray:
        """Working-level ``(C, H, W, 3)`` images blurred by ``blur`` px and averaged over the
        level's pixels: ``(C, h * w, 3)`` (each view over its own pixels when they are padded)."""
        v = blur_images(images, blur, self.sizes).reshape(len(images), -1, 3)
        if factor == 1.0 or self.valid is None:
            return v if factor == 1.0 else self.level_map(factor).average(v)
        return np.stack([own_average(self.level_map(factor), x, ok) for x, ok in zip(v, self.valid, strict=True)])

    def level(self, images: np.ndarray, *, factor: float = 1.0, blur: float = 0.0) -> Level:
        """The ``Level`` of a full-resolution frame ``(C, H0, W0, 3)``: the working-level images
        blurred by ``blur`` px and averaged over the areas of the level's pixels in the colour space
        the synthesised views are (RGB then converted to CIELab, or CIELab), and the backgrounds
        alike (once per level)."""
        if blur > 0 and not self.blur_ok:
            raise ValueError("blurred levels need the images path (path='images'); the sampled path uses coarser levels")
        with self.clock("levels"):
            C = len(images)
            rgb = self.working_images(images)
            key = (factor, blur)
            if self.colour_space == "lab":
                obs, obs_lab = (self._at_level(v, factor, blur) for v in (rgb, rgb_to_lab(rgb)))
                if key not in self._background_levels:
                    self._background_levels[key] = tuple(self._at_level(v, factor, blur)
                                                         for v in (self.backgrounds, self.synth_backgrounds))
            else:                       # RGB averaged, then converted
                obs = self._at_level(rgb, factor, blur)
                obs_lab = rgb_to_lab(obs)
                if key not in self._background_levels:
                    b = self._at_level(self.backgrounds, factor, blur)
                    self._background_levels[key] = (b, rgb_to_lab(b))
            bgs, bgs_lab = self._background_levels[key]
            m = self.level_map(factor) if factor != 1.0 else None
            shape = (C,) + (self.backgrounds.shape[1:] if m is None else (m.height, m.width, 3))
            ob = Observation(obs.reshape(shape), obs_lab, bgs.reshape(shape), bgs_lab,
                             None if self.sizes is None else level_sizes(self.sizes, factor))
            return Level(factor, blur, ob, self.likelihood.frame(ob))
