"""A run's outputs beside its frame records: poses.csv and joints.csv appended a row per frame,
poses.json, diagnostics.json and motion.bvh rewritten whole from the records; and the per-stage
time profile that `track run --profile` prints."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recon.fileio import write_text
from recon.skeleton import DOF_NAMES, JOINTS
from recon.template import Template

from . import posefile
from .bvh_poses import write_poses
from .records import load_frames


def stage_profile(out: str | Path) -> dict:
    """Per stage of the tracker (skinning, projection, rasterising, likelihood, sampling,
    resampling, levels; "output" for writing records and outputs, which a frame's ``seconds``
    leave out; "other" for the rest of a frame): the median seconds a frame over the frames
    tracked in ``out``, and the median seconds a frame in all."""
    recs = [r for r in load_frames(out) if "stages" in r and r.get("seconds") is not None]
    if not recs:
        return {}
    names = sorted({k for r in recs for k in r["stages"]})
    per = {k: [r["stages"].get(k, 0.0) for r in recs] for k in names}
    per["other"] = [r["seconds"] - sum(v for k, v in r["stages"].items() if k != "output") for r in recs]
    return {"frames": len(recs), "seconds_per_frame": float(np.median([r["seconds"] for r in recs])),
            "stages": {k: round(float(np.median(v)), 4) for k, v in per.items()}}


def write_outputs(out: Path, template: Template, fps: float) -> None:
    """Every output rewritten from the records (at the start of a resumed run and at the end):
    a skipped frame is a row of nan in poses.csv and joints.csv and repeats the last pose in the
    BVH (which cannot hold a gap)."""
    recs = load_frames(out)
    if not recs:
        return
    frames = [r["frame"] for r in recs]
    poses = np.array([r["pose"] for r in recs])
    skipped = np.array([bool(r.get("skipped")) for r in recs])
    joints = template.skeleton.joint_centres(poses)
    posefile.write_poses(out / "poses.csv", frames, np.where(skipped[:, None], np.nan, poses))
    posefile.write_joints(out / "joints.csv", frames, np.where(skipped[:, None, None], np.nan, joints))
    write_text(out / "poses.json", json.dumps({"dof_names": DOF_NAMES, "joint_names": JOINTS, "frames": [
        {"frame": r["frame"], "pose": None if r.get("skipped") else r["pose"], "skipped": r.get("skipped")}
        for r in recs]}, indent=0))
    write_text(out / "diagnostics.json", json.dumps([{"frame": r["frame"], "seconds": r.get("seconds"),
                                                      "skipped": r.get("skipped"), "layers": r.get("layers", []),
                                                      "silhouette_iou": r.get("silhouette_iou")}
                                                     for r in recs], indent=0))
    write_poses(out / "motion.bvh", template.skeleton, poses, fps=fps)


def append_outputs(out: Path, template: Template, rec: dict) -> None:
    """One finished (or skipped) frame appended to poses.csv and joints.csv: O(1) a frame
    however long the take; the JSON and BVH outputs are written at the end."""
    f = [rec["frame"]]
    if rec.get("skipped"):
        posefile.append_rows(out / "poses.csv", "poses", f, np.full((1, len(DOF_NAMES)), np.nan))
        posefile.append_rows(out / "joints.csv", "joints", f, np.full((1, len(JOINTS) * 3), np.nan))
        return
    pose = np.asarray(rec["pose"])[None]
    posefile.append_rows(out / "poses.csv", "poses", f, pose)
    posefile.append_rows(out / "joints.csv", "joints", f, template.skeleton.joint_centres(pose))
