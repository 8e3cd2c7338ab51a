"""A sequence folder's meta.json: read and checked, or, for a plain EasyMocap folder (no
meta.json), what it would say."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import read_json

FORMAT = "gsmocap-sequence"
IMAGE_EXTS = (".jpg", ".jpeg", ".png")


MIN_FPS, MAX_FPS = 0.01, 10_000.0     # frame rates a camera can have (a time-lapse to a high-speed camera)

def read_meta(root: Path) -> tuple[dict, Path, int, float]:
    """(meta, its path, frames, fps) of a sequence folder: meta.json checked (or, for a plain
    EasyMocap folder, what it would say), its ``image_ext`` filled in."""
    meta_path = root / "meta.json"
    if not meta_path.is_file():
        if not ((root / "intri.yml").is_file() and (root / "images").is_dir()):
            raise InputError(meta_path, "sequence has no meta.json (is the folder complete? a capture of your own "
                                        "goes in with `track import SRC -o SEQ`)")
        meta = easymocap_meta(root)
    else:
        meta = read_json(meta_path)
    for key in ("fps", "cameras", "frames"):
        if key not in meta:
            raise InputError(meta_path, f"missing '{key}'")
    if meta.get("units", "mm") != "mm":
        raise InputError(meta_path, f"units must be 'mm', got {meta['units']!r}")
    if not isinstance(meta["frames"], int) or isinstance(meta["frames"], bool):
        raise InputError(meta_path, f"frames must be a whole number, got {meta['frames']!r}")
    try:
        n_frames, fps = int(meta["frames"]), float(meta["fps"])
    except (TypeError, ValueError):
        raise InputError(meta_path, f"fps must be a number, got {meta['fps']!r}") from None
    if n_frames < 1 or not np.isfinite(fps) or fps <= 0:
        raise InputError(meta_path, f"frames ({n_frames}) and fps ({fps}) must be positive")
    if isinstance(meta["fps"], bool) or not MIN_FPS <= fps <= MAX_FPS:
        raise InputError(meta_path, f"fps must be a frame rate ({MIN_FPS:g} to {MAX_FPS:g} a second), got {meta['fps']!r}")
    names = meta["cameras"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise InputError(meta_path, "'cameras' must be a non-empty list of camera names")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(meta_path, f"camera name(s) {dupes} listed more than once")
    meta["image_ext"] = meta.get("image_ext", ".jpg")
    if meta["image_ext"] not in IMAGE_EXTS:
        raise InputError(meta_path, f"image_ext must be one of {IMAGE_EXTS}")
    return meta, meta_path, n_frames, fps


def easymocap_meta(root: Path) -> dict:
    """What meta.json would say for a plain EasyMocap folder (``intri.yml``, ``extri.yml``,
    ``images/<cam>/000000.jpg`` ...): the calibration's cameras, the frames every camera has
    (numbered from 0), their image type; the frame rate is not stored there (30 assumed)."""
    from recon.easymocap import _fs_open, _names

    fs = _fs_open(root / "intri.yml")
    try:
        names = _names(fs, root / "intri.yml")
    finally:
        fs.release()
    counts, exts = {}, set()
    for n in names:
        d = root / "images" / n
        if not d.is_dir():
            raise InputError(d, f"camera {n!r} of intri.yml has no image folder")
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.stem.isdigit())
        if not files:
            raise InputError(d, f"camera {n!r} has no numbered images (000000.jpg, ...)")
        exts |= {p.suffix.lower() for p in files}
        numbers = {int(p.stem) for p in files}
        k = 0
        while k in numbers:
            k += 1
        counts[n] = k
    if len(exts) != 1:
        raise InputError(root / "images", f"mixes image types {sorted(exts)}: run `track import` to make one sequence")
    ext = exts.pop()
    return {"format": FORMAT, "version": 1, "fps": 30.0, "units": "mm", "calibration_units": "m", "cameras": names,
            "frames": min(counts.values()), "image_ext": ext, "inferred": True}
