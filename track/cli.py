"""`track`: stage two of the toolkit — sequences, the synthetic benchmark, motion."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from recon.cli import run


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 656x490, got {text!r}") from None
    return w, h


def _start(text: str):
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"start must be seconds or 'auto', got {text!r}") from None


def _cmd_synth(a) -> int:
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


def _cmd_overview(a) -> int:
    from recon.fileio import write_image

    from .overview import sequence_overview
    from .sequence import open_sequence

    seq = open_sequence(a.sequence)
    out = Path(a.out) if a.out else Path(a.sequence) / "overview.png"
    write_image(out, sequence_overview(seq, a.frame))
    print(f"wrote {out}")
    return 0


def _cmd_info(a) -> int:
    from .sequence import open_sequence

    seq = open_sequence(a.sequence)
    bad = seq.image_problems()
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


def _cmd_import(a) -> int:
    from .importer import plan_import, write_import

    plan = plan_import(a.source, calib=a.calib, units=a.units, background=a.background, tpose=a.tpose, fps=a.fps,
                       offsets=a.offsets, cameras=_camera_list(a.cameras, a.source), up=a.up)
    say = (lambda m: print(f"track import: {m}", file=sys.stderr)) if not a.quiet else None
    summary = write_import(plan, a.out, progress=say)
    print(json.dumps({"out": str(a.out), **summary}, indent=1))
    for n in plan.notes:
        print(f"track import: note: {n}", file=sys.stderr)
    return 0


def _cmd_overlay(a) -> int:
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


def _cmd_export(a) -> int:
    import numpy as np

    from recon.errors import InputError
    from recon.skeleton import JOINTS
    from recon.template import load

    from . import bvh
    from .records import load_frames, run_settings

    run_dir = Path(a.run)
    settings = run_settings(run_dir)
    recs = [r for r in load_frames(run_dir) if not r.get("skipped")]
    if not recs:
        raise InputError(run_dir, "holds no tracked frame")
    tpath = a.template or settings.get("template")
    if not tpath or not Path(tpath).is_file():
        raise InputError(Path(tpath or run_dir), "the run's template is missing: give --template")
    if not (a.bvh or a.trc or a.glb):
        raise InputError(run_dir, "nothing to export: give --bvh, --trc and/or --glb FILE")
    template = load(tpath)
    skel = template.skeleton
    from .sequence import open_sequence

    fps = a.fps or open_sequence(settings["sequence"], check_all_frames=False).fps
    poses = np.array([r["pose"] for r in recs])
    frames = [r["frame"] for r in recs]
    if a.bvh:
        bvh.write_poses(a.bvh, skel, poses, fps=fps, units=a.bvh_units)
        print(f"wrote {a.bvh} ({len(poses)} frames, {a.bvh_units})")
    if a.trc:
        bvh.write_trc(a.trc, skel.joint_centres(poses), JOINTS, fps=fps, units=a.trc_units, frames=frames)
        print(f"wrote {a.trc} ({len(poses)} frames, {len(JOINTS)} joint centres, {a.trc_units})")
    if a.glb:
        from recon.template import export_glb

        if [f - frames[0] for f in frames] != list(range(len(frames))):
            print(f"note: frames {frames[0]}..{frames[-1]} have gaps (skipped frames): the animation plays the "
                  f"{len(frames)} tracked ones at {fps} fps", file=sys.stderr)
        export_glb(template, a.glb, poses=poses, fps=fps)
        print(f"wrote {a.glb} (the textured, skinned subject playing {len(poses)} frames)")
    return 0


def _cmd_retarget(a) -> int:
    import numpy as np
    from tqdm import tqdm

    from recon.generic import default_template
    from recon.template import load

    from . import bvh, posefile
    from .motion import place, retarget

    from recon.fileio import check_writable_path

    skel = (default_template() if a.template == "default" else load(a.template)).skeleton
    out = Path(a.out)
    check_writable_path(out)
    check_writable_path(out.with_suffix(".poses.csv"))
    bars = []      # the bar starts with the first frame, after the file has been read and checked

    def progress(done, total):
        if not bars:
            bars.append(tqdm(desc="retarget", unit="frame", total=total, disable=a.quiet))
        bars[0].n = done
        bars[0].refresh()

    try:
        poses, fps, rms = retarget(a.bvh, skel, fps=a.fps, start=a.start, n_frames=a.frames, progress=progress)
    finally:
        for b in bars:
            b.close()
    if a.centre:
        poses = place(poses, skel)
    bvh.write_poses(out, skel, poses, fps=fps)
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
    return names


def _cmd_run(a) -> int:
    from recon.template import load

    from .apf import APFConfig, appearance_problem
    from .run import run
    from .sequence import open_sequence

    from recon.errors import InputError

    cfg = APFConfig()
    if a.config:
        from recon.fileio import read_json

        p = Path(a.config)
        over = read_json(p, what="config file", expect=None)
        if not isinstance(over, dict):
            raise InputError(p, "must hold a JSON object of settings (see track.apf.APFConfig)")
        for k, v in over.items():
            if not hasattr(cfg, k):
                raise InputError(p, f"unknown setting {k!r}")
            want = type(getattr(cfg, k))
            ok = isinstance(v, want) or (want is float and isinstance(v, int) and not isinstance(v, bool))
            if not ok or (want is int and isinstance(v, bool)):
                raise InputError(p, f"setting {k!r} must be {want.__name__}, got {v!r}")
            setattr(cfg, k, float(v) if want is float else v)
    cfg.particles = a.particles if a.particles is not None else cfg.particles
    cfg.layers = a.layers if a.layers is not None else cfg.layers
    if a.scale is not None:
        cfg.scale = a.scale
    if a.no_gradual_sampling:
        cfg.gradual = False
    try:
        cfg.check()
    except ValueError as e:
        raise InputError(a.config, f"bad tracker setting: {e}") from None
    from recon.fileio import check_writable_folder

    check_writable_folder(a.out)
    seq = open_sequence(a.sequence)
    if not 0 <= a.start < seq.n_frames:
        raise InputError(seq.root, f"--start {a.start} is outside the sequence's frames 0..{seq.n_frames - 1}")
    if a.frames is not None and a.frames < 1:
        raise InputError(seq.root, f"--frames must be at least 1, got {a.frames}")
    template = load(a.template)
    problem = appearance_problem(template, cfg)
    if problem:
        raise InputError(a.template if template.texture is None else (a.config or a.template), problem)
    stop = seq.n_frames if a.frames is None else min(seq.n_frames, a.start + a.frames)
    res = run(seq, template, a.out, config=cfg, likelihood=a.likelihood, seed=a.seed, frames=range(a.start, stop),
              cameras=_camera_list(a.cameras, seq.root), init=a.init, resume=a.resume,
              progress=not a.quiet, template_path=str(Path(a.template).resolve()))
    print(json.dumps({"out": str(a.out), **res}))
    if a.profile:
        from .run import stage_profile

        prof = stage_profile(a.out)
        total = prof.get("seconds_per_frame", 0.0) or 1.0
        print(f"median seconds a frame over {prof.get('frames', 0)} frames: {total:.3f}", file=sys.stderr)
        for k, v in sorted(prof.get("stages", {}).items(), key=lambda kv: -kv[1]):
            print(f"  {k:<12} {v:8.3f} s  {100 * v / total:5.1f} %", file=sys.stderr)
    return 0


def _cmd_eval(a) -> int:
    from recon.template import load

    from .evaluate import evaluate
    from .sequence import open_sequence

    from recon.errors import InputError

    try:
        frames = [int(x) for x in a.frames.split(",")] if a.frames else None
    except ValueError:
        raise InputError(a.out, f"--frames must be comma-separated frame numbers, got {a.frames!r}") from None
    seq = open_sequence(a.gt)
    s = evaluate(a.out, seq, template=load(a.template) if a.template else None, frames=frames, dest=a.dest)
    print(f"mean joint error {s['mean_mm']:.1f} +- {s['std_mm']:.1f} mm over {s['frames']} frames "
          f"(worst frame {s['worst_frame']}: {s['max_frame_mm']:.1f} mm); pictures in {s['pictures']}")
    for key, what in (("skipped_frames", "skipped (unreadable images)"), ("missing_frames", "never tracked (the run stopped?)")):
        if s[key]:
            more = ", ..." if len(s[key]) > 10 else ""
            print(f"warning: {len(s[key])} frame(s) {what}, not in the figures: "
                  f"{', '.join(map(str, s[key][:10]))}{more}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from recon.calibration import UP_AXES

    p = argparse.ArgumentParser(prog="track", description=__doc__)
    from recon import __version__

    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic multi-view sequence with exact ground truth")
    s.add_argument("-o", "--out", required=True, help="output sequence folder")
    s.add_argument("--frames", type=int, default=60)
    s.add_argument("--cameras", type=int, default=4)
    s.add_argument("--size", type=_size, default=(656, 490), help="WxH (default 656x490, like HumanEva-II)")
    s.add_argument("--fov", type=float, default=50.0, help="horizontal field of view, degrees")
    s.add_argument("--radius", type=float, default=4000.0, help="camera ring radius, mm")
    s.add_argument("--camera-height", type=float, default=2000.0, help="mm")
    s.add_argument("--fps", type=float, default=60.0)
    s.add_argument("--motion", default="walk", help="'walk' (procedural) or a BVH clip to retarget")
    s.add_argument("--start", type=_start, default="auto",
                   help="seconds skipped at the start of a BVH clip, or 'auto' (default): the window where it walks")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--no-illumination-change", action="store_true")
    s.add_argument("--no-gain", action="store_true", help="identical cameras (no per-camera gain/colour)")
    s.add_argument("--noise", type=float, default=2.0, help="sensor noise sigma, grey levels (0: none)")
    s.add_argument("--jpeg-quality", type=int, default=90)
    s.add_argument("--png", action="store_true", help="lossless PNG frames instead of JPEG")
    s.add_argument("--body", default="default",
                   help="body preset: default (1.75 m), short-slim (1.57 m), tall (1.95 m), heavy (1.68 m, broad), "
                        "loose (default body, loose clothing), child (1.2 m, large head), hair (default body, "
                        "long hair)")
    s.add_argument("--capture-pose", choices=("t", "a"), default="t",
                   help="the subject's pose in the capture for recon build (tpose/): t (T-pose) or a (A-pose, "
                        "arms hanging 50 degrees below the horizontal)")
    s.add_argument("--outfit", default="default",
                   help="clothing colours: default (checked shirt, trousers with side stripes), plain (flat, low "
                        "contrast), wall (shirt and trousers in the room's wall and floor colours)")
    s.add_argument("--shadow", action="store_true",
                   help="the subject casts shadows on the floor (the background images have none)")
    s.add_argument("--background-change", action="store_true",
                   help="the live room differs from the background images: boxes added or moved, a slow "
                        "per-camera gain drift")
    s.add_argument("--overwrite", action="store_true",
                   help="replace a sequence made by track synth with other settings: the new one is rendered "
                        "beside it and swapped in when complete; a folder holding anything else is refused")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_synth)

    s = sub.add_parser("overview", help="picture of every camera's frame with the ground-truth skeleton")
    s.add_argument("sequence")
    s.add_argument("-o", "--out", help="PNG (default <sequence>/overview.png)")
    s.add_argument("--frame", type=int, default=0)
    s.set_defaults(func=_cmd_overview)

    s = sub.add_parser("info", help="validate a sequence folder and summarise it")
    s.add_argument("sequence")
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("run", help="track a sequence with the annealed particle filter")
    s.add_argument("sequence")
    s.add_argument("--template", required=True, help="template .npz made by recon build")
    s.add_argument("-o", "--out", required=True, help="output folder")
    s.add_argument("--particles", type=int, default=None, help="default 200")
    s.add_argument("--layers", type=int, default=None, help="default 10")
    s.add_argument("--likelihood", choices=["mi", "silhouette"], default="mi")
    s.add_argument("--no-gradual-sampling", action="store_true", help="full images in every layer, no blur")
    s.add_argument("--scale", type=float, default=None, help="working image scale (default 0.5)")
    s.add_argument("--config", help="JSON file of APF settings (see track.apf.APFConfig)")
    s.add_argument("--cameras", help="comma-separated cameras to use (default all)")
    s.add_argument("--start", type=int, default=0)
    s.add_argument("--frames", type=int, default=None)
    s.add_argument("--init", help="the first frame's pose: a poses CSV (its row for that frame, else its first), "
                                  "'auto' (found from the frame's silhouettes), 'tpose' (the same, the subject "
                                  "standing in the T-pose); default: from ground truth when the sequence has it, else auto")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--resume", action="store_true", help="continue a stopped run in the same folder")
    s.add_argument("--profile", action="store_true",
                   help="print the median time a frame spends in each stage (also in each frame's record)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("eval", help="joint-centre errors against ground truth, error plot, overlays")
    s.add_argument("out", help="a track run output folder")
    s.add_argument("--gt", required=True, help="the sequence with gt/joints.csv")
    s.add_argument("--template", help="default: the one named in <out>/run.json")
    s.add_argument("--frames", help="comma-separated frames for overlay pictures (default first, middle, last)")
    s.add_argument("--dest", help="folder for the results (default <out>/eval)")
    s.set_defaults(func=_cmd_eval)

    s = sub.add_parser("import", help="make a sequence folder from your own capture (images or videos + a calibration)")
    s.add_argument("source", help="folder with images/<cam>/, <cam>/ or videos/<cam>.<ext> and a calibration")
    s.add_argument("-o", "--out", required=True, help="the sequence folder to write (must not exist, or be empty)")
    s.add_argument("--calib", help="calibration file (default: the one in SOURCE; intri.yml, *.toml or *_par.txt)")
    s.add_argument("--units", choices=["m", "cm", "mm"], help="units of the calibration's translations (default m)")
    s.add_argument("--background", help="folder of per-camera backgrounds (<cam>.png, <cam>/ or <cam>.mp4; "
                                        "default SOURCE/background, else the take's temporal median)")
    s.add_argument("--tpose", help="folder of per-camera T-pose captures for recon build (default SOURCE/tpose)")
    s.add_argument("--fps", type=float, help="frame rate (default: the videos', else 30)")
    s.add_argument("--offsets", help="frames to drop at the start of cameras not started together: cam=N,...")
    s.add_argument("--cameras", help="comma-separated cameras to import (default all the calibration has)")
    s.add_argument("--up", default="z", choices=UP_AXES,
                   help="the calibration world's up axis, turned to +z as the toolkit assumes (default z; write --up=-y)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_import)

    s = sub.add_parser("overlay", help="pictures of a run without ground truth: overlays, silhouette IoU, a video")
    s.add_argument("run", help="a track run folder")
    s.add_argument("--frames", help="comma-separated frames to draw (default first, middle, last)")
    s.add_argument("--video", help="also write an MP4 of every tracked frame's overlay")
    s.add_argument("--sequence", help="default: the run's sequence")
    s.add_argument("--template", help="default: the run's template")
    s.add_argument("--dest", help="default RUN/overlay")
    s.set_defaults(func=_cmd_overlay)

    s = sub.add_parser("export", help="a run's motion as BVH (mm, cm or m) and/or TRC joint centres (OpenSim, Pose2Sim)")
    s.add_argument("run", help="a track run folder")
    s.add_argument("--bvh", help="BVH file to write")
    s.add_argument("--bvh-units", choices=["mm", "cm", "m"], default="mm", help="default mm (as run/motion.bvh)")
    s.add_argument("--trc", help="TRC marker file of the 15 joint centres to write")
    s.add_argument("--glb", help="animated glTF of the template following the motion (Blender: File > Import > glTF)")
    s.add_argument("--trc-units", choices=["mm", "cm", "m"], default="m", help="default m (as Pose2Sim writes)")
    s.add_argument("--template", help="default: the run's template")
    s.add_argument("--fps", type=float, help="default: the sequence's")
    s.set_defaults(func=_cmd_export)

    s = sub.add_parser("retarget", help="retarget a BVH clip onto the 25-DOF skeleton; writes BVH and poses CSV")
    s.add_argument("bvh")
    s.add_argument("-o", "--out", required=True, help="output .bvh (poses go beside it as .poses.csv)")
    s.add_argument("--template", default="default", help="template whose skeleton to use")
    s.add_argument("--fps", type=float, default=None)
    s.add_argument("--start", type=_start, default=0.0, help="seconds to skip, or 'auto'")
    s.add_argument("--frames", type=int, default=None)
    s.add_argument("--centre", action="store_true", help="centre the clip and stand it on the floor")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_retarget)
    return p


def main(argv=None) -> int:
    return run(argv, build_parser(), "track")


if __name__ == "__main__":
    sys.exit(main())
