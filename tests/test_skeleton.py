import numpy as np
import pytest

from recon import skeleton as sk
from recon.skeleton import DOF_INDEX, JOINT_INDEX, NDOF


def test_dof_table_is_25_and_matches_segments():
    assert NDOF == 25 and len(sk.DOFS) == 25
    counts = {}
    for d in sk.DOFS:
        counts[d.segment] = counts.get(d.segment, 0) + 1
    assert counts == {"torso": 6, "head": 3, "l_upperarm": 3, "r_upperarm": 3, "l_forearm": 1, "r_forearm": 1,
                      "l_thigh": 3, "r_thigh": 3, "l_shin": 1, "r_shin": 1}
    assert np.all(sk.LOWER < sk.UPPER)
    table = sk.limits_table_markdown()
    assert table.count("\n") == 26 and "l_elbow" in table


def test_rest_pose_gives_rest_joints(skeleton):
    J = skeleton.joint_centres(skeleton.rest_pose())
    assert np.abs(J[0] - skeleton.rest_joints).max() < 1e-9


def test_elbow_flexion_moves_forearm_forward(skeleton):
    p = skeleton.rest_pose()
    p[DOF_INDEX["r_elbow"]] = np.pi / 2
    J = skeleton.joint_centres(p)[0]
    rest = skeleton.rest_joints
    L = np.linalg.norm(rest[JOINT_INDEX["r_wrist"]] - rest[JOINT_INDEX["r_elbow"]])
    expect = rest[JOINT_INDEX["r_elbow"]] + np.array([0, L, 0])  # the forearm now points forward (+y)
    assert np.abs(J[JOINT_INDEX["r_wrist"]] - expect).max() < 1e-6
    # nothing else moved
    others = [i for i in range(15) if i != JOINT_INDEX["r_wrist"]]
    assert np.abs(J[others] - rest[others]).max() < 1e-9


def test_hip_flexion_and_knee(skeleton):
    p = skeleton.rest_pose()
    p[DOF_INDEX["l_hip_rx"]] = np.pi / 2      # thigh forward, horizontal
    p[DOF_INDEX["l_knee"]] = np.pi / 2        # shin back down, vertical
    J = skeleton.joint_centres(p)[0]
    r = skeleton.rest_joints
    hip, knee, ankle = (JOINT_INDEX[n] for n in ("l_hip", "l_knee", "l_ankle"))
    thigh = r[knee] - r[hip]
    shin = r[ankle] - r[knee]
    # Rx(90) takes (x, y, z) to (x, -z, y)
    assert np.allclose(J[knee], r[hip] + [thigh[0], -thigh[2], thigh[1]], atol=1e-6)
    assert np.allclose(J[ankle], J[knee] + shin, atol=1e-6)


def test_root_yaw_turns_about_pelvis(skeleton):
    p = skeleton.rest_pose()
    p[DOF_INDEX["root_rz"]] = np.pi / 2
    J = skeleton.joint_centres(p)[0]
    r = skeleton.rest_joints - skeleton.rest_joints[JOINT_INDEX["pelvis"]]
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    assert np.allclose(J, r @ Rz.T + skeleton.rest_joints[JOINT_INDEX["pelvis"]], atol=1e-6)


def test_batched_equals_one_by_one(skeleton, rng):
    P = rng.uniform(sk.LOWER.clip(-3, 3), sk.UPPER.clip(-3, 3), (6, NDOF))
    P[:, :3] = rng.normal(0, 500, (6, 3))
    J = skeleton.joint_centres(P)
    for n in range(6):
        assert np.allclose(J[n], skeleton.joint_centres(P[n])[0])
    # bone lengths are kept by every pose
    for seg in sk.SEGMENTS:
        a, b = JOINT_INDEX[seg.origin], JOINT_INDEX[seg.end]
        L = np.linalg.norm(skeleton.rest_joints[b] - skeleton.rest_joints[a])
        assert np.allclose(np.linalg.norm(J[:, b] - J[:, a], axis=1), L)


def test_limits_clip_and_check(rng):
    P = rng.uniform(-10, 10, (50, NDOF))
    assert not sk.within_limits(P).all()
    C = sk.clip_to_limits(P)
    assert sk.within_limits(C).all()
    assert P.shape == C.shape and not np.shares_memory(P, C)
    with pytest.raises(ValueError, match="25"):
        sk.clip_to_limits(np.zeros((3, 24)))
    with pytest.raises(ValueError, match="NaN"):
        sk.clip_to_limits(np.full(25, np.nan))
