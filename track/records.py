"""Per-frame records of a tracking run: ``<out>/frames/NNNNNN.json`` (+ ``NNNNNN.npz``).

A record holds the frame's pose, joint centres, per-layer diagnostics and seconds (or ``skipped``
with the reason); its presence marks the frame as done (the resume state). Beside it,
``NNNNNN.npz`` keeps the last annealing layer's particles and weights, which the next frame's
temporal model resamples, so that a resumed run continues exactly. Both are written atomically,
the particles first. Only names of six digits count: temporary files of an interrupted write
(``.NNNNNN.xxxx.json``) are never read as frames.
"""
from __future__ import annotations

import hashlib
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import atomic_path, write_text
from recon.skeleton import NDOF

from .temporal import ParticleSet

_NAME = re.compile(r"^(\d{6})\.json$")


def frames_dir(out: str | Path) -> Path:
    """``<out>/frames``, the folder of a run's per-frame records."""
    return Path(out) / "frames"


def record_path(out: str | Path, frame: int) -> Path:
    """The record file of ``frame``: ``<out>/frames/NNNNNN.json``."""
    return frames_dir(out) / f"{frame:06d}.json"


def read_record(path: Path) -> dict:
    """A frame record (a dict with "frame" and "pose"); InputError naming the file when it cannot be read, is not
    a record, holds another frame than its name says, or a pose that is not 25 finite numbers."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"frame record cannot be read ({e}); delete it to track the frame again") from None
    if not isinstance(rec, dict) or "frame" not in rec or "pose" not in rec:
        raise InputError(path, "not a frame record (no frame or pose)")
    m = _NAME.match(Path(path).name)
    if m and rec["frame"] != int(m.group(1)):
        raise InputError(path, f"holds frame {rec['frame']!r}, not the frame its name says ({int(m.group(1))}); "
                               "delete it to track the frame again")
    try:
        pose = np.asarray(rec["pose"], dtype=np.float64)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (NDOF,) or not np.all(np.isfinite(pose)):
        raise InputError(path, f"its pose is not {NDOF} finite numbers; delete it to track the frame again")
    return rec


def recorded_frames(out: str | Path) -> list[int]:
    """The frames that have a record, in order (names of six digits only)."""
    d = frames_dir(out)
    if not d.is_dir():
        return []
    frames = sorted(int(m.group(1)) for m in (_NAME.match(p.name) for p in d.iterdir()) if m)
    span = _run_span(out)
    stray = [f for f in frames if span is not None and f not in span]
    if stray:
        raise InputError(record_path(out, stray[0]), f"frame {stray[0]} is outside this run's frames {span.start}.."
                                                     f"{span.stop - 1} (run.json): a record from another run? "
                                                     "Move it out of frames/")
    return frames


def _run_span(out: str | Path) -> range | None:
    """The frames a run folder's run.json says it tracks; None without a readable one."""
    path = Path(out) / "run.json"
    try:
        d = json.loads(path.read_text()) if path.is_file() else None
        f = d.get("frames") if isinstance(d, dict) else None
        return range(*(int(v) for v in f)) if isinstance(f, list) and len(f) == 3 else None
    except (OSError, ValueError, TypeError):
        return None


def load_frames(out: str | Path) -> list[dict]:
    """Every finished frame's record, in frame order."""
    return [read_record(record_path(out, f)) for f in recorded_frames(out)]


def write_record(out: str | Path, rec: dict, particles: ParticleSet | None = None) -> None:
    """Write frame ``rec["frame"]``'s particles (if any) and then its record, atomically."""
    f = int(rec["frame"])
    if particles is not None:
        path = frames_dir(out) / f"{f:06d}.npz"
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, particles=np.asarray(particles.particles, np.float64),
                         weights=np.asarray(particles.weights, np.float64))
    write_text(record_path(out, f), json.dumps(rec))


def read_particles(out: str | Path, frame: int) -> ParticleSet | None:
    """Frame ``frame``'s last-layer particles, or None when it has none (skipped, or an older run)."""
    path = frames_dir(out) / f"{frame:06d}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return ParticleSet(z["particles"], z["weights"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(path, f"particle file cannot be read ({e}); delete it and its .json to redo the frame") from None


