"""The temporal model: the first layer's particles."""
import numpy as np
import pytest

from recon.skeleton import DOF_INDEX, LOWER, NDOF, UPPER
from track.temporal import DEFAULT_SIGMA0, LIMBS, ParticleSet, TemporalConfig, predict, reflect, sigma_vector

SIG = sigma_vector(DEFAULT_SIGMA0)


def _mid():
    return 0.5 * (LOWER + UPPER)


def test_propagation_resamples_the_last_frames_hypotheses():
    a, b = _mid(), _mid()
    b[DOF_INDEX["l_knee"]] += 1.0                                   # a second hypothesis, 1 rad away
    prev = ParticleSet(np.stack([a] * 50 + [b] * 50), np.r_[np.full(50, 0.8), np.full(50, 0.2)])
    cfg = TemporalConfig(limb_proposals=0.0)
    x = predict(400, a, SIG, np.random.default_rng(0), previous=prev, config=cfg)
    near_b = np.abs(x[:, DOF_INDEX["l_knee"]] - b[DOF_INDEX["l_knee"]]) < 0.4
    assert abs(near_b.mean() - 0.2) < 0.04                          # the weights carry over
    y = predict(400, a, SIG, np.random.default_rng(0), previous=prev, config=TemporalConfig(propagate=False,
                                                                                            limb_proposals=0.0))
    assert not (np.abs(y[:, DOF_INDEX["l_knee"]] - b[DOF_INDEX["l_knee"]]) < 0.4).any()


def test_root_velocity_is_damped_and_noise_is_sigma0():
    est = _mid()
    v = np.zeros(NDOF)
    v[DOF_INDEX["root_tx"]] = 20.0
    v[DOF_INDEX["l_knee"]] = 0.3                                    # not a root DOF: no velocity
    x = predict(4000, est, SIG, np.random.default_rng(1), velocity=v,
                config=TemporalConfig(root_velocity=0.7, limb_proposals=0.0))
    d = x - est
    assert abs(d[:, DOF_INDEX["root_tx"]].mean() - 14.0) < 1.0
    assert abs(d[:, DOF_INDEX["l_knee"]].mean()) < 0.01
    assert np.allclose(d.std(0), SIG, rtol=0.08)


def test_limb_proposals_widen_one_limb_of_a_few_particles():
    est = _mid()
    narrow = predict(2000, est, SIG, np.random.default_rng(2), config=TemporalConfig(limb_proposals=0.0))
    wide = predict(2000, est, SIG, np.random.default_rng(2), config=TemporalConfig(limb_proposals=0.2, limb_scale=4.0))
    limbs = np.any(np.stack(list(LIMBS.values())), 0)
    z_n, z_w = np.abs(narrow - est) / np.maximum(SIG, 1e-9), np.abs(wide - est) / np.maximum(SIG, 1e-9)
    far_w = (z_w[:, limbs] > 4.5).any(1).mean()
    assert (z_n[:, limbs] > 4.5).any(1).mean() < 0.01 and 0.05 < far_w < 0.2
    assert (z_w[:, ~limbs & (SIG > 0)] > 4.5).mean() < 0.001       # the torso, root and neck stay narrow
    # each wide particle widens one limb only
    per = np.stack([(z_w[:, m] > 4.5).any(1) for m in LIMBS.values()], 1)
    assert per.sum(1).max() <= 2 and per.any(0).all()
    with pytest.raises(ValueError):
        TemporalConfig(limb_proposals=0.9).check()


def test_reflection_keeps_particles_inside_the_limits():
    rng = np.random.default_rng(3)
    x = reflect(_mid() + rng.normal(0, 3.0, (500, NDOF)) * (UPPER - LOWER))
    assert np.all(x >= LOWER - 1e-9) and np.all(x <= UPPER + 1e-9)
    inside = _mid()
    assert np.allclose(reflect(inside), inside)
