"""`track run`: follow the subject through a sequence, frame by frame, resumably.

Outputs in ``<out>/``:

* ``frames/000000.json`` — one file per finished frame: pose, joint centres, per-layer diagnostics,
  seconds, and ``skipped`` with the reason when the frame could not be read (written atomically;
  their presence is the resume state);
* ``poses.csv`` and ``joints.csv`` (mm) — a row appended as each frame finishes (a skipped
  frame is a row of ``nan``), so a long take costs the same output work per frame at frame 10,000
  as at frame 1; ``poses.json``, ``motion.bvh`` (mm), ``diagnostics.json`` — written at the end
  (also when stopped); all of them rewritten whole from the frame files at the start of a resumed
  run and at the end;
* ``run.json`` — the settings; ``--resume`` refuses a folder whose settings differ.

Frame ``k``'s randomness comes from ``numpy.random.default_rng([seed, k])`` and its temporal
model from frame ``k-1``'s stored estimate, so a stopped and resumed run gives exactly the result
of one that was never stopped.
"""
from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import read_json, write_text
from recon.progress import teller
from recon.template import Template

from . import posefile
from .advice import first_frame_advice
from .apf import APFConfig, Tracker
from .likelihood import make_likelihood
from .outputs import append_outputs, write_outputs
from .records import (content_digest, load_frames, read_particles, read_record, record_path, recorded_frames,
                      run_settings, settings_digest, write_record)
from .sequence import Sequence


AUTO_INITS = ("auto", "tpose")


def limb_grid_frame(k: int, every: int, found: bool) -> bool:
    """Whether the run's ``k``-th frame (0: its first) gets the limb grid (``limb_grid_every``):
    after every ``every``-th frame, and on each of the first ``every`` when the start pose was
    ``found`` from the frame itself (a start can put an arm in the wrong basin)."""
    return every > 0 and (k % every == every - 1 or (found and k < every))


def initial_pose(seq: Sequence, template: Template, init: str | None, start: int = 0) -> np.ndarray | None:
    """The pose of frame ``start``, where tracking begins: from a poses CSV (``init``: its row for
    that frame, else its first row), else fitted to the sequence's ground-truth joints there;
    None when it is to be found from the frame itself (``init`` "auto" or "tpose", or no ground
    truth: ``track.autostart``)."""
    from .motion import fit_poses

    if init in AUTO_INITS:
        return None
    if init:
        frames, poses = posefile.read_poses(init)
        if len(poses) == 0:
            raise InputError(init, "no poses")
        rows = np.flatnonzero(np.asarray(frames) == start)
        if not len(rows) and len(poses) > 1:
            raise InputError(init, f"has no row for frame {start}, where tracking starts")
        pose = poses[rows[0]] if len(rows) else poses[0]
        if not np.all(np.isfinite(pose)):
            raise InputError(init, f"its row for frame {start} has no estimate (nan: a skipped frame)")
        return pose
    if seq.gt_joints is not None and start < len(seq.gt_joints):
        p, _ = fit_poses(template.skeleton, seq.gt_joints[start:start + 1])
        return p[0]
    if seq.gt_poses is not None and start < len(seq.gt_poses):
        return seq.gt_poses[start]
    return None


def auto_start(tracker: Tracker, seq: Sequence, cam_idx: list[int], template: Template, frame: int, *,
               tpose: bool, seed: int, progress: bool, **search) -> tuple[np.ndarray, dict]:
    """The first frame's pose found from its silhouettes and the tracker's energy (``track.autostart``;
    ``search``: more of ``find_start_pose``'s settings, for the benchmarks)."""
    from .autostart import ARMS_DEG, find_start_pose

    images = [seq.image(i, frame) for i in cam_idx]           # each camera's own size
    level = tracker.energy.level(images)
    say = teller("track: start", quiet=not progress)
    pose, record = find_start_pose(template, [seq.cameras[i] for i in cam_idx], images,
                                   [seq.background(i) for i in cam_idx],
                                   energy=lambda P: tracker.energy.full(P, level).energies,
                                   arms=(0.0,) if tpose else ARMS_DEG, seed=seed, say=say, **search)
    return pose, {"frame": frame, **record}


def silhouette_quality(tracker: Tracker, images, pose: np.ndarray) -> list[float]:
    """Per view, the IoU of the estimate's silhouette and the frame's background subtraction at
    the working level, in the view's own image: a quality signal that needs no ground truth."""
    from recon.raster import rasterize
    from recon.silhouette import iou, subtract_background

    from .padding import crop

    E = tracker.energy
    V = E.template.posed_vertices(pose[None])[0]
    work = E.working_images(images)
    out = []
    for c, cam in enumerate(E.cameras):
        own = (cam.height, cam.width)          # a padded view's own pixels (track.padding)
        m = subtract_background(crop(work[c], own), crop(E.backgrounds[c], own), min_area_frac=0.0002)
        out.append(round(float(iou(rasterize(cam, V, E.template.faces).mask[0], m)), 4))
    return out


