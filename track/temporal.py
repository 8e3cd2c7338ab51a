"""The temporal model: where a frame's first annealing layer draws its particles from.

``predict`` (Deutscher, Blake and Reid's APF; the paper's Algorithm 1, step 1) takes the last
frame's particle set and weights (``ParticleSet``) and resamples it, so that more than one
hypothesis can survive from frame to frame (``propagate=False``: every particle starts from the
last estimate, as the first version of this tracker did). It then adds a damped velocity of the
root (its translation moves tens of mm a frame while a Gaussian around the last pose has no
direction) and Gaussian noise of per-DOF standard deviations ``sigma0`` (``P0``), and folds the
result back inside the joint limits by reflection (clipping would pile particles onto the
limits). A fraction ``limb_proposals`` of the particles search one limb (an arm or a leg, drawn
at random) ``limb_scale`` times wider than ``sigma0``: a limb the filter has lost (its particles
all in a wrong basin of the likelihood, where ``sigma0`` of frame-to-frame motion never reaches
the right one) can be found again, and the annealing discards these particles where the limb
was not lost.

``DEFAULT_SIGMA0`` was learned from motion statistics: the standard deviation of the
frame-to-frame change of each DOF at 60 fps in the CMU clips 131_01-03 retargeted onto the
generic skeleton (``motion_sigma``), times a margin, with floors for the DOFs those walks hardly
move.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from recon.arrays import checked
from recon.skeleton import DOF_GROUPS, DOF_INDEX, DOF_NAMES, LOWER, NDOF, UPPER

from .annealing import systematic_resample


class ParticleSet(NamedTuple):
    """A frame's last annealing layer: ``particles (N, 25)`` and their ``weights (N,)``."""
    particles: np.ndarray
    weights: np.ndarray


# per-DOF frame-to-frame standard deviation (mm for the root translation, radians otherwise) at
# 60 fps; see the module docstring and benchmarks/motion_stats.py for how they were measured
DEFAULT_SIGMA0 = {
    "root_tx": 12.0, "root_ty": 12.0, "root_tz": 8.0,
    "root_rz": 0.06, "root_rx": 0.02, "root_ry": 0.015,
    "neck_rx": 0.03, "neck_ry": 0.015, "neck_rz": 0.02,
    "l_shoulder_ry": 0.09, "l_shoulder_rz": 0.065, "l_shoulder_rx": 0.14, "l_elbow": 0.11,
    "r_shoulder_ry": 0.09, "r_shoulder_rz": 0.065, "r_shoulder_rx": 0.14, "r_elbow": 0.11,
    "l_hip_rx": 0.10, "l_hip_ry": 0.05, "l_hip_rz": 0.09, "l_knee": 0.16,
    "r_hip_rx": 0.10, "r_hip_ry": 0.05, "r_hip_rz": 0.09, "r_knee": 0.16,
}
LIMBS = {name: np.isin(DOF_NAMES, DOF_GROUPS[name]) for name in ("larm", "lleg", "rarm", "rleg")}
ROOT_VELOCITY_DOFS = (DOF_INDEX["root_tx"], DOF_INDEX["root_ty"], DOF_INDEX["root_tz"], DOF_INDEX["root_rz"])


def sigma_vector(sigma0: dict) -> np.ndarray:
    """(25,) per-DOF standard deviations from a ``{dof name: value}`` dict (unnamed DOFs: 0)."""
    unknown = set(sigma0) - set(DOF_NAMES)
    if unknown:
        raise ValueError(f"sigma0 names unknown DOFs: {sorted(unknown)}")
    v = np.array([float(sigma0.get(n, 0.0)) for n in DOF_NAMES])
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError("sigma0 values must be finite and >= 0")
    root_t = np.array([n.startswith("root_t") for n in DOF_NAMES])
    if np.any(v[root_t] > 1000.0) or np.any(v[~root_t] > np.pi):
        raise ValueError("sigma0 values are a frame's spread of each DOF: at most 1000 mm for the root's "
                         "translations and pi radians for the angles")
    return v


def motion_sigma(poses: list[np.ndarray]) -> np.ndarray:
    """(25,) standard deviation of the frame-to-frame change of each DOF over clips of poses (F, 25)."""
    d = np.concatenate([np.diff(np.asarray(p, float), axis=0) for p in poses])
    return d.std(0)


def reflect(x: np.ndarray, lower: np.ndarray = LOWER, upper: np.ndarray = UPPER) -> np.ndarray:
    """Fold ``x (..., 25)`` into ``[lower, upper]`` by reflection at the limits (periodic folding)."""
    x = np.asarray(x, float)
    span = upper - lower
    t = np.mod(x - lower, 2 * span)
    return lower + np.where(t > span, 2 * span - t, t)


@dataclass(frozen=True)
class TemporalConfig:
    """The temporal model's settings: whether the last frame's particles are resampled, the root velocity's damping,
    the scale of sigma0, and the fraction and width of the limb proposals (see the module docstring)."""
    propagate: bool = True          # resample the last frame's particles (False: all from the estimate)
    root_velocity: float = 0.7      # damping of the root's velocity (0: no velocity)
    p0_scale: float = 1.0           # multiplies sigma0
    limb_proposals: float = 0.0     # fraction of particles that search one limb widely (off: measured worse)
    limb_scale: float = 4.0         # ... with this many times sigma0

    def check(self) -> None:
        """ValueError for a setting out of range."""
        if not 0 <= self.limb_proposals <= 0.5 or not self.limb_scale >= 1:
            raise ValueError("limb_proposals must be in [0, 0.5] and limb_scale >= 1")
        if not 0 <= self.root_velocity <= 1:
            raise ValueError("root_velocity (damping) must be in [0, 1]")
        if not self.p0_scale > 0:
            raise ValueError("p0_scale must be > 0")


def predict(n: int, estimate: np.ndarray, sigma0: np.ndarray, rng: np.random.Generator, *,
            previous: ParticleSet | None = None, velocity: np.ndarray | None = None,
            config: TemporalConfig = TemporalConfig()) -> np.ndarray:
    """``n`` particles ``(n, 25)`` for a frame's first layer.

    ``estimate (25,)`` last frame's estimate; ``previous`` its particle set (used when
    ``config.propagate``); ``velocity (25,)`` the estimate's change over the last frame (only the
    root's translation and heading are used, damped by ``config.root_velocity``)."""
    est = checked("estimate", estimate, (NDOF,), dtype=float)
    if config.propagate and previous is not None:
        idx = systematic_resample(previous.weights, rng, n)
        base = np.asarray(previous.particles, float)[idx]
    else:
        base = np.repeat(est[None], n, 0)
    if velocity is not None and config.root_velocity > 0:
        shift = np.zeros(NDOF)
        dofs = list(ROOT_VELOCITY_DOFS)
        shift[dofs] = config.root_velocity * np.asarray(velocity, float)[dofs]
        base = base + shift
    std = np.repeat((np.asarray(sigma0, float) * config.p0_scale)[None], n, 0)
    k = int(round(config.limb_proposals * n))
    if k:
        masks = np.stack(list(LIMBS.values()))                      # (4, 25)
        pick = rng.choice(n, k, replace=False)
        std[pick] *= np.where(masks[rng.integers(0, len(masks), k)], config.limb_scale, 1.0)
    return reflect(base + rng.normal(0.0, 1.0, base.shape) * std)
