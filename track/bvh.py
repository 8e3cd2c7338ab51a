"""BVH motion files: reading any BVH, and writing/reading our 25-DOF skeleton exactly.

BVH is Y-up; the toolkit's world is Z-up (see ``recon.skeleton``). Points convert by
``p_world = BVH_TO_WORLD @ p_bvh``, a proper rotation (x stays, y_world = -z_bvh,
z_world = y_bvh), so rotations convert by conjugation and no handedness flips.

``write_poses`` writes the 10 segments as BVH joints named after the segments, in
millimetres, each joint with three rotation channels whose order reproduces our
intrinsic Euler angles exactly; ``read_poses`` recognises such a file and decodes
the channels straight back to ``(F, 25)`` poses (round trip ~1e-10 rad).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from recon.errors import InputError
from recon.fileio import write_text
from recon.skeleton import JOINT_INDEX, NDOF, ROT_COLUMNS, SEGMENTS, Skeleton

BVH_TO_WORLD = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
WORLD_TO_BVH = BVH_TO_WORLD.T


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray                      # (3,) in file units
    channels: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None      # offset of an End Site child, if any


@dataclass
class Bvh:
    path: Path
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray                      # (F, total channels), file units and degrees

    @property
    def n_frames(self) -> int:
        return len(self.motion)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    def channel_slices(self) -> list[slice]:
        out, k = [], 0
        for j in self.joints:
            out.append(slice(k, k + len(j.channels)))
            k += len(j.channels)
        return out

    def global_positions(self, scale: float = 1.0, *, frames=None) -> tuple[np.ndarray, np.ndarray]:
        """World-frame (Z-up) positions, scaled by ``scale``.

        Returns ``(joints (F, J, 3), end_sites (F, J, 3))``; end_sites is NaN where a joint has none.
        """
        motion = self.motion if frames is None else self.motion[frames]
        F, J = len(motion), len(self.joints)
        Rg = np.zeros((F, J, 3, 3))
        pg = np.zeros((F, J, 3))
        ends = np.full((F, J, 3), np.nan)
        for j, (jt, sl) in enumerate(zip(self.joints, self.channel_slices())):
            vals = motion[:, sl]
            local_t = np.broadcast_to(jt.offset, (F, 3)).copy()
            rot_names, rot_vals = [], []
            for c, name in enumerate(jt.channels):
                axis = name[0].upper()
                if name.lower().endswith("position"):
                    local_t[:, "XYZ".index(axis)] += vals[:, c]
                else:
                    rot_names.append(axis)
                    rot_vals.append(vals[:, c])
            R = (Rotation.from_euler("".join(rot_names), np.stack(rot_vals, 1), degrees=True).as_matrix()
                 if rot_names else np.tile(np.eye(3), (F, 1, 1)))
            if jt.parent < 0:
                Rg[:, j] = R
                pg[:, j] = local_t
            else:
                Rp = Rg[:, jt.parent]
                Rg[:, j] = Rp @ R
                pg[:, j] = np.einsum("fab,fb->fa", Rp, local_t) + pg[:, jt.parent]
            if jt.end_site is not None:
                ends[:, j] = np.einsum("fab,b->fa", Rg[:, j], jt.end_site) + pg[:, j]
        return (pg * scale) @ BVH_TO_WORLD.T, (ends * scale) @ BVH_TO_WORLD.T


def read(path: str | Path) -> Bvh:
    """Parse a BVH file; InputError naming the file and line on malformed input."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "BVH file is missing")
    tokens_by_line = [l.split() for l in path.read_text(errors="replace").splitlines()]
    joints: list[BvhJoint] = []
    stack: list[int] = []
    i = 0
    pending_end = False

    def fail(msg):
        raise InputError(path, f"line {i + 1}: {msg}")

    if not tokens_by_line or not tokens_by_line[0] or tokens_by_line[0][0] != "HIERARCHY":
        i = 0
        fail("a BVH file starts with HIERARCHY")
    i = 1
    while i < len(tokens_by_line):
        tok = tokens_by_line[i]
        if not tok:
            i += 1
            continue
        head = tok[0]
        if head in ("ROOT", "JOINT"):
            if len(tok) < 2:
                fail(f"{head} without a name")
            joints.append(BvhJoint(tok[1], stack[-1] if stack else -1, np.zeros(3)))
            if head == "ROOT" and stack:
                fail("ROOT inside another joint")
        elif head == "End":
            pending_end = True
        elif head == "{":
            if pending_end:
                stack.append(-2)  # marker: inside an End Site
            else:
                if not joints:
                    fail("'{' before any joint")
                stack.append(len(joints) - 1)
        elif head == "}":
            if not stack:
                fail("unbalanced '}'")
            top = stack.pop()
            if top == -2:
                pending_end = False
            if not stack:
                i += 1
                break
        elif head == "OFFSET":
            try:
                off = np.array([float(x) for x in tok[1:4]])
            except ValueError:
                fail("OFFSET needs three numbers")
            if len(off) != 3:
                fail("OFFSET needs three numbers")
            if stack and stack[-1] == -2:
                owner = [k for k in stack if k >= 0][-1]
                joints[owner].end_site = off
            else:
                joints[stack[-1]].offset = off
        elif head == "CHANNELS":
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                fail("CHANNELS needs a count")
            names = tok[2:2 + n]
            if len(names) != n or any(c[0].upper() not in "XYZ" or c[1:].lower() not in ("position", "rotation") for c in names):
                fail(f"bad channel list {names}")
            joints[stack[-1]].channels = names
        i += 1
    else:
        fail("hierarchy never closes")
    # MOTION
    while i < len(tokens_by_line) and not tokens_by_line[i]:
        i += 1
    if i >= len(tokens_by_line) or tokens_by_line[i][0] != "MOTION":
        fail("expected MOTION")
    try:
        n_frames = int(tokens_by_line[i + 1][-1])
        frame_time = float(tokens_by_line[i + 2][-1])
    except (IndexError, ValueError):
        fail("expected 'Frames: N' and 'Frame Time: T'")
    n_ch = sum(len(j.channels) for j in joints)
    rows = [l for l in tokens_by_line[i + 3:] if l]
    if len(rows) < n_frames:
        raise InputError(path, f"says {n_frames} frames but has {len(rows)}")
    try:
        motion = np.array([[float(x) for x in r] for r in rows[:n_frames]], dtype=np.float64)
    except ValueError:
        raise InputError(path, "non-numeric value in MOTION") from None
    if motion.ndim != 2 or motion.shape[1] != n_ch:
        raise InputError(path, f"motion rows should have {n_ch} values (one per channel)")
    if frame_time <= 0:
        raise InputError(path, f"frame time must be positive, got {frame_time}")
    return Bvh(path, joints, frame_time, motion)


