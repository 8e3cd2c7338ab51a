"""A run's motion out to the tools people open it in: BVH (Blender, MotionBuilder), TRC joint
centres (OpenSim, Pose2Sim) and an animated glTF of the textured, skinned subject (`track export`)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from recon.errors import InputError
from recon.fileio import check_writable_path, refuse_colliding, refuse_overwriting
from recon.skeleton import JOINTS
from recon.template import load

from .bvh_poses import write_poses
from .records import check_same_template, load_frames, run_inputs, run_settings
from .sequence import open_sequence, sequence_inputs
from .trc import write_trc


def export_run(run: str | Path, *, bvh=None, trc=None, glb=None, template: str | None = None, fps: float | None = None,
               bvh_units: str = "mm", trc_units: str = "m", say: Callable[[str], None] | None = None) -> list[str]:
    """Write the tracked frames of the run folder ``run`` as ``bvh``, ``trc`` and/or ``glb`` files
    (the template: ``template`` or the run's own; ``fps``: the sequence's unless given). Every
    argument is checked before anything is written; nothing is written over the run, its template
    or its sequence. Returns a line per file written; ``say`` gets notes (gaps in the frames)."""
    run_dir = Path(run)
    settings = run_settings(run_dir)
    for opt, path in (("--bvh", bvh), ("--trc", trc), ("--glb", glb)):
        if path is not None and not str(path).strip():
            raise InputError(run_dir, f"{opt} was given an empty file name")
        if path:
            check_writable_path(path)
    refuse_colliding([("--bvh", bvh), ("--trc", trc), ("--glb", glb)])
    if fps is not None and not (np.isfinite(fps) and 0 < fps <= 10_000):
        raise InputError(run_dir, f"--fps must be a positive number of frames a second, got {fps}")
    recs = [r for r in load_frames(run_dir) if not r.get("skipped")]
    if not recs:
        raise InputError(run_dir, "holds no tracked frame")
    tpath = template or settings.get("template")
    if not tpath or not Path(tpath).is_file():
        raise InputError(Path(tpath or run_dir), "the run's template is missing: give --template")
    if not (bvh or trc or glb):
        raise InputError(run_dir, "nothing to export: give --bvh, --trc and/or --glb FILE")
    check_same_template(settings, tpath, run_dir)
    refuse_overwriting([bvh, trc, glb], [tpath, *sequence_inputs(settings.get("sequence") or run_dir),
                                         *run_inputs(run_dir)])
    tpl = load(tpath)
    skel = tpl.skeleton
    fps = fps if fps is not None else open_sequence(settings["sequence"], check_all_frames=False).fps
    poses = np.array([r["pose"] for r in recs])
    frames = [r["frame"] for r in recs]
    wrote = []
    if bvh:
        write_poses(bvh, skel, poses, fps=fps, units=bvh_units)
        wrote.append(f"wrote {bvh} ({len(poses)} frames, {bvh_units})")
    if trc:
        write_trc(trc, skel.joint_centres(poses), JOINTS, fps=fps, units=trc_units, frames=frames)
        wrote.append(f"wrote {trc} ({len(poses)} frames, {len(JOINTS)} joint centres, {trc_units})")
    if glb:
        from recon.export import export_glb

        if [f - frames[0] for f in frames] != list(range(len(frames))) and say:
            say(f"note: frames {frames[0]}..{frames[-1]} have gaps (skipped frames): the animation plays the "
                f"{len(frames)} tracked ones at {fps} fps")
        export_glb(tpl, glb, poses=poses, fps=fps)
        wrote.append(f"wrote {glb} (the textured, skinned subject playing {len(poses)} frames)")
    return wrote
