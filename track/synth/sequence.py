"""A synthetic sequence end to end: inputs made and checked first, then rendered frame by frame,
resumably, into the sequence layout."""
from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.camera import ring
from recon.calibration import write_easymocap
from recon.errors import InputError
from recon.fileio import folder_lock, write_image, write_text
from recon.skeleton import Skeleton
from recon.export import export_ply
from recon.template import Template, save

from .. import posefile
from .config import SynthConfig, capture_pose
from .folder import (STATE, TOOL, _nothing_rendered, _output_path, _plan, _recover_swap,
                     _remove_synth_folder, _sibling, _swap, inspect_folder)
from .room import gain_drift, make_props, make_room
from .scene import (SceneRenderer, calibration_cameras, camera_gains, finish, lighting_at,
                    subject_mask)
from .subject import height_mm, make_subject


def make_motion(cfg: SynthConfig, skeleton: Skeleton, progress=None) -> np.ndarray:
    """(frames, 25) poses of ``cfg.motion``: the procedural walk or the retargeted, placed BVH clip.

    InputError if the clip is unreadable or gives fewer than ``cfg.frames`` frames."""
    from ..motion import place, retarget, walk

    if cfg.motion == "walk":
        return walk(skeleton, cfg.frames, fps=cfg.fps, seed=cfg.seed)
    poses, fps, _ = retarget(cfg.motion, skeleton, fps=cfg.fps, start=cfg.motion_start,
                             n_frames=cfg.frames, progress=progress)
    if len(poses) < cfg.frames:
        raise InputError(cfg.motion, f"clip gives only {len(poses)} frames at {fps:.0f} fps from "
                                     f"start {cfg.motion_start}; {cfg.frames} asked")
    return place(poses, skeleton)


# --- the pipeline, end to end --------------------------------------------------------
@dataclass
class Inputs:
    """Everything a sequence is rendered from, made (and so checked) before any output is touched."""
    subject: Template
    cameras: list
    gains: np.ndarray
    room: list
    poses: np.ndarray
    joints: np.ndarray
    props: list | None = None            # live-room props (background_change), trimesh meshes
    background_props: list | None = None  # the props as the background images show them
    props_info: list | None = None
    drift: np.ndarray | None = None      # (frames, cameras, 3) gain drift (background_change)


def prepare(cfg: SynthConfig) -> Inputs:
    """Subject, camera ring, gains, room, props and motion of ``cfg`` (a bad or too short BVH fails here)."""
    cams = ring(cfg.cameras, radius=cfg.radius, height=cfg.camera_height, width=cfg.width,
                height_px=cfg.height, fov_deg=cfg.fov_deg)
    gains = camera_gains(cfg.cameras, np.random.default_rng([cfg.seed, 2]), cfg.camera_gain)
    room = make_room(np.random.default_rng([cfg.seed, 3]))
    calib = None
    if cfg.outfit == "wall":
        calib = calibration_cameras(cfg.cameras, radius=cfg.radius, height=cfg.camera_height, fov_deg=cfg.fov_deg,
                                    aspect=cfg.height / cfg.width)
    subject = make_subject(cfg.seed, body=cfg.body, outfit=cfg.outfit, room=room, cams=calib)
    poses = make_motion(cfg, subject.skeleton)
    inputs = Inputs(subject, cams, gains, room, poses, subject.skeleton.joint_centres(poses))
    if cfg.background_change:
        props = make_props(cams, np.random.default_rng([cfg.seed, 5]))
        inputs.props, inputs.background_props, inputs.props_info = props
        inputs.drift = gain_drift(cfg, np.random.default_rng([cfg.seed, 6]))
    return inputs


def synthesize(cfg: SynthConfig, out: str | Path, *, progress: bool = True, overwrite: bool = False) -> dict:
    """Write a synthetic sequence to the folder ``out``; resumes a stopped run with the same settings.

    All settings and the motion are checked before any output is touched. ``out`` may be absent,
    empty or a folder made by ``track synth`` (marker in .synth-config.json, nothing but synth's
    own entries); anything else is refused with InputError and left alone, ``overwrite`` or not.
    With the same settings a complete sequence is left as it is and a stopped one is finished
    (same bytes as an uninterrupted run); other settings are refused unless ``overwrite``. With
    ``overwrite`` the new sequence is rendered into ``.<name>.synth-new`` beside ``out`` (a rerun
    after a kill resumes it) and only when complete swapped in for the old one, which is then
    removed; until then the old sequence is untouched. One writer at a time: a second process
    gets InputError (recon.fileio.folder_lock).

    Returns timing figures: seconds per frame for rendering and writing.
    """
    cfg.check()
    out = _output_path(out)
    digest = cfg.digest()
    if _plan(out, digest, overwrite) == "done" and not _sibling(out, "old").exists():
        return _nothing_rendered()  # read-only so far: refusals come before any work
    inputs = prepare(cfg)
    with folder_lock(out):
        _recover_swap(out)
        plan = _plan(out, digest, overwrite)  # again, now that no one else can write
        if plan == "done":
            return _nothing_rendered()
        if plan == "write":
            return render_sequence(cfg, inputs, out, digest, progress=progress)
        new = _sibling(out, "new")
        f = inspect_folder(new)
        if f.kind == "synth" and f.digest != digest:
            _remove_synth_folder(new)  # an earlier, stopped replacement with other settings
        figures = (_nothing_rendered() if f.kind == "synth" and f.digest == digest and f.complete
                   else render_sequence(cfg, inputs, new, digest, progress=progress))
        _swap(new, out)
        return figures


