"""The annealed particle filter with gradual sampling (the paper's Algorithm 1), one frame at a time.

``Tracker.track_frame(images, state, rng)`` runs ``M`` layers over ``N`` particles (poses
``(N, 25)``), each layer:

1. particles from the temporal model (first layer, ``track.temporal``) or the last layer;
2. energies on the pixels gradual sampling chose (``track.sampling``; all pixels without it)
   (``track.energy``), coarse early and fine late: with ``resolution="pyramid"`` (the default) a
   layer whose schedule says ``blur`` px is compared at an image level ``level_factor(blur)`` =
   1 + blur / 2 times coarser than the working level, rounded to quarters, only the sampled
   pixels synthesised; ``resolution="blur"`` is the paper's form, whole images rendered at the
   working level and blurred by ``blur`` px (slower; kept for the ablation);
3. the block errors for the next layer's pixel choice (eq. 4-5);
4. ``lambda_m`` from the survival rate ``alpha`` and the weights (``track.annealing``);
5. resampling and a perturbation: ``P_m = P_{m-1} alpha`` (the paper, ``covariance="schedule"``)
   or, by default, Gaussian noise scaled to the surviving particles' own spread per DOF
   (``covariance="spread"``, Deutscher and Reid), folded into the joint limits. With
   ``partitions`` (partitioned annealing, Deutscher and Reid), the layers after the first diffuse
   one DOF group each in turn (torso, legs, arms), so that 200 particles search a few DOFs at a
   time instead of 25; ``partitions=""`` diffuses every DOF in every layer, as the paper does.

The estimate is the weighted mean of the last layer, then (``refine_iterations`` > 0) refined
by a local compass search on the full image at the working level (``track.refine``), and the
particle set moved with it for the next frame. Every random choice draws from the
``numpy.random.Generator`` passed in; each layer's lambda, survival rate, energies, pixels and
time go into the diagnostics.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from recon.arrays import checked
from recon.camera import Camera
from recon.decimate import decimate
from recon.skeleton import DOF_GROUPS, DOF_NAMES, NDOF
from recon.template import Template

from .annealing import anneal_layers, systematic_resample, weighted_mean, weighted_std
from .energy import ParticleEnergy
from .recovery import recover
from .refine import polish
from .sampling import GradualSampler, SamplingConfig
from .temporal import DEFAULT_SIGMA0, ParticleSet, TemporalConfig, predict, reflect, sigma_vector
from .views import APPEARANCES, COLOUR_SPACES, appearance_problem


# settings that take one of a few values
CHOICES = {"colour_space": COLOUR_SPACES, "appearance": APPEARANCES, "resolution": ("pyramid", "blur"),
           "covariance": ("spread", "schedule"), "refine_pixels": ("region", "full")}


@dataclass
class APFConfig:
    """The tracker's settings; every field can be given in ``track run --config``."""
    particles: int = 200
    layers: int = 10
    alpha: float = 0.5                 # survival rate of every layer
    gradual: bool = True               # gradual sampling (blur schedule + NEP block sampling)
    block: int = 16                    # block size, pixels at the working level
    beta_first: float = 1.0            # beta_m, decreasing linearly over the layers
    beta_last: float = 0.2
    blur_first: float = 2.0            # Gaussian blur sigma (px at the working level), first layer
    blur_last: float = 0.0
    resolution: str = "pyramid"        # "pyramid": coarser image levels for blurred layers; "blur": blurred images
    distance: str = "silhouette"       # gradual sampling's distance from the body: "silhouette" or "centroid"
    sigma_px: float = 24.0             # silhouette distance kept at full weight (px)
    min_block_pixels: int = 4          # floor per block the body touches
    min_view_pixels: int = 600         # floor per view
    scale: float = 0.5                 # working image level (0.5: 328x245 for HumanEva's 656x490)
    chunk: int = 25                    # particles rendered at once (bounds memory)
    moved_faces: bool = True           # a batch turning a few limbs of one pose drawn from its moved faces (track.moved)
    render_faces: int = 0              # decimate the template to this many faces for rendering, texture re-sampled (0: as is)
    appearance: str = "auto"           # "auto" (the texture if the template has one), "texture" or "vertex" colours
    colour_space: str = "rgb"          # views synthesised and levels averaged in "rgb" and converted, or in "lab"
    covariance: str = "spread"         # "spread" (surviving particles' spread) or "schedule" (P_m = P_{m-1} alpha)
    spread_factor: float = 0.7         # spread covariance: noise std = factor x particles' std
    spread_floor: float = 0.05         # ... but at least this fraction of sigma0
    partitions: str = "torso,legs,arms"  # layers after the first perturb one DOF group each, in turn ("": all DOFs)
    propagate: bool = True             # the first layer resamples the last frame's particles
    root_velocity: float = 0.7         # damped root velocity in the temporal model (0: none)
    p0_scale: float = 1.0              # multiplies sigma0
    limb_proposals: float = 0.0        # fraction of the first layer's particles that search one limb widely
    limb_recovery: bool = False        # after each frame, a lost forearm or shin put back from the silhouettes (track.recovery)
    limb_scale: float = 4.0            # ... with this many times sigma0
    refine_iterations: int = 12        # local compass search after the last layer (0: none)
    refine_step: float = 0.5           # its first step per DOF, in units of sigma0
    refine_pixels: str = "region"      # "region": the blocks near the estimate's projection; "full": every pixel
    refine_stride: int = 1             # every refine_stride-th pixel in x and y (2 measured worse)
    refine_limbs: int = 0              # then each limb searched on its own pixels for this many iterations (0: not)
    limb_grid_every: int = 5           # after every k-th frame each limb tried at its grid on the full-image energy (0: never)
    limb_grid_iterations: int = 6      # the compass search from the grid's best configuration
    limb_hold: bool = True             # then each limb's DOFs from the last frame's estimate kept where the full-image energy is lower
    polish_iterations: int = 12        # last, a compass search on the full-image energy for this many iterations (0: none)
    sigma0: dict = field(default_factory=lambda: dict(DEFAULT_SIGMA0))

    def check(self) -> None:
        """ValueError naming the first setting that is out of range or not one of its choices."""
        check_config(self)

    def sigma_vector(self) -> np.ndarray:
        """(25,) the temporal model's per-DOF standard deviations (rad, mm for the root)."""
        return sigma_vector(self.sigma0)

    def sampling(self) -> SamplingConfig:
        """Gradual sampling's settings."""
        return SamplingConfig(block=self.block, beta_first=self.beta_first, beta_last=self.beta_last,
                              blur_first=self.blur_first, blur_last=self.blur_last, distance=self.distance,
                              sigma_px=self.sigma_px, min_block=self.min_block_pixels, min_view=self.min_view_pixels)

    def temporal(self) -> TemporalConfig:
        """The temporal model's settings."""
        return TemporalConfig(propagate=self.propagate, root_velocity=self.root_velocity, p0_scale=self.p0_scale,
                              limb_proposals=self.limb_proposals, limb_scale=self.limb_scale)

    def schedule(self, m: int) -> tuple[float, float]:
        """(beta_m, blur_m) of layer m (0-based); no blur without gradual sampling."""
        beta, blur = self.sampling().schedule(m, self.layers)
        return beta, (blur if self.gradual else 0.0)

    def refine_steps(self) -> np.ndarray:
        """(25,) the refinement's first step per DOF (the polish starts at half of it)."""
        return self.refine_step * self.sigma_vector() * self.p0_scale

    def level_of(self, blur: float) -> tuple[float, float]:
        """(factor, blur) of the image level a layer with schedule ``blur`` is compared at."""
        if self.resolution == "blur":
            return 1.0, blur
        return level_factor(blur), 0.0


