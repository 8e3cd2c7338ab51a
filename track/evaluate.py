"""`track eval`: joint-centre errors against ground truth, an error plot and overlay pictures.

Error of a frame = mean over the 15 joint centres of the Euclidean distance (mm), as HumanEva
reports it. Writes ``errors_per_frame.csv``, ``errors_per_joint.csv``, ``summary.json``,
``errors.png`` (error against frame, like the paper's Fig. 4) and ``overlay_<frame>.png`` (the
tracked template drawn over every view, marking the views the tracker did not use, like Fig. 6).
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import refuse_overwriting, write_image, write_text
from recon.output_folder import check_output_folder, claim_output_folder
from recon.raster import rasterize
from recon.skeleton import JOINTS
from recon.template import Template, load

from .overview import draw_skeleton, mosaic
from .records import check_same_sequence, load_frames, run_inputs, run_settings
from .sequence import Sequence, sequence_inputs


def joint_errors(joints: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(F, 15) mm."""
    return np.linalg.norm(np.asarray(joints) - np.asarray(gt), axis=2)


def overlay(seq: Sequence, template: Template, pose: np.ndarray, frame: int, used: list[str], *, alpha=0.55):
    """The template in ``pose`` (25,) blended (``alpha``) over every view of ``frame`` with its skeleton, as one
    labelled mosaic (uint8 RGB); views not in ``used`` are marked as not used in tracking."""
    V = template.posed_vertices(pose[None])[0]
    J = template.skeleton.joint_centres(pose[None])[0]
    tiles, labels = [], []
    for i, cam in enumerate(seq.cameras):
        img = seq.image(i, frame)
        r = rasterize(cam, V, template.faces, template.colors.astype(np.float32))
        m = r.mask[0]
        out = img.astype(np.float32)
        out[m] = (1 - alpha) * out[m] + alpha * r.image[0][m]
        out = draw_skeleton(np.clip(out, 0, 255).astype(np.uint8), cam, J)
        tiles.append(out)
        labels.append(f"{cam.name} frame {frame}" + ("" if cam.name in used else "  (not used in tracking)"))
    return mosaic(tiles, labels)