def run_settings(out: str | Path) -> dict:
    """A run folder's ``run.json`` (its settings); InputError naming it when it is missing
    (not a run folder), broken, or edited since the run wrote it (its digest no longer matches)."""
    from recon.fileio import read_json

    path = Path(out) / "run.json"
    if not path.is_file():
        raise InputError(path, "not a track run folder (no run.json)")
    d = read_json(path)
    edited = settings_digest({k: v for k, v in d.items() if k != "digest"}) != d.get("digest")
    if isinstance(d.get("state"), int) and d["state"] >= 5 and edited:   # (older runs kept paths in their digest)
        raise InputError(path, "was edited after the run wrote it (its settings no longer match their digest); "
                               "track again into a new folder")
    return d


# what --resume and the tamper check compare: the settings without where the inputs lie (a moved
# workspace resumes; the inputs' contents are in the settings as digests)
PATH_KEYS = ("sequence", "template")


def settings_digest(d: dict) -> str:
    """16 hex digits of the SHA-1 of ``d`` as sorted JSON, its paths (``PATH_KEYS``) left out:
    what ``--resume`` compares and what ``run.json`` keeps."""
    kept = {k: v for k, v in d.items() if k not in PATH_KEYS}
    return hashlib.sha1(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()[:16]


RUN_FILES = ("run.json", "start.json", "poses.csv", "joints.csv", "poses.json", "motion.bvh", "diagnostics.json")


def run_inputs(out: str | Path) -> list[Path]:
    """The files and folders a run owns (its settings, records and outputs): what commands that
    read a run must never write over (``recon.fileio.refuse_overwriting``)."""
    return [Path(out) / f for f in RUN_FILES] + [frames_dir(out)]


def check_same_sequence(settings: dict, seq, where: Path) -> None:
    """InputError naming ``seq`` when it is not the sequence the run with ``settings`` tracked
    (its cameras, length or first frame differ from the run's record of them)."""
    now = content_digest(seq, None)
    differ = [k for k in ("cameras_sha1", "n_frames", "frame0_sha1") if k in settings and settings[k] != now.get(k)]
    if differ:
        raise InputError(seq.root, f"is not the sequence the run in {where} tracked ({', '.join(differ)} differ)")


def check_same_template(settings: dict, path: str | Path, where: Path) -> None:
    """InputError naming the template file ``path`` when its bytes are not those of the template
    the run with ``settings`` tracked (another template gives other joint centres)."""
    want = settings.get("template_sha1")
    if want and Path(path).is_file() and hashlib.sha1(Path(path).read_bytes()).hexdigest()[:16] != want:
        raise InputError(path, f"is not the template the run in {where} tracked with (its bytes differ)")


def _first_frame_sha1(seq) -> str:
    """16 hex digits over the bytes of every camera's first frame (the image file, or a video's
    first MiB): two takes in one studio share their cameras and may share their length."""
    h = hashlib.sha1()
    for name in seq.camera_names:
        video = seq._videos.get(name)
        path = video["path"] if video else seq.image_path(name, 0)
        try:
            with open(path, "rb") as f:
                h.update(f.read(1 << 20))
        except OSError as e:
            raise InputError(path, f"cannot be read ({e.strerror})") from None
    return h.hexdigest()[:16]


def content_digest(seq, template_path: str | None) -> dict:
    """What a resumed run must share with the stopped one beyond its settings: the template file's
    bytes and the sequence's cameras, length and first frame (a template rebuilt at the same path
    differs)."""
    h = hashlib.sha1()
    for c in seq.cameras:
        h.update(c.name.encode())
        for a in (c.K, c.R, c.t, c.dist):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        h.update(np.array([c.width, c.height], np.int64).tobytes())
    out = {"cameras_sha1": h.hexdigest()[:16], "n_frames": seq.n_frames, "frame0_sha1": _first_frame_sha1(seq)}
    if template_path and Path(template_path).is_file():
        out["template_sha1"] = hashlib.sha1(Path(template_path).read_bytes()).hexdigest()[:16]
    return out
