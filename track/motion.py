"""Motion for the 25-DOF skeleton: BVH retargeting and a procedural walk.

``retarget(bvh, skeleton)`` maps a mocap clip's joints onto our 15 joint centres
(``CMU_SCHEMES`` knows both CMU naming conventions), re-chains them with *our*
bone lengths (so that a differently proportioned performer's directions are kept),
then fits the 25 DOF per frame by bounded least squares (SciPy ``least_squares``)
within the joint limits, warm-started from the previous frame.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from recon.arrays import checked
from recon.errors import InputError
from recon.lsq import fit_subset
from recon.skeleton import DOF_INDEX, JOINT_INDEX, JOINTS, LOWER, NDOF, UPPER, Skeleton

from .bvh import Bvh, read
from .bvh_poses import is_own_skeleton, read_poses

CMU_UNIT_MM = 56.444  # CMU FAQ: multiply by 0.056444 for metres

# our joint -> (BVH joint, "joint" | "end"): where that joint centre sits in the clip
CMU_SCHEMES = {
    # the cgspeed/snippet naming used by the shipped 131_*.bvh
    "cmu-snippets": {
        "pelvis": ("Hips", "joint"), "thorax": ("Neck", "joint"), "head": ("Head", "end"),
        "l_shoulder": ("LeftShoulder", "joint"), "l_elbow": ("LeftElbow", "joint"), "l_wrist": ("LeftWrist", "joint"),
        "r_shoulder": ("RightShoulder", "joint"), "r_elbow": ("RightElbow", "joint"), "r_wrist": ("RightWrist", "joint"),
        "l_hip": ("LeftHip", "joint"), "l_knee": ("LeftKnee", "joint"), "l_ankle": ("LeftAnkle", "joint"),
        "r_hip": ("RightHip", "joint"), "r_knee": ("RightKnee", "joint"), "r_ankle": ("RightAnkle", "joint"),
    },
    # the CMU "daz-friendly"/MotionBuilder naming (also the MakeHuman rig's)
    "cmu-mb": {
        "pelvis": ("Hips", "joint"), "thorax": ("Neck", "joint"), "head": ("Head", "end"),
        "l_shoulder": ("LeftArm", "joint"), "l_elbow": ("LeftForeArm", "joint"), "l_wrist": ("LeftHand", "joint"),
        "r_shoulder": ("RightArm", "joint"), "r_elbow": ("RightForeArm", "joint"), "r_wrist": ("RightHand", "joint"),
        "l_hip": ("LeftUpLeg", "joint"), "l_knee": ("LeftLeg", "joint"), "l_ankle": ("LeftFoot", "joint"),
        "r_hip": ("RightUpLeg", "joint"), "r_knee": ("RightLeg", "joint"), "r_ankle": ("RightFoot", "joint"),
    },
}

# the torso's joint centres move rigidly together in our skeleton
_TORSO = ("pelvis", "thorax", "l_shoulder", "r_shoulder", "l_hip", "r_hip")
# limb joint centres, each re-chained from its parent
_CHAIN = {
    "head": "thorax",
    "l_elbow": "l_shoulder", "l_wrist": "l_elbow",
    "r_elbow": "r_shoulder", "r_wrist": "r_elbow",
    "l_knee": "l_hip", "l_ankle": "l_knee",
    "r_knee": "r_hip", "r_ankle": "r_knee",
}


def bvh_joint_positions(bvh: Bvh, *, unit_mm: float = CMU_UNIT_MM, frames=None) -> np.ndarray:
    """(F, 15, 3) mm: our 15 joint centres read off a clip (world frame, Z up)."""
    names = bvh.names()
    scheme = next((k for k, m in CMU_SCHEMES.items() if all(b in names for b, _ in m.values())), None)
    if scheme is None:
        best = min(CMU_SCHEMES.values(), key=lambda m: sum(b not in names for b, _ in m.values()))
        missing = sorted({b for b, _ in best.values() if b not in names})
        raise InputError(bvh.path, f"cannot map the clip's joints onto the skeleton: missing {missing}")
    mapping = CMU_SCHEMES[scheme]
    pos, ends = bvh.global_positions(unit_mm, frames=frames)
    out = np.empty((pos.shape[0], len(JOINTS), 3))
    for j, name in enumerate(JOINTS):
        b, kind = mapping[name]
        k = names.index(b)
        if kind == "end":
            if bvh.joints[k].end_site is None:
                raise InputError(bvh.path, f"joint {b} has no End Site for the {name} joint centre")
            out[:, j] = ends[:, k]
        else:
            out[:, j] = pos[:, k]
    return out


def rechain(targets: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Targets (F, 15, 3) that ``skeleton`` can reach: our rigid torso fitted to the clip's
    torso points (Kabsch), then each limb bone along the clip's direction with our length."""
    from scipy.spatial.transform import Rotation

    rest = skeleton.rest_joints
    torso = [JOINT_INDEX[j] for j in _TORSO]
    pel = JOINT_INDEX["pelvis"]
    out = np.empty_like(targets)
    for f in range(len(targets)):
        a = targets[f, torso] - targets[f, pel]
        b = rest[torso] - rest[pel]
        R, _ = Rotation.align_vectors(a, b)
        out[f] = targets[f, pel] + R.apply(rest - rest[pel])
    for child, parent in _CHAIN.items():  # dict order is parent-before-child
        c, p = JOINT_INDEX[child], JOINT_INDEX[parent]
        d = targets[:, c] - targets[:, p]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        out[:, c] = out[:, p] + d * np.linalg.norm(rest[c] - rest[p])
    return out


