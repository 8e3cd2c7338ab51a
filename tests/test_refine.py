"""The local compass search that follows the last annealing layer."""
import numpy as np
import pytest

from track.refine import pattern_search


def _quadratic(centre, scales):
    calls = []

    def energy(x):
        x = np.atleast_2d(x)
        calls.append(len(x))
        return (((x - centre) / scales) ** 2).sum(1)
    return energy, calls


def test_compass_search_walks_down_a_coupled_quadratic():
    rng = np.random.default_rng(0)
    centre = rng.normal(0, 1, 6)
    A = np.eye(6) + 0.3 * np.ones((6, 6))               # coupled DOFs: no axis is an eigenvector

    def energy(x):
        d = np.atleast_2d(x) - centre
        return np.einsum("ni,ij,nj->n", d, A, d)

    x0 = centre + 0.8
    r = pattern_search(energy, x0, np.full(6, 0.5), 30, fold=lambda x: x)
    assert r.energy < 1e-3 * r.start_energy
    assert np.abs(r.pose - centre).max() < 0.05
    assert r.accepted >= 5 and r.evaluations == 1 + 30 * (12 + 2)


def test_compass_search_never_raises_the_energy_and_keeps_fixed_dofs():
    energy, _ = _quadratic(np.array([1.0, -2.0, 0.5]), np.array([1.0, 10.0, 0.1]))
    x0 = np.zeros(3)
    r = pattern_search(energy, x0, np.array([0.4, 0.0, 0.05]), 10, fold=lambda x: x)
    assert r.energy <= r.start_energy and r.pose[1] == 0.0                     # DOF 1 has no step
    assert abs(r.pose[0] - 1.0) < 0.05 and abs(r.pose[2] - 0.5) < 0.01
    # already at the minimum: steps shrink, the pose stays
    r2 = pattern_search(energy, np.array([1.0, -2.0, 0.5]), np.full(3, 0.1), 5, fold=lambda x: x)
    assert r2.accepted == 0 and np.array_equal(r2.pose, [1.0, -2.0, 0.5])
    with pytest.raises(ValueError):
        pattern_search(energy, x0, np.array([-1.0, 0, 0]), 3)


def test_compass_search_folds_candidates_into_the_limits():
    from recon.skeleton import DOF_INDEX
    from track.temporal import UPPER, reflect

    k = DOF_INDEX["l_knee"]
    target = np.zeros(25)
    target[k] = UPPER[k] + 1.0                      # beyond the limit: the search must stop at it
    energy, _ = _quadratic(target, np.ones(25))
    step = np.zeros(25)
    step[k] = 0.3
    start = np.zeros(25)
    start[k] = UPPER[k] - 0.5
    r = pattern_search(energy, start, step, 20, fold=reflect)
    assert r.pose[k] <= UPPER[k] + 1e-12 and r.pose[k] > UPPER[k] - 0.05