# --- our own skeleton as BVH --------------------------------------------------------
# For each segment: BVH channel order and, per channel, (pose column, sign). Derived
# from C R_axis(theta) C^T with C = WORLD_TO_BVH: x -> x, y -> -z, z -> y.
_AXIS_TO_BVH = {"X": ("X", 1.0), "Y": ("Z", -1.0), "Z": ("Y", 1.0)}


def _segment_channels(s: int) -> list[tuple[str, int | None, float]]:
    seg = SEGMENTS[s]
    cols = ROT_COLUMNS[s]
    if seg.euler is not None:
        out = []
        for axis, col in zip(seg.euler, cols):
            b, sign = _AXIS_TO_BVH[axis]
            out.append((b, col, sign))
        return out
    # 1-DOF joint about +-x, +-y or +-z: one live channel, two zero channels
    ax = np.asarray(seg.axis)
    k = int(np.argmax(np.abs(ax)))
    b, sign = _AXIS_TO_BVH["XYZ"[k]]
    sign *= float(np.sign(ax[k]))
    others = [a for a in "XYZ" if a != b]
    return [(b, cols[0], sign), (others[0], None, 1.0), (others[1], None, 1.0)]


UNIT_SCALE = {"mm": 1.0, "cm": 0.1, "m": 0.001}


def write_poses(path: str | Path, skeleton: Skeleton, poses: np.ndarray, *, fps: float, units: str = "mm") -> None:
    """Write poses (F, 25) as a BVH (Y-up; offsets and root positions in ``units``: mm, the
    default, cm or m) of the 10-segment skeleton, atomically."""
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {sorted(UNIT_SCALE)}, got {units!r}")
    k = UNIT_SCALE[units]
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != NDOF:
        raise ValueError(f"poses must be (F, {NDOF}), got {poses.shape}")
    origins = skeleton.rest_origins
    ends = {s: skeleton.rest_joints[JOINT_INDEX[seg.end]] for s, seg in enumerate(SEGMENTS)}
    lines = ["HIERARCHY"]

    def fmt(v):
        return " ".join(f"{x:.6f}" for x in v)

    def emit(s: int, depth: int):
        seg = SEGMENTS[s]
        ind = "\t" * depth
        off = origins[s] - (origins[seg.parent] if seg.parent >= 0 else origins[s])
        lines.append(f"{ind}{'ROOT' if seg.parent < 0 else 'JOINT'} {seg.name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {fmt(WORLD_TO_BVH @ off * k)}")
        rot = " ".join(f"{b}rotation" for b, _, _ in _segment_channels(s))
        if seg.parent < 0:
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot}")
        else:
            lines.append(f"{ind}\tCHANNELS 3 {rot}")
        for c, cs in enumerate(SEGMENTS):
            if cs.parent == s:
                emit(c, depth + 1)
        if not any(cs.parent == s for cs in SEGMENTS):
            lines.append(f"{ind}\tEnd Site")
            lines.append(f"{ind}\t{{")
            lines.append(f"{ind}\t\tOFFSET {fmt(WORLD_TO_BVH @ (ends[s] - origins[s]) * k)}")
            lines.append(f"{ind}\t}}")
        lines.append(f"{ind}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {len(poses)}", f"Frame Time: {1.0 / fps:.10f}"]
    order = _dfs_order()
    root_pos = poses[:, :3] @ WORLD_TO_BVH.T * k
    for f in range(len(poses)):
        vals = list(root_pos[f])
        for s in order:
            for _, col, sign in _segment_channels(s):
                vals.append(0.0 if col is None else sign * np.degrees(poses[f, col]))
        lines.append(" ".join(f"{v:.10f}" for v in vals))
    write_text(path, "\n".join(lines) + "\n")


