import numpy as np
import pytest

from recon.errors import InputError
from recon.skeleton import JOINT_INDEX, within_limits
from track import bvh, bvh_poses
from track.motion import bvh_joint_positions, place, rechain, retarget, walk

from conftest import shared


def test_read_cmu_clip_in_millimetres():
    b = bvh.read(shared("cmu-mocap", "131_01.bvh"))
    assert b.n_frames == 994 and b.fps == pytest.approx(120, rel=1e-3)
    J = bvh_joint_positions(b, frames=[200])[0]
    # CMU units x 56.444 mm: an adult thigh is 350-500 mm, the head 1.25-2 m above the ankles
    thigh = np.linalg.norm(J[JOINT_INDEX["l_knee"]] - J[JOINT_INDEX["l_hip"]])
    assert 350 < thigh < 500
    assert 1250 < J[JOINT_INDEX["head"], 2] - J[JOINT_INDEX["l_ankle"], 2] < 2000


def test_retarget_fits_within_limits(skeleton):
    poses, fps, rms = retarget(shared("cmu-mocap", "131_01.bvh"), skeleton, fps=60, start=2.0, n_frames=40)
    assert poses.shape == (40, 25) and fps == pytest.approx(60, rel=1e-3)
    assert within_limits(poses).all()
    assert np.median(rms) < 10.0 and rms.max() < 40.0   # mm, against the re-chained targets
    # the fit follows the clip's bone directions: compare knee angles with the clip's own
    b = bvh.read(shared("cmu-mocap", "131_01.bvh"))
    T = rechain(bvh_joint_positions(b, frames=np.arange(240, 240 + 80, 2)), skeleton)
    J = skeleton.joint_centres(poses)
    err = np.linalg.norm(J - T, axis=2)
    assert np.median(err) < 10.0


def test_bvh_round_trip(skeleton, tmp_path):
    poses, fps, _ = retarget(shared("cmu-mocap", "131_03.bvh"), skeleton, fps=30, start=1.0, n_frames=20)
    bvh_poses.write_poses(tmp_path / "a.bvh", skeleton, poses, fps=fps)
    back, skel2, fps2 = bvh_poses.read_poses(tmp_path / "a.bvh")
    assert np.abs(back - poses).max() < 1e-6                 # rad (and mm for the root)
    assert fps2 == pytest.approx(fps, rel=1e-6)
    bvh_poses.write_poses(tmp_path / "b.bvh", skel2, back, fps=fps2)
    again, _, _ = bvh_poses.read_poses(tmp_path / "b.bvh")
    assert np.abs(again - poses).max() < 1e-6
    # the BVH's own forward kinematics agrees with ours: the file is a faithful skeleton
    b = bvh.read(tmp_path / "a.bvh")
    pos, ends = b.global_positions(1.0)
    ours = skeleton.joint_centres(poses)
    names = b.names()
    assert np.abs(pos[:, names.index("r_forearm")] - ours[:, JOINT_INDEX["r_elbow"]]).max() < 1e-4
    assert np.abs(ends[:, names.index("l_shin")] - ours[:, JOINT_INDEX["l_ankle"]]).max() < 1e-4
    assert np.abs(ends[:, names.index("head")] - ours[:, JOINT_INDEX["head"]]).max() < 1e-4


def test_bvh_rotation_channels_turn_the_way_the_file_says_without_shared_data(tmp_path):
    """A two-joint BVH written by hand: the child 10 units up (+y, BVH's up) from the root. A root
    turned +90 degrees about BVH's x puts it at +z (BVH), which is -y in our Z-up world; about z,
    at -x; about y (the child on the axis) it stays up (+z world). Worked out on paper, so a sign
    flip of any rotation channel on reading fails here even without ../shared/data."""
    text = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 4
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0
0 0 0 0 90 0 0 0 0
0 0 0 90 0 0 0 0 0
1 2 3 0 0 90 0 0 0
"""
    (tmp_path / "two.bvh").write_text(text)
    pos, ends = bvh.read(tmp_path / "two.bvh").global_positions(1.0)
    chest = pos[:, 1]
    assert np.allclose(chest[0], [0, 0, 10], atol=1e-9)         # up
    assert np.allclose(chest[1], [0, -10, 0], atol=1e-9)        # +90 about x: BVH +z, world -y
    assert np.allclose(chest[2], [-10, 0, 0], atol=1e-9)        # +90 about z: BVH -x, world -x
    assert np.allclose(chest[3], [1, -3, 12], atol=1e-9)        # about y: on the axis; the root moved (1, 2, 3) BVH
    assert np.allclose(ends[1, 1], [0, -15, 0], atol=1e-9)


def test_own_bvh_walk_round_trip_without_shared_data(skeleton, tmp_path):
    poses = walk(skeleton, 30)
    bvh_poses.write_poses(tmp_path / "w.bvh", skeleton, poses, fps=60)
    back, _, _ = bvh_poses.read_poses(tmp_path / "w.bvh")
    assert np.abs(back - poses).max() < 1e-6


def test_unmappable_bvh_is_refused(tmp_path):
    p = tmp_path / "robot.bvh"
    p.write_text("""HIERARCHY
ROOT Base
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Arm
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.01
0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 10 0 0
""")
    b = bvh.read(p)
    assert b.n_frames == 2
    with pytest.raises(InputError, match=r"robot\.bvh.*cannot map.*Hips"):
        bvh_joint_positions(b)


def test_malformed_bvh_names_file_and_line(tmp_path):
    p = tmp_path / "bad.bvh"
    p.write_text("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n")
    with pytest.raises(InputError, match=r"bad\.bvh: line 4"):
        bvh.read(p)
    with pytest.raises(InputError, match="missing"):
        bvh.read(tmp_path / "absent.bvh")


def test_walk_is_plausible(skeleton):
    P = walk(skeleton, 240, fps=60)
    assert within_limits(P).all()
    J = skeleton.joint_centres(P)
    ankles = J[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]], 2]
    rest_ankle = skeleton.rest_joints[JOINT_INDEX["l_ankle"], 2]
    assert ankles.min() > rest_ankle - 40 and ankles.min(1).max() < rest_ankle + 60  # one foot near the floor
    pelvis = J[:, JOINT_INDEX["pelvis"], :2]
    speed = np.linalg.norm(np.diff(pelvis, axis=0), axis=1).sum() / (239 / 60)
    assert 900 < speed < 1300   # mm/s
    # the subject faces where it walks: the nose direction (+y at rest) follows the velocity
    v = pelvis[1] - pelvis[0]
    across = J[0, JOINT_INDEX["r_hip"]] - J[0, JOINT_INDEX["l_hip"]]
    facing = np.cross([0, 0, 1.0], across)[:2]   # for x right, z up: up x right = forward
    assert np.dot(facing, v) / (np.linalg.norm(facing) * np.linalg.norm(v)) > 0.9
    moved = place(P, skeleton, centre=(100.0, 0.0))
    assert np.allclose(skeleton.joint_centres(moved)[:, 0, :2].mean(0), [100.0, 0.0], atol=1e-6)
