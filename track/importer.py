"""`track import`: a user's own capture -> a sequence folder (``docs/sequence-layout.md``).

``plan_import(src, ...)`` finds, checks and describes everything before anything is written;
``write_import(plan, out)`` writes the sequence into a hidden staging folder beside ``out`` and
renames it into place, so a failed import leaves nothing behind and never touches what exists.

What ``src`` may hold, per camera ``<cam>`` named by the calibration:

* frames: ``images/<cam>/`` (EasyMocap), ``<cam>/`` (image folders; files in name order), or a
  video ``videos/<cam>.<ext>`` / ``<cam>.<ext>`` in any container OpenCV reads;
* the calibration: ``intri.yml``/``extri.yml``, one ``*.toml`` (Anipose, Pose2Sim, FreeMoCap,
  Caliscope) or a Middlebury ``*_par.txt`` (``recon.calibration.find_calibration``), or ``--calib``;
  image sizes come from the media when the calibration lacks them;
* ``background`` and ``tpose`` (or given by ``--background`` / ``--tpose``): per camera an image
  ``<cam>.<ext>``, an image folder ``<cam>/`` (its images averaged) or a video ``<cam>.<ext>``
  (its frames averaged). Without a background, each camera's is the temporal median of the take
  (``temporal_background``): pixels the subject covers in a minority of the sampled frames get
  the scene behind it.

Per-camera frame offsets (``--offsets cam=N``) drop each camera's first N frames, for takes whose
cameras were not started together; the take is as long as the shortest camera after that.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recon.calibration import find_calibration, image_sizes, read_any, write_easymocap
from recon.camera import Camera
from recon.errors import InputError
from recon.fileio import staging_folder, write_image
from recon.images import check_same_colour_mode, image_file_problem, read_image

from .media import Media, read_still, find_media, mean_image, median_background_problem, take_frames, temporal_background
from .sequence_meta import FORMAT


STAGING_MARK = ".track-import-staging"


@dataclass
class ImportPlan:
    """What ``plan_import`` found, before anything is written: the source and calibration, the cameras, per camera
    name the take's Media, its start offset (frames dropped), its background and T-pose Media (None: the temporal
    median; no T-pose), the frame count, fps and where it came from, and notes."""
    src: Path
    calibration: Path
    cameras: list[Camera]
    media: dict                  # name -> Media of the take
    offsets: dict                # name -> frames dropped at the start
    n_frames: int
    fps: float
    fps_source: str
    background: dict             # name -> Media or None (then the temporal median)
    tpose: dict                  # name -> Media or None
    notes: list = field(default_factory=list)

    def summary(self) -> dict:
        """The plan as a JSON-ready dict (what ``write_import`` returns and ``track import`` prints)."""
        return {"source": str(self.src), "calibration": str(self.calibration), "frames": self.n_frames,
                "fps": self.fps, "fps_from": self.fps_source,
                "cameras": {c.name: {"size": [c.width, c.height], "frames_from": str(self.media[c.name].where),
                                     "offset": self.offsets.get(c.name, 0),
                                     "background": (str(self.background[c.name].where) if self.background[c.name]
                                                    else "temporal median of the take"),
                                     "tpose": str(self.tpose[c.name].where) if self.tpose[c.name] else None}
                            for c in self.cameras},
                "notes": self.notes}


def _parse_offsets(text: str | None, names: list[str]) -> dict:
    out = {}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        cam, _, n = part.partition("=")
        cam = cam.strip()
        try:
            k = int(n)
        except ValueError:
            raise InputError("command line", f"--offsets wants cam=N, got {part!r}") from None
        if cam not in names:
            raise InputError("command line", f"--offsets names a camera the calibration does not have (cameras: {names})")
        if k < 0:
            raise InputError("command line", f"--offsets must be >= 0, got {k}")
        if cam in out:
            raise InputError("command line", f"--offsets gives camera {cam!r} twice")
        out[cam] = k
    return out


def plan_import(src: str | Path, *, calib: str | Path | None = None, units: str | None = None,
                background: str | Path | None = None, tpose: str | Path | None = None, fps: float | None = None,
                offsets: str | None = None, cameras: list[str] | None = None, up: str = "z") -> ImportPlan:
    """Find and check everything ``write_import`` needs; InputError naming the file on any problem."""
    src = Path(src)
    if not src.is_dir():
        raise InputError(src, "capture folder does not exist")
    cal = Path(calib) if calib else find_calibration(src)
    if cal is None:
        raise InputError(src, "holds no calibration (intri.yml/extri.yml, a .toml or a *_par.txt): give --calib FILE")
    if not cal.exists():
        raise InputError(cal, "calibration file is missing")
    if cal.name in ("intri.yml", "extri.yml") or cal.is_dir():
        from recon.calibration import read_easymocap

        root = cal if cal.is_dir() else cal.parent
        beside, in_src = image_sizes(root), image_sizes(src)
        cams = read_easymocap(root / "intri.yml", root / "extri.yml", units=units or "m",
                              image_size=lambda n: beside(n) or in_src(n))
    else:
        cams = read_any(cal, units=units)
    if up != "z":
        from recon.calibration import reorient

        cams = reorient(cams, up)
    if cameras:
        unknown = [n for n in cameras if n not in [c.name for c in cams]]
        if unknown:
            raise InputError(cal, f"has no camera(s) {unknown} (cameras: {[c.name for c in cams]})")
        cams = [c for c in cams if c.name in cameras]
    names = [c.name for c in cams]
    media, missing = {}, []
    for n in names:
        m = find_media(src, n)
        if m is None:
            missing.append(n)
        else:
            media[n] = m
    if missing:
        raise InputError(src, f"no frames for camera(s) {missing} (looked for images/<cam>/, <cam>/, videos/<cam>.<ext> "
                              f"and <cam>.<ext>); use --cameras to import the others")
    notes = []
    for c in cams:
        _check_media(media[c.name], c, "frames are")
    if len({(c.width, c.height) for c in cams}) > 1:
        notes.append("cameras differ in resolution: " + ", ".join(f"{c.name} {c.width}x{c.height}" for c in cams))
    offs = _parse_offsets(offsets, names)
    counts = {n: media[n].count - offs.get(n, 0) for n in names}
    n_frames = min(counts.values())
    if n_frames < 1:
        short = min(counts, key=counts.get)
        raise InputError(media[short].where, f"camera {short!r} has no frames left after its offset")
    if len(set(counts.values())) > 1:
        notes.append("cameras hold different numbers of frames (" + ", ".join(f"{n} {k}" for n, k in counts.items())
                     + f"): the take is the first {n_frames} of each")
    vfps = sorted({round(m.fps, 3) for m in media.values() if m.fps})
    if fps is not None:
        if not (np.isfinite(fps) and 0.01 <= fps <= 10_000):
            raise InputError("command line", f"--fps must be a frame rate (0.01 to 10000 a second), got {fps}")
        fps_source = "--fps"
    elif vfps:
        fps, fps_source = vfps[0], "the videos"
        if len(vfps) > 1:
            notes.append(f"the videos' frame rates differ ({vfps}); using {fps}")
    else:
        fps, fps_source = 30.0, "assumed (image folders carry no frame rate: give --fps)"
    bg_base = Path(background) if background else (src / "background" if (src / "background").is_dir() else None)
    tp_base = Path(tpose) if tpose else (src / "tpose" if (src / "tpose").is_dir() else None)
    for base, what in ((bg_base, "--background"), (tp_base, "--tpose")):
        if base is not None and not base.is_dir():
            raise InputError(base, f"{what} must be a folder holding <cam>.png, <cam>/ or <cam>.<video> per camera")
    bgs = {n: read_still(bg_base, n) for n in names}
    tps = {n: read_still(tp_base, n) for n in names}
    if bg_base is not None and all(v is None for v in bgs.values()):
        raise InputError(bg_base, f"holds no background for any camera ({names})")
    if tp_base is not None and any(v is None for v in tps.values()):
        raise InputError(tp_base, f"has no T-pose image for camera(s) {[n for n in names if tps[n] is None]}")
    for c in cams:
        for what, m in (("background is", bgs[c.name]), ("T-pose is", tps[c.name])):
            if m is not None:
                _check_media(m, c, what)
                check_same_colour_mode(media[c.name].paths[0] if media[c.name].kind == "images" else None,
                                       m.paths[0] if m.kind == "images" else None, c.name, m.paths[0])
    return ImportPlan(src, cal, cams, media, offs, n_frames, float(fps), fps_source, bgs, tps, notes)


def _check_media(m: Media, cam: Camera, what: str) -> None:
    """InputError naming the file when one of ``m``'s images is missing, empty or truncated, or
    its size is not the calibration's (``what``: "frames are", "background is", ...)."""
    from recon.images import media_size

    if m.kind == "images":
        for p in m.paths:
            why = image_file_problem(p, (cam.width, cam.height))
            if why:
                raise InputError(p, why)
    w, h = media_size(m.paths[0])
    if (w, h) != (cam.width, cam.height):
        raise InputError(m.paths[0], f"{what} {w}x{h} but the calibration of camera {cam.name!r} says "
                                     f"{cam.width}x{cam.height}")


