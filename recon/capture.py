"""A calibrated multi-view capture of the subject for ``recon build``: cameras, one image per
camera, and a foreground mask per camera.

Accepted folders:

* a sequence (``docs/sequence-layout.md``) with ``tpose/<cam>.png`` and ``background/<cam>.png``;
* ``intri.yml`` + ``extri.yml`` with ``images/<cam>.{png,jpg}`` or ``<cam>.{png,jpg}`` beside them,
  and optionally ``background/<cam>.png``;
* a Middlebury multi-view folder (``*_par.txt`` and its images; views restricted to
  ``*_good_silhouette_images.txt`` when present).

Masks come from background subtraction when backgrounds exist, otherwise from the
threshold recipe for a dark background (``recon.silhouette.threshold_recipe``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .calibration import image_sizes, read_easymocap, read_middlebury
from .camera import Camera
from .errors import InputError
from .fileio import read_json
from .images import is_grey, is_greyscale_file, read_image
from .silhouette import subtract_background, threshold_recipe


@dataclass
class Capture:
    """A loaded capture: its ``root`` folder, and per view the camera, the image (H, W, 3) uint8, the foreground
    mask (H, W) bool, the image file, and the background image (H, W, 3) uint8 when the capture has them."""
    root: Path
    cameras: list[Camera]
    images: list[np.ndarray]             # (H, W, 3) uint8 each
    masks: list[np.ndarray]              # (H, W) bool each
    paths: list[Path]                    # the image file of each view (for messages)
    backgrounds: list[np.ndarray] | None = None

    @property
    def names(self) -> list[str]:
        """The views' camera names, in order."""
        return [c.name for c in self.cameras]


def _find_image(folder: Path, stem: str) -> Path | None:
    for ext in (".png", ".jpg", ".jpeg"):
        p = folder / f"{stem}{ext}"
        if p.is_file():
            return p
    return None