def level_factor(blur: float) -> float:
    """How much coarser than the working level a layer of schedule ``blur`` px is compared:
    1 + blur / 2, rounded to quarters (so a few levels serve all layers)."""
    return round(4 * (1 + max(blur, 0.0) / 2)) / 4


def check_config(cfg: "APFConfig") -> None:
    """ValueError naming the first setting of ``cfg`` that is out of range or not one of its choices."""
    for ok, why in ((2 <= cfg.particles <= 100_000 and 1 <= cfg.layers <= 200, "particles 2..100000, layers 1..200"),
                    (0 < cfg.alpha < 1, "alpha (survival rate) must be in (0, 1)"),
                    (0 < cfg.scale <= 1, "scale must be in (0, 1]"),
                    (cfg.chunk >= 1, "chunk (particles rendered at once) must be >= 1"),
                    (cfg.render_faces == 0 or cfg.render_faces >= 500,
                     "render_faces must be 0 (render the template as it is) or at least 500 faces"),
                    (0 < cfg.p0_scale <= 100, "p0_scale must be in (0, 100]")):
        if not ok:
            raise ValueError(why)
    for name, choices in CHOICES.items():
        if getattr(cfg, name) not in choices:
            raise ValueError(f"{name} must be one of {choices}, got {getattr(cfg, name)!r}")
    if min(cfg.limb_grid_every, cfg.limb_grid_iterations, cfg.polish_iterations) < 0:
        raise ValueError("limb_grid_every, limb_grid_iterations and polish_iterations must be >= 0")
    if cfg.refine_iterations < 0 or cfg.refine_limbs < 0 or not cfg.refine_step > 0 or cfg.refine_stride < 1:
        raise ValueError("refine_iterations and refine_limbs must be >= 0, refine_step > 0 and refine_stride >= 1")
    if not (cfg.spread_factor > 0 and cfg.spread_floor >= 0):
        raise ValueError("spread_factor must be > 0 and spread_floor >= 0")
    cfg.sampling().check()
    cfg.temporal().check()
    partition_masks(cfg.partitions)
    sigma_vector(cfg.sigma0)


