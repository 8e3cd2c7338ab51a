"""A multi-view sequence on disk, and the one type that reads it.

Layout (see ``docs/sequence-layout.md``)::

    <seq>/intri.yml, <seq>/extri.yml       calibration (EasyMocap; T in metres)
    <seq>/images/<cam>/000000.jpg ...      frames (or <seq>/videos/<cam>.mp4)
    <seq>/background/<cam>.png             mean static background of each camera
    <seq>/tpose/<cam>.png                  optional: the subject in a T-pose, for recon build
    <seq>/gt/joints.csv                    optional: frame, then x,y,z (mm) of the 15 joints
    <seq>/gt/poses.csv                     optional: frame, then the 25 DOF
    <seq>/meta.json                        fps, units, camera names, frame count

Frame ``k`` of every camera and row ``k`` of the ground truth are the same instant.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recon.calibration import read_easymocap
from recon.camera import Camera
from recon.errors import InputError
from recon.images import check_same_colour_mode, cv_path, read_image

from . import posefile
from .sequence_meta import read_meta



@dataclass
class Sequence:
    """A sequence folder opened by ``open_sequence``: its cameras, frame count, fps, ``meta.json``,
    and the ground truth where it has one; images are read on demand, checked against the
    camera's size."""
    root: Path
    cameras: list[Camera]
    n_frames: int
    fps: float
    meta: dict = field(default_factory=dict)
    gt_joints: np.ndarray | None = None    # (F, 15, 3) mm
    gt_poses: np.ndarray | None = None     # (F, 25)
    _videos: dict = field(default_factory=dict, repr=False)

    # -- cameras ---------------------------------------------------------------------
    @property
    def camera_names(self) -> list[str]:
        """The cameras' names, in order."""
        return [c.name for c in self.cameras]

    def camera(self, cam: int | str) -> Camera:
        """The camera of index or name ``cam`` (IndexError for an index out of range, KeyError naming the
        sequence for an unknown name)."""
        if isinstance(cam, (int, np.integer)):
            if not 0 <= cam < len(self.cameras):
                raise IndexError(f"camera index {cam} out of range (0..{len(self.cameras) - 1})")
            return self.cameras[int(cam)]
        if cam not in self.camera_names:
            raise KeyError(f"no camera {cam!r} in {self.root} (cameras: {self.camera_names})")
        return self.cameras[self.camera_names.index(cam)]

    # -- images ----------------------------------------------------------------------
    def image_path(self, cam: int | str, frame: int) -> Path:
        """Where camera ``cam``'s image of ``frame`` lies (image folders; videos have none)."""
        name = self.camera(cam).name
        return self.root / "images" / name / f"{frame:06d}{self.meta.get('image_ext', '.jpg')}"

    def image(self, cam: int | str, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of ``frame`` from camera ``cam``; InputError naming the file if bad."""
        if not 0 <= frame < self.n_frames:
            raise IndexError(f"frame {frame} out of range (0..{self.n_frames - 1})")
        c = self.camera(cam)
        if c.name in self._videos:
            img = _read_video_frame(self._videos[c.name], frame)
            where = self._videos[c.name]["path"]
        else:
            where = self.image_path(cam, frame)
            img = read_image(where)
        _check_size(where, img, c)
        return img

    def frame(self, frame: int) -> np.ndarray:
        """(C, H, W, 3) uint8: one frame from every camera (all cameras must share a size)."""
        return np.stack([self.image(i, frame) for i in range(len(self.cameras))])

    def background(self, cam: int | str) -> np.ndarray:
        """(H, W, 3) uint8 RGB: camera ``cam``'s image of the empty room."""
        return self._still("background", cam)

    def has_tpose(self) -> bool:
        """Whether every camera has a T-pose capture image (what ``recon build`` needs)."""
        return all((self.root / "tpose" / f"{c.name}.png").is_file() for c in self.cameras)

    def tpose(self, cam: int | str) -> np.ndarray:
        """(H, W, 3) uint8 RGB: camera ``cam``'s image of the subject in the capture pose."""
        return self._still("tpose", cam)

    def _still(self, folder: str, cam: int | str) -> np.ndarray:
        c = self.camera(cam)
        p = self.root / folder / f"{c.name}.png"
        img = read_image(p)
        _check_size(p, img, c)
        return img

    def close(self) -> None:
        """Release the video readers (frame images need none)."""
        for v in self._videos.values():
            if v.get("cap") is not None:
                v["cap"].release()
                v["cap"] = None


def image_problems(seq: Sequence) -> list[tuple[Path, str]]:
    """(file, what is wrong) for every frame image of ``seq`` that is missing, empty, truncated or
    of another size than its camera's calibration, judged from each file's first and last bytes
    (videos are checked when read)."""
    from recon.images import image_file_problem

    out = []
    for cam in seq.cameras:
        c = cam.name
        if c in seq._videos:
            continue
        for f in range(seq.n_frames):
            why = image_file_problem(seq.image_path(c, f), (cam.width, cam.height))
            if why:
                out.append((seq.image_path(c, f), why))
    return out


def _read_video_frame(v: dict, frame: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB of ``frame`` (plus the camera's ``offset``) from the video ``v``
    (``{"path", "offset"}``; its reader and position are kept in it: reading on seeks only when
    the frames are not consecutive)."""
    import cv2

    cap = v.get("cap")
    if cap is None:
        cap = v["cap"] = cv2.VideoCapture(cv_path(v["path"]))
        v["next"] = 0
    at = frame + v.get("offset", 0)
    if v["next"] != at:
        cap.set(cv2.CAP_PROP_POS_FRAMES, at)
    ok, bgr = cap.read()
    if not ok:
        raise InputError(v["path"], f"cannot decode frame {at}")
    v["next"] = at + 1
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _check_size(path, img: np.ndarray, cam: Camera) -> None:
    if img.shape[:2] != (cam.height, cam.width):
        raise InputError(path, f"image is {img.shape[1]}x{img.shape[0]} but the calibration of camera "
                               f"{cam.name!r} says {cam.width}x{cam.height}")


def open_sequence(root: str | Path, *, check_all_frames: bool = True) -> Sequence:
    """Read and validate a sequence folder (see the module docstring).

    Checks: meta.json, calibration and its camera names, every camera's frames present
    (``check_all_frames``), the first image's size against the calibration, backgrounds,
    and that ground truth, when present, has one row per frame.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "sequence folder does not exist")
    meta, meta_path, n_frames, fps = read_meta(root)
    from recon.calibration import image_sizes

    cams = read_easymocap(root / "intri.yml", root / "extri.yml", units=meta.get("calibration_units", "m"),
                          units_from=f"{meta_path}'s \"calibration_units\" as" if meta_path.is_file() else "--units",
                          image_size=image_sizes(root))
    by_name = {c.name: c for c in cams}
    missing = [n for n in meta["cameras"] if n not in by_name]
    if missing:
        raise InputError(root / "intri.yml", f"has no calibration for camera(s) {missing} listed in meta.json")
    cameras = [by_name[n] for n in meta["cameras"]]
    videos = _frame_sources(root, cameras, meta, meta_path, n_frames, check_all_frames)
    seq = Sequence(root, cameras, n_frames, fps, meta, _videos=videos)
    bg = root / "background"
    for i, c in enumerate(cameras):
        seq.image(i, 0)         # the first frame of each camera must match its calibrated size
        if not (bg / f"{c.name}.png").is_file():
            raise InputError(bg / f"{c.name}.png", f"camera {c.name!r} has no background image (`track import` "
                                                   "makes one from the take when there is none)")
        frame0 = None if c.name in videos else seq.image_path(i, 0)
        check_same_colour_mode(frame0, bg / f"{c.name}.png", c.name, bg / f"{c.name}.png")
        tpose = root / "tpose" / f"{c.name}.png"
        if tpose.is_file():
            check_same_colour_mode(frame0, tpose, c.name, tpose)
    gt = root / "gt"
    if (gt / "joints.csv").is_file():
        frames, seq.gt_joints = posefile.read_joints(gt / "joints.csv")
        _check_frames(gt / "joints.csv", frames, n_frames, seq.gt_joints)
    if (gt / "poses.csv").is_file():
        frames, seq.gt_poses = posefile.read_poses(gt / "poses.csv")
        _check_frames(gt / "poses.csv", frames, n_frames, seq.gt_poses)
    return seq


def _frame_sources(root: Path, cameras: list[Camera], meta: dict, meta_path: Path, n_frames: int,
                   check_all_frames: bool) -> dict:
    """Where each camera's frames come from, checked: ``{name: {"path", "offset"}}`` for the
    cameras whose frames are a video (listed in meta.json, or ``videos/<cam>.mp4``); the others
    have an image folder holding every frame (checked when ``check_all_frames``)."""
    ext, videos = meta["image_ext"], {}
    listed = meta.get("videos", {})
    if not isinstance(listed, dict):
        raise InputError(meta_path, "'videos' must map camera names to {\"file\": ..., \"offset\": N}")
    for c in cameras:
        folder = root / "images" / c.name
        video = root / "videos" / f"{c.name}.mp4"
        if c.name in listed:
            v = listed[c.name]
            try:
                video, offset = root / str(v["file"]), int(v.get("offset", 0))
            except (TypeError, KeyError, ValueError):
                raise InputError(meta_path, f"'videos' entry of camera {c.name!r} must be {{\"file\": ..., \"offset\": N}}") from None
            if not video.is_file() or offset < 0:
                raise InputError(video, f"video of camera {c.name!r} listed in meta.json is missing (or its offset < 0)")
            count = _video_frame_count(video)
            if count - offset < n_frames:
                raise InputError(video, f"video has {count} frames ({count - offset} after its offset {offset}), "
                                        f"meta.json says {n_frames}")
            videos[c.name] = {"path": video, "offset": offset}
        elif folder.is_dir():
            if check_all_frames:       # counted from the folder, not from meta.json's (perhaps huge) frames
                numbers = {int(p.name[:6]) for p in folder.iterdir()
                           if len(p.name) == 6 + len(ext) and p.name.endswith(ext) and p.name[:6].isdigit()}
                present = sum(1 for k in numbers if k < n_frames)
                if present == 0:
                    raise InputError(folder, f"camera {c.name!r} has no images")
                if present < n_frames:
                    first = next(k for k in range(n_frames) if k not in numbers)
                    raise InputError(folder, f"camera {c.name!r} is missing {n_frames - present} of {n_frames} frames "
                                             f"(first: {first:06d}{ext})")
        elif video.is_file():
            if _video_frame_count(video) < n_frames:
                raise InputError(video, f"video has {_video_frame_count(video)} frames, meta.json says {n_frames}")
            videos[c.name] = {"path": video, "offset": 0}
        else:
            raise InputError(folder, f"camera {c.name!r} has no images (no {folder} and no {video})")
    return videos


def _video_frame_count(video: Path) -> int:
    """How many frames OpenCV says ``video`` has (0 when it cannot open it)."""
    import cv2

    cap = cv2.VideoCapture(cv_path(video))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    cap.release()
    return count


def _check_frames(path: Path, frames: np.ndarray, n_frames: int, values: np.ndarray) -> None:
    if len(frames) != n_frames or not np.array_equal(frames, np.arange(n_frames)):
        raise InputError(path, f"needs one row per frame 0..{n_frames - 1}, has {len(frames)} rows")
    bad = np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))
    if len(bad):
        raise InputError(path, f"the row of frame {int(frames[bad[0]])} holds nan or inf ({len(bad)} such rows): "
                               "ground truth must be given for every frame")


def sequence_inputs(root: str | Path) -> list[Path]:
    """What a sequence folder holds that commands read (meta.json, the calibration, frames,
    backgrounds, T-pose images, ground truth): never to be written over
    (``recon.fileio.refuse_overwriting``); other files beside them (an overview) may be."""
    from recon.fileio import SEQUENCE_INPUTS

    root = Path(root)
    return [root / n for n in SEQUENCE_INPUTS]