def sequence_frame(root: Path, name: str, frame: int, meta: dict) -> tuple[np.ndarray, Path]:
    """(RGB image, where) of frame ``frame`` of camera ``name`` in a sequence folder:
    ``images/<cam>/NNNNNN.<ext>`` or the camera's video (``meta`` (its meta.json) "videos", with
    its offset, else ``videos/<cam>.mp4``)."""
    import cv2

    for ext in (".jpg", ".jpeg", ".png"):
        p = root / "images" / name / f"{frame:06d}{ext}"
        if p.is_file():
            return read_image(p), p
    v = (meta.get("videos") or {}).get(name)
    video, offset = (root / v["file"], int(v.get("offset", 0))) if isinstance(v, dict) else (root / "videos" / f"{name}.mp4", 0)
    if not video.is_file():
        raise InputError(root / "images" / name, f"camera {name!r} has no frame {frame} (no image, no video)")
    from .images import cv_path

    cap = cv2.VideoCapture(cv_path(video))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, frame + offset)
        ok, bgr = cap.read()
    finally:
        cap.release()
    if not ok:
        raise InputError(video, f"cannot decode frame {frame + offset}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), video


def load_capture(path: str | Path, *, threshold: float | None = None, bg_threshold: float = 14.0,
                 views: list[str] | None = None, frame: int | None = None) -> Capture:
    """Read a capture folder (see the module docstring); InputError naming the file on any problem.
    ``frame``: the subject's images are that frame of a sequence (``images/<cam>/`` or its
    videos) instead of its T-pose capture, for takes without one."""
    root = Path(path)
    if not root.is_dir():
        raise InputError(root, "capture folder does not exist")
    if frame is not None and not (root / "intri.yml").is_file():
        raise InputError(root, "--frame needs a sequence folder (intri.yml/extri.yml and images/ or videos/)")
    pars = sorted(root.glob("*_par.txt"))
    backgrounds = None
    if (root / "intri.yml").is_file():
        meta = read_json(root / "meta.json") if (root / "meta.json").is_file() else {}
        cams = read_easymocap(root / "intri.yml", root / "extri.yml", units=meta.get("calibration_units", "m"),
                              units_from=f"{root / 'meta.json'}'s \"calibration_units\" as" if meta else "--units",
                              image_size=image_sizes(root))
        paths = []
        for c in cams if frame is None else []:
            p = None
            for folder in (root / "tpose", root / "images", root):
                p = _find_image(folder, c.name)
                if p is not None:
                    break
            if p is None:
                raise InputError(root / "tpose", f"no image for camera {c.name!r} (tpose/{c.name}.png, "
                                                 f"images/{c.name}.png or {c.name}.png)")
            paths.append(p)
        bgs = [root / "background" / f"{c.name}.png" for c in cams]
        wanted = [b for c, b in zip(cams, bgs, strict=True) if views is None or c.name in set(views)]
        if wanted and all(b.is_file() for b in wanted):
            backgrounds = [read_image(b) if b.is_file() else None for b in bgs]   # the unused ones dropped below
        elif any(b.is_file() for b in wanted):     # some views subtracted, others thresholded: refuse
            missing = next(b for b in wanted if not b.is_file())
            raise InputError(missing, "this camera's background image is missing (the others have one)")
        if frame is not None:
            if frame < 0:
                raise InputError(root, f"--frame must be >= 0, got {frame}")
            frames = [sequence_frame(root, c.name, frame, meta) for c in cams]
            paths = [p for _, p in frames]
    elif pars:
        cams = read_middlebury(pars[0])
        paths = [pars[0].parent / f"{c.name}.png" for c in cams]
        good = sorted(root.glob("*_good_silhouette_images.txt"))
        if good and views is None:
            keep = {Path(l.strip()).stem for l in good[0].read_text().splitlines() if l.strip()}
            sel = [i for i, c in enumerate(cams) if c.name in keep]
            cams, paths = [cams[i] for i in sel], [paths[i] for i in sel]
    else:
        raise InputError(root, "not a capture: no intri.yml/extri.yml and no Middlebury *_par.txt")
    if views is not None:
        sel = [i for i, c in enumerate(cams) if c.name in set(views)]
        if not sel:
            raise InputError(root, f"none of the views {views} is in the capture ({[c.name for c in cams]})")
        cams, paths = [cams[i] for i in sel], [paths[i] for i in sel]
        if backgrounds is not None:
            backgrounds = [backgrounds[i] for i in sel]
        if frame is not None:
            frames = [frames[i] for i in sel]
    images = []
    for k, (c, p) in enumerate(zip(cams, paths, strict=True)):
        img = frames[k][0] if frame is not None else read_image(p)
        if img.shape[:2] != (c.height, c.width):
            raise InputError(p, f"image is {img.shape[1]}x{img.shape[0]} but the calibration of {c.name!r} "
                                f"says {c.width}x{c.height}")
        images.append(img)
    masks = []
    for k, (c, p, img) in enumerate(zip(cams, paths, images, strict=True)):
        if backgrounds is not None and threshold is None:
            bg_path = root / "background" / f"{c.name}.png"
            if backgrounds[k].shape != img.shape:
                raise InputError(bg_path, "background and image sizes differ")
            if is_grey(backgrounds[k]) != is_grey(img) and (is_greyscale_file(bg_path) or is_greyscale_file(p)):
                raise InputError(bg_path, f"one of this background and {p.name} is a greyscale image and the other is "
                                          "in colour: give both in the same colour mode")
            m = subtract_background(img, backgrounds[k], threshold=bg_threshold)
        else:
            m = threshold_recipe(img, threshold=0.19 if threshold is None else threshold)
        if not m.any():
            raise InputError(p, "the foreground of this view is empty (nothing differs from the background)")
        masks.append(m)
    return Capture(root, cams, images, masks, paths, backgrounds)