def partition_masks(spec: str) -> list[np.ndarray]:
    """(25,) bool masks of the partitions in ``spec``: comma-separated, each a DOF group or groups
    joined by ``+`` ("torso,legs,arms", "root,legs,arms+neck"; "" for none)."""
    parts = [p.strip() for p in spec.split(",") if p.strip()]
    names = [n.strip() for p in parts for n in p.split("+")]
    unknown = [n for n in names if n not in DOF_GROUPS]
    if unknown:
        raise ValueError(f"unknown DOF group(s) {unknown} in partitions (use {sorted(DOF_GROUPS)})")
    return [np.isin(DOF_NAMES, sum((DOF_GROUPS[n.strip()] for n in p.split("+")), ())) for p in parts]


class FrameResult(NamedTuple):
    """What ``Tracker.track_frame`` returns for one frame."""
    pose: np.ndarray              # (25,) the estimate
    particles: ParticleSet        # the last layer, for the next frame's temporal model
    layers: list                  # per-layer diagnostics
    stages: dict                  # seconds per stage (skinning, rasterising, likelihood, sampling, ...)
    refine: dict | None = None    # the local search's start and end energies, evaluations (None: off)
    recovery: dict | None = None  # the limbs found lost and put back (track.recovery; None: off)


def _blas_on_one_thread(method):
    """The numba kernels use both cores; BLAS (the skinning's product) on its own threads would
    fight them for the cores after each call (measured: rasterising 4.2 s a frame against 2.5)."""
    @functools.wraps(method)
    def wrapped(*args, **kwargs):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return method(*args, **kwargs)
    return wrapped