def _place(src: Path, dst: Path) -> None:
    """dst as a hard link to src where the file system allows, else a copy."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def write_import(plan: ImportPlan, out: str | Path, *, say=None, background_samples: int = 40) -> dict:
    """Write the sequence folder ``out`` (which must not exist or be empty); returns the summary."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "output exists and is not an empty folder (import never overwrites)")
    if not out.parent.exists():
        raise InputError(out.parent, "output's parent folder does not exist")
    stage = staging_folder(out.parent / f".{out.name}.import-tmp", STAGING_MARK, "track import")
    say = say or (lambda _: None)
    try:
        _write(plan, stage, say, background_samples)
        (stage / STAGING_MARK).unlink()
        if out.exists():
            out.rmdir()                  # empty, checked above
        stage.rename(out)
    except BaseException as e:
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(e, OSError) and not isinstance(e, FileNotFoundError):
            raise InputError(out, f"cannot write the sequence here ({e.strerror or e}); nothing was written") from None
        raise
    return plan.summary()


def _write(plan: ImportPlan, stage: Path, say, background_samples: int) -> None:
    write_easymocap(plan.cameras, stage, units="m")
    videos, exts = {}, set()
    for c in plan.cameras:
        m, off = plan.media[c.name], plan.offsets.get(c.name, 0)
        if m.kind == "video":
            (stage / "videos").mkdir(exist_ok=True)
            dst = stage / "videos" / f"{c.name}{m.paths[0].suffix.lower()}"
            _place(m.paths[0], dst)
            videos[c.name] = {"file": f"videos/{dst.name}", "offset": off}
            continue
        d = stage / "images" / c.name
        d.mkdir(parents=True)
        files = m.paths[off:off + plan.n_frames]
        ext = files[0].suffix.lower()
        keep = ext in (".jpg", ".png") and all(p.suffix.lower() == ext for p in files)
        exts.add(ext if keep else ".png")
        for k, p in enumerate(files):
            if keep:
                _place(p, d / f"{k:06d}{ext}")
            else:
                write_image(d / f"{k:06d}.png", read_image(p))
        say(f"{c.name}: {len(files)} frames from {m.where}")
    if len(exts) > 1:          # one image_ext for the sequence: re-write the odd cameras as PNG
        for c in plan.cameras:
            d = stage / "images" / c.name
            for p in sorted(d.glob("*.jpg")):
                write_image(p.with_suffix(".png"), read_image(p))
                p.unlink()
        exts = {".png"}
    (stage / "background").mkdir()
    sample = np.unique(np.linspace(0, plan.n_frames - 1, min(background_samples, plan.n_frames)).round().astype(int))
    for c in plan.cameras:
        b = plan.background[c.name]
        if b is None:
            say(f"{c.name}: background from the median of {len(sample)} frames of the take")
            frames = take_frames(plan.media[c.name], plan.offsets.get(c.name, 0), sample)
            img = temporal_background(frames)
            note = median_background_problem(frames, img)
            if note:
                plan.notes.append(f"{c.name}: {note}")
        else:
            img = mean_image(b)
        write_image(stage / "background" / f"{c.name}.png", img)
        t = plan.tpose[c.name]
        if t is not None:
            (stage / "tpose").mkdir(exist_ok=True)
            write_image(stage / "tpose" / f"{c.name}.png", mean_image(t))
    meta = {"format": FORMAT, "version": 1, "fps": plan.fps, "units": "mm", "calibration_units": "m",
            "cameras": [c.name for c in plan.cameras], "frames": plan.n_frames,
            "image_ext": exts.pop() if exts else ".jpg",
            "imported_from": str(plan.src.resolve()), "calibration_from": str(plan.calibration.resolve())}
    if videos:
        meta["videos"] = videos
    (stage / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
