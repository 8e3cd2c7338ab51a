"""Per-frame records of a tracking run: ``<out>/frames/NNNNNN.json`` (+ ``NNNNNN.npz``).

A record holds the frame's pose, joint centres, per-layer diagnostics and seconds (or ``skipped``
with the reason); its presence marks the frame as done (the resume state). Beside it,
``NNNNNN.npz`` keeps the last annealing layer's particles and weights, which the next frame's
temporal model resamples, so that a resumed run continues exactly. Both are written atomically,
the particles first. Only names of six digits count: temporary files of an interrupted write
(``.NNNNNN.xxxx.json``) are never read as frames.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import atomic_path, write_text

from .temporal import ParticleSet

_NAME = re.compile(r"^(\d{6})\.json$")


def frames_dir(out: str | Path) -> Path:
    """``<out>/frames``, the folder of a run's per-frame records."""
    return Path(out) / "frames"


def record_path(out: str | Path, frame: int) -> Path:
    """The record file of ``frame``: ``<out>/frames/NNNNNN.json``."""
    return frames_dir(out) / f"{frame:06d}.json"


def read_record(path: Path) -> dict:
    """A frame record (a dict with "frame" and "pose"); InputError naming the file when it cannot be read or is not
    a record."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"frame record cannot be read ({e}); delete it to track the frame again") from None
    if not isinstance(rec, dict) or "frame" not in rec or "pose" not in rec:
        raise InputError(path, "not a frame record (no frame or pose)")
    return rec


def recorded_frames(out: str | Path) -> list[int]:
    """The frames that have a record, in order (names of six digits only)."""
    d = frames_dir(out)
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for m in (_NAME.match(p.name) for p in d.iterdir()) if m)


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
    except (OSError, ValueError, KeyError) as e:
        raise InputError(path, f"particle file cannot be read ({e}); delete it and its .json to redo the frame") from None


def run_settings(out: str | Path) -> dict:
    """A run folder's ``run.json`` (its settings); InputError naming it when it is missing
    (not a run folder) or broken."""
    from recon.fileio import read_json

    path = Path(out) / "run.json"
    if not path.is_file():
        raise InputError(path, "not a track run folder (no run.json)")
    return read_json(path)