class Tracker:
    """APF over one template, a set of cameras and their backgrounds (full resolution)."""

    def __init__(self, template: Template, cameras: list[Camera], backgrounds: np.ndarray, likelihood,
                 config: APFConfig | None = None, *, backend: str = "numba"):
        self.config = config or APFConfig()
        self.config.check()
        problem = appearance_problem(template, self.config.appearance)
        if problem:
            raise ValueError(problem)
        if self.config.render_faces and len(template.faces) > self.config.render_faces:
            template = decimate(template, self.config.render_faces)
        self.template = template
        self.energy = ParticleEnergy(template, cameras, backgrounds, likelihood, scale=self.config.scale,
                                     chunk=self.config.chunk, backend=backend, appearance=self.config.appearance,
                                     colour_space=self.config.colour_space, moved=self.config.moved_faces,
                                     path="sampled" if self.config.resolution == "pyramid" else "images")
        C, H, W = self.energy.shape
        self.sampler = GradualSampler(self.config.sampling(), H, W, C, self.energy.view_sizes)
        self._sigma0 = self.config.sigma_vector()
        self._partitions = partition_masks(self.config.partitions)

    @_blas_on_one_thread
    def track_frame(self, images: np.ndarray, estimate: np.ndarray, rng: np.random.Generator, *,
                    previous: ParticleSet | None = None, velocity: np.ndarray | None = None,
                    limb_grid: bool = False) -> FrameResult:
        """Track one frame ``images (C, H, W, 3)`` from the last frame's ``estimate (25,)``, the last
        frame's particles ``previous`` and the root's ``velocity`` (25,) per frame (the temporal model).
        ``limb_grid``: after the refinement, each limb tried at its grid (``track.refine.limb_grid_search``)."""
        cfg = self.config
        estimate = checked("estimate", estimate, (NDOF,), dtype=float)
        x = predict(cfg.particles, estimate, self._sigma0, rng, previous=previous, velocity=velocity,
                    config=cfg.temporal())
        self.energy.clock.take()
        self.sampler.start_frame(rng)
        levels: dict = {}
        diags: list[dict] = []

        def evaluate(m: int, x: np.ndarray) -> np.ndarray:
            t0 = time.perf_counter()
            beta, blur = cfg.schedule(m)
            key = self.config.level_of(blur)
            if key not in levels:
                levels[key] = self.energy.level(images, factor=key[0], blur=key[1])
            body = body_points(self.energy, x, rng) if cfg.gradual else None
            with self.energy.clock("sampling"):
                pixels = self.sampler.pixels(beta, body, rng) if cfg.gradual else self.energy.all_pixels()
            res = self.energy(x, levels[key], pixels) if cfg.gradual else self.energy.full(x, levels[key])
            if cfg.gradual:
                with self.energy.clock("sampling"):
                    self.sampler.update(pixels, res.pixel_errors)
            diags.append({"layer": m + 1, "energy_min": float(res.energies.min()),
                          "energy_mean": float(res.energies.mean()), "beta": beta, "blur_px": blur, "level_factor": key[0],
                          "pixels_per_view": float(np.mean([len(p) for p in pixels])),
                          "seconds": round(time.perf_counter() - t0, 4)})
            return res.energies

        def perturb(m: int, x: np.ndarray, w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
            with self.energy.clock("resampling"):
                return perturb_particles(x, w, rng, cfg, self._sigma0, self._partitions, layer=m + 1)

        x, last, history = anneal_layers(x, evaluate, perturb, layers=cfg.layers, alpha=cfg.alpha, rng=rng)
        for d, layer in zip(diags, history, strict=True):
            d.update({"lambda": layer.lam, "survival": layer.survival})
        est = reflect(weighted_mean(x, last.weights))
        est, x, refined = polish(self.energy, self.sampler.grid, levels, images, est, x, cfg,
                                 cfg.refine_steps(), limb_grid=limb_grid, held=estimate)
        recovered = None
        if cfg.limb_recovery:
            est, x, recovered = recover(self.energy, images, est, x, levels)
        return FrameResult(est, ParticleSet(x, last.weights), diags, self.energy.clock.take(), refined, recovered)


def body_points(energy: ParticleEnergy, x: np.ndarray, rng: np.random.Generator, k: int = 16) -> list[np.ndarray]:
    """Where the bodies are: per view, the projected vertices (k, V, 2) px of up to ``k`` of the
    particles ``x`` (N, 25), drawn without replacement."""
    pick = x if len(x) <= k else x[rng.choice(len(x), k, replace=False)]
    with energy.clock("sampling"):
        uv = energy.project(pick)                              # (k, C, V, 2)
    return [uv[:, c] for c in range(uv.shape[1])]


def perturb_particles(x: np.ndarray, w: np.ndarray, rng: np.random.Generator, cfg: APFConfig, sigma0: np.ndarray,
                      partitions: list[np.ndarray], *, layer: int) -> np.ndarray:
    """Particles ``x`` (N, 25) resampled by weights ``w`` (N,) and diffused for layer ``layer``
    (1-based): noise of std ``sigma0 * p0_scale * sqrt(alpha^layer)`` (``covariance="schedule"``,
    the paper's P_m = P_{m-1} alpha) or the survivors' spread (``"spread"``), on the DOFs of the
    layer's partition only (all without partitions), folded into the joint limits."""
    sig0 = sigma0 * cfg.p0_scale
    if cfg.covariance == "schedule":
        std = sig0 * np.sqrt(cfg.alpha ** layer)
    else:
        std = np.maximum(cfg.spread_factor * weighted_std(x, w), cfg.spread_floor * sig0)
    if partitions:
        std = std * partitions[(layer - 1) % len(partitions)]
    idx = systematic_resample(w, rng)
    return reflect(x[idx] + rng.normal(0, 1, x.shape) * std)