def ground_truth_poses(seq: Sequence, template: Template, frames: range | None = None, **fit) -> dict[int, np.ndarray] | None:
    """{frame: (25,) pose}: the template's poses that best fit the sequence's ground-truth joints in
    ``frames`` (default all), fitted in order with a warm start (``fit``: ``fit_poses``'s settings); None without ground truth."""
    from .motion import fit_poses

    if seq.gt_joints is None:
        return None
    frames = [f for f in (range(seq.n_frames) if frames is None else frames) if 0 <= f < len(seq.gt_joints)]
    if not frames:
        return {}
    return dict(zip(frames, fit_poses(template.skeleton, seq.gt_joints[frames], **fit)[0], strict=True))


def diagnose(tracker: Tracker, images: np.ndarray, poses: dict[str, np.ndarray], gt_joints: np.ndarray | None,
             skeleton) -> dict:
    """Full-image energies (every pixel, no blur, at the working level) of named poses (25,), each
    pose's mean and per-joint errors (mm) when ``gt_joints (15, 3)`` is given, and
    ``search_failure``: the estimate's energy above the ground truth's (the search, not the
    likelihood, is at fault)."""
    level = tracker.energy.level(images)
    names = list(poses)
    E = tracker.energy.full(np.stack([poses[n] for n in names]), level).energies
    out = {"energy": {n: float(e) for n, e in zip(names, E, strict=True)}}
    if gt_joints is not None:
        err = {n: np.linalg.norm(skeleton.joint_centres(poses[n][None])[0] - gt_joints, axis=1) for n in names}
        out["mean_mm"] = {n: float(e.mean()) for n, e in err.items()}
        out["joint_mm"] = {n: [round(float(v), 1) for v in e] for n, e in err.items()}
    if "estimate" in poses and "truth" in poses:
        out["search_failure"] = bool(out["energy"]["estimate"] > out["energy"]["truth"])
    return out


