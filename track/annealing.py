"""Annealing: lambda from the survival rate, weights in log space, systematic resampling.

One annealing layer of the APF (Deutscher, Blake and Reid) turns energies ``E (N,)`` into
weights ``w = exp(-lambda E)``; ``lambda`` is solved so that the effective fraction of survivors
``(sum w)^2 / (N sum w^2)`` equals the layer's survival rate ``alpha`` (the paper's Algorithm 1,
step 4; the adaptive tempering of nchopin/particles' ``smc_samplers``, solved with ``brentq``).
Weights are kept in log space and never edited in place.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq


class Layer(NamedTuple):
    """One layer's weighting: ``weights (N,)`` summing to 1, ``lam`` and the survival it gives."""
    weights: np.ndarray
    lam: float
    survival: float


def survival_rate(weights: np.ndarray) -> float:
    """``(sum w)^2 / (N sum w^2)`` of weights ``(N,)``: 1 when all are equal, 1/N for one survivor."""
    w = np.asarray(weights, float)
    return float(w.sum() ** 2 / (len(w) * (w * w).sum()))


def _weights(energies: np.ndarray, lam: float) -> np.ndarray:
    lw = -lam * (energies - energies.min())
    w = np.exp(lw - lw.max())
    return w / w.sum()


def solve_lambda(energies: np.ndarray, alpha: float) -> float:
    """``lambda >= 0`` with ``alpha N sum w^2 = (sum w)^2``, ``w = exp(-lambda E)``, energies ``(N,)``.

    Returns 0 when every energy is equal (any lambda keeps them all)."""
    e = np.asarray(energies, float)
    if e.ndim != 1 or len(e) < 2 or not np.all(np.isfinite(e)):
        raise ValueError(f"energies must be a finite (N >= 2,) array, got shape {e.shape}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha (survival rate) must be in (0, 1), got {alpha}")
    e = e - e.min()
    if np.ptp(e) <= 0:
        return 0.0

    def f(lam):
        return survival_rate(_weights(e, lam)) - alpha

    hi = 1.0 / np.ptp(e)
    while f(hi) > 0:
        hi *= 2.0
        if hi > 1e15:
            return hi
    return float(brentq(f, 0.0, hi, xtol=1e-12 * hi, rtol=1e-10))


def anneal(energies: np.ndarray, alpha: float) -> Layer:
    """Weights ``(N,)`` of one layer at the lambda that gives survival rate ``alpha``."""
    e = np.asarray(energies, float)
    lam = solve_lambda(e, alpha)
    w = _weights(e, lam)
    return Layer(w, lam, survival_rate(w))


def systematic_resample(weights: np.ndarray, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """``n`` (default N) indices drawn by systematic resampling from ``weights (N,)``.

    Particle ``i`` is drawn ``floor(n w_i)`` or ``ceil(n w_i)`` times (w normalised)."""
    w = np.asarray(weights, float)
    if w.ndim != 1 or np.any(w < 0) or not w.sum() > 0:
        raise ValueError("weights must be a non-negative (N,) array with a positive sum")
    n = len(w) if n is None else int(n)
    c = np.cumsum(w / w.sum())
    c[-1] = 1.0
    u = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u, side="right"), len(w) - 1)


def weighted_mean(x: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The weighted mean ``(D,)`` of particles ``x (N, D)``."""
    w = np.asarray(weights, float)
    return (w[:, None] * x).sum(0) / w.sum()


def weighted_std(x: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-dimension weighted standard deviation ``(D,)`` of particles ``x (N, D)``."""
    w = np.asarray(weights, float) / np.sum(weights)
    mu = (w[:, None] * x).sum(0)
    return np.sqrt(np.maximum((w[:, None] * (x - mu) ** 2).sum(0), 0.0))


def anneal_layers(x: np.ndarray, evaluate, perturb, *, layers: int, alpha: float, rng: np.random.Generator):
    """The annealing loop over ``layers`` layers from particles ``x (N, D)``.

    ``evaluate(m, x) -> (N,)`` energies of layer ``m`` (0-based); ``perturb(m, x, weights, rng)``
    the particles of layer ``m + 1`` (resampled and diffused). Returns the last layer's particles,
    its ``Layer`` (weights, lambda, survival) and the list of every layer's ``Layer``."""
    history = []
    for m in range(layers):
        layer = anneal(evaluate(m, x), alpha)
        history.append(layer)
        if m == layers - 1:
            return x, layer, history
        x = perturb(m, x, layer.weights, rng)
    raise ValueError("layers must be >= 1")
