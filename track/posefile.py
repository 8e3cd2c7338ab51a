"""Per-frame tables: 25-DOF poses and 15 joint centres as CSV (header row, one frame a row).

``poses.csv``:  ``frame,root_tx,...,r_knee``   (mm and radians, ``recon.skeleton.DOF_NAMES``)
``joints.csv``: ``frame,pelvis_x,pelvis_y,pelvis_z,...``  (mm, ``recon.skeleton.JOINTS``)
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from recon.arrays import checked
from recon.errors import InputError
from recon.fileio import write_text
from recon.skeleton import DOF_NAMES, JOINTS

POSE_COLUMNS = ("frame",) + DOF_NAMES
JOINT_COLUMNS = ("frame",) + tuple(f"{j}_{a}" for j in JOINTS for a in "xyz")


def _row(f, row, fmt) -> str:
    return f"{int(f)}," + ",".join(fmt % v for v in row) + "\n"


def _write(path, columns, frames, values, fmt):
    buf = io.StringIO()
    buf.write(",".join(columns) + "\n")
    for f, row in zip(frames, values, strict=True):
        buf.write(_row(f, row, fmt))
    write_text(path, buf.getvalue())


def append_rows(path, kind: str, frames, values) -> None:
    """Append rows to a ``kind`` ("poses" or "joints") table, its header first when the file is
    new or empty; a frame with no estimate (skipped) is a row of ``nan``."""
    columns, fmt = (POSE_COLUMNS, "%.12g") if kind == "poses" else (JOINT_COLUMNS, "%.4f")
    values = np.asarray(values, np.float64).reshape(len(frames), len(columns) - 1)
    path = Path(path)
    new = not path.is_file() or path.stat().st_size == 0
    with open(path, "a") as fh:
        if new:
            fh.write(",".join(columns) + "\n")
        fh.write("".join(_row(f, r, fmt) for f, r in zip(frames, values, strict=True)))


def _read(path, columns) -> tuple[np.ndarray, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file is missing")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()     # a spreadsheet's byte-order mark is no header
    except UnicodeDecodeError:
        raise InputError(path, "is not text (UTF-8)") from None
    if not lines or tuple(lines[0].strip().split(",")) != columns:
        raise InputError(path, f"header should be {','.join(columns[:4])},... ({len(columns)} columns)")
    try:
        data = np.array([[float(x) for x in l.split(",")] for l in lines[1:] if l.strip()], dtype=np.float64)
    except ValueError:
        raise InputError(path, "non-numeric value") from None
    if data.size == 0:
        return np.zeros(0, int), np.zeros((0, len(columns) - 1))
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise InputError(path, f"every row needs {len(columns)} values")
    frames = data[:, 0]
    if not np.all(np.isfinite(frames)) or np.any(frames != np.round(frames)) or np.any(frames < 0):
        bad = frames[~(np.isfinite(frames) & (frames == np.round(frames)) & (frames >= 0))][0]
        raise InputError(path, f"frame numbers must be whole numbers >= 0, got {bad:g}")
    frames = frames.astype(int)
    if len(np.unique(frames)) != len(frames):
        u, c = np.unique(frames, return_counts=True)
        raise InputError(path, f"frame {int(u[c > 1][0])} has more than one row")
    return frames, data[:, 1:]


def write_poses(path, frames, poses) -> None:
    """Write ``poses`` (F, 25) mm and radians, one row per entry of ``frames``, as a poses.csv table atomically;
    ValueError for another shape."""
    poses = checked("poses", poses, ("F", len(DOF_NAMES)))
    _write(path, POSE_COLUMNS, frames, poses, "%.12g")


def read_poses(path) -> tuple[np.ndarray, np.ndarray]:
    """(frames (F,), poses (F, 25))."""
    return _read(path, POSE_COLUMNS)


def write_joints(path, frames, joints) -> None:
    """Write joint centres ``joints`` (F, 15, 3) mm, one row per entry of ``frames``, as a joints.csv table
    atomically; ValueError for another shape."""
    joints = checked("joints", joints, ("F", len(JOINTS), 3))
    _write(path, JOINT_COLUMNS, frames, joints.reshape(len(joints), -1), "%.4f")


def read_joints(path) -> tuple[np.ndarray, np.ndarray]:
    """(frames (F,), joints (F, 15, 3) mm)."""
    f, v = _read(path, JOINT_COLUMNS)
    return f, v.reshape(len(v), len(JOINTS), 3)