def run(seq: Sequence, template: Template, out: str | Path, *, config: APFConfig, likelihood: str = "mi",
        seed: int = 0, frames: range | None = None, cameras: list[str] | None = None, init: str | None = None,
        resume: bool = False, progress: bool = True, template_path: str | None = None,
        diagnostics: bool = True) -> dict:
    """Track ``frames`` of ``seq`` into ``out`` (see the module docstring); returns a summary.

    ``diagnostics``: when the sequence has ground truth, each frame's record also gets
    ``diagnose``'s full-image energies of the estimate, the truth and the prediction."""
    from tqdm import tqdm

    out = Path(out)
    frames = range(seq.n_frames) if frames is None else frames
    cam_idx = camera_indices(seq, cameras)
    settings = {"sequence": str(seq.root.resolve()), "template": template_path, "likelihood": likelihood,
                "seed": seed, "frames": [frames.start, frames.stop, frames.step],
                "cameras": [seq.camera_names[i] for i in cam_idx], "config": asdict(config),
                "diagnostics": diagnostics, "init": init, "state": 5, **content_digest(seq, template_path)}
    if init is not None and init not in AUTO_INITS and Path(init).is_file():   # a poses file: its content, not its path
        import hashlib

        settings["init_sha1"] = hashlib.sha1(Path(init).read_bytes()).hexdigest()
    digest = settings_digest(settings)
    state = out / "run.json"
    first = frames.start if len(frames) else 0
    pose = initial_pose(seq, template, init, first)   # before any output
    check_resumable(out, digest, resume)
    if seed < 0:
        raise InputError(out, f"the seed must be >= 0, got {seed}")

    cams = [seq.cameras[i] for i in cam_idx]
    bgs = [seq.background(i) for i in cam_idx]       # cameras of different sizes: padded by the tracker
    tracker = Tracker(template, cams, bgs, make_likelihood(likelihood), config)
    start_file = out / "start.json"
    found = pose is None   # the start found from the frame itself: its limbs get the grid on the first frames too
    if pose is None:       # found from the first frame, once: a resumed run reads it back
        if resume and start_file.is_file():
            pose = np.array(read_json(start_file)["pose"])
        else:
            pose, start_record = auto_start(tracker, seq, cam_idx, template, first, tpose=init == "tpose", seed=seed,
                                            progress=progress)
            out.mkdir(parents=True, exist_ok=True)
            write_text(start_file, json.dumps({"pose": pose.tolist(), **start_record}, indent=1))
    out.mkdir(parents=True, exist_ok=True)
    write_text(state, json.dumps({"digest": digest, **settings}, indent=1, default=str))
    gt_poses = ground_truth_poses(seq, template, frames) if diagnostics else None
    last, velocity, previous = None, None, None
    done, failures = 0, 0
    bar = tqdm(list(frames), desc="track", unit="frame", disable=not progress)
    t_run = time.perf_counter()
    pending_output = 0.0
    newest = max(recorded_frames(out), default=-1)
    write_outputs(out, template, seq.fps)     # a resumed run's outputs made whole, then appended to
    try:   # the outputs follow the records however the loop ends (Ctrl-C, SIGTERM, a bad record)
        for f in bar:
            path = record_path(out, f)
            rec = read_record(path) if path.is_file() else None
            if rec is not None and not rec.get("skipped"):     # done; a skipped frame is tried again
                velocity = None if last is None else np.array(rec["pose"]) - last
                pose = last = np.array(rec["pose"])
                previous = read_particles(out, f)
                failures += bool(rec.get("diagnostics", {}).get("search_failure"))
                continue
            rng = np.random.default_rng([seed, f])
            t0 = time.perf_counter()
            try:
                images = [seq.image(i, f) for i in cam_idx]
            except InputError as e:  # one unreadable frame: say so, mark it, keep the last pose, go on
                warnings.warn(f"frame {f} skipped: {e}")
                rec = {"frame": f, "skipped": str(e), "pose": pose.tolist()}
                write_record(out, rec)
                if f > newest:
                    append_outputs(out, template, rec)
                    newest = f
                last, velocity, previous = None, None, None
                continue
            predicted = pose.copy()
            grid = limb_grid_frame((f - frames.start) // frames.step, tracker.config.limb_grid_every, found)
            res = tracker.track_frame(images, pose, rng, previous=previous, velocity=velocity, limb_grid=grid)
            velocity = None if last is None else res.pose - pose
            last, pose, previous = res.pose, res.pose, res.particles
            rec = frame_record(tracker, seq, images, f, res, predicted, gt_poses, t0)
            failures += bool(rec.get("diagnostics", {}).get("search_failure"))
            if done == 0:      # once a run: a view that does not see the body, or a part MI cannot see, is worth a word
                first_frame_advice(rec, seq, cam_idx, template, res.pose, likelihood)
            rec["stages"]["output"] = round(pending_output, 4)   # writing since the last record (the stage clock's "output")
            t1 = time.perf_counter()
            write_record(out, rec, res.particles)
            done += 1
            if f > newest:      # in order: appended (a retried frame among done ones waits for the end)
                append_outputs(out, template, rec)
                newest = f
            pending_output = time.perf_counter() - t1
            bar.set_postfix(s_per_frame=f"{rec['seconds']:.1f}")
    finally:
        write_outputs(out, template, seq.fps)
    skipped = sum(bool(r.get("skipped")) for r in load_frames(out))
    return {"frames_tracked": done, "frames_skipped": skipped, "seconds": round(time.perf_counter() - t_run, 2),
            **({"search_failures": failures} if gt_poses is not None else {})}


def camera_indices(seq: Sequence, cameras: list[str] | None) -> list[int]:
    """Indices into ``seq.cameras`` of the cameras named (all when None or empty); InputError
    naming the sequence for an unknown name. Cameras of different image sizes are tracked
    together (each view padded to the largest: ``track.padding``)."""
    unknown = [c for c in cameras or [] if c not in seq.camera_names]
    if unknown:
        raise InputError(seq.root, f"unknown camera(s) {unknown}; the sequence has {seq.camera_names}")
    return list(range(len(seq.cameras))) if not cameras else [seq.camera_names.index(c) for c in cameras]


def frame_record(tracker: Tracker, seq: Sequence, images: np.ndarray, f: int, res, predicted: np.ndarray,
                 gt_poses: dict | None, t0: float) -> dict:
    """The record of tracked frame ``f``: pose (25,), joint centres (15, 3) mm, per-layer and
    per-stage diagnostics, seconds since ``t0``, each view's silhouette IoU, the refinement's
    figures and, with ground truth, ``diagnose``'s energies of estimate, truth and ``predicted``."""
    pose = res.pose
    rec = {"frame": f, "pose": pose.tolist(), "joints": tracker.template.skeleton.joint_centres(pose[None])[0].tolist(),
           "layers": res.layers, "seconds": round(time.perf_counter() - t0, 3), "stages": res.stages,
           "silhouette_iou": silhouette_quality(tracker, images, pose), **({"refine": res.refine} if res.refine else {}),
           **({"recovery": res.recovery} if res.recovery else {})}
    if gt_poses is not None and f in gt_poses:
        rec["diagnostics"] = diagnose(tracker, images, {"estimate": pose, "truth": gt_poses[f], "prediction": predicted},
                                      seq.gt_joints[f], tracker.template.skeleton)
    return rec


def check_resumable(out: Path, digest: str, resume: bool) -> None:
    """Before anything is written: an output folder that is empty or missing, or (``resume``) one
    whose run.json has this ``digest`` and whose every record and particle file reads; InputError
    naming the folder or file otherwise."""
    if not (out.exists() and any(out.iterdir())):
        return
    if not resume:
        raise InputError(out, "output folder is not empty; use --resume to continue a stopped run, or another folder")
    state = out / "run.json"
    if not state.is_file():
        raise InputError(out, "holds no run.json, so it is no stopped run to resume (was it deleted?): "
                              "track into a new folder")
    if run_settings(out).get("digest") != digest:
        raise InputError(state, "the stopped run used other settings; --resume needs the same ones")
    for f in recorded_frames(out):
        read_record(record_path(out, f))
        read_particles(out, f)