def evaluate(out: str | Path, seq: Sequence, *, template: Template | None = None, frames: list[int] | None = None,
             dest: str | Path | None = None) -> dict:
    """Joint errors (mm) of the run in ``out`` against ``seq``'s ground truth: errors_per_frame.csv,
    errors_per_joint.csv, summary.json, errors.png and overlays of ``frames`` (default: first, middle, last)
    written into ``dest`` (default <out>/eval); returns the summary. InputError when there is nothing to
    evaluate."""
    out = Path(out)
    dest = Path(dest) if dest else out / "eval"
    recs = load_frames(out)
    if not recs:
        raise InputError(out / "frames", "no tracked frames to evaluate (run track run first)")
    if seq.gt_joints is None:
        raise InputError(seq.root / "gt" / "joints.csv", "the sequence has no ground-truth joints")
    run_info = run_settings(out) if (out / "run.json").is_file() else {}
    if run_info:
        check_same_sequence(run_info, seq, out)
    refuse_overwriting([dest], [*sequence_inputs(seq.root), *run_inputs(out)])
    check_output_folder(dest, owner=out)
    if template is None:
        tp = run_info.get("template")
        if not tp:
            raise InputError(out / "run.json", "does not name the template; pass --template")
        template = load(tp)
    tracked = [r for r in recs if not r.get("skipped")]
    if not tracked:
        raise InputError(out / "frames", "every frame was skipped (unreadable images); nothing to evaluate")
    fr = np.array([r["frame"] for r in tracked])
    asked = run_info.get("frames")
    expected = range(*asked) if isinstance(asked, list) and len(asked) == 3 else range(0)
    have = {r["frame"] for r in recs}
    missing = [f for f in expected if f not in have]          # a stopped run: frames never tracked
    if fr.max() >= seq.n_frames:
        raise InputError(out, f"tracked frame {fr.max()} is beyond the sequence's {seq.n_frames} frames")
    unknown = [f for f in (frames or []) if f not in set(fr.tolist())]
    if unknown:     # before anything is written
        raise InputError(out, f"frame(s) {unknown} given to --frames were not tracked in this run")
    poses = np.array([r["pose"] for r in tracked])
    J = template.skeleton.joint_centres(poses)
    E = joint_errors(J, seq.gt_joints[fr])
    per_frame = E.mean(1)
    buf = io.StringIO()
    buf.write("frame,mean_mm," + ",".join(JOINTS) + "\n")
    for f, e, row in zip(fr, per_frame, E, strict=True):
        buf.write(f"{f},{e:.2f}," + ",".join(f"{v:.2f}" for v in row) + "\n")
    claim_output_folder(dest)
    write_text(dest / "errors_per_frame.csv", buf.getvalue())
    buf = io.StringIO()
    buf.write("joint,mean_mm,std_mm\n")
    for j, name in enumerate(JOINTS):
        buf.write(f"{name},{E[:, j].mean():.2f},{E[:, j].std():.2f}\n")
    write_text(dest / "errors_per_joint.csv", buf.getvalue())
    seconds = [r["seconds"] for r in tracked if r.get("seconds") is not None]
    summary = {"frames": int(len(fr)), "skipped_frames": [r["frame"] for r in recs if r.get("skipped")],
               "missing_frames": missing,
               "mean_mm": float(per_frame.mean()), "std_mm": float(per_frame.std()), "max_frame_mm": float(per_frame.max()),
               "worst_frame": int(fr[np.argmax(per_frame)]), "median_s_per_frame": float(np.median(seconds)) if seconds else None,
               "per_joint_mean_mm": {n: float(E[:, j].mean()) for j, n in enumerate(JOINTS)}}
    write_text(dest / "summary.json", json.dumps(summary, indent=1))
    _plot(dest / "errors.png", fr, per_frame, summary)
    used = run_info.get("cameras", seq.camera_names)
    pick = frames if frames is not None else sorted({int(fr[0]), int(fr[len(fr) // 2]), int(fr[-1])})
    pose_of = {int(f): p for f, p in zip(fr, poses, strict=True)}
    for f in pick:
        if f in pose_of:
            write_image(dest / f"overlay_{f:06d}.png", overlay(seq, template, pose_of[f], f, used))
    summary["pictures"] = str(dest)
    return summary


def _plot(path: Path, frames, err, summary) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recon.fileio import atomic_path

    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    ax.plot(frames, err, lw=1.2)
    ax.axhline(summary["mean_mm"], color="k", lw=0.8, ls="--", label=f"mean {summary['mean_mm']:.1f} mm")
    ax.set_xlabel("frame")
    ax.set_ylabel("mean joint error (mm)")
    ax.set_ylim(0, max(100.0, float(np.max(err)) * 1.1))
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def overlays(out: str | Path, seq: Sequence, *, template: Template | None = None, frames: list[int] | None = None,
             dest: str | Path | None = None, video: str | Path | None = None, progress=None) -> dict:
    """Pictures of a run that need no ground truth: ``overlay_<frame>.png`` (the tracked template
    and skeleton over every view) for ``frames`` (default: first, middle, last), ``quality.png``
    (each view's silhouette IoU against frame), and with ``video`` an MP4 of every tracked frame's
    overlay."""
    import cv2

    out = Path(out)
    dest = Path(dest) if dest else out / "overlay"
    recs = [r for r in load_frames(out) if not r.get("skipped")]
    if not recs:
        raise InputError(out / "frames", "no tracked frames (run track run first)")
    run_info = run_settings(out) if (out / "run.json").is_file() else {}
    if run_info:
        check_same_sequence(run_info, seq, out)
    refuse_overwriting([dest, video], [*sequence_inputs(seq.root), *run_inputs(out)])
    check_output_folder(dest, owner=out)
    if video is not None and Path(video).suffix.lower() != ".mp4":
        raise InputError(Path(video), "the video is written as MP4: give a .mp4 name")
    if template is None:
        tp = run_info.get("template")
        if not tp or not Path(tp).is_file():
            raise InputError(out / "run.json", "does not name an existing template; pass --template")
        template = load(tp)
    used = run_info.get("cameras", seq.camera_names)
    pose_of = {int(r["frame"]): np.array(r["pose"]) for r in recs}
    fr = sorted(pose_of)
    if max(fr) >= seq.n_frames:
        raise InputError(out, f"tracked frame {max(fr)} is beyond the sequence's {seq.n_frames} frames")
    unknown = [f for f in (frames or []) if f not in pose_of]
    if unknown:
        raise InputError(out, f"frame(s) {unknown} were not tracked in this run")
    pick = frames if frames else sorted({fr[0], fr[len(fr) // 2], fr[-1]})
    claim_output_folder(dest)
    written = []
    for f in pick:
        p = dest / f"overlay_{f:06d}.png"
        write_image(p, overlay(seq, template, pose_of[f], f, used))
        written.append(str(p))
    q = [(r["frame"], r["silhouette_iou"]) for r in recs if r.get("silhouette_iou")]
    if q:
        _quality_plot(dest / "quality.png", q, used)
    if video:
        from recon.fileio import atomic_path

        first = overlay(seq, template, pose_of[fr[0]], fr[0], used)
        with atomic_path(video, suffix=".mp4") as tmp:
            from recon.images import cv_path

            w = cv2.VideoWriter(cv_path(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(seq.fps), (first.shape[1], first.shape[0]))
            if not w.isOpened():
                raise InputError(Path(video), "OpenCV cannot write an MP4 here")
            for k, f in enumerate(fr):
                img = first if k == 0 else overlay(seq, template, pose_of[f], f, used)
                w.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                if progress:
                    progress(k + 1, len(fr))
            w.release()
    return {"pictures": written, "quality": str(dest / "quality.png") if q else None,
            "video": str(video) if video else None,
            "silhouette_iou_median": ({c: float(np.median([v[i] for _, v in q])) for i, c in enumerate(used)} if q else None)}


def _quality_plot(path: Path, q, cams) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = [a for a, _ in q]
    v = np.array([b for _, b in q])
    fig, ax = plt.subplots(figsize=(8, 3), dpi=100)
    for i, c in enumerate(cams[:v.shape[1]]):
        ax.plot(f, v[:, i], label=c)
    ax.set_xlabel("frame")
    ax.set_ylabel("silhouette IoU")
    ax.set_ylim(0, 1)
    ax.legend(loc="lower right", fontsize=7, ncol=len(cams))
    ax.set_title("tracked template against background subtraction, per view")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    from recon.fileio import write_bytes

    write_bytes(path, buf.getvalue())
