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
with fewer, less noisy pixels for the likelihood. Two paths synthesise the views (``path``):

* ``"sampled"`` (the tracker's): only the needed pixels are rasterised
  (``recon.raster.rasterize_points``) and composited; no whole-image buffer per particle; no blur.
* ``"images"`` (the slow reference, and the paper's blurred layers): whole images per particle
  and view (``track.render``), composited, blurred like the observation around the pixels, read there.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import NamedTuple, Sequence

import cv2
import numba as nb
import numpy as np

from recon.camera import Camera, project_all
from recon.colour import rgb_to_lab
from recon.raster import PointRaster, PointTargets, point_targets, rasterize_points
from recon.skinning import blend_matrix, skin_blended
from recon.template import Template

from .likelihood import Observation
from .render import ParticleRenderer, can_cull, scale_image

PATHS = ("sampled", "images")
COLOUR_SPACES = ("lab", "rgb")


class EnergyResult(NamedTuple):
    energies: np.ndarray          # (P,)
    per_view: np.ndarray          # (P, C)
    pixel_errors: list            # C arrays (K_c,), at the working-level pixels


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
def _group_means(rgb, mask, first, out_rgb, out_mask):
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
    lab = np.ascontiguousarray(lab, np.float32)
    observed = np.ascontiguousarray(observed, np.float32)
    if lab.ndim != 3 or lab.shape[1:] != observed.shape or observed.shape[-1:] != (3,):
        raise ValueError(f"need lab (n, K, 3) and observed (K, 3), got {lab.shape} and {observed.shape}")
    out = np.zeros(lab.shape[1])
    _distance_sums(lab, observed, out)
    return out


def group_means(rgb: np.ndarray, mask: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Synthesised ``rgb (n, M, 3)`` and silhouette ``mask (n, M)`` at working pixels grouped by
    level pixel (group ``k`` is ``first[k]:first[k + 1]``) -> the groups' mean colours
    ``(n, K, 3)`` float32 and whether at least half of each group is covered ``(n, K)``."""
    rgb = np.ascontiguousarray(rgb, np.float32)
    mask = np.ascontiguousarray(mask, np.bool_)
    first = np.ascontiguousarray(first, np.int64)
    if np.any(np.diff(first) < 1) or first[0] != 0 or first[-1] != rgb.shape[1]:
        raise ValueError("groups must be non-empty and cover the pixels in order")
    out_rgb = np.empty((rgb.shape[0], len(first) - 1, 3), np.float32)
    out_mask = np.empty((rgb.shape[0], len(first) - 1), np.bool_)
    _group_means(rgb, mask, first, out_rgb, out_mask)
    return out_rgb, out_mask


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


class StageClock:
    """Seconds spent in named stages (skinning, rasterising, ...), summed until ``take()``.
    Stages nest: a stage's time leaves out the stages timed inside it (so the stages of a frame
    add up to its time; "refining" is the local search's own work beyond the energies it asks for)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._inner: list[float] = []

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        self._inner.append(0.0)
        try:
            yield
        finally:
            elapsed = time.perf_counter() - t0
            inner = self._inner.pop()
            self.seconds[stage] = self.seconds.get(stage, 0.0) + elapsed - inner
            if self._inner:
                self._inner[-1] += elapsed

    def take(self) -> dict[str, float]:
        """The sums so far (rounded to 0.1 ms), and start again from zero."""
        out, self.seconds, self._inner = {k: round(v, 4) for k, v in self.seconds.items()}, {}, []
        return out


def blur_images(images: np.ndarray, blur: float) -> np.ndarray:
    """Gaussian blur of ``(C, H, W, 3)`` images by ``blur`` px (0: unchanged)."""
    if blur <= 0:
        return images
    return np.stack([cv2.GaussianBlur(im, (0, 0), blur) for im in images])


APPEARANCES = ("auto", "texture", "vertex")


def surface_texture(template: Template, cameras: Sequence[Camera], appearance: str = "auto"):
    """(texture for the rasteriser or None, mip level): what the synthesised views paint.
    ``"vertex"``: vertex colours; ``"texture"``: the template's texture (an error without one);
    ``"auto"``: the texture when there is one. The texture is taken at the mip level whose texels
    are closest to one pixel of ``cameras`` (the working level) on a body at the capture volume's
    centre (the median camera distance to the point nearest all optical axes), since the levels
    above average working pixels."""
    from recon.camera import view_centre
    from recon.texture import chart_mask, mip_image, mip_level, texel_mm

    if appearance not in APPEARANCES:
        raise ValueError(f"appearance must be one of {APPEARANCES}, got {appearance!r}")
    tex = template.texture
    if appearance == "vertex" or (appearance == "auto" and tex is None):
        return None, None
    if tex is None:
        raise ValueError("appearance 'texture' needs a template with a texture (recon build --texture-size)")
    centre = view_centre(cameras)
    pixel = float(np.median([np.linalg.norm(c.centre - centre) / c.K[0, 0] for c in cameras]))
    n_levels = int(np.log2(min(tex.image.shape[:2]))) + 1
    charts = chart_mask(tex)
    level = mip_level(texel_mm(template.vertices, template.faces, charts), pixel, n_levels)
    return (tex.uvs[tex.uv_faces], mip_image(tex.image, level, charts)), level


class ParticleEnergy:
    """The energy of poses of ``template`` seen by ``cameras`` (full resolution) over
    ``backgrounds`` (full resolution), at the working level ``scale``."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds: np.ndarray, likelihood, *,
                 scale: float = 0.5, chunk: int = 25, backend: str = "numba", path: str = "sampled",
                 appearance: str = "auto", colour_space: str = "rgb"):
        if not 0 < scale <= 1:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        if chunk < 1:
            raise ValueError("chunk must be >= 1")
        if path not in PATHS:
            raise ValueError(f"unknown energy path {path!r} (use one of {PATHS})")
        if colour_space not in COLOUR_SPACES:
            raise ValueError(f"colour_space must be one of {COLOUR_SPACES}, got {colour_space!r}")
        bgs = np.asarray(backgrounds)
        if bgs.ndim != 4 or len(bgs) != len(cameras):
            raise ValueError(f"backgrounds must be (C, H, W, 3) for {len(cameras)} cameras, got {bgs.shape}")
        self.scale, self.chunk, self.path = scale, chunk, path
        self.template = template
        self.blend = blend_matrix(template.vertices, template.weights)     # skinning's fixed factor, once
        self.colors = template.colors.astype(np.float32)
        self.cull = can_cull(template)
        self.cameras = [c.scaled(scale) for c in cameras]
        self.texture, self.mip = surface_texture(template, self.cameras, appearance)
        palette = self.colors if self.texture is None else self.texture[1].reshape(-1, 3)
        self.likelihood = likelihood.with_template(rgb_to_lab(palette))
        self.backgrounds = np.stack([scale_image(np.asarray(b), scale) for b in bgs]).astype(np.float32)
        # what the rasteriser interpolates and the levels average: RGB (converted per particle), or
        # Lab copies of the vertex colours, the texture and the backgrounds
        self.colour_space = colour_space
        lab = colour_space == "lab"
        self.synth_colors = rgb_to_lab(self.colors) if lab else self.colors
        self.synth_texture = (self.texture[0], rgb_to_lab(self.texture[1])) if lab and self.texture is not None else self.texture
        self.synth_backgrounds = rgb_to_lab(self.backgrounds) if lab else self.backgrounds
        self.renderer = None
        if path == "images":   # pyrender draws RGB (converted after compositing); numba draws either
            draws = lab and backend == "numba"
            self.renderer = ParticleRenderer(template, self.cameras, self.synth_backgrounds if draws else self.backgrounds,
                                             backend=backend, texture=self.synth_texture if draws else self.texture,
                                             colors=self.synth_colors if draws else None)
        self._maps: dict[float, LevelMap] = {}
        self._background_levels: dict = {}
        self.clock = StageClock()

    def level_map(self, factor: float) -> LevelMap:
        """The (cached) ``LevelMap`` of the level ``factor``."""
        if factor not in self._maps:
            _, H, W = self.shape
            self._maps[factor] = level_map(H, W, factor)
        return self._maps[factor]

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) at the working level."""
        c = self.cameras[0]
        return len(self.cameras), c.height, c.width

    def working_images(self, images: np.ndarray) -> np.ndarray:
        """Full-resolution frame ``(C, H0, W0, 3)`` -> ``(C, H, W, 3)`` float32 at the working level."""
        return np.stack([scale_image(np.asarray(im), self.scale) for im in images]).astype(np.float32)

    def _at_level(self, images: np.ndarray, factor: float, blur: float) -> np.ndarray:
        """Working-level ``(C, H, W, 3)`` images blurred by ``blur`` px and averaged over the
        level's pixels: ``(C, h * w, 3)``."""
        v = blur_images(images, blur).reshape(len(images), -1, 3)
        return v if factor == 1.0 else self.level_map(factor).average(v)

    def level(self, images: np.ndarray, *, factor: float = 1.0, blur: float = 0.0) -> Level:
        """The ``Level`` of a full-resolution frame ``(C, H0, W0, 3)``: the working-level images
        blurred by ``blur`` px and averaged over the areas of the level's pixels in the colour space
        the synthesised views are (RGB then converted to CIELab, or CIELab), and the backgrounds
        alike (once per level)."""
        if blur > 0 and self.path != "images":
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
            if factor != 1.0:
                m = self.level_map(factor)
                shape = (C, m.height, m.width, 3)
            else:
                shape = (C,) + self.backgrounds.shape[1:]
            ob = Observation(obs.reshape(shape), obs_lab, bgs.reshape(shape), bgs_lab)
            return Level(factor, blur, ob, self.likelihood.frame(ob))

    def project(self, poses: np.ndarray) -> np.ndarray:
        """(P, C, V, 2) pixel positions of the posed template's vertices at the working level."""
        return project_all(self.cameras, self.posed_vertices(poses))[0]

    def posed_vertices(self, poses: np.ndarray) -> np.ndarray:
        """(P, V, 3) the template skinned to ``poses (P, 25)`` (``Template.posed_vertices``, with
        the blend matrix computed once)."""
        return skin_blended(self.template.skeleton, self.blend, np.atleast_2d(poses))

    def all_pixels(self) -> list[np.ndarray]:
        C, H, W = self.shape
        return [np.arange(H * W) for _ in range(C)]

    def __call__(self, poses: np.ndarray, level: Level, pixels: list[np.ndarray], *, errors: bool = True) -> EnergyResult:
        """``errors=False`` skips the per-pixel errors (``pixel_errors`` then all zero)."""
        poses = np.atleast_2d(np.asarray(poses, float))
        C, H, W = self.shape
        if len(pixels) != C:
            raise ValueError(f"need a pixel set per view ({C}), got {len(pixels)}")
        pixels = [np.asarray(p, np.int64) for p in pixels]
        if level.factor == 1.0:     # the level's pixels are the working pixels
            lpix, inverse, members = pixels, [np.arange(len(p)) for p in pixels], None
        else:
            m = self.level_map(level.factor)
            lpix, inverse = zip(*(np.unique(m.of[p], return_inverse=True) for p in pixels), strict=True)
            members = [m.members(lp) for lp in lpix]
        work = pixels if members is None else [mb[0] for mb in members]
        P = len(poses)
        per_view = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in lpix]
        if self.path == "sampled":
            targets = point_targets(work, H, W, background=[self.synth_backgrounds[c].reshape(-1, 3)[px]
                                                             for c, px in enumerate(work)])
            K = int(targets.sizes.max()) if C else 0
            n = min(self.chunk, P) * C
            buffers = PointRaster(np.empty((n, K, 3), np.float32), np.empty((n, K), bool), np.empty((n, K), np.float32))
            synth = lambda x, blur, work: self._sampled(x, targets, buffers)     # noqa: E731
        else:
            synth = self._images
        for s in range(0, P, self.chunk):
            for c, (lab, mask) in enumerate(synth(poses[s:s + self.chunk], level.blur, work)):
                if len(lpix[c]) == 0:
                    continue
                if members is not None:     # area means over each level pixel's working pixels
                    lab, mask = group_means(lab, mask, members[c][1])
                per_view[s:s + len(lab), c], e = self._score(level, c, lab, mask, lpix[c], errors)
                err[c] += e
        return EnergyResult(per_view.mean(1), per_view, [e[i] / P for e, i in zip(err, inverse, strict=True)])

    def synthesise(self, poses: np.ndarray, pixels: list[np.ndarray], *, blur: float = 0.0) -> list:
        """Per view, the synthesised CIELab ``(P, K_c, 3)`` and silhouette ``(P, K_c)`` of ``poses``
        at working-level ``pixels`` (the path's way: only those pixels, or whole images blurred
        by ``blur`` px), over the mean backgrounds."""
        poses = np.atleast_2d(np.asarray(poses, float))
        if self.path == "images":
            views = self._images(poses, blur, pixels)
        else:
            C, H, W = self.shape
            targets = point_targets(pixels, H, W, background=[self.synth_backgrounds[c].reshape(-1, 3)[np.asarray(px)]
                                                              for c, px in enumerate(pixels)])
            views = self._sampled(poses, targets, None)
        return views if self.colour_space == "lab" else [(rgb_to_lab(col), m) for col, m in views]

    def _score(self, level: Level, c: int, lab: np.ndarray, mask: np.ndarray, px: np.ndarray,
               errors: bool = True) -> tuple[np.ndarray, np.ndarray | float]:
        """(n,) energies and (K,) summed Lab errors (0 when not ``errors``) of view ``c`` from
        synthesised colours ``(n, K, 3)`` (CIELab, or RGB in the "rgb" colour space)."""
        with self.clock("likelihood"):
            if self.colour_space == "rgb":
                lab = rgb_to_lab(lab)
            e = level.likelihood.view_energy(c, lab, mask, px)
            return e, (lab_distance_sums(lab, level.obs.lab[c][px]) if errors else 0.0)

    def _sampled(self, poses: np.ndarray, targets: PointTargets, out: PointRaster):
        """Per view, synthesised colours ``(n, K_c, 3)`` (in the colour space) and silhouette
        ``(n, K_c)`` at the working-level pixels of ``targets``: only those pixels rasterised (into
        ``out``)."""
        C, H, W = self.shape
        with self.clock("skinning"):
            V = self.posed_vertices(poses)                                     # (n, Vn, 3)
        n = len(V)
        with self.clock("projection"):
            uv, z = project_all(self.cameras, V)                               # (n, C, Vn, 2), (n, C, Vn)
        with self.clock("rasterising"):
            r = rasterize_points(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), self.template.faces, self.synth_colors,
                                 targets, view=np.tile(np.arange(C), n), cull_back_faces=self.cull,
                                 texture=self.synth_texture, out=out)
        col, mask = r.colour.reshape(n, C, -1, 3), r.mask.reshape(n, C, -1)
        return [(col[:, c, :k], mask[:, c, :k]) for c, k in enumerate(targets.sizes)]

    def _images(self, poses: np.ndarray, blur: float, pixels: list[np.ndarray]):
        """The same from whole rendered images (composited and blurred by ``blur`` px when > 0, in
        the colour space, as the observation is blurred)."""
        C, H, W = self.shape
        with self.clock("rendering"):
            r = self.renderer.render(poses, composite=blur > 0)
        drawn_rgb = self.colour_space == "rgb" or self.renderer.backend != "numba"
        rgb_out = drawn_rgb and self.colour_space == "lab"     # pyrender's RGB converted here for the Lab space
        bgs = self.backgrounds if drawn_rgb else self.synth_backgrounds
        out = []
        for c, px in enumerate(pixels):
            ys, xs = np.divmod(px, W)
            m = r.masks[:, c, ys, xs]                                           # (n, K)
            if blur > 0 and len(px):   # blur the composited view around the chosen pixels, then take them
                m3 = int(np.ceil(3 * blur)) + 1
                y0, y1 = max(ys.min() - m3, 0), min(ys.max() + m3 + 1, H)
                x0, x1 = max(xs.min() - m3, 0), min(xs.max() + m3 + 1, W)
                with self.clock("blurring"):
                    ims = r.images[:, c, y0:y1, x0:x1]
                    if rgb_out:
                        ims = rgb_to_lab(ims)
                    col = np.stack([cv2.GaussianBlur(im, (0, 0), blur)[ys - y0, xs - x0] for im in ims])
            else:
                col = np.where(m[..., None], r.images[:, c, ys, xs], bgs[c][ys, xs][None])
                if rgb_out:
                    col = rgb_to_lab(col)
            out.append((col.astype(np.float32), m))
        return out

    def full(self, poses: np.ndarray, level: Level) -> EnergyResult:
        """Energies on every pixel of every view (no sampling)."""
        return self(poses, level, self.all_pixels())
