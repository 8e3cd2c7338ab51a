"""Calibration I/O: any supported calibration read into ``Camera`` objects.

The native format is EasyMocap's ``intri.yml`` / ``extri.yml`` (``recon.easymocap``, whose
``read_easymocap`` and ``write_easymocap`` this module re-exports); translations are read in
``units`` (``recon.calib_units``) and converted to the toolkit's millimetres. Importers here:
Anipose / Pose2Sim / FreeMoCap / Caliscope ``calibration.toml``, Qualisys ``.qca.txt`` and Vicon
``.xcp`` (``recon.mocap_calib``) and Middlebury ``*_par.txt``;
``read_any`` picks the reader by the file, ``find_calibration`` finds one in a folder, and
``reorient`` turns a world whose up axis is not +z.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from .camera import Camera, rotation_is_valid
from .errors import InputError
from .calib_units import _unit, check_calibration, check_units
from .easymocap import _orthonormalise, read_easymocap, write_easymocap
from .mocap_calib import read_qca, read_xcp
from .opencap import FILE as OPENCAP_FILE
from .opencap import opencap_files, read_opencap

__all__ = ["UP_AXES", "check_units", "find_calibration", "image_sizes", "read_any", "read_easymocap",
           "read_middlebury", "read_opencap", "read_qca", "read_toml", "read_xcp", "reorient", "write_easymocap"]


def image_sizes(folder: str | Path):
    """A function of a camera name giving ``(width, height)`` read from its first image under
    ``folder`` (``images/<cam>/``, ``<cam>/``, ``images/<cam>.*``, ``<cam>.*``, ``tpose/<cam>.*``,
    ``background/<cam>.*``) or its video (``videos/<cam>.*``, ``<cam>.*``), or None when none is there."""
    from .images import IMAGE_SUFFIXES, VIDEO_SUFFIXES, media_size

    folder = Path(folder)

    def size(name: str):
        for d in (folder / "images" / name, folder / name):
            if d.is_dir():
                for p in sorted(d.iterdir()):
                    if p.suffix.lower() in IMAGE_SUFFIXES:
                        return media_size(p)
        for base in (folder / "images", folder, folder / "tpose", folder / "background", folder / "videos"):
            for suffix in IMAGE_SUFFIXES + VIDEO_SUFFIXES:
                p = base / f"{name}{suffix}"
                if p.is_file():
                    return media_size(p)
        return None

    return size


def read_toml(path: str | Path, *, units: str = "m") -> list[Camera]:
    """Anipose / Pose2Sim ``calibration.toml``: one ``[cam_*]`` table per camera.

    Keys: ``name`` (default the table's; Caliscope's ``port`` is used when there is no name),
    ``size = [w, h]``, ``matrix`` (3x3), ``distortions`` (4 or 5), ``rotation`` (Rodrigues 3, or a
    3x3 matrix as Caliscope writes), ``translation`` (3, in ``units``; Pose2Sim writes metres).
    ``fisheye = true`` is refused (the pinhole model would misplace every point off-centre).
    Other tables (``[metadata]``) are ignored.
    """
    from .fileio import read_toml as read_toml_file

    path = Path(path)
    scale = _unit(units)
    doc = read_toml_file(path, what="calibration file")
    cams = []
    for key, tab in doc.items():
        if not isinstance(tab, dict) or key == "metadata" or "matrix" not in tab:
            continue
        name = str(tab.get("name", tab.get("port", key)))
        if tab.get("fisheye") is True:
            raise InputError(path, f"camera [{key}] is calibrated as a fisheye lens, which is not supported: "
                                   "undistort its images (cv2.fisheye.undistortImage) and calibrate as a pinhole")
        try:
            K = np.asarray(tab["matrix"], dtype=np.float64).reshape(3, 3)
            dist = np.asarray(tab.get("distortions", [0, 0, 0, 0]), dtype=np.float64).ravel()
            rot = np.asarray(tab["rotation"], dtype=np.float64)
            tvec = np.asarray(tab["translation"], dtype=np.float64).reshape(3)
            w, h = (int(v) for v in tab["size"])
            if rot.size not in (3, 9):
                raise ValueError(f"rotation has {rot.size} values, want 3 (Rodrigues) or 9 (a matrix)")
        except (KeyError, ValueError, TypeError) as e:
            raise InputError(path, f"camera table [{key}] is incomplete or malformed ({e})") from None
        R = cv2.Rodrigues(rot.reshape(3))[0] if rot.size == 3 else rot.reshape(3, 3)
        if not rotation_is_valid(R, tol=1e-4):
            raise InputError(path, f"camera [{key}]: rotation is not a rotation matrix")
        R = _orthonormalise(R)
        try:
            cams.append(Camera(name, K, R, tvec * scale, w, h, dist))
        except ValueError as e:
            raise InputError(path, str(e)) from None
    if not cams:
        raise InputError(path, "contains no camera tables (with 'matrix', 'rotation', 'translation', 'size')")
    check_calibration(cams, path, units)
    return cams


def read_middlebury(path: str | Path, *, image_size: tuple[int, int] | None = None,
                    units: str = "m") -> list[Camera]:
    """Middlebury multi-view ``*_par.txt``: ``name k11..k33 r11..r33 t1 t2 t3`` per line, P = K [R t].

    The image size is read from each image beside the file unless ``image_size`` is given;
    the Middlebury scenes are in metres.
    """
    path = Path(path)
    scale = _unit(units)
    if not path.is_file():
        raise InputError(path, "calibration file is missing")
    lines = [l.split() for l in path.read_text().splitlines() if l.strip()]
    if not lines:
        raise InputError(path, "is empty")
    try:
        count = int(lines[0][0]) if len(lines[0]) == 1 else None
    except ValueError:
        raise InputError(path, "first line should be the number of cameras") from None
    rows = lines[1:] if count is not None else lines
    if count is not None and len(rows) != count:
        raise InputError(path, f"says {count} cameras but lists {len(rows)}")
    cams = []
    for i, row in enumerate(rows, start=2 if count is not None else 1):
        if len(row) != 22:
            raise InputError(path, f"line {i}: expected 22 fields (name + 21 numbers), got {len(row)}")
        name = row[0]
        try:
            vals = np.array([float(x) for x in row[1:]])
        except ValueError:
            raise InputError(path, f"line {i}: non-numeric calibration value") from None
        K, R, t = vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3), vals[18:]
        if not rotation_is_valid(R, tol=1e-4):
            raise InputError(path, f"line {i} ({name}): R is not a rotation matrix")
        if image_size is None:
            img = path.parent / name
            from .images import media_size

            if not img.is_file():
                raise InputError(img, "image named in the calibration is missing or unreadable")
            size = media_size(img)
        else:
            size = image_size
        try:
            cams.append(Camera(Path(name).stem, K / K[2, 2], _orthonormalise(R), t * scale, size[0], size[1]))
        except ValueError as e:
            raise InputError(path, f"line {i}: {e}") from None
    check_calibration(cams, path, units)
    return cams


def read_any(path: str | Path, *, units: str | None = None) -> list[Camera]:
    """Read a calibration by its kind: a folder with intri/extri.yml (image sizes from the images
    beside them when the files lack them), a .toml, a Qualisys .qca.txt or Vicon .xcp
    (``recon.mocap_calib``) or OpenCap's camera pickles (``recon.opencap``; these three in mm
    unless ``units``), or a Middlebury _par.txt."""
    path = Path(path)
    if path.is_dir() and not (path / "intri.yml").is_file():
        found = find_calibration(path)
        if found is None:
            raise InputError(path, "holds no calibration (intri.yml/extri.yml, *.toml, *.qca.txt, *.xcp, "
                                   f"OpenCap's <Cam>/{OPENCAP_FILE} or *_par.txt)")
        path = found
    if path.is_dir() or path.name in ("intri.yml", "extri.yml"):
        root = path if path.is_dir() else path.parent
        return read_easymocap(root / "intri.yml", root / "extri.yml", units=units or "m", image_size=image_sizes(root))
    if path.suffix == ".toml":
        return read_toml(path, units=units or "m")
    if path.name.endswith("_par.txt"):
        return read_middlebury(path, units=units or "m")
    if path.name.lower().endswith(".qca.txt"):
        return read_qca(path, units=units or "mm")
    if path.suffix.lower() == ".xcp":
        return read_xcp(path, units=units or "mm")
    if path.name == OPENCAP_FILE:         # one camera's: read the session's cameras together
        return read_opencap(path.parent.parent, units=units or "mm")
    raise InputError(path, "unknown calibration kind (want a folder with intri.yml/extri.yml, a .toml, a Qualisys "
                           f".qca.txt, a Vicon .xcp, OpenCap's <Cam>/{OPENCAP_FILE} or a Middlebury *_par.txt)")


def find_calibration(folder: str | Path) -> Path | None:
    """The calibration in ``folder``: its intri.yml (EasyMocap), else its one .toml (Anipose,
    Pose2Sim, FreeMoCap, Caliscope), .qca.txt (Qualisys) or .xcp (Vicon), else OpenCap's camera
    pickles (``recon.opencap``: the first camera's file stands for them), else its *_par.txt
    (Middlebury); None when there is none."""
    folder = Path(folder)
    if (folder / "intri.yml").is_file():
        return folder / "intri.yml"
    found = sorted(p for pattern in ("*.toml", "*.qca.txt", "*.xcp") for p in folder.glob(pattern) if p.is_file())
    if len(found) > 1:
        raise InputError(folder, f"holds several calibrations ({', '.join(p.name for p in found)}): give one with --calib")
    if found:
        return found[0]
    opencap = opencap_files(folder)
    if opencap:
        return opencap[0]
    pars = sorted(folder.glob("*_par.txt"))
    return pars[0] if pars else None


# world rotations that take the named axis to +z (proper rotations, the other axes kept right-handed)
_UP = {"z": np.eye(3), "-z": np.diag([1.0, -1.0, -1.0]),
       "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
       "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]), "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])}
UP_AXES = tuple(_UP)


def reorient(cameras: Sequence[Camera], up: str) -> list[Camera]:
    """The same cameras in a world turned so that its axis ``up`` (x, y, z, -x, -y or -z: the
    calibration's vertical, pointing up) becomes +z, as the toolkit assumes; the world origin
    stays. A world point X becomes Q X, and each camera's R becomes R Q^T."""
    from dataclasses import replace

    if up not in _UP:
        raise ValueError(f"up must be one of {UP_AXES}, got {up!r}")
    Q = _UP[up]
    return [replace(c, R=np.asarray(c.R) @ Q.T) for c in cameras]
