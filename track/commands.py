"""The handlers of the `track` subcommands: each takes the parsed arguments and returns the exit status."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def cmd_synth(a) -> int:
    """``track synth``: render a synthetic sequence into ``--out`` and print its figures as JSON; returns 0."""
    from .synth import SynthConfig, synthesize

    cfg = SynthConfig(frames=a.frames, cameras=a.cameras, width=a.size[0], height=a.size[1], fov_deg=a.fov,
                      radius=a.radius, camera_height=a.camera_height, fps=a.fps, motion=a.motion,
                      motion_start=a.start, seed=a.seed, illumination_change=not a.no_illumination_change,
                      camera_gain=not a.no_gain, noise_sigma=a.noise, jpeg_quality=0 if a.png else a.jpeg_quality,
                      body=a.body, outfit=a.outfit, shadow=a.shadow, background_change=a.background_change,
                      capture_pose=a.capture_pose)
    figures = synthesize(cfg, a.out, progress=not a.quiet, overwrite=a.overwrite)
    print(json.dumps({"out": str(a.out), **figures}))
    return 0


def cmd_overview(a) -> int:
    """``track overview``: write a frame of every camera with the ground-truth skeleton (default
    <sequence>/overview.png); returns 0."""
    from recon.fileio import write_image

    from .overview import sequence_overview
    from .sequence import open_sequence

    from recon.errors import InputError
    from recon.fileio import IMAGE_WRITE_SUFFIXES, check_writable_path, refuse_overwriting

    from .sequence import sequence_inputs

    seq = open_sequence(a.sequence)
    out = Path(a.out) if a.out else Path(a.sequence) / "overview.png"
    if not 0 <= a.frame < seq.n_frames:
        raise InputError(seq.root, f"--frame must be 0..{seq.n_frames - 1}, got {a.frame}")
    if out.suffix.lower() not in IMAGE_WRITE_SUFFIXES:
        raise InputError(out, f"is not an image file name (use one of {', '.join(IMAGE_WRITE_SUFFIXES)})")
    check_writable_path(out)
    refuse_overwriting([out], sequence_inputs(seq.root))
    write_image(out, sequence_overview(seq, a.frame))
    print(f"wrote {out}")
    return 0


def cmd_info(a) -> int:
    """``track info``: print a sequence's summary as JSON and its bad image files on stderr; returns 2 when an image
    is bad, else 0."""
    from .sequence import image_problems, open_sequence

    seq = open_sequence(a.sequence)
    bad = image_problems(seq)
    print(json.dumps({
        "root": str(seq.root), "frames": seq.n_frames, "fps": seq.fps, "bad_images": len(bad),
        "cameras": {c.name: {"size": [c.width, c.height], "fov_deg": [round(v, 1) for v in c.fov_deg()],
                             "centre_mm": c.centre.round(1).tolist()} for c in seq.cameras},
        "ground_truth": {"joints": seq.gt_joints is not None, "poses": seq.gt_poses is not None},
        "tpose": seq.has_tpose(),
    }, indent=1))
    for p, why in bad[:20]:
        print(f"track: error: {p}: {why}", file=sys.stderr)
    if len(bad) > 20:
        print(f"track: error: {seq.root}: {len(bad) - 20} more bad image files", file=sys.stderr)
    return 2 if bad else 0


def cmd_import(a) -> int:
    """``track import``: write a user's capture as a sequence folder and print its summary as JSON (notes on
    stderr); returns 0."""
    from recon.progress import teller

    from .importer import plan_import, write_import

    plan = plan_import(a.source, calib=a.calib, units=a.units, background=a.background, tpose=a.tpose, fps=a.fps,
                       offsets=a.offsets, cameras=_camera_list(a.cameras, a.source), up=a.up)
    summary = write_import(plan, a.out, say=teller("track import", quiet=a.quiet))
    print(json.dumps({"out": str(a.out), **summary}, indent=1))
    for n in plan.notes:
        print(f"track import: note: {n}", file=sys.stderr)
    return 0


def cmd_overlay(a) -> int:
    """``track overlay``: a run's pictures that need no ground truth (overlays, silhouette IoU, optionally a video),
    printed as JSON; returns 0."""
    from recon.errors import InputError
    from recon.template import load

    from .evaluate import overlays
    from .records import run_settings
    from .sequence import open_sequence

    settings = run_settings(a.run)
    try:
        frames = [int(x) for x in a.frames.split(",")] if a.frames else None
    except ValueError:
        raise InputError(Path(a.run), f"--frames must be comma-separated frame numbers, got {a.frames!r}") from None
    seq = open_sequence(a.sequence or settings["sequence"], check_all_frames=False)
    res = overlays(a.run, seq, template=load(a.template) if a.template else None, frames=frames, dest=a.dest,
                   video=a.video)
    print(json.dumps(res, indent=1))
    return 0


def cmd_export(a) -> int:
    """``track export``: a run's tracked frames as BVH, TRC joint centres and/or an animated GLB; returns 0."""
    from .export import export_run

    for line in export_run(a.run, bvh=a.bvh, trc=a.trc, glb=a.glb, template=a.template, fps=a.fps,
                           bvh_units=a.bvh_units, trc_units=a.trc_units, say=lambda m: print(m, file=sys.stderr)):
        print(line)
    return 0


