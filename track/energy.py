"""Energies of many poses against one frame: poses + frame level + pixel sets -> ``EnergyResult``.

``ParticleEnergy`` holds the template, the cameras and mean backgrounds, and a likelihood
(``track.likelihood``). Pixels are chosen at the *working level* (full resolution x ``scale``);
a frame is compared at a ``Level``: an image-pyramid level ``factor`` times coarser than the
working level (1: the working level itself), optionally blurred by ``blur`` px, with the observed
images converted to CIELab and the likelihood built for them once. ``level(images, factor=,
blur=)`` makes one from a full-resolution frame. ``__call__(poses (P, 25), level, pixels)`` maps
the working-level pixels to the level's pixels, synthesises each particle's views there over the
mean backgrounds, and returns:

* ``energies (P,)`` — the mean over views of each view's energy (the paper's eq. 3);
* ``per_view (P, C)``;
* ``pixel_errors`` — per view ``(K_c,)`` at the working-level pixels given, the mean over particles
  of the CIELab distance between synthesised and observed colour at the level pixel each maps to
  (gradual sampling's error statistics).

Two paths compute the same thing (``path``):

* ``"sampled"`` (the tracker's): only the evaluated pixels are rasterised
  (``recon.raster.rasterize_points``), composited over the background and converted to Lab; no
  whole-image buffer per particle. It has no blur: coarse layers use coarser levels instead.
* ``"images"`` (the slow reference, and the paper's blurred layers): whole images per particle
  and view (``track.render``), composited, blurred like the observation around the sampled pixels,
  and read at them.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import NamedTuple, Sequence

import cv2
import numpy as np

from recon.camera import Camera, project_all
from recon.colour import rgb_to_lab
from recon.raster import rasterize_points
from recon.template import Template

from .likelihood import Observation, observation
from .render import ParticleRenderer, can_cull, scale_image

PATHS = ("sampled", "images")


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


class _Views(NamedTuple):
    cameras: list                 # Camera per view at the level
    backgrounds: np.ndarray       # (C, H, W, 3) float32
    renderer: object              # ParticleRenderer (images path) or None


class StageClock:
    """Seconds spent in named stages (skinning, rasterising, ...), summed until ``take()``."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0

    def take(self) -> dict[str, float]:
        """The sums so far (rounded to 0.1 ms), and start again from zero."""
        out, self.seconds = {k: round(v, 4) for k, v in self.seconds.items()}, {}
        return out


def blur_images(images: np.ndarray, blur: float) -> np.ndarray:
    """Gaussian blur of ``(C, H, W, 3)`` images by ``blur`` px (0: unchanged)."""
    if blur <= 0:
        return images
    return np.stack([cv2.GaussianBlur(im, (0, 0), blur) for im in images])


