"""The 25-DOF poses as BVH files: ``write_poses`` writes a clip on the generic skeleton's hierarchy
(Y-up, offsets and root positions in mm, cm or m) and ``read_poses`` reads such a file back exactly
(``is_own_skeleton`` tells it from a mocap clip, which ``track.motion.retarget`` handles)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from recon.arrays import checked
from recon.errors import InputError
from recon.fileio import write_text
from recon.skeleton import JOINT_INDEX, NDOF, ROT_COLUMNS, SEGMENTS, Skeleton
from .bvh import BVH_TO_WORLD, Bvh, WORLD_TO_BVH, read


# --- our own skeleton as BVH --------------------------------------------------------
# For each segment: BVH channel order and, per channel, (pose column, sign). Derived
# from C R_axis(theta) C^T with C = WORLD_TO_BVH: x -> x, y -> -z, z -> y.
_AXIS_TO_BVH = {"X": ("X", 1.0), "Y": ("Z", -1.0), "Z": ("Y", 1.0)}


def _segment_channels(s: int) -> list[tuple[str, int | None, float]]:
    seg = SEGMENTS[s]
    cols = ROT_COLUMNS[s]
    if seg.euler is not None:
        out = []
        for axis, col in zip(seg.euler, cols, strict=True):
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
    poses = checked("poses", poses, ("F", NDOF), dtype=np.float64)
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
    """Whether ``bvh`` has the toolkit's 10-segment hierarchy (joints named after the segments, in ``write_poses``'s
    order), as ``read_poses`` needs."""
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
