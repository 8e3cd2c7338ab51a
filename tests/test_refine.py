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


class _LimbEnergy:
    """A crafted energy for ``refine_limbs``: one camera of 160 x 160 px; each limb's vertices project
    into their own quarter of the image and the torso's into the middle. On a set of pixels the
    energy is the squared error of the DOFs of the limbs whose quarter those pixels reach, plus a
    constant per pixel set; ``whole`` is the error over every DOF (what the guard sees)."""

    def __init__(self, target, *, guard_target=None):
        from recon.skeleton import SEGMENT_INDEX
        from track.refine import LIMB_PARTS
        from track.sampling import block_grid

        self.grid = block_grid(160, 160, 16)
        corners = {"larm": (20, 20), "rarm": (140, 20), "lleg": (20, 140), "rleg": (140, 140)}
        W = np.zeros((50, 10))
        uv = np.zeros((50, 2))
        W[:10, SEGMENT_INDEX["torso"]] = 1
        uv[:10] = (80, 80)
        self.cols = {}
        for k, (limb, (dofs, segments)) in enumerate(LIMB_PARTS.items()):
            rows = slice(10 + 10 * k, 20 + 10 * k)
            W[rows, SEGMENT_INDEX[segments[k % 2]]] = 1
            uv[rows] = corners[limb]
            from recon.skeleton import DOF_INDEX
            self.cols[limb] = ([DOF_INDEX[d] for d in dofs], corners[limb])
        self.template = type("T", (), {"weights": W})()
        self.uv = uv
        self.target = np.asarray(target, float)
        self.guard_target = self.target if guard_target is None else np.asarray(guard_target, float)
        self.calls = 0

    def project(self, poses):
        return np.broadcast_to(self.uv, (len(np.atleast_2d(poses)), 1) + self.uv.shape)

    def __call__(self, poses, level, region, errors=True):
        self.calls += 1
        P = np.atleast_2d(poses)
        px = region[0]
        xy = np.stack([px % 160, px // 160], 1)
        e = np.full(len(P), 0.01 * len(px))                   # a constant per pixel set
        for cols, (cx, cy) in self.cols.values():
            if len(xy) and np.any((np.abs(xy[:, 0] - cx) < 16) & (np.abs(xy[:, 1] - cy) < 16)):
                e = e + ((P[:, cols] - self.target[cols]) ** 2).sum(1)
        return type("R", (), {"energies": e})()

    def whole(self, poses):
        return ((np.atleast_2d(poses) - self.guard_target) ** 2).sum(1)


def test_limb_refinement_moves_each_limb_on_its_own_pixels_and_the_guard_keeps_a_worse_move_out():
    from recon.skeleton import DOF_INDEX
    from track.refine import refine_limbs
    from track.temporal import reflect

    rng = np.random.default_rng(3)
    target = np.zeros(25)
    E = _LimbEnergy(target)
    start = target + rng.normal(0, 0.3, 25)
    start[:9] = 0.0                                       # the root and neck at the target: the limbs are off
    start = reflect(start)                                # within the joint limits
    pose, energy, rec = refine_limbs(E, E.grid, None, start, step=np.full(25, 0.2), iterations=20, sigma_px=8.0,
                             guard=E.whole)
    assert set(rec) == {"larm", "rarm", "lleg", "rleg"} and all(r["kept"] for r in rec.values())
    limbs = [c for cols, _ in E.cols.values() for c in cols]
    others = [c for c in range(25) if c not in limbs]
    assert np.abs(pose[limbs] - target[limbs]).max() < 0.02               # each limb found its own target
    assert np.allclose(pose[others], start[others], rtol=0, atol=1e-12)   # the torso and head were not moved
    assert E.whole(pose[None])[0] < 0.05 * E.whole(start[None])[0] and energy == E.whole(pose[None])[0]
    # the guard sees the whole body disagree with the left arm's own pixels: that move is not kept
    guard_target = target.copy()
    larm = E.cols["larm"][0]
    guard_target[larm] = start[larm] + 1.0                                 # moving the arm towards 0 raises it
    E2 = _LimbEnergy(target, guard_target=guard_target)
    pose2, _, rec2 = refine_limbs(E2, E2.grid, None, start, step=np.full(25, 0.2), iterations=20, sigma_px=8.0,
                               guard=E2.whole)
    assert not rec2["larm"]["kept"] and np.allclose(pose2[larm], start[larm], rtol=0, atol=1e-12)
    assert rec2["rarm"]["kept"] and abs(pose2[DOF_INDEX["r_elbow"]] - target[DOF_INDEX["r_elbow"]]) < 0.02


def test_the_limb_grid_finds_an_arm_far_from_a_local_minimum_and_leaves_held_limbs_alone():
    """An energy with two wells for the left arm: a shallow one where the search left it and the
    true one 80-100 degrees away, beyond any compass step; the other limbs sit at their minimum."""
    from recon.register import limb_grids
    from recon.skeleton import DOF_INDEX
    from track.refine import LIMB_PARTS, limb_grid_search
    from track.temporal import reflect

    larm = [DOF_INDEX[d] for d in LIMB_PARTS["larm"][0]]
    grid = next(g for c, g in limb_grids().items() if list(c) == larm)
    far = reflect(np.zeros(25))
    far[larm] = grid[17] + np.radians([4.0, -3.0, 5.0, 6.0])          # the true arm, between grid points
    held = far.copy()
    held[larm] = grid[200] + np.radians([2.0, 1.0, -3.0, 2.0])       # where the search left it
    assert np.linalg.norm(held[larm] - far[larm]) > np.radians(60)

    def score(P):
        P = np.atleast_2d(P)
        rest = ((P - far) ** 2).sum(1) - ((P[:, larm] - far[larm]) ** 2).sum(1)
        true_well = ((P[:, larm] - far[larm]) ** 2).sum(1)
        local_well = 0.05 + ((P[:, larm] - held[larm]) ** 2).sum(1)
        return rest + np.minimum(true_well, local_well)

    pose, rec = limb_grid_search(score, held, step=np.full(25, 0.05), iterations=15)
    assert rec["larm"]["moved"] and np.abs(pose[larm] - far[larm]).max() < np.radians(2.0), np.degrees(pose[larm] - far[larm])
    assert score(pose)[0] < 0.01 * score(held)[0]
    assert not any(rec[k]["moved"] for k in ("rarm", "lleg", "rleg"))
    others = [c for c in range(25) if c not in larm]
    assert np.allclose(pose[others], held[others], atol=1e-9)
    # the compass search alone, from where the search left the arm, stays in the local well
    from track.refine import pattern_search
    step = np.zeros(25)
    step[larm] = 0.05
    local = pattern_search(score, held, step, 15)
    assert np.abs(local.pose[larm] - far[larm]).max() > np.radians(30)


def test_a_held_limb_comes_back_only_where_the_energy_is_lower():
    """``hold_limbs``: each limb given the last frame's DOFs is kept where the whole energy falls;
    a limb whose held DOFs are worse stays where the search left it, and the torso never moves."""
    from recon.skeleton import DOF_GROUPS, DOF_INDEX
    from track.refine import hold_limbs

    rng = np.random.default_rng(4)
    target = rng.normal(0, 0.2, 25)
    energy, calls = _quadratic(target, np.ones(25))
    pose = target + rng.normal(0, 0.3, 25)
    held = pose.copy()
    for limb in ("larm", "rleg"):                        # the last frame had these two right
        cols = [DOF_INDEX[d] for d in DOF_GROUPS[limb]]
        held[cols] = target[cols]
    cols = [DOF_INDEX[d] for d in DOF_GROUPS["rarm"]]
    held[cols] = pose[cols] + 0.5                        # and this one further off than now
    out, kept = hold_limbs(energy, pose, held)
    assert kept == ["larm", "rleg"] and len(calls) == 1 + 3          # lleg's held DOFs equal: not scored
    for limb in ("larm", "rleg"):
        c = [DOF_INDEX[d] for d in DOF_GROUPS[limb]]
        assert np.array_equal(out[c], target[c])
    others = [c for c in range(25) if c not in [DOF_INDEX[d] for g in ("larm", "rleg") for d in DOF_GROUPS[g]]]
    assert np.array_equal(out[others], pose[others])
    assert energy(out)[0] < energy(pose)[0]


def test_the_limb_grid_runs_on_the_first_frames_after_a_found_start():
    from track.run import limb_grid_frame

    assert [k for k in range(12) if limb_grid_frame(k, 5, False)] == [4, 9]         # a given start: every 5th
    assert [k for k in range(12) if limb_grid_frame(k, 5, True)] == [0, 1, 2, 3, 4, 9]
    assert not any(limb_grid_frame(k, 0, True) for k in range(12))                 # 0: never


def test_a_limb_grid_point_that_lost_before_the_search_wins_in_the_next_round():
    """The automatic start's last rounds (``track.autostart._more_rounds``): a grid configuration of
    the right arm is best only once the root has moved; the compass search moves the root but
    cannot reach the arm across a flat plateau, so only the grid tried again finds it."""
    from recon.register import limb_grids, limb_search
    from recon.skeleton import DOF_INDEX
    from track.autostart import _more_rounds

    arm = [DOF_INDEX[n] for n in ("r_shoulder_ry", "r_shoulder_rz", "r_shoulder_rx", "r_elbow")]
    g = limb_grids()[tuple(arm)][54]

    def energy(x):
        x = np.atleast_2d(x)
        near = np.linalg.norm(x[:, arm] - g, axis=1)
        well = near < 0.3                     # a narrow well at the grid point, a plateau elsewhere
        return (x[:, 0] - 50.0) ** 2 / 100.0 + np.where(well, near ** 2, 1.0) + well * 0.05 * np.abs(x[:, 0] - 50.0)

    x0 = np.zeros(25)
    x0[arm] = limb_grids()[tuple(arm)][0]     # another grid configuration: on the plateau
    start = limb_search(x0, energy)
    assert np.array_equal(start, x0)          # with the root at 0 the grid point is worse (2.5 > 1.0)
    step = np.zeros(25)
    step[0], step[arm] = 8.0, 0.2
    ref = pattern_search(energy, start, step, 20)
    assert abs(ref.pose[0] - 50.0) < 1.0 and np.allclose(ref.pose[arm], x0[arm])   # root found, arm stuck
    assert _more_rounds(energy, ref, energy, 20, 0) == (ref, 0)
    more, done = _more_rounds(energy, ref, energy, 20, 2)
    assert done == 1                          # the second round finds nothing more
    assert more.energy < ref.energy - 0.9 and np.abs(more.pose[arm] - g).max() < 0.05
    assert more.evaluations > ref.evaluations and more.start_energy == ref.start_energy