def level_pixels(pixels: np.ndarray, width: int, factor: float, level_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Working-level flat pixels ``(K,)`` (image ``width`` wide) -> the distinct pixels of a level
    ``factor`` times coarser (``level_shape`` = (H, W)) whose areas hold their centres, and for
    each input pixel the index of its level pixel."""
    px = np.asarray(pixels, np.int64)
    if factor == 1.0:
        return px, np.arange(len(px))
    H, W = level_shape
    y, x = np.divmod(px, width)
    ly = np.minimum(((y + 0.5) / factor).astype(np.int64), H - 1)
    lx = np.minimum(((x + 0.5) / factor).astype(np.int64), W - 1)
    return np.unique(ly * W + lx, return_inverse=True)


class ParticleEnergy:
    """The energy of poses of ``template`` seen by ``cameras`` (full resolution) over
    ``backgrounds`` (full resolution), at the working level ``scale``."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds: np.ndarray, likelihood, *,
                 scale: float = 0.5, chunk: int = 25, backend: str = "numba", path: str = "sampled"):
        if not 0 < scale <= 1:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        if chunk < 1:
            raise ValueError("chunk must be >= 1")
        if path not in PATHS:
            raise ValueError(f"unknown energy path {path!r} (use one of {PATHS})")
        bgs = np.asarray(backgrounds)
        if bgs.ndim != 4 or len(bgs) != len(cameras):
            raise ValueError(f"backgrounds must be (C, H, W, 3) for {len(cameras)} cameras, got {bgs.shape}")
        self.scale, self.chunk, self.path, self.backend = scale, chunk, path, backend
        self.full_cameras, self.full_backgrounds = list(cameras), bgs
        self.template = template
        self.colors = template.colors.astype(np.float32)
        self.cull = can_cull(template)
        self.likelihood = likelihood.with_template(rgb_to_lab(self.colors))
        self._views: dict[float, _Views] = {}
        self.clock = StageClock()
        self.cameras = self.views(1.0).cameras
        self.backgrounds = self.views(1.0).backgrounds

    def views(self, factor: float) -> _Views:
        """Cameras, backgrounds (and the images path's renderer) of the level ``factor`` (cached)."""
        if factor < 1:
            raise ValueError(f"a level is at least as coarse as the working level (factor >= 1), got {factor}")
        if factor not in self._views:
            s = self.scale / factor
            cams = [c.scaled(s) for c in self.full_cameras]
            bgs = np.stack([scale_image(np.asarray(b), s) for b in self.full_backgrounds]).astype(np.float32)
            ren = ParticleRenderer(self.template, cams, bgs, backend=self.backend) if self.path == "images" else None
            self._views[factor] = _Views(cams, bgs, ren)
        return self._views[factor]

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) at the working level."""
        c = self.cameras[0]
        return len(self.cameras), c.height, c.width

    def working_images(self, images: np.ndarray, factor: float = 1.0) -> np.ndarray:
        """Full-resolution frame ``(C, H0, W0, 3)`` -> ``(C, H, W, 3)`` float32 at the level ``factor``."""
        s = self.scale / factor
        return np.stack([scale_image(np.asarray(im), s) for im in images]).astype(np.float32)

    def level(self, images: np.ndarray, *, factor: float = 1.0, blur: float = 0.0) -> Level:
        """The ``Level`` of a full-resolution frame ``(C, H0, W0, 3)``."""
        if blur > 0 and self.path != "images":
            raise ValueError("blurred levels need the images path (path='images'); the sampled path uses coarser levels")
        v = self.views(factor)
        with self.clock("levels"):
            obs = observation(blur_images(self.working_images(images, factor), blur), blur_images(v.backgrounds, blur))
            return Level(factor, blur, obs, self.likelihood.frame(obs))

    def project(self, poses: np.ndarray) -> np.ndarray:
        """(P, C, V, 2) pixel positions of the posed template's vertices at the working level."""
        return project_all(self.cameras, self.template.posed_vertices(np.atleast_2d(poses)))[0]

    def all_pixels(self) -> list[np.ndarray]:
        C, H, W = self.shape
        return [np.arange(H * W) for _ in range(C)]

    def __call__(self, poses: np.ndarray, level: Level, pixels: list[np.ndarray]) -> EnergyResult:
        poses = np.atleast_2d(np.asarray(poses, float))
        C, H, W = self.shape
        if len(pixels) != C:
            raise ValueError(f"need a pixel set per view ({C}), got {len(pixels)}")
        v = self.views(level.factor)
        lshape = (v.cameras[0].height, v.cameras[0].width)
        mapped = [level_pixels(px, W, level.factor, lshape) for px in pixels]
        lpix = [m[0] for m in mapped]
        per_view, err = (self._sampled if self.path == "sampled" else self._images)(poses, level, v, lpix)
        return EnergyResult(per_view.mean(1), per_view, [e[m[1]] / len(poses) for e, m in zip(err, mapped, strict=True)])

    def _score(self, level: Level, c: int, rgb: np.ndarray, mask: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) energies and (K,) summed Lab errors of view ``c`` from synthesised RGB ``(n, K, 3)``."""
        with self.clock("likelihood"):
            lab = rgb_to_lab(rgb)
            e = level.likelihood.view_energy(c, lab, mask, px)
            return e, np.linalg.norm(lab - level.obs.lab[c][px][None], axis=2).sum(0)

    def _sampled(self, poses, level, v, lpix):
        P, C = len(poses), len(v.cameras)
        H, W = v.cameras[0].height, v.cameras[0].width
        per_view = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in lpix]
        bg = [v.backgrounds[c].reshape(-1, 3)[px] for c, px in enumerate(lpix)]
        for s in range(0, P, self.chunk):
            with self.clock("skinning"):
                V = self.template.posed_vertices(poses[s:s + self.chunk])        # (n, Vn, 3)
            n = len(V)
            with self.clock("projection"):
                uv, z = project_all(v.cameras, V)                              # (n, C, Vn, 2), (n, C, Vn)
            with self.clock("rasterising"):
                r = rasterize_points(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), self.template.faces, self.colors,
                                     lpix, H, W, view=np.tile(np.arange(C), n), background=bg, cull_back_faces=self.cull)
            col = r.colour.reshape(n, C, -1, 3)
            mask = r.mask.reshape(n, C, -1)
            for c, px in enumerate(lpix):
                if len(px):
                    K = len(px)
                    per_view[s:s + n, c], e = self._score(level, c, col[:, c, :K], mask[:, c, :K], px)
                    err[c] += e
        return per_view, err

    def _images(self, poses, level, v, lpix):
        P, C = len(poses), len(v.cameras)
        H, W = v.cameras[0].height, v.cameras[0].width
        blur = level.blur
        per_view = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in lpix]
        yx = [np.divmod(px, W) for px in lpix]
        for s in range(0, P, self.chunk):
            with self.clock("rendering"):
                r = v.renderer.render(poses[s:s + self.chunk], composite=blur > 0, uint8=True)
            n = len(r.masks)
            for c in range(C):
                ys, xs = yx[c]
                if len(ys) == 0:
                    continue
                m = r.masks[:, c, ys, xs]                                   # (n, K)
                if blur > 0:   # blur the composited view around the chosen pixels, then take them
                    m3 = int(np.ceil(3 * blur)) + 1
                    y0, y1 = max(ys.min() - m3, 0), min(ys.max() + m3 + 1, H)
                    x0, x1 = max(xs.min() - m3, 0), min(xs.max() + m3 + 1, W)
                    with self.clock("blurring"):
                        rgb = np.stack([cv2.GaussianBlur(im[y0:y1, x0:x1], (0, 0), blur)[ys - y0, xs - x0]
                                        for im in r.images[:, c]]).astype(np.float32)
                else:
                    rgb = np.where(m[..., None], r.images[:, c, ys, xs], v.backgrounds[c][ys, xs][None])
                per_view[s:s + n, c], e = self._score(level, c, rgb, m, lpix[c])
                err[c] += e
        return per_view, err

    def full(self, poses: np.ndarray, level: Level) -> EnergyResult:
        """Energies on every pixel of every view (no sampling)."""
        return self(poses, level, self.all_pixels())