def render_sequence(cfg: SynthConfig, inputs: Inputs, out: Path, digest: str, *, progress: bool = True) -> dict:
    """Render the sequence into the folder ``out`` (ours, see synthesize), skipping what is already there."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    write_text(out / STATE, json.dumps({"tool": TOOL, "digest": digest, "config": cfg.as_dict()}, indent=1))
    subject, cams, gains, poses = inputs.subject, inputs.cameras, inputs.gains, inputs.poses

    write_easymocap(cams, out)
    posefile.write_poses(out / "gt" / "poses.csv", range(cfg.frames), poses)
    if cfg.capture_pose != "t":  # the T-pose capture is the rest pose (gt/subject.npz)
        posefile.write_poses(out / "gt" / "capture_pose.csv", [0], capture_pose(subject.skeleton, cfg.capture_pose)[None])
    posefile.write_joints(out / "gt" / "joints.csv", range(cfg.frames), inputs.joints)
    save(subject, out / "gt" / "subject.npz")
    export_ply(subject, out / "gt" / "subject_tpose.ply")

    ext = ".jpg" if cfg.jpeg_quality > 0 else ".png"
    drift = inputs.drift

    def gain(f: int, c: int) -> np.ndarray:
        return gains[c] if drift is None else gains[c] * drift[f, c]

    r = SceneRenderer(inputs.room, cfg.width, cfg.height, shadows=cfg.shadow)
    try:
        # empty room: background images and the depth that tells the subject's silhouette
        r.set_lighting(*lighting_at(SynthConfig(illumination_change=False), 0))
        room_depth = []
        if inputs.props is not None:
            r.set_props(inputs.background_props)  # the room as it was when the backgrounds were taken
        for c, cam in enumerate(cams):
            colour, depth = r.render(cam)
            room_depth.append(depth)
            bg = out / "background" / f"{cam.name}.png"
            if not bg.is_file():
                write_image(bg, finish(colour, gains[c], 0.0, None))
        if inputs.props is not None:
            # the live room: the silhouette is what is in front of it (a prop may hide the subject)
            r.set_props(inputs.props)
            room_depth = [r.render(cam)[1] for cam in cams]
        # T-pose capture (for recon build), in the live room at the start of the take
        r.set_subject(subject.vertices if cfg.capture_pose == "t" else
                      subject.posed_vertices(capture_pose(subject.skeleton, cfg.capture_pose))[0], subject)
        for c, cam in enumerate(cams):
            p = out / "tpose" / f"{cam.name}.png"
            if p.is_file():
                continue
            colour, depth = r.render(cam)
            write_image(out / "gt" / "tpose_masks" / f"{cam.name}.png", subject_mask(depth, room_depth[c]).astype(np.uint8) * 255)
            write_image(p, finish(colour, gain(0, c), cfg.noise_sigma, np.random.default_rng([cfg.seed, 10**6, c])))
        # the sequence
        todo = [f for f in range(cfg.frames)
                if not all((out / "images" / cam.name / f"{f:06d}{ext}").is_file() for cam in cams)]
        t0 = time.perf_counter()
        clipped: dict[str, list[int]] = {}
        bar = tqdm(todo, desc="synth", unit="frame", disable=not progress, initial=cfg.frames - len(todo),
                   total=cfg.frames)
        frame_seconds = []
        for f in bar:
            tf = time.perf_counter()
            verts = subject.posed_vertices(poses[f:f + 1])[0]
            r.set_lighting(*lighting_at(cfg, f))
            r.set_subject(verts, subject)
            for c, cam in enumerate(cams):
                colour, depth = r.render(cam)
                mask = subject_mask(depth, room_depth[c])
                if mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
                    clipped.setdefault(cam.name, []).append(f)
                write_image(out / "gt" / "masks" / cam.name / f"{f:06d}.png", mask.astype(np.uint8) * 255)
                img = finish(colour, gain(f, c), cfg.noise_sigma, np.random.default_rng([cfg.seed, f, c]))
                # the frame goes last: its presence marks the (frame, camera) as done
                write_image(out / "images" / cam.name / f"{f:06d}{ext}", img, jpeg_quality=cfg.jpeg_quality)
            frame_seconds.append(time.perf_counter() - tf)
        elapsed = time.perf_counter() - t0
        for name, frames in clipped.items():
            warnings.warn(f"the subject touches the edge of {name}'s image in {len(frames)} frame(s) "
                          f"({frames[0]}..{frames[-1]}); move the cameras out or shorten the motion")
    finally:
        r.close()
    meta = {
        "format": "gsmocap-sequence", "version": 1, "fps": cfg.fps, "units": "mm", "calibration_units": "m",
        "cameras": [c.name for c in cams], "frames": cfg.frames, "image_ext": ext,
        "synthetic": {"config": cfg.as_dict(), "subject": subject.name, "gains": gains.tolist(),
                      "height_mm": round(height_mm(subject), 1)},
    }
    if inputs.props is not None:
        meta["synthetic"]["props"] = inputs.props_info
        meta["synthetic"]["gain_drift"] = np.round(drift, 5).tolist()
    write_text(out / "meta.json", json.dumps(meta, indent=1))
    return {"resumed": len(todo) < cfg.frames, "frames_rendered": len(todo), "clipped": clipped,
            "s_per_frame": elapsed / max(len(todo), 1),
            "median_s_per_frame": float(np.median(frame_seconds)) if frame_seconds else 0.0}
