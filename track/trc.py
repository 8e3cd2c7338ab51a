"""TRC marker files (OpenSim, Pose2Sim): joint centres per frame, in mm, cm or m."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .bvh_poses import UNIT_SCALE
from .bvh import WORLD_TO_BVH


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