def cmd_retarget(a) -> int:
    """``track retarget``: retarget a BVH clip onto a template's skeleton, write it as our BVH and a .poses.csv
    beside it and print figures as JSON; returns 0."""
    import numpy as np

    from recon.generic import default_template
    from recon.progress import counter
    from recon.template import load

    from . import posefile
    from .bvh_poses import write_poses
    from .motion import place, retarget

    from recon.errors import InputError
    from recon.fileio import check_writable_path, refuse_overwriting

    from .records import run_inputs

    out = Path(a.out)
    if a.fps is not None and not (np.isfinite(a.fps) and 0 < a.fps <= 10_000):
        raise InputError("command line", f"--fps must be a frame rate (0 to 10000 a second), got {a.fps}")
    if a.start != "auto" and not (np.isfinite(a.start) and a.start >= 0):
        raise InputError("command line", f"--start must be >= 0 seconds (or 'auto'), got {a.start}")
    if a.frames is not None and a.frames < 1:
        raise InputError("command line", f"--frames must be at least 1, got {a.frames}")
    bvh_dir = Path(a.bvh).parent
    protected = [a.bvh, *(run_inputs(bvh_dir) if (bvh_dir / "run.json").is_file() else [])]
    refuse_overwriting([out, out.with_suffix(".poses.csv")], protected + ([a.template] if a.template != "default" else []))
    skel = (default_template() if a.template == "default" else load(a.template)).skeleton
    check_writable_path(out)
    check_writable_path(out.with_suffix(".poses.csv"))
    with counter("retarget", unit="frame", quiet=a.quiet) as progress:   # the bar starts after the file is checked
        poses, fps, rms = retarget(a.bvh, skel, fps=a.fps, start=a.start, n_frames=a.frames, progress=progress)
    if a.centre:
        poses = place(poses, skel)
    write_poses(out, skel, poses, fps=fps)
    posefile.write_poses(out.with_suffix(".poses.csv"), range(len(poses)), poses)
    print(json.dumps({"frames": len(poses), "fps": round(fps, 3), "rms_mm_mean": float(np.mean(rms)),
                      "rms_mm_max": float(np.max(rms)), "out": str(out)}))
    return 0


def _camera_list(spec: str | None, where) -> list[str] | None:
    """``--cameras a,b,c`` as names (None: all); an empty list is refused."""
    from recon.errors import InputError

    if spec is None:
        return None
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise InputError(where, f"--cameras names no camera ({spec!r}); give comma-separated names or leave it out")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(where, f"--cameras names {twice} more than once")
    return names


