"""The 10-segment, 25-DOF articulated skeleton and its batched forward kinematics.

World frame: right-handed, millimetres, z up. In the rest pose (the T-pose) the
subject faces +y, so +x points to the subject's *right*; every segment's rest frame
is parallel to the world frame, placed at the segment's origin joint.

Batch layout: poses are ``(N, 25)``; segment transforms ``(N, 10, 4, 4)`` map
rest-relative coordinates (a point minus its segment's rest origin) to world;
joint centres are ``(N, 15, 3)`` in mm.

The DOF table (``DOFS``) lists every parameter's name, unit and anatomical limits;
``docs/skeleton.md`` reproduces it. Rotations of a 3-DOF joint are intrinsic Euler
angles in the order given by ``SEGMENTS[..].euler`` (SciPy's upper-case convention),
about the axes of the parent's frame at rest. A 1-DOF joint (elbow, knee) turns
about a fixed axis, signed so that positive is flexion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .arrays import checked

# --- the 15 joint centres used for evaluation (HumanEva style) --------------------
JOINTS = (
    "pelvis", "thorax", "head",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle",
    "r_hip", "r_knee", "r_ankle",
)
JOINT_INDEX = {n: i for i, n in enumerate(JOINTS)}

# Bones drawn between joint centres (for overlays).
BONES = (
    ("pelvis", "thorax"), ("thorax", "head"),
    ("thorax", "l_shoulder"), ("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"),
    ("thorax", "r_shoulder"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist"),
    ("pelvis", "l_hip"), ("l_hip", "l_knee"), ("l_knee", "l_ankle"),
    ("pelvis", "r_hip"), ("r_hip", "r_knee"), ("r_knee", "r_ankle"),
)


@dataclass(frozen=True)
class Segment:
    """One of the 10 rigid segments: its parent (index into SEGMENTS, -1 for the root), the joint it turns about and
    the one at its far end, and an intrinsic Euler order (3 DOF) or a rotation axis (1 DOF)."""
    name: str
    parent: int            # index into SEGMENTS, -1 for the root
    origin: str            # the joint centre the segment turns about
    end: str               # the joint centre at its far end (defines the bone axis)
    euler: str | None      # intrinsic Euler order of a 3-DOF joint (e.g. "XYZ"), or None
    axis: tuple[float, float, float] | None  # rotation axis of a 1-DOF joint


SEGMENTS = (
    Segment("torso", -1, "pelvis", "thorax", "ZXY", None),
    Segment("head", 0, "thorax", "head", "XYZ", None),
    Segment("l_upperarm", 0, "l_shoulder", "l_elbow", "YZX", None),
    Segment("l_forearm", 2, "l_elbow", "l_wrist", None, (0.0, 0.0, -1.0)),
    Segment("r_upperarm", 0, "r_shoulder", "r_elbow", "YZX", None),
    Segment("r_forearm", 4, "r_elbow", "r_wrist", None, (0.0, 0.0, 1.0)),
    Segment("l_thigh", 0, "l_hip", "l_knee", "XYZ", None),
    Segment("l_shin", 6, "l_knee", "l_ankle", None, (-1.0, 0.0, 0.0)),
    Segment("r_thigh", 0, "r_hip", "r_knee", "XYZ", None),
    Segment("r_shin", 8, "r_knee", "r_ankle", None, (-1.0, 0.0, 0.0)),
)
SEGMENT_NAMES = tuple(s.name for s in SEGMENTS)
SEGMENT_INDEX = {n: i for i, n in enumerate(SEGMENT_NAMES)}

# Each joint centre rides on one segment (the one whose frame carries it).
JOINT_SEGMENT = {
    "pelvis": "torso", "thorax": "torso", "head": "head",
    "l_shoulder": "torso", "l_elbow": "l_upperarm", "l_wrist": "l_forearm",
    "r_shoulder": "torso", "r_elbow": "r_upperarm", "r_wrist": "r_forearm",
    "l_hip": "torso", "l_knee": "l_thigh", "l_ankle": "l_shin",
    "r_hip": "torso", "r_knee": "r_thigh", "r_ankle": "r_shin",
}


@dataclass(frozen=True)
class Dof:
    """One of the 25 pose DOFs: its name, the segment it moves, its unit ("mm" or "rad"), lower and upper limit in
    that unit, and what it means."""
    name: str
    segment: str
    unit: str          # "mm" or "rad"
    lower: float
    upper: float
    meaning: str


def _d(deg: float) -> float:
    return float(np.deg2rad(deg))


_BIG = 1.0e5  # mm: root translation is bounded only by sanity
DOFS = (
    Dof("root_tx", "torso", "mm", -_BIG, _BIG, "pelvis x (towards the rest pose's right)"),
    Dof("root_ty", "torso", "mm", -_BIG, _BIG, "pelvis y (forward at rest)"),
    Dof("root_tz", "torso", "mm", -_BIG, _BIG, "pelvis height"),
    Dof("root_rz", "torso", "rad", _d(-540), _d(540), "heading: turn about the vertical"),
    Dof("root_rx", "torso", "rad", _d(-90), _d(90), "pitch: + leans backward, - forward"),
    Dof("root_ry", "torso", "rad", _d(-90), _d(90), "roll: + leans to the subject's right"),
    Dof("neck_rx", "head", "rad", _d(-60), _d(60), "neck flexion: - chin down, + head back"),
    Dof("neck_ry", "head", "rad", _d(-45), _d(45), "neck lateral bend: + towards the right shoulder"),
    Dof("neck_rz", "head", "rad", _d(-80), _d(80), "neck axial rotation"),
    Dof("l_shoulder_ry", "l_upperarm", "rad", _d(-100), _d(170), "left abduction: + arm up, -90 deg hangs at the side"),
    Dof("l_shoulder_rz", "l_upperarm", "rad", _d(-100), _d(60), "left flexion: - arm forward, + backward"),
    Dof("l_shoulder_rx", "l_upperarm", "rad", _d(-100), _d(100), "left upper-arm twist"),
    Dof("l_elbow", "l_forearm", "rad", _d(0), _d(150), "left elbow flexion"),
    Dof("r_shoulder_ry", "r_upperarm", "rad", _d(-170), _d(100), "right abduction: - arm up, +90 deg hangs at the side"),
    Dof("r_shoulder_rz", "r_upperarm", "rad", _d(-60), _d(100), "right flexion: + arm forward, - backward"),
    Dof("r_shoulder_rx", "r_upperarm", "rad", _d(-100), _d(100), "right upper-arm twist"),
    Dof("r_elbow", "r_forearm", "rad", _d(0), _d(150), "right elbow flexion"),
    Dof("l_hip_rx", "l_thigh", "rad", _d(-40), _d(120), "left hip flexion: + thigh forward"),
    Dof("l_hip_ry", "l_thigh", "rad", _d(-30), _d(50), "left hip abduction: + leg outwards"),
    Dof("l_hip_rz", "l_thigh", "rad", _d(-50), _d(50), "left hip axial rotation"),
    Dof("l_knee", "l_shin", "rad", _d(0), _d(150), "left knee flexion"),
    Dof("r_hip_rx", "r_thigh", "rad", _d(-40), _d(120), "right hip flexion: + thigh forward"),
    Dof("r_hip_ry", "r_thigh", "rad", _d(-50), _d(30), "right hip abduction: - leg outwards"),
    Dof("r_hip_rz", "r_thigh", "rad", _d(-50), _d(50), "right hip axial rotation"),
    Dof("r_knee", "r_shin", "rad", _d(0), _d(150), "right knee flexion"),
)
NDOF = len(DOFS)
assert NDOF == 25
DOF_NAMES = tuple(d.name for d in DOFS)
DOF_INDEX = {n: i for i, n in enumerate(DOF_NAMES)}
LOWER = np.array([d.lower for d in DOFS])
UPPER = np.array([d.upper for d in DOFS])

# DOFs by body part (the tracker's partitioned annealing and limb search use them)
_ROOT = ("root_tx", "root_ty", "root_tz", "root_rz", "root_rx", "root_ry")
_NECK = ("neck_rx", "neck_ry", "neck_rz")
_ARM = ("shoulder_ry", "shoulder_rz", "shoulder_rx", "elbow")
_LEG = ("hip_rx", "hip_ry", "hip_rz", "knee")
DOF_GROUPS = {
    "root": _ROOT, "neck": _NECK, "torso": _ROOT + _NECK,
    "larm": tuple(f"l_{d}" for d in _ARM), "rarm": tuple(f"r_{d}" for d in _ARM),
    "lleg": tuple(f"l_{d}" for d in _LEG), "rleg": tuple(f"r_{d}" for d in _LEG),
    "arms": tuple(f"{s}_{d}" for s in "lr" for d in _ARM), "legs": tuple(f"{s}_{d}" for s in "lr" for d in _LEG),
    "limbs": tuple(f"{s}_{d}" for s in "lr" for d in _ARM + _LEG), "all": DOF_NAMES,
}

# Which pose columns drive each segment's rotation, in the Euler order's sequence.
_ROT_COLUMNS: tuple[tuple[int, ...], ...] = (
    (DOF_INDEX["root_rz"], DOF_INDEX["root_rx"], DOF_INDEX["root_ry"]),          # "ZXY"
    (DOF_INDEX["neck_rx"], DOF_INDEX["neck_ry"], DOF_INDEX["neck_rz"]),          # "XYZ"
    (DOF_INDEX["l_shoulder_ry"], DOF_INDEX["l_shoulder_rz"], DOF_INDEX["l_shoulder_rx"]),  # "YZX"
    (DOF_INDEX["l_elbow"],),
    (DOF_INDEX["r_shoulder_ry"], DOF_INDEX["r_shoulder_rz"], DOF_INDEX["r_shoulder_rx"]),
    (DOF_INDEX["r_elbow"],),
    (DOF_INDEX["l_hip_rx"], DOF_INDEX["l_hip_ry"], DOF_INDEX["l_hip_rz"]),        # "XYZ"
    (DOF_INDEX["l_knee"],),
    (DOF_INDEX["r_hip_rx"], DOF_INDEX["r_hip_ry"], DOF_INDEX["r_hip_rz"]),
    (DOF_INDEX["r_knee"],),
)
ROT_COLUMNS = _ROT_COLUMNS
ROOT_TRANSLATION = slice(0, 3)


def clip_to_limits(poses: np.ndarray) -> np.ndarray:
    """Return a copy of ``poses`` (N, 25) clipped to the joint limits."""
    poses = _check_poses(poses)
    return np.clip(poses, LOWER, UPPER)


def within_limits(poses: np.ndarray, *, atol: float = 1e-9) -> np.ndarray:
    """(N,) bool: which poses respect every joint limit."""
    poses = _check_poses(poses)
    return np.all((poses >= LOWER - atol) & (poses <= UPPER + atol), axis=1)


def _check_poses(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses[None]
    checked("poses", poses, ("N", NDOF))
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or inf")
    return poses


def segment_rotations(poses: np.ndarray) -> np.ndarray:
    """Local rotation of every segment relative to its parent: (N, 10, 3, 3)."""
    poses = _check_poses(poses)
    n = poses.shape[0]
    out = np.empty((n, len(SEGMENTS), 3, 3))
    for s, seg in enumerate(SEGMENTS):
        cols = ROT_COLUMNS[s]
        if seg.euler is not None:
            out[:, s] = Rotation.from_euler(seg.euler, poses[:, cols]).as_matrix()
        else:
            rotvec = np.outer(poses[:, cols[0]], seg.axis)
            out[:, s] = Rotation.from_rotvec(rotvec).as_matrix()
    return out


@dataclass(frozen=True)
class Skeleton:
    """A subject's rest skeleton: the 15 joint centres in the T-pose, mm, (15, 3)."""

    rest_joints: np.ndarray

    def __post_init__(self):
        j = np.asarray(self.rest_joints, dtype=np.float64)
        if j.shape != (len(JOINTS), 3) or not np.all(np.isfinite(j)):
            raise ValueError(f"rest_joints must be finite ({len(JOINTS)}, 3) mm, got {j.shape}")
        j = j.copy()
        j.setflags(write=False)
        object.__setattr__(self, "rest_joints", j)

    # -- derived rest quantities ---------------------------------------------------
    @property
    def rest_origins(self) -> np.ndarray:
        """(10, 3): each segment's origin joint at rest."""
        return self.rest_joints[[JOINT_INDEX[s.origin] for s in SEGMENTS]]

    def bone_lengths(self) -> dict[str, float]:
        """Length (mm) of each segment, origin joint to end joint."""
        return {
            s.name: float(np.linalg.norm(self.rest_joints[JOINT_INDEX[s.end]] - self.rest_joints[JOINT_INDEX[s.origin]]))
            for s in SEGMENTS
        }

    def rest_pose(self) -> np.ndarray:
        """(25,) the pose that reproduces the rest skeleton exactly (pelvis where it is at rest)."""
        p = np.zeros(NDOF)
        p[ROOT_TRANSLATION] = self.rest_joints[JOINT_INDEX["pelvis"]]
        return p

    # -- forward kinematics --------------------------------------------------------
    def segment_transforms(self, poses: np.ndarray) -> np.ndarray:
        """(N, 10, 4, 4): world transform of each segment's rest-relative frame.

        A point ``p`` on segment ``s`` at rest goes to ``T[n, s] @ [p - origin_s, 1]``.
        """
        poses = _check_poses(poses)
        n = poses.shape[0]
        rot = segment_rotations(poses)
        origins = self.rest_origins
        T = np.zeros((n, len(SEGMENTS), 4, 4))
        T[:, :, 3, 3] = 1.0
        for s, seg in enumerate(SEGMENTS):
            if seg.parent < 0:
                T[:, s, :3, :3] = rot[:, s]
                T[:, s, :3, 3] = poses[:, ROOT_TRANSLATION]
            else:
                P = T[:, seg.parent]
                offset = origins[s] - origins[seg.parent]
                T[:, s, :3, :3] = P[:, :3, :3] @ rot[:, s]
                T[:, s, :3, 3] = P[:, :3, :3] @ offset + P[:, :3, 3]
        return T

    def joint_centres(self, poses: np.ndarray, *, transforms: np.ndarray | None = None) -> np.ndarray:
        """(N, 15, 3) mm: the evaluation joint centres for each pose."""
        T = self.segment_transforms(poses) if transforms is None else transforms
        seg = np.array([SEGMENT_INDEX[JOINT_SEGMENT[j]] for j in JOINTS])
        local = self.rest_joints - self.rest_origins[seg]           # (15, 3)
        Ts = T[:, seg]                                               # (N, 15, 4, 4)
        return np.einsum("njab,jb->nja", Ts[:, :, :3, :3], local) + Ts[:, :, :3, 3]

    def scaled(self, factor: float) -> "Skeleton":
        """The same skeleton uniformly scaled about the origin."""
        return Skeleton(self.rest_joints * float(factor))


def limits_table_markdown() -> str:
    """The DOF table as Markdown (docs/skeleton.md is generated from this)."""
    rows = ["| # | DOF | segment | unit | lower | upper | meaning |", "|---|---|---|---|---|---|---|"]
    for i, d in enumerate(DOFS):
        if d.unit == "rad":
            lo, hi = f"{np.rad2deg(d.lower):.0f} deg", f"{np.rad2deg(d.upper):.0f} deg"
        else:
            lo, hi = f"{d.lower:.0f}", f"{d.upper:.0f}"
        rows.append(f"| {i} | `{d.name}` | {d.segment} | {d.unit} | {lo} | {hi} | {d.meaning} |")
    return "\n".join(rows)