def _dfs_order() -> list[int]:
    out = []

    def visit(s):
        out.append(s)
        for c, cs in enumerate(SEGMENTS):
            if cs.parent == s:
                visit(c)

    visit(0)
    return out


def is_own_skeleton(bvh: Bvh) -> bool:
    return bvh.names() == [SEGMENTS[s].name for s in _dfs_order()]


def read_poses(path: str | Path) -> tuple[np.ndarray, Skeleton, float]:
    """Read a BVH written by :func:`write_poses`: poses (F, 25), its skeleton, fps."""
    bvh = read(path)
    if not is_own_skeleton(bvh):
        raise InputError(path, "not a 25-DOF skeleton BVH written by this toolkit; use track.motion.retarget")
    poses = np.zeros((bvh.n_frames, NDOF))
    sl = bvh.channel_slices()
    for j, s in enumerate(_dfs_order()):
        chans = _segment_channels(s)
        jt = bvh.joints[j]
        expect = [f"{b}rotation" for b, _, _ in chans]
        got = jt.channels[-3:]
        if got != expect:
            raise InputError(path, f"joint {jt.name}: channels {got}, expected {expect}")
        vals = bvh.motion[:, sl[j]][:, -3:]
        for c, (_, col, sign) in enumerate(chans):
            if col is not None:
                poses[:, col] = sign * np.radians(vals[:, c])
        if s == 0:
            poses[:, :3] = bvh.motion[:, sl[j]][:, :3] @ BVH_TO_WORLD.T
    # rest skeleton from the offsets (pelvis at the origin; only relative positions matter)
    origins = np.zeros((len(SEGMENTS), 3))
    ends = {}
    for j, s in enumerate(_dfs_order()):
        seg = SEGMENTS[s]
        jt = bvh.joints[j]
        origins[s] = (origins[seg.parent] if seg.parent >= 0 else 0.0) + BVH_TO_WORLD @ jt.offset
        if jt.end_site is not None:
            ends[seg.end] = origins[s] + BVH_TO_WORLD @ jt.end_site
    rest = np.zeros((len(JOINT_INDEX), 3))
    for s, seg in enumerate(SEGMENTS):
        rest[JOINT_INDEX[seg.origin]] = origins[s]
    rest[JOINT_INDEX["thorax"]] = origins[1]
    for name, p in ends.items():
        rest[JOINT_INDEX[name]] = p
    return poses, Skeleton(rest), bvh.fps


def write_trc(path: str | Path, joints: np.ndarray, names, *, fps: float, units: str = "m", frames=None) -> None:
    """Joint centres ``(F, J, 3)`` world mm as an OpenSim / Pose2Sim TRC marker file (Y-up like
    the BVH, ``units`` m (default), cm or mm), atomically."""
    from recon.fileio import write_text

    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {sorted(UNIT_SCALE)}, got {units!r}")
    J = np.asarray(joints, np.float64) @ WORLD_TO_BVH.T * UNIT_SCALE[units]
    F, n = J.shape[:2]
    frames = np.arange(F) if frames is None else np.asarray(frames)
    head = ["PathFileType\t4\t(X/Y/Z)\t" + Path(path).name,
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{fps:.2f}\t{fps:.2f}\t{F}\t{n}\t{units}\t{fps:.2f}\t{int(frames[0]) + 1 if F else 1}\t{F}",
            "Frame#\tTime\t" + "\t".join(f"{m}\t\t" for m in names).rstrip("\t"),
            "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n)), ""]
    rows = [f"{int(f) + 1}\t{f / fps:.6f}\t" + "\t".join(f"{v:.6f}" for v in J[i].ravel())
            for i, f in enumerate(frames)]
    write_text(path, "\n".join(head + rows) + "\n")
