"""`track`: stage two of the toolkit — sequences, the synthetic benchmark, motion."""
from __future__ import annotations

import argparse
import sys

from recon.cli import run

from . import batch_command, commands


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


def _likelihood(text: str) -> str:
    from .likelihood import make_likelihood

    try:
        make_likelihood(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _add_synth(sub) -> None:
    from .synth.config import CAPTURE_POSES, SynthConfig

    d = SynthConfig()          # the defaults are SynthConfig's (typed once)
    s = sub.add_parser("synth", help="render a synthetic multi-view sequence with exact ground truth")
    s.add_argument("-o", "--out", required=True, help="output sequence folder")
    s.add_argument("--frames", type=int, default=d.frames)
    s.add_argument("--cameras", type=int, default=d.cameras)
    s.add_argument("--size", type=_size, default=(d.width, d.height),
                   help=f"WxH (default {d.width}x{d.height}, like HumanEva-II)")
    s.add_argument("--fov", type=float, default=d.fov_deg, help="horizontal field of view, degrees")
    s.add_argument("--radius", type=float, default=d.radius, help="camera ring radius, mm")
    s.add_argument("--camera-height", type=float, default=d.camera_height, help="mm")
    s.add_argument("--fps", type=float, default=d.fps)
    s.add_argument("--motion", default=d.motion, help="'walk' (procedural) or a BVH clip to retarget")
    s.add_argument("--start", type=_start, default=d.motion_start,
                   help="seconds skipped at the start of a BVH clip, or 'auto' (default): the window where it walks")
    s.add_argument("--seed", type=int, default=d.seed)
    s.add_argument("--no-illumination-change", action="store_true")
    s.add_argument("--no-gain", action="store_true", help="identical cameras (no per-camera gain/colour)")
    s.add_argument("--noise", type=float, default=d.noise_sigma, help="sensor noise sigma, grey levels (0: none)")
    s.add_argument("--jpeg-quality", type=int, default=d.jpeg_quality)
    s.add_argument("--png", action="store_true", help="lossless PNG frames instead of JPEG")
    s.add_argument("--body", default=d.body,
                   help="body preset: default (1.75 m), short-slim (1.57 m), tall (1.95 m), heavy (1.68 m, broad), "
                        "loose (default body, loose clothing), child (1.2 m, large head), hair (default body, "
                        "long hair)")
    s.add_argument("--capture-pose", choices=CAPTURE_POSES, default=d.capture_pose,
                   help="the subject's pose in the capture for recon build (tpose/): t (T-pose) or a (A-pose, "
                        "arms hanging 50 degrees below the horizontal)")
    s.add_argument("--outfit", default=d.outfit,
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
    s.set_defaults(func=commands.cmd_synth)


def _add_overview(sub) -> None:
    s = sub.add_parser("overview", help="picture of every camera's frame with the ground-truth skeleton")
    s.add_argument("sequence")
    s.add_argument("-o", "--out", help="PNG (default <sequence>/overview.png)")
    s.add_argument("--frame", type=int, default=0)
    s.set_defaults(func=commands.cmd_overview)


def _add_info(sub) -> None:
    s = sub.add_parser("info", help="validate a sequence folder and summarise it")
    s.add_argument("sequence")
    s.set_defaults(func=commands.cmd_info)


def _add_run(sub) -> None:
    s = sub.add_parser("run", help="track a sequence with the annealed particle filter")
    s.add_argument("sequence")
    s.add_argument("--template", required=True, help="template .npz made by recon build")
    s.add_argument("-o", "--out", required=True, help="output folder")
    s.add_argument("--particles", type=int, default=None, help="default 200")
    s.add_argument("--layers", type=int, default=None, help="default 10")
    s.add_argument("--likelihood", type=_likelihood, default="mi",
                   help="mi (default), silhouette, or mi+silhouette[:WEIGHT] (MI plus WEIGHT, default 1, times the "
                        "silhouette energy)")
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
    s.set_defaults(func=commands.cmd_run)


def _add_eval(sub) -> None:
    s = sub.add_parser("eval", help="joint-centre errors against ground truth, error plot, overlays")
    s.add_argument("out", help="a track run output folder")
    s.add_argument("--gt", required=True, help="the sequence with gt/joints.csv")
    s.add_argument("--template", help="default: the one named in <out>/run.json")
    s.add_argument("--frames", help="comma-separated frames for overlay pictures (default first, middle, last)")
    s.add_argument("--dest", help="folder for the results (default <out>/eval)")
    s.set_defaults(func=commands.cmd_eval)


def _add_import(sub) -> None:
    from recon.calibration import UP_AXES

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
    s.set_defaults(func=commands.cmd_import)


def _add_overlay(sub) -> None:
    s = sub.add_parser("overlay", help="pictures of a run without ground truth: overlays, silhouette IoU, a video")
    s.add_argument("run", help="a track run folder")
    s.add_argument("--frames", help="comma-separated frames to draw (default first, middle, last)")
    s.add_argument("--video", help="also write an MP4 of every tracked frame's overlay")
    s.add_argument("--sequence", help="default: the run's sequence")
    s.add_argument("--template", help="default: the run's template")
    s.add_argument("--dest", help="default RUN/overlay")
    s.set_defaults(func=commands.cmd_overlay)


def _add_export(sub) -> None:
    s = sub.add_parser("export", help="a run's motion as BVH (mm, cm or m) and/or TRC joint centres (OpenSim, Pose2Sim)")
    s.add_argument("run", help="a track run folder")
    s.add_argument("--bvh", help="BVH file to write")
    s.add_argument("--bvh-units", choices=["mm", "cm", "m"], default="mm", help="default mm (as run/motion.bvh)")
    s.add_argument("--trc", help="TRC marker file of the 15 joint centres to write")
    s.add_argument("--glb", help="animated glTF of the template following the motion (Blender: File > Import > glTF)")
    s.add_argument("--trc-units", choices=["mm", "cm", "m"], default="m", help="default m (as Pose2Sim writes)")
    s.add_argument("--template", help="default: the run's template")
    s.add_argument("--fps", type=float, help="default: the sequence's")
    s.set_defaults(func=commands.cmd_export)


def _add_retarget(sub) -> None:
    s = sub.add_parser("retarget", help="retarget a BVH clip onto the 25-DOF skeleton; writes BVH and poses CSV")
    s.add_argument("bvh")
    s.add_argument("-o", "--out", required=True, help="output .bvh (poses go beside it as .poses.csv)")
    s.add_argument("--template", default="default", help="template whose skeleton to use")
    s.add_argument("--fps", type=float, default=None)
    s.add_argument("--start", type=_start, default=0.0, help="seconds to skip, or 'auto'")
    s.add_argument("--frames", type=int, default=None)
    s.add_argument("--centre", action="store_true", help="centre the clip and stand it on the floor")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=commands.cmd_retarget)


def _add_batch(sub) -> None:
    s = sub.add_parser("batch", help="build every subject and track every take of a manifest on Ray (docs/scale-out.md)")
    s.add_argument("manifest", help="a TOML manifest of subjects and takes (see track.manifest)")
    s.add_argument("-o", "--out", required=True, help="output folder (run again into it to resume)")
    s.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="join this Ray cluster ('auto' or host:port); default: start a local Ray instance")
    s.add_argument("--workers", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    s.add_argument("--chunk", type=int, default=None, metavar="FRAMES", help="cut takes into chunks of this many frames")
    s.add_argument("--overlap", type=int, default=10, help="frames two chunks share at a seam (default 10)")
    s.add_argument("--retries", type=int, default=2, help="times a task whose worker died is tried again (default 2)")
    s.add_argument("--threads", type=int, default=1, help="CPU threads (and Ray CPUs) per task (default 1)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=batch_command.cmd_batch)


def build_parser() -> argparse.ArgumentParser:
    """The ``track`` argument parser with its subcommands (synth, overview, info, run, eval, import, overlay,
    export, retarget, batch)."""
    from recon import __version__

    p = argparse.ArgumentParser(prog="track", description=__doc__)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_synth, _add_overview, _add_info, _add_run, _add_eval, _add_import, _add_overlay, _add_export, _add_retarget,
                _add_batch):
        add(sub)
    return p


def main(argv=None) -> int:
    """The ``track`` command: parse ``argv`` (default ``sys.argv[1:]``), run the subcommand and return its exit
    status (``recon.cli.run``)."""
    return run(argv, build_parser(), "track")


if __name__ == "__main__":
    sys.exit(main())