def _initial_pose(skeleton: Skeleton, target: np.ndarray) -> np.ndarray:
    p = np.zeros(NDOF)
    p[:3] = target[JOINT_INDEX["pelvis"]]
    across = target[JOINT_INDEX["r_hip"]] - target[JOINT_INDEX["l_hip"]]  # +x at rest
    p[DOF_INDEX["root_rz"]] = np.arctan2(across[1], across[0])
    # arms hanging is the usual start of a clip
    p[DOF_INDEX["l_shoulder_ry"]] = np.radians(-80)
    p[DOF_INDEX["r_shoulder_ry"]] = np.radians(80)
    p[DOF_INDEX["l_elbow"]] = p[DOF_INDEX["r_elbow"]] = np.radians(10)
    p[DOF_INDEX["l_knee"]] = p[DOF_INDEX["r_knee"]] = np.radians(5)
    return np.clip(p, LOWER, UPPER)


def fit_poses(skeleton: Skeleton, targets: np.ndarray, *, smooth_mm_per_rad: float = 30.0,
              init: np.ndarray | None = None, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Fit 25-DOF poses to joint-centre targets (F, 15, 3) mm.

    Bounded least squares per frame (joint limits as bounds), warm-started from the previous
    frame, with a small pull ``smooth_mm_per_rad`` towards it that settles DOFs the joint
    centres cannot see (upper-arm twist with a straight elbow). Returns poses (F, 25) and
    the per-frame RMS joint residual (F,) mm.
    """
    targets = checked("targets", targets, ("F", len(JOINTS), 3), dtype=np.float64)
    F = len(targets)
    poses = np.zeros((F, NDOF))
    rms = np.zeros(F)
    prev = _initial_pose(skeleton, targets[0]) if init is None else np.clip(init, LOWER, UPPER)
    rot = np.arange(3, NDOF)

    for f in range(F):
        # the first frame is free to move far from the initial guess
        w = smooth_mm_per_rad if f > 0 else 1.0

        def residuals(P, target=targets[f], anchor=prev, w=w):
            J = skeleton.joint_centres(P).reshape(len(P), -1)
            return np.concatenate([J - target.ravel(), w * (P[:, rot] - anchor[rot])], axis=1)

        x = fit_subset(residuals, np.clip(prev, LOWER + 1e-9, UPPER - 1e-9), np.arange(NDOF), LOWER, UPPER,
                       eps=1e-6, max_nfev=200)
        poses[f] = x
        rms[f] = np.sqrt(np.mean(np.sum((skeleton.joint_centres(x[None])[0] - targets[f]) ** 2, axis=1)))
        prev = x
        if progress is not None:
            progress(f + 1, F)
    return poses, rms


def most_travel_start(bvh: Bvh, n_frames: int | None, step: int, unit_mm: float = CMU_UNIT_MM) -> int:
    """The first clip frame of the window of ``n_frames`` (every ``step``-th) in which the
    pelvis travels furthest: the walking part of a "start, walk, stop" clip."""
    pos, _ = bvh.global_positions(unit_mm)
    pelvis = pos[:, 0, :2]
    span = (n_frames or 1) * step
    if span >= len(pelvis):
        return 0
    travel = np.linalg.norm(pelvis[span:] - pelvis[:-span], axis=1)
    return int(np.argmax(travel))


def retarget(path: str | Path, skeleton: Skeleton, *, fps: float | None = None, start: float | str = 0.0,
             n_frames: int | None = None, unit_mm: float = CMU_UNIT_MM, progress=None) -> tuple[np.ndarray, float, np.ndarray]:
    """Poses (F, 25) for ``skeleton`` from a BVH clip, resampled to ``fps`` (default: the clip's).

    ``start`` (seconds) skips the beginning, or ``"auto"`` picks the window in which the
    performer travels furthest (the walk of a "start, walk, stop" clip); ``n_frames`` limits the length. A BVH written by
    this toolkit is decoded exactly instead of fitted. Returns (poses, fps, rms residual mm).
    """
    bvh = read(path)
    if is_own_skeleton(bvh):
        poses, _, clip_fps = read_poses(path)
        step = 1 if fps is None else max(1, int(round(clip_fps / fps)))
        first = 0 if start == "auto" else int(round(float(start) * clip_fps))
        sel = poses[first::step][:n_frames]
        if len(sel) == 0:
            raise InputError(path, f"no frames left after skipping {start} s of a {len(poses) / clip_fps:.1f} s clip")
        return sel, clip_fps / step, np.zeros(len(sel))
    step = 1 if fps is None else max(1, int(round(bvh.fps / fps)))
    first = most_travel_start(bvh, n_frames, step, unit_mm) if start == "auto" else int(round(float(start) * bvh.fps))
    frames = np.arange(first, bvh.n_frames, step)[:n_frames]
    if len(frames) == 0:
        raise InputError(path, f"no frames left after skipping {start} s of a {bvh.n_frames / bvh.fps:.1f} s clip")
    targets = rechain(bvh_joint_positions(bvh, unit_mm=unit_mm, frames=frames), skeleton)
    poses, rms = fit_poses(skeleton, targets, progress=progress)
    return poses, bvh.fps / step, rms


def place(poses: np.ndarray, skeleton: Skeleton, *, centre=(0.0, 0.0), floor: float = 0.0) -> np.ndarray:
    """Move a clip so its mean pelvis (x, y) is at ``centre`` and its lowest ankle stands at rest height."""
    poses = np.array(poses, dtype=np.float64)
    J = skeleton.joint_centres(poses)
    poses[:, 0] += centre[0] - J[:, JOINT_INDEX["pelvis"], 0].mean()
    poses[:, 1] += centre[1] - J[:, JOINT_INDEX["pelvis"], 1].mean()
    rest_ankle = skeleton.rest_joints[[JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]], 2].min()
    lowest = np.percentile(J[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]], 2].min(1), 5)
    poses[:, 2] += floor + rest_ankle - lowest
    return poses


def walk(skeleton: Skeleton, n_frames: int, *, fps: float = 60.0, speed: float = 1100.0,
         radius: float = 800.0, cadence: float = 1.8, seed: int | None = None) -> np.ndarray:
    """A procedural walk (F, 25) on a circle of ``radius`` mm at ``speed`` mm/s.

    ``cadence`` is steps per second; a seed adds a little per-cycle variation.
    """
    if n_frames < 1:
        raise ValueError("n_frames must be positive")
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    phase = np.pi * cadence * t + (rng.uniform(0, 2 * np.pi) if seed is not None else 0.0)
    amp = 1.0 + (0.05 * rng.standard_normal() if seed is not None else 0.0)
    ang = speed * t / radius
    P = np.zeros((n_frames, NDOF))
    d = np.radians
    rest = skeleton.rest_joints
    pelvis_h = rest[JOINT_INDEX["pelvis"], 2]
    P[:, 0] = radius * np.cos(ang)
    P[:, 1] = radius * np.sin(ang)
    P[:, 2] = pelvis_h - 25 + 12 * np.cos(4 * np.pi * cadence * t / 2)    # bob twice a stride
    P[:, DOF_INDEX["root_rz"]] = ang  # heading along the tangent: Rz(a) turns the rest facing +y to (-sin a, cos a)
    P[:, DOF_INDEX["root_rx"]] = d(-4)                                         # slight forward lean
    P[:, DOF_INDEX["root_ry"]] = d(3) * np.sin(phase)
    s = np.sin(phase)
    P[:, DOF_INDEX["l_hip_rx"]] = d(5 + 22 * amp * s)
    P[:, DOF_INDEX["r_hip_rx"]] = d(5 - 22 * amp * s)
    P[:, DOF_INDEX["l_knee"]] = d(8 + 30 * amp * np.clip(np.sin(phase - 1.2), 0, None) ** 1.5 + 10 * np.clip(-s, 0, None))
    P[:, DOF_INDEX["r_knee"]] = d(8 + 30 * amp * np.clip(np.sin(phase - 1.2 + np.pi), 0, None) ** 1.5 + 10 * np.clip(s, 0, None))
    P[:, DOF_INDEX["l_shoulder_ry"]] = d(-82)
    P[:, DOF_INDEX["r_shoulder_ry"]] = d(82)
    P[:, DOF_INDEX["l_shoulder_rz"]] = d(18 * amp * s)     # left arm swings with the right leg
    P[:, DOF_INDEX["r_shoulder_rz"]] = d(18 * amp * s)
    P[:, DOF_INDEX["l_elbow"]] = d(20 + 10 * np.clip(-s, 0, None))
    P[:, DOF_INDEX["r_elbow"]] = d(20 + 10 * np.clip(s, 0, None))
    P[:, DOF_INDEX["neck_rx"]] = d(-3)
    return np.clip(P, LOWER, UPPER)