def cmd_run(a) -> int:
    """``track run``: track a sequence with a template (settings from ``--config`` and the flags), print the result
    as JSON (``--profile``: the stage times on stderr); returns 0."""
    from recon.template import load

    from .apf import APFConfig
    from .views import appearance_problem
    from .run import run
    from .sequence import open_sequence

    from recon.errors import InputError

    cfg = APFConfig()
    if a.config:
        from recon.fileio import read_json

        from .config_file import config_from

        cfg = config_from(read_json(Path(a.config), what="config file", expect=None), Path(a.config))
    cfg.particles = a.particles if a.particles is not None else cfg.particles
    cfg.layers = a.layers if a.layers is not None else cfg.layers
    if a.scale is not None:
        cfg.scale = a.scale
    if a.no_gradual_sampling:
        cfg.gradual = False
    try:
        cfg.check()
    except ValueError as e:     # the file's settings passed: the command line's options are at fault
        raise InputError("command line", f"bad tracker setting (--particles, --layers or --scale): {e}") from None
    if a.seed < 0:
        raise InputError("command line", f"--seed must be >= 0, got {a.seed}")
    from recon.fileio import check_writable_folder

    check_writable_folder(a.out)
    seq = open_sequence(a.sequence)
    from .levels import working_size_problem

    small = working_size_problem(seq.cameras, cfg.scale)
    if small:
        raise InputError("command line" if a.scale is not None or not a.config else a.config, small)
    if not 0 <= a.start < seq.n_frames:
        raise InputError(seq.root, f"--start {a.start} is outside the sequence's frames 0..{seq.n_frames - 1}")
    if a.frames is not None and a.frames < 1:
        raise InputError(seq.root, f"--frames must be at least 1, got {a.frames}")
    if a.frames is not None and a.start + a.frames > seq.n_frames:
        raise InputError(seq.root, f"--start {a.start} --frames {a.frames} asks for frames {a.start}..{a.start + a.frames - 1} "
                                   f"but the sequence has {seq.n_frames} (0..{seq.n_frames - 1}): give --frames "
                                   f"{seq.n_frames - a.start} or less, or leave it out to track to the end")
    template = load(a.template)
    problem = appearance_problem(template, cfg.appearance)
    if problem:
        raise InputError(a.template if template.texture is None else (a.config or a.template), problem)
    stop = seq.n_frames if a.frames is None else a.start + a.frames
    from recon.fileio import folder_lock

    with folder_lock(a.out):       # one writer: a second run into the same folder is refused, not mixed in
        res = run(seq, template, a.out, config=cfg, likelihood=a.likelihood, seed=a.seed, frames=range(a.start, stop),
                  cameras=_camera_list(a.cameras, seq.root), init=a.init, resume=a.resume,
                  progress=not a.quiet, template_path=str(Path(a.template).resolve()))
    print(json.dumps({"out": str(a.out), **res}))
    if a.profile:
        from .outputs import stage_profile

        prof = stage_profile(a.out)
        total = prof.get("seconds_per_frame", 0.0) or 1.0
        print(f"median seconds a frame over {prof.get('frames', 0)} frames: {total:.3f}", file=sys.stderr)
        for k, v in sorted(prof.get("stages", {}).items(), key=lambda kv: -kv[1]):
            print(f"  {k:<12} {v:8.3f} s  {100 * v / total:5.1f} %", file=sys.stderr)
    return 0


def cmd_eval(a) -> int:
    """``track eval``: joint errors of a run against the sequence's ground truth, with plot and overlays; prints the
    summary and warns of skipped or missing frames; returns 0."""
    from recon.template import load

    from .evaluate import evaluate
    from .sequence import open_sequence

    from recon.errors import InputError

    try:
        frames = [int(x) for x in a.frames.split(",")] if a.frames else None
    except ValueError:
        raise InputError(a.out, f"--frames must be comma-separated frame numbers, got {a.frames!r}") from None
    seq = open_sequence(a.gt)
    if a.template and (Path(a.out) / "run.json").is_file():
        from .records import check_same_template, run_settings

        check_same_template(run_settings(a.out), a.template, Path(a.out))
    s = evaluate(a.out, seq, template=load(a.template) if a.template else None, frames=frames, dest=a.dest)
    print(f"mean joint error {s['mean_mm']:.1f} +- {s['std_mm']:.1f} mm over {s['frames']} frames "
          f"(worst frame {s['worst_frame']}: {s['max_frame_mm']:.1f} mm); pictures in {s['pictures']}")
    for key, what in (("skipped_frames", "skipped (unreadable images)"), ("missing_frames", "never tracked (the run stopped?)")):
        if s[key]:
            more = ", ..." if len(s[key]) > 10 else ""
            print(f"warning: {len(s[key])} frame(s) {what}, not in the figures: "
                  f"{', '.join(map(str, s[key][:10]))}{more}", file=sys.stderr)
    return 0
