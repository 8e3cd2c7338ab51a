"""A camera's frames, background and T-pose as the user has them: image folders, single images or videos.

``find_media`` finds each camera's frames (``images/<cam>/``, ``<cam>/`` or a video in any container
OpenCV reads); ``mean_image`` averages an image folder or a video, ``take_frames`` samples a take,
and ``temporal_background`` is the robust temporal median of a take with the moving subject rejected
(``median_background_problem`` says when the subject stood still and so stays in it).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.images import IMAGE_SUFFIXES, VIDEO_SUFFIXES, read_image, video_frames


@dataclass
class Media:
    """Where one camera's frames are: image files in order, or a video (``count`` frames)."""
    kind: str                    # "images" or "video"
    paths: list[Path]            # the images, or [the video]
    count: int
    fps: float | None = None

    @property
    def where(self) -> Path:
        """The folder of the images, or the video file (for messages)."""
        return self.paths[0].parent if self.kind == "images" else self.paths[0]


def _images_in(folder: Path) -> list[Path]:
    """The image files of ``folder`` in frame order: by the number in each name (its last run of
    digits, so ``frame2`` comes before ``frame10``); InputError naming the folder when some names
    have a number and others not, when two share one, or when a number is missing in the run
    (a dropped frame would shift every later frame of that camera)."""
    import re

    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")]
    numbers = {p: re.findall(r"\d+", p.stem) for p in files}
    if not any(numbers.values()):
        return sorted(files)
    bare = sorted(p.name for p, n in numbers.items() if not n)
    if bare:
        raise InputError(folder, f"image names carry frame numbers, but {bare[:3]} have none: which frames are they?")
    num = {p: int(n[-1]) for p, n in numbers.items()}
    order = sorted(files, key=lambda p: (num[p], p.name))
    seen = [num[p] for p in order]
    for a, b, pa, pb in zip(seen, seen[1:], order, order[1:], strict=False):
        if b == a:
            raise InputError(folder, f"{pa.name} and {pb.name} carry the same frame number {a}")
        if b != a + 1:
            raise InputError(folder, f"frame numbers jump from {a} ({pa.name}) to {b} ({pb.name}): "
                                     f"{b - a - 1} frame(s) missing, which would shift every later frame of this camera")
    return order


def _video(path: Path) -> Media:
    import cv2

    from recon.images import cv_path

    cap = cv2.VideoCapture(cv_path(path))
    try:
        if not cap.isOpened():
            raise InputError(path, "video cannot be opened (a container or codec OpenCV cannot read?)")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    if count < 1:
        raise InputError(path, "video holds no frames")
    return Media("video", [path], count, fps if np.isfinite(fps) and fps > 0 else None)


def find_media(base: Path, name: str, *, folders=("images", ""), videos=("videos", "")) -> Media | None:
    """The frames of camera ``name`` under ``base``: an image folder, else a video; None if neither."""
    for sub in folders:
        d = base / sub / name if sub else base / name
        if d.is_dir():
            files = _images_in(d)
            if files:
                return Media("images", files, len(files))
    for sub in videos:
        for suffix in VIDEO_SUFFIXES:
            for s in (suffix, suffix.upper()):
                p = (base / sub if sub else base) / f"{name}{s}"
                if p.is_file():
                    return _video(p)
    return None


def read_still(base: Path | None, name: str) -> Media | None:
    """A per-camera still under ``base``: ``<cam>.<image ext>``, an image folder ``<cam>/`` or a video."""
    if base is None:
        return None
    for suffix in IMAGE_SUFFIXES:
        p = base / f"{name}{suffix}"
        if p.is_file():
            return Media("images", [p], 1)
    return find_media(base, name, folders=("",), videos=("",))


def mean_image(m: Media, limit: int = 200) -> np.ndarray:
    """The mean of a still's images or video frames (at most ``limit``), uint8 RGB."""
    frames = (read_image(p) for p in m.paths) if m.kind == "images" else video_frames(m.paths[0])
    acc, n = None, 0
    for im in frames:
        acc = im.astype(np.float64) if acc is None else acc + im
        n += 1
        if n >= limit:
            break
    if acc is None:
        raise InputError(m.where, "holds no readable image")
    return np.clip(np.rint(acc / n), 0, 255).astype(np.uint8)


def take_frames(m: Media, offset: int, indices) -> list[np.ndarray]:
    """Frames ``indices`` (after ``offset``) of one camera, uint8 RGB."""
    want = sorted(set(int(i) + offset for i in indices))
    if m.kind == "images":
        return [read_image(m.paths[i]) for i in want]
    out, wanted = [], set(want)
    for k, im in enumerate(video_frames(m.paths[0])):
        if k in wanted:
            out.append(im)
        if k >= want[-1]:
            break
    if len(out) != len(want):
        raise InputError(m.paths[0], f"video ends before frame {want[-1]}")
    return out


def temporal_background(frames: list[np.ndarray], *, reject_lab: float = 12.0) -> np.ndarray:
    """A scene without the moving subject from frames ``(N, H, W, 3)`` of a fixed camera: the
    per-pixel median, then the median again of the samples within ``reject_lab`` Delta E of it
    (the subject's samples left out), uint8 RGB."""
    from recon.colour import rgb_to_lab

    F = np.asarray(frames)
    med = np.median(F, axis=0)
    lab = rgb_to_lab(F.astype(np.float32))
    dist = np.linalg.norm(lab - rgb_to_lab(med.astype(np.float32))[None], axis=-1)      # (N, H, W)
    keep = dist <= reject_lab
    masked = np.where(keep[..., None], F.astype(np.float32), np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            again = np.nanmedian(masked, axis=0)
    out = np.where(np.isnan(again), med, again)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def median_background_problem(frames, background: np.ndarray) -> str | None:
    """Why a temporal background looks unreliable, or None: a subject seen against its true
    background covers about the same share of every frame; where the median kept the subject
    (it stood still for much of the take), the share falls in the frames it resembles."""
    from recon.silhouette import subtract_background

    share = np.array([subtract_background(f, background).mean() for f in frames])
    if len(share) < 3 or share.max() <= 0:
        return None
    if share.min() < 0.5 * share.max():
        return (f"against the take's median the subject covers {100 * share.min():.1f} to {100 * share.max():.1f} % "
                "of the sampled frames: it may stand still too long for a temporal background (the median keeps "
                "it); give --background images of the empty scene")
    return None
