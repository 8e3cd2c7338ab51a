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

BVH_TO_WORLD = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
WORLD_TO_BVH = BVH_TO_WORLD.T


@dataclass
class BvhJoint:
    """One BVH joint: name, ``parent`` index (-1 for the root), ``offset`` (3,) in file units, its channel names
    (e.g. "Zrotation") and the offset of its End Site, if any."""
    name: str
    parent: int
    offset: np.ndarray                      # (3,) in file units
    channels: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None      # offset of an End Site child, if any


@dataclass
class Bvh:
    """A parsed BVH file: its ``joints`` in file order, ``frame_time`` in seconds and ``motion`` (F, channels) in
    file units and degrees."""
    path: Path
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray                      # (F, total channels), file units and degrees

    @property
    def n_frames(self) -> int:
        """The number of frames F."""
        return len(self.motion)

    @property
    def fps(self) -> float:
        """Frames per second (1 / frame_time)."""
        return 1.0 / self.frame_time

    def names(self) -> list[str]:
        """The joints' names in file order."""
        return [j.name for j in self.joints]

    def channel_slices(self) -> list[slice]:
        """Per joint, the slice of ``motion``'s columns that holds its channels."""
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
        for j, (jt, sl) in enumerate(zip(self.joints, self.channel_slices(), strict=True)):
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
    if n_frames < 1:
        raise InputError(path, f"has no motion (Frames: {n_frames})")
    if len(rows) != n_frames:
        raise InputError(path, f"says {n_frames} frames but has {len(rows)}")
    return Bvh(path, joints, frame_time, _motion(path, rows[:n_frames], n_ch, frame_time))


def _motion(path: Path, rows: list, n_ch: int, frame_time: float) -> np.ndarray:
    """The MOTION rows as (F, n_ch) floats; InputError naming the file for a non-numeric or
    non-finite value, a row of the wrong length or a frame time that is not positive."""
    wrong = next((k for k, r in enumerate(rows) if len(r) != n_ch), None)
    if wrong is not None:
        raise InputError(path, f"motion frame {wrong} has {len(rows[wrong])} values, the hierarchy's channels are {n_ch}")
    try:
        motion = np.array([[float(x) for x in r] for r in rows], dtype=np.float64)
    except ValueError:
        raise InputError(path, "non-numeric value in MOTION") from None
    if motion.ndim != 2 or motion.shape[1] != n_ch:
        raise InputError(path, f"motion rows should have {n_ch} values (one per channel)")
    if not (np.isfinite(frame_time) and 1e-4 <= frame_time <= 100.0):
        raise InputError(path, f"frame time must be a camera's (1e-4 to 100 seconds, 10000 to 0.01 fps), got {frame_time}")
    bad = np.argwhere(~np.isfinite(motion))
    if len(bad):
        raise InputError(path, f"frame {bad[0][0]} has a value that is not a finite number (nan or inf) "
                               f"in channel {bad[0][1] + 1}")
    return motion


