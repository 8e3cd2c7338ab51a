"""Energies of many poses against one frame: poses + frame + pixel sets -> ``EnergyResult``.

``ParticleEnergy`` holds the template's renderer at the working image level and a likelihood
(``track.likelihood``). Per frame and blur level, ``level(images, blur)`` makes a ``Level``: the
observed images blurred and converted to CIELab once, and the likelihood built for them once.
``__call__(poses (P, 25), level, pixels)`` renders the particles in chunks, composites the
synthesised views over the mean backgrounds, blurs them like the observation (around the
sampled pixels only), and returns:

* ``energies (P,)`` — the mean over views of each view's energy (the paper's eq. 3);
* ``per_view (P, C)``;
* ``pixel_errors`` — per view ``(K_c,)``, the mean over particles of the CIELab distance between
  synthesised and observed colour at each evaluated pixel (gradual sampling's error statistics).
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import cv2
import numpy as np

from recon.camera import Camera
from recon.colour import rgb_to_lab
from recon.template import Template

from .likelihood import Observation, observation
from .render import ParticleRenderer, scale_image


class EnergyResult(NamedTuple):
    energies: np.ndarray          # (P,)
    per_view: np.ndarray          # (P, C)
    pixel_errors: list            # C arrays (K_c,)


class Level(NamedTuple):
    """One frame at the working level, blurred by ``blur`` px, and the likelihood built for it."""
    blur: float
    obs: Observation
    likelihood: object


def blur_images(images: np.ndarray, blur: float) -> np.ndarray:
    """Gaussian blur of ``(C, H, W, 3)`` images by ``blur`` px (0: unchanged)."""
    if blur <= 0:
        return images
    return np.stack([cv2.GaussianBlur(im, (0, 0), blur) for im in images])


class ParticleEnergy:
    """The energy of poses of ``template`` seen by ``cameras`` over ``backgrounds``, at ``scale``."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds: np.ndarray, likelihood, *,
                 scale: float = 0.5, chunk: int = 25, backend: str = "numba"):
        if not 0 < scale <= 1:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        if chunk < 1:
            raise ValueError("chunk must be >= 1")
        bgs = np.asarray(backgrounds)
        if bgs.ndim != 4 or len(bgs) != len(cameras):
            raise ValueError(f"backgrounds must be (C, H, W, 3) for {len(cameras)} cameras, got {bgs.shape}")
        self.scale, self.chunk = scale, chunk
        self.cameras = [c.scaled(scale) for c in cameras]
        self.backgrounds = np.stack([scale_image(np.asarray(b), scale) for b in bgs]).astype(np.float32)
        self.renderer = ParticleRenderer(template, self.cameras, self.backgrounds, backend=backend)
        self.likelihood = likelihood.with_template(rgb_to_lab(template.colors.astype(np.float32)))
        self.template = template

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) at the working level."""
        return self.renderer.shape

    def working_images(self, images: np.ndarray) -> np.ndarray:
        """Full-resolution frame ``(C, H0, W0, 3)`` -> ``(C, H, W, 3)`` float32 at the working level."""
        return np.stack([scale_image(np.asarray(im), self.scale) for im in images]).astype(np.float32)

    def level(self, working: np.ndarray, blur: float) -> Level:
        """The ``Level`` of a frame already at the working level (``working_images``)."""
        obs = observation(blur_images(working, blur), blur_images(self.backgrounds, blur))
        return Level(blur, obs, self.likelihood.frame(obs))

    def project(self, poses: np.ndarray) -> np.ndarray:
        """(P, C, V, 2) pixel positions of the posed template's vertices at the working level."""
        V = self.template.posed_vertices(np.atleast_2d(poses))
        return np.stack([cam.project(V) for cam in self.cameras], axis=1)

    def all_pixels(self) -> list[np.ndarray]:
        C, H, W = self.shape
        return [np.arange(H * W) for _ in range(C)]

    def __call__(self, poses: np.ndarray, level: Level, pixels: list[np.ndarray]) -> EnergyResult:
        poses = np.atleast_2d(np.asarray(poses, float))
        C, H, W = self.shape
        if len(pixels) != C:
            raise ValueError(f"need a pixel set per view ({C}), got {len(pixels)}")
        P, blur = len(poses), level.blur
        per_view = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in pixels]
        yx = [np.divmod(px, W) for px in pixels]
        for s in range(0, P, self.chunk):
            r = self.renderer.render(poses[s:s + self.chunk], composite=blur > 0, uint8=True)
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
                    rgb = np.stack([cv2.GaussianBlur(v[y0:y1, x0:x1], (0, 0), blur)[ys - y0, xs - x0]
                                    for v in r.images[:, c]]).astype(np.float32)
                else:
                    rgb = np.where(m[..., None], r.images[:, c, ys, xs], self.backgrounds[c][ys, xs][None])
                lab = rgb_to_lab(rgb)
                per_view[s:s + n, c] = level.likelihood.view_energy(c, lab, m, pixels[c])
                err[c] += np.linalg.norm(lab - level.obs.lab[c][pixels[c]][None], axis=2).sum(0)
        return EnergyResult(per_view.mean(1), per_view, [e / P for e in err])

    def full(self, poses: np.ndarray, level: Level) -> EnergyResult:
        """Energies on every pixel of every view (no sampling)."""
        return self(poses, level, self.all_pixels())
