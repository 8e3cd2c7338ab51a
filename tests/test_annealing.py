"""The annealing layer and loop on known energies, without rendering."""
import numpy as np
import pytest

from track.annealing import (anneal, anneal_layers, solve_lambda, survival_rate, systematic_resample,
                             weighted_mean, weighted_std)


def test_lambda_gives_the_survival_rate(rng):
    E = rng.gamma(2.0, 1.0, 200)
    for alpha in (0.3, 0.5, 0.8):
        lam = solve_lambda(E, alpha)
        w = np.exp(-lam * (E - E.min()))
        assert abs(w.sum() ** 2 / (len(w) * (w * w).sum()) - alpha) < 1e-6
        assert abs(anneal(E, alpha).survival - alpha) < 1e-6
    assert solve_lambda(np.ones(10), 0.5) == 0.0
    with pytest.raises(ValueError):
        solve_lambda(np.r_[1.0, np.nan], 0.5)


def test_systematic_resampling_counts_are_within_floor_and_ceil(rng):
    for _ in range(20):
        w = rng.gamma(0.5, 1.0, 37)
        w[rng.random(37) < 0.2] = 0.0
        w /= w.sum()
        idx = systematic_resample(w, rng)
        counts = np.bincount(idx, minlength=len(w))
        assert len(idx) == len(w)
        assert np.all(counts >= np.floor(len(w) * w) - 1e-9) and np.all(counts <= np.ceil(len(w) * w) + 1e-9)
        assert np.all(counts[w == 0] == 0)                      # a zero weight is never drawn


def test_weighted_statistics(rng):
    x = rng.normal(0, 1, (500, 3)) * [1.0, 2.0, 3.0] + [5.0, -1.0, 0.0]
    w = np.ones(500)
    assert np.allclose(weighted_mean(x, w), x.mean(0))
    assert np.allclose(weighted_std(x, w), x.std(0))
    w2 = np.r_[np.ones(250), np.zeros(250)]
    assert np.allclose(weighted_mean(x, w2), x[:250].mean(0))


def _quadratic_run(rng, *, layers=10, alpha=0.5, schedule=True, n=200):
    target = np.array([3.0, -2.0, 1.0, 0.5])
    scale = np.array([1.0, 2.0, 0.5, 1.0])

    def energy(x):
        return (((x - target) / scale) ** 2).sum(1)

    x0 = rng.normal(0, 1, (n, 4)) * 3.0
    seen = []

    def evaluate(m, x):
        e = energy(x)
        seen.append(e)
        return e

    def perturb(m, x, w, rng):
        idx = systematic_resample(w, rng)
        std = 3.0 * np.sqrt(alpha ** (m + 1)) if schedule else 3.0
        return x[idx] + rng.normal(0, 1, x.shape) * std

    x, last, history = anneal_layers(x0, evaluate, perturb, layers=layers, alpha=alpha, rng=rng)
    return target, energy, x, last, history, seen


def test_annealing_reaches_the_minimum_of_a_quadratic(rng):
    target, energy, x, last, history, seen = _quadratic_run(rng)
    est = weighted_mean(x, last.weights)
    assert np.linalg.norm(est - target) < 0.3                  # started ~5 away
    assert np.median(seen[-1]) < 0.2 * np.median(seen[0])      # the energy falls over the layers
    assert all(abs(h.survival - 0.5) < 1e-6 for h in history)  # every layer keeps its survival rate
    assert len(history) == 10


def test_annealing_without_covariance_shrinking_is_worse(rng):
    t1, _, x1, l1, _, _ = _quadratic_run(np.random.default_rng(3))
    t2, _, x2, l2, _, _ = _quadratic_run(np.random.default_rng(3), schedule=False)
    assert np.linalg.norm(weighted_mean(x1, l1.weights) - t1) < 0.5 * np.linalg.norm(weighted_mean(x2, l2.weights) - t2)


def test_one_layer_gives_the_weighted_mean_of_the_first_particles(rng):
    x0 = rng.normal(0, 1, (50, 2))
    E = (x0 ** 2).sum(1)
    x, last, history = anneal_layers(x0, lambda m, x: (x ** 2).sum(1), None, layers=1, alpha=0.5, rng=rng)
    assert np.array_equal(x, x0)
    assert np.allclose(last.weights, anneal(E, 0.5).weights)
    assert survival_rate(last.weights) == pytest.approx(0.5, abs=1e-6)


def test_the_tracker_perturbation_noise_anneals_by_the_schedule_and_by_the_survivors_spread():
    """``track.apf.perturb_particles``: with ``covariance="schedule"`` the noise of layer m has
    std sigma0 sqrt(alpha^m) (the paper's P_m = P_{m-1} alpha); with ``"spread"`` it is
    ``spread_factor`` times the survivors' weighted std (above the floor), so particles spread
    by s leave with std s sqrt(1 + factor^2). Measured per DOF over 4000 particles, on DOFs whose
    joint range is wide enough for the folding into the limits not to matter."""
    from recon.skeleton import LOWER, UPPER
    from track.apf import APFConfig, perturb_particles

    rng = np.random.default_rng(5)
    n = 4000
    centre = np.where(np.isfinite(LOWER + UPPER), 0.5 * (LOWER + UPPER), 0.0)
    for layer in (1, 3):
        cfg = APFConfig(covariance="schedule", alpha=0.5)
        sig0 = cfg.sigma_vector()
        wide = (UPPER - LOWER) > 12 * sig0
        out = perturb_particles(np.tile(centre, (n, 1)), np.ones(n), rng, cfg, sig0, [], layer=layer)
        ratio = out.std(0)[wide] / sig0[wide]
        assert np.abs(ratio - np.sqrt(0.5 ** layer)).max() < 0.06, (layer, ratio)
    cfg = APFConfig(covariance="spread")
    sig0 = cfg.sigma_vector()
    wide = (UPPER - LOWER) > 12 * sig0
    x = centre + rng.normal(0, 1, (n, 25)) * 0.2 * sig0
    out = perturb_particles(x, np.ones(n), rng, cfg, sig0, [], layer=2)
    ratio = out.std(0)[wide] / sig0[wide]
    assert np.abs(ratio - 0.2 * np.sqrt(1 + cfg.spread_factor ** 2)).max() < 0.03, ratio
