"""Lost limbs found again from the silhouettes (track.recovery)."""
from __future__ import annotations

import numpy as np

import pytest

from recon.skeleton import DOF_INDEX, JOINT_INDEX


@pytest.fixture(scope="module")
def walk_frame0(synth_seq, built):
    """(template, sequence, the true pose of frame 0, an MI tracker with default settings, frame 0's images)."""
    from track.apf import APFConfig, Tracker
    from track.likelihood import make_likelihood
    from track.motion import fit_poses
    from track.sequence import open_sequence

    template, _ = built
    seq = open_sequence(synth_seq[0])
    truth = fit_poses(template.skeleton, seq.gt_joints[:1])[0][0]
    tracker = Tracker(template, seq.cameras, np.stack([seq.background(i) for i in range(4)]), make_likelihood("mi"),
                      APFConfig())
    return template, seq, truth, tracker, seq.frame(0)


def test_an_arm_thrown_off_the_body_is_put_back_and_a_held_one_is_left(walk_frame0):
    """Frame 0 of the walk from its true pose: with the left arm thrown up and out (its forearm on
    the background in every view) the arm is found lost and put back near the truth; from the true
    pose nothing is found lost and the pose is returned as it is."""
    from track.recovery import recover_limbs

    template, seq, truth, tracker, images = walk_frame0
    same, record = recover_limbs(tracker.energy, images, truth)
    assert np.array_equal(same, truth) and not any(r.get("recovered") for r in record.values()), record
    wrong = truth.copy()
    wrong[DOF_INDEX["l_shoulder_ry"]] = np.radians(-150.0)          # the arm raised over the head
    wrong[DOF_INDEX["l_elbow"]] = np.radians(90.0)
    wrist = JOINT_INDEX["l_wrist"]

    def wrist_mm(p):
        return float(np.linalg.norm(template.skeleton.joint_centres(p[None])[0][wrist] - seq.gt_joints[0][wrist]))

    assert wrist_mm(wrong) > 300.0
    fixed, record = recover_limbs(tracker.energy, images, wrong)
    assert record["l_arm"].get("recovered"), record
    assert wrist_mm(fixed) < 0.4 * wrist_mm(wrong) and wrist_mm(fixed) < 150.0, (wrist_mm(wrong), wrist_mm(fixed))
    untouched = [i for i in range(25) if i not in (DOF_INDEX["l_shoulder_ry"], DOF_INDEX["l_shoulder_rz"],
                                                   DOF_INDEX["l_shoulder_rx"], DOF_INDEX["l_elbow"])]
    assert np.array_equal(fixed[untouched], wrong[untouched])
    # with the tracker's energy as the second opinion (as Tracker.track_frame asks): it agrees here
    level = tracker.energy.level(images)
    agreed, record = recover_limbs(tracker.energy, images, wrong, score=lambda P: tracker.energy.full(P, level).energies)
    assert record["l_arm"].get("recovered") and record["l_arm"]["energy"][1] <= record["l_arm"]["energy"][0]
    assert np.array_equal(agreed, fixed)


def test_the_limb_grid_finds_a_folded_forearm_and_leaves_held_wrists(walk_frame0):
    """Frame 0 of the walk from its true pose with the left arm forward and the forearm folded up
    (the wrist 250+ mm off, beyond any compass step): the limb grid on the full-image energy puts it
    back near the truth and lowers the energy; from the true pose the wrists stay."""
    from track.refine import limb_grid_search
    from track.temporal import DEFAULT_SIGMA0, sigma_vector

    template, seq, truth, tracker, images = walk_frame0
    level = tracker.energy.level(images)
    score = lambda P: tracker.energy.full(P, level).energies           # noqa: E731
    wrist = JOINT_INDEX["l_wrist"]

    def wrist_mm(p):
        return float(np.linalg.norm(template.skeleton.joint_centres(p[None])[0][wrist] - seq.gt_joints[0][wrist]))

    folded = truth.copy()
    folded[DOF_INDEX["l_shoulder_rz"]] = np.radians(-60.0)                # the upper arm forward
    folded[DOF_INDEX["l_elbow"]] = np.radians(130.0)                      # the forearm across the chest
    assert wrist_mm(folded) > 250.0
    step = 0.5 * sigma_vector(DEFAULT_SIGMA0)
    found, rec = limb_grid_search(score, folded, step=step, iterations=6)
    assert rec["larm"]["moved"] and score(found[None])[0] < score(folded[None])[0]
    assert wrist_mm(found) < 0.25 * wrist_mm(folded) and wrist_mm(found) < 60.0, (wrist_mm(folded), wrist_mm(found))
    held, rec = limb_grid_search(score, truth, step=step, iterations=6)
    assert wrist_mm(held) < 30.0 and score(held[None])[0] <= score(truth[None])[0]
