"""The annealed particle filter with gradual sampling (the paper's Algorithm 1).

For each frame, ``M`` layers over ``N`` particles (poses ``(N, 25)``):

1. the first layer is drawn from the temporal model: the last frame's estimate plus Gaussian
   noise of covariance ``P0`` (per-DOF standard deviations ``sigma0``), within the joint limits;
2. every particle's energy ``E`` is evaluated on the pixels gradual sampling chose (all pixels
   without it), on images blurred by the layer's ``blur`` (sharper each layer), and the error
   statistics per block are averaged over the particles;
3. ``NEP`` per block for the next layer from eq. (4)-(5): ``N_i beta_m err_i / max err``, decayed
   by a Gaussian of the distance from the body's projected centroid ``C_bo`` beyond ``sigma`` (the
   T-pose's projected radius);
4. ``lambda_m`` solves ``alpha N sum w^2 = (sum w)^2`` with ``w = exp(-lambda E)`` (bisection with
   SciPy's ``brentq``; weights kept in log space);
5. weights, systematic resampling, and perturbation by ``P_m = P_{m-1} alpha_m``, clipped to the
   joint limits.

The estimate is the weighted mean of the last layer. Every random choice draws from the
``numpy.random.Generator`` passed in; ``diagnostics`` records each layer's lambda, survival rate,
energies, pixels evaluated and time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import brentq

from recon.camera import Camera
from recon.skeleton import DOF_NAMES, LOWER, NDOF, UPPER
from recon.template import Template

from .likelihood import to_lab
from .render import ParticleRenderer, scale_image

# default temporal-model noise per DOF (P0 = diag(sigma0^2)): mm for the root, radians otherwise
DEFAULT_SIGMA0 = {
    "root_tx": 40.0, "root_ty": 40.0, "root_tz": 20.0,
    "root_rz": 0.10, "root_rx": 0.05, "root_ry": 0.05,
    "neck_rx": 0.10, "neck_ry": 0.08, "neck_rz": 0.10,
    "l_shoulder_ry": 0.20, "l_shoulder_rz": 0.25, "l_shoulder_rx": 0.20, "l_elbow": 0.25,
    "r_shoulder_ry": 0.20, "r_shoulder_rz": 0.25, "r_shoulder_rx": 0.20, "r_elbow": 0.25,
    "l_hip_rx": 0.20, "l_hip_ry": 0.08, "l_hip_rz": 0.10, "l_knee": 0.25,
    "r_hip_rx": 0.20, "r_hip_ry": 0.08, "r_hip_rz": 0.10, "r_knee": 0.25,
}


@dataclass
class APFConfig:
    particles: int = 200
    layers: int = 10
    alpha: float = 0.5                 # survival rate of every layer
    gradual: bool = True               # gradual sampling (blur schedule + NEP block sampling)
    block: int = 16                    # block size, pixels at the working level
    beta_first: float = 1.0            # beta_m, decreasing linearly over the layers
    beta_last: float = 0.2
    blur_first: float = 2.0            # Gaussian blur sigma (px at the working level), first layer
    blur_last: float = 0.0
    scale: float = 0.5                 # working image level (0.5: 328x245 for HumanEva's 656x490)
    min_block_pixels: int = 2          # a block that keeps any weight is sampled at least this much
    chunk: int = 25                    # particles rendered at once (bounds memory)
    render_faces: int = 3000           # the template is decimated to this many faces for rendering (0: as is)
    sigma0: dict = field(default_factory=lambda: dict(DEFAULT_SIGMA0))

    def check(self) -> None:
        if self.particles < 2 or self.layers < 1:
            raise ValueError("need at least 2 particles and 1 layer")
        if not 0 < self.alpha < 1:
            raise ValueError("alpha (survival rate) must be in (0, 1)")
        if not 0 < self.scale <= 1:
            raise ValueError("scale must be in (0, 1]")
        unknown = set(self.sigma0) - set(DOF_NAMES)
        if unknown:
            raise ValueError(f"sigma0 names unknown DOFs: {sorted(unknown)}")

    def sigma_vector(self) -> np.ndarray:
        return np.array([self.sigma0.get(n, 0.0) for n in DOF_NAMES], float)

    def schedule(self, m: int) -> tuple[float, float]:
        """(beta_m, blur_m) of layer m (0-based)."""
        t = m / max(self.layers - 1, 1)
        beta = self.beta_first + (self.beta_last - self.beta_first) * t
        blur = self.blur_first + (self.blur_last - self.blur_first) * t
        return beta, (blur if self.gradual else 0.0)


def solve_lambda(energies: np.ndarray, alpha: float) -> float:
    """lambda with alpha N sum w^2 = (sum w)^2, w = exp(-lambda (E - min E))."""
    e = np.asarray(energies, float) - np.min(energies)
    n = len(e)
    if np.ptp(e) <= 0:
        return 0.0

    def f(lam):
        lw = -lam * e
        w = np.exp(lw - lw.max())
        return w.sum() ** 2 / (n * (w * w).sum()) - alpha

    hi = 1.0 / max(np.ptp(e), 1e-12)
    while f(hi) > 0:
        hi *= 2.0
        if hi > 1e12:
            return hi
    return float(brentq(f, 0.0, hi, xtol=1e-12 * hi, rtol=1e-10))


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    w = np.asarray(weights, float)
    c = np.cumsum(w / w.sum())
    u = (rng.random() + np.arange(len(w))) / len(w)
    return np.minimum(np.searchsorted(c, u), len(w) - 1)


class Tracker:
    """APF over one template, a set of cameras and their backgrounds (full resolution)."""

    def __init__(self, template: Template, cameras: list[Camera], backgrounds: np.ndarray, likelihood,
                 config: APFConfig | None = None, *, backend: str = "numba"):
        self.config = config or APFConfig()
        self.config.check()
        if self.config.render_faces and len(template.faces) > self.config.render_faces:
            from recon.generic import decimate

            template = decimate(template, self.config.render_faces)
        self.template = template
        s = self.config.scale
        self.cameras = [c.scaled(s) for c in cameras]
        self.backgrounds = np.stack([scale_image(np.asarray(b), s) for b in backgrounds]).astype(np.float32)
        self.renderer = ParticleRenderer(template, self.cameras, self.backgrounds, backend=backend)
        self.likelihood = likelihood
        C, H, W = self.renderer.shape
        b = self.config.block
        self.by, self.bx = int(np.ceil(H / b)), int(np.ceil(W / b))
        yy, xx = np.mgrid[0:H, 0:W]
        self.block_of = ((yy // b) * self.bx + xx // b).ravel()                 # block id per pixel
        self.block_pixels = [np.flatnonzero(self.block_of == k) for k in range(self.by * self.bx)]
        self.block_centres = np.array([[(k % self.bx + 0.5) * b, (k // self.bx + 0.5) * b]
                                       for k in range(self.by * self.bx)])
        # sigma: the scattering radius of the T-pose template's projection, per view
        rest = template.posed_vertices(template.skeleton.rest_pose())[0]
        self.sigma_px = []
        for cam in self.cameras:
            uv = cam.project(rest)
            self.sigma_px.append(float(np.sqrt(np.mean(np.sum((uv - uv.mean(0)) ** 2, axis=1)))))

    # -- energies ----------------------------------------------------------------------
    def _observe(self, images: np.ndarray, blur: float) -> np.ndarray:
        obs = np.stack([scale_image(np.asarray(im), self.config.scale) for im in images]).astype(np.float32)
        if blur > 0:
            obs = np.stack([cv2.GaussianBlur(o, (0, 0), blur) for o in obs])
        return obs

    def energies(self, poses: np.ndarray, obs: np.ndarray, pixels: list[np.ndarray], blur: float,
                 obs_lab: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        """(P,) energies and, per view, the mean per-pixel Lab error over particles at ``pixels``."""
        C = len(self.cameras)
        P = len(poses)
        _, H, W = self.renderer.shape
        E = np.zeros((P, C))
        err = [np.zeros(len(px)) for px in pixels]
        yx = [np.divmod(px, W) for px in pixels]
        for s in range(0, P, self.config.chunk):
            r = self.renderer.render(poses[s:s + self.config.chunk], composite=blur > 0, uint8=True)
            n = len(r.masks)
            for c in range(C):
                ys, xs = yx[c]
                m = r.masks[:, c, ys, xs]                                   # (n, K)
                if blur > 0:   # blur the composited view around the chosen pixels, then take them
                    m3 = int(np.ceil(3 * blur)) + 1
                    y0, y1 = max(ys.min() - m3, 0), min(ys.max() + m3 + 1, H)
                    x0, x1 = max(xs.min() - m3, 0), min(xs.max() + m3 + 1, W)
                    rgb = np.stack([cv2.GaussianBlur(v[y0:y1, x0:x1], (0, 0), blur)[ys - y0, xs - x0]
                                    for v in r.images[:, c]]).astype(np.float32)
                else:
                    rgb = np.where(m[..., None], r.images[:, c, ys, xs], self.backgrounds[c][ys, xs][None])
                lab = to_lab(rgb)
                E[s:s + n, c] = self.likelihood.view_energy(c, lab, m, pixels[c])
                err[c] += np.abs(lab - obs_lab[c][pixels[c]][None]).sum(2).sum(0)
        return E.mean(1), [e / P for e in err]

    def _all_pixels(self) -> list[np.ndarray]:
        _, H, W = self.renderer.shape
        return [np.arange(H * W) for _ in self.cameras]

    def nep_pixels(self, err_blocks: list[np.ndarray] | None, beta: float, centres_px: list[np.ndarray],
                   rng: np.random.Generator) -> list[np.ndarray]:
        """Pixels per view for the next layer from eq. (4)-(5)."""
        out = []
        nb = self.by * self.bx
        for c in range(len(self.cameras)):
            if err_blocks is None:
                ratio = np.ones(nb)
            else:
                e = err_blocks[c]
                ratio = e / e.max() if e.max() > 0 else np.ones(nb)
            eta = beta * ratio
            Ni = np.array([len(p) for p in self.block_pixels], float)
            dist = np.linalg.norm(self.block_centres - centres_px[c], axis=1)
            sig = self.sigma_px[c]
            # eq. (4) as printed: inside sigma the block keeps N_i eta; beyond it the Gaussian density
            # 1/sqrt(2 pi sigma^2) exp(-d^2 / 2 sigma^2) (per pixel) scales it down
            decay = np.where(dist < sig, 1.0, np.exp(-dist ** 2 / (2 * sig ** 2)) / np.sqrt(2 * np.pi * sig ** 2))
            nep = Ni * eta * decay
            k = np.where(nep >= 0.5, np.maximum(np.rint(nep), self.config.min_block_pixels), 0).astype(int)
            k = np.minimum(k, Ni.astype(int))
            chosen = [rng.choice(self.block_pixels[i], k[i], replace=False) for i in np.flatnonzero(k)]
            out.append(np.sort(np.concatenate(chosen)) if chosen else np.arange(0))
        return out

    def _block_errors(self, pixels: list[np.ndarray], err: list[np.ndarray]) -> list[np.ndarray]:
        nb = self.by * self.bx
        out = []
        for px, e in zip(pixels, err):
            blk = self.block_of[px]
            s = np.bincount(blk, weights=e, minlength=nb)
            n = np.bincount(blk, minlength=nb)
            out.append(np.where(n > 0, s / np.maximum(n, 1), 0.0))
        return out

    def _centres(self, pose: np.ndarray) -> list[np.ndarray]:
        J = self.template.skeleton.joint_centres(pose[None])[0]
        c3 = J.mean(0)
        return [cam.project(c3) for cam in self.cameras]

    # -- one frame ---------------------------------------------------------------------
    def track_frame(self, images: np.ndarray, prev_pose: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, list[dict]]:
        cfg = self.config
        sig = cfg.sigma_vector()
        x = np.clip(prev_pose[None] + rng.normal(0, 1, (cfg.particles, NDOF)) * sig, LOWER, UPPER)
        diags = []
        err_blocks = None
        centres = self._centres(prev_pose)
        cov_scale = 1.0
        cache: dict[float, tuple] = {}
        for m in range(cfg.layers):
            t0 = time.perf_counter()
            beta, blur = cfg.schedule(m)
            key = round(blur, 3)
            if key not in cache:
                obs = self._observe(images, blur)
                cache[key] = (obs, [to_lab(o).reshape(-1, 3) for o in obs])
            obs, obs_lab = cache[key]
            self.likelihood.set_frame(obs, self.backgrounds)
            pixels = self.nep_pixels(err_blocks, beta, centres, rng) if cfg.gradual else self._all_pixels()
            E, err = self.energies(x, obs, pixels, blur, obs_lab)
            if cfg.gradual:
                err_blocks = self._block_errors(pixels, err)
            lam = solve_lambda(E, cfg.alpha)
            lw = -lam * (E - E.min())
            w = np.exp(lw - lw.max())
            survival = float(w.sum() ** 2 / (len(w) * (w * w).sum()))
            est = (w[:, None] * x).sum(0) / w.sum()
            centres = self._centres(est)
            diags.append({"layer": m + 1, "lambda": lam, "survival": survival, "energy_min": float(E.min()),
                          "energy_mean": float(E.mean()), "beta": beta, "blur_px": blur,
                          "pixels_per_view": float(np.mean([len(p) for p in pixels])),
                          "seconds": round(time.perf_counter() - t0, 4)})
            if m == cfg.layers - 1:
                return np.clip(est, LOWER, UPPER), diags
            idx = systematic_resample(w, rng)
            cov_scale *= cfg.alpha                      # P_m = P_{m-1} alpha_m
            x = np.clip(x[idx] + rng.normal(0, 1, x.shape) * sig * np.sqrt(cov_scale), LOWER, UPPER)
        raise AssertionError("unreachable")
