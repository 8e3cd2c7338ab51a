"""Calibration I/O.

Native format: EasyMocap's ``intri.yml`` / ``extri.yml`` (OpenCV FileStorage)::

    intri.yml: names (seq of str), K_<cam> (3x3), dist_<cam> (1x5), H_<cam>, W_<cam> (image size)
    extri.yml: names, R_<cam> (3x1 Rodrigues), Rot_<cam> (3x3), T_<cam> (3x1)

EasyMocap writes ``T`` in metres; so does this module (``units="m"``), and converts to
the toolkit's millimetres on reading. ``Rot`` wins over ``R`` when both are present.
Image sizes (``H_``/``W_``) are an extension EasyMocap ignores; without them the size
must be given or comes from the images.

Importers: Anipose / Pose2Sim ``calibration.toml`` and Middlebury ``*_par.txt``.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from .camera import Camera, rotation_is_valid
from .errors import InputError
from .fileio import write_text

UNIT_MM = {"m": 1000.0, "mm": 1.0, "cm": 10.0}


def _unit(units: str) -> float:
    if units not in UNIT_MM:
        raise ValueError(f"units must be one of {sorted(UNIT_MM)}, got {units!r}")
    return UNIT_MM[units]


def _fs_open(path: Path):
    """An OpenCV FileStorage over the file's text, read by Python (OpenCV's own file opening
    crashes on a path that is not UTF-8)."""
    if not path.is_file():
        raise InputError(path, "calibration file is missing")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (not UTF-8): not an OpenCV FileStorage file") from None
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror or e})") from None
    if not text.strip():
        raise InputError(path, "is empty")
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as e:      # a parse error in memory mode surfaces as SystemError
        cause = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
        detail = cause.msg.strip() if hasattr(cause, "msg") else str(cause).strip().splitlines()[-1]
        raise InputError(path, f"not an OpenCV FileStorage file ({detail})") from None
    if not fs.isOpened():
        raise InputError(path, "cannot be opened as an OpenCV FileStorage file")
    return fs


def _names(fs, path: Path) -> list[str]:
    """The ``names`` sequence; integer names (``- 1``, as some writers leave them unquoted) as text."""
    node = fs.getNode("names")
    if node.empty() or not node.isSeq() or node.size() == 0:
        raise InputError(path, "has no 'names' sequence of camera names")
    out = []
    for i in range(node.size()):
        n = node.at(i)
        if n.isInt() or n.isReal():
            v = n.real()
            out.append(str(int(v)) if float(v).is_integer() else str(v))
        else:
            out.append(n.string())
    if any(not n or "/" in n or "\\" in n or n in (".", "..") for n in out):
        raise InputError(path, f"camera names must be non-empty and hold no path separator, got {out}")
    return out


def _mat(fs, key: str, path: Path, shape: tuple[int, ...] | None = None, required: bool = True):
    node = fs.getNode(key)
    if node.empty():
        if required:
            raise InputError(path, f"missing '{key}'")
        return None
    if node.isReal() or node.isInt():
        m = np.array([node.real()])
    else:
        m = node.mat() if node.isMap() else None
        if m is None:
            raise InputError(path, f"'{key}' is not a matrix")
    m = np.asarray(m, dtype=np.float64)
    if shape is not None and m.size != int(np.prod(shape)):
        raise InputError(path, f"'{key}' has {m.size} values, expected {int(np.prod(shape))}")
    return m.reshape(shape) if shape is not None else m


def read_easymocap(intri: str | Path, extri: str | Path, *, units: str = "m",
                   image_size=None) -> list[Camera]:
    """Cameras from EasyMocap ``intri.yml`` and ``extri.yml`` (``T`` in ``units``).

    Distortion from ``dist_<cam>`` or, as older EasyMocap files have it, ``D_<cam>``. The image
    size from ``H_``/``W_`` when present, else from ``image_size``: one ``(width, height)`` for
    every camera, or a function of the camera name giving it (or None: not found), such as
    ``image_sizes(folder)`` which reads it from the images. Camera distances implausible for
    ``units`` are refused (``check_units``)."""
    intri, extri = Path(intri), Path(extri)
    scale = _unit(units)
    fi, fe = _fs_open(intri), _fs_open(extri)
    try:
        names = _names(fi, intri)
        enames = _names(fe, extri)
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(intri, f"camera name(s) {dupes} listed more than once")
        if sorted(names) != sorted(enames):
            raise InputError(extri, f"camera names {enames} differ from those in {intri.name}: {names}")
        cams = []
        for n in names:
            K = _mat(fi, f"K_{n}", intri, (3, 3))
            dist = _mat(fi, f"dist_{n}", intri, None, required=False)
            if dist is None:
                dist = _mat(fi, f"D_{n}", intri, None, required=False)
            dist = np.zeros(5) if dist is None else dist.ravel()
            H = _mat(fi, f"H_{n}", intri, None, required=False)
            W = _mat(fi, f"W_{n}", intri, None, required=False)
            size = None
            if H is not None and W is not None:
                size = (int(np.asarray(W).ravel()[0]), int(np.asarray(H).ravel()[0]))
            elif callable(image_size):
                size = image_size(n)
            elif image_size is not None:
                size = tuple(image_size)
            if size is None:
                raise InputError(intri, f"camera {n!r} has no image size (H_{n}, W_{n}) and no image of it was "
                                        f"found to read it from (images/{n}/, videos/{n}.mp4 or {n}.png beside it)")
            Rot = _mat(fe, f"Rot_{n}", extri, (3, 3), required=False)
            if Rot is None:
                rvec = _mat(fe, f"R_{n}", extri, (3,))
                Rot = cv2.Rodrigues(rvec)[0]
            T = _mat(fe, f"T_{n}", extri, (3,))
            if not rotation_is_valid(Rot, tol=1e-4):
                raise InputError(extri, f"camera {n!r}: Rot is not a rotation matrix (R R^T != I or det != 1)")
            Rot = _orthonormalise(Rot)
            try:
                cams.append(Camera(n, K, Rot, T * scale, size[0], size[1], dist))
            except ValueError as e:
                raise InputError(intri, str(e)) from None
    finally:
        fi.release()
        fe.release()
    check_units(cams, extri, units)
    return cams


# camera centres further apart than this, or all closer than that, mean the units are wrong
_SPREAD_MM = (100.0, 200_000.0)


def check_units(cameras: Sequence[Camera], path: Path, units: str) -> None:
    """Refuse a calibration whose cameras are implausibly far apart (> 200 m) or close together
    (all within 10 cm) once read in ``units``, naming the units that would make them plausible."""
    if len(cameras) < 2:
        return
    C = np.array([c.centre for c in cameras])
    spread = float(np.max(np.linalg.norm(C[:, None] - C[None], axis=2)))
    if _SPREAD_MM[0] <= spread <= _SPREAD_MM[1]:
        return
    fits = [u for u, s in UNIT_MM.items() if _SPREAD_MM[0] <= spread / UNIT_MM[units] * s <= _SPREAD_MM[1]
            and 500.0 <= spread / UNIT_MM[units] * s <= 50_000.0]
    hint = f"; the translations look like {fits[0]}: give --units {fits[0]}" if fits else ""
    raise InputError(path, f"cameras read in {units} are {spread / 1000:.4g} m apart, not a capture volume{hint}")


def image_sizes(folder: str | Path):
    """A function of a camera name giving ``(width, height)`` read from its first image under
    ``folder`` (``images/<cam>/``, ``<cam>/``, ``images/<cam>.*``, ``<cam>.*``, ``tpose/<cam>.*``,
    ``background/<cam>.*``) or its video (``videos/<cam>.*``, ``<cam>.*``), or None when none is there."""
    from .fileio import IMAGE_SUFFIXES, VIDEO_SUFFIXES, media_size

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


def _orthonormalise(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def write_easymocap(cameras: Sequence[Camera], folder: str | Path, *, units: str = "m") -> tuple[Path, Path]:
    """Write ``intri.yml`` and ``extri.yml`` into ``folder`` (atomically); returns their paths."""
    folder = Path(folder)
    scale = _unit(units)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f"camera names must be unique, got {names}")
    out = []
    for fname, writer in (("intri.yml", _write_intri), ("extri.yml", _write_extri)):
        path = folder / fname
        fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
        for c in cameras:
            writer(fs, c, scale)
        write_text(path, fs.releaseAndGetString())      # Python writes the file: any path, atomically
        out.append(path)
    return out[0], out[1]


def _write_intri(fs, c: Camera, scale: float) -> None:
    fs.write(f"K_{c.name}", np.asarray(c.K, dtype=np.float64))
    fs.write(f"dist_{c.name}", np.asarray(c.dist, dtype=np.float64).reshape(1, 5))
    fs.write(f"H_{c.name}", int(c.height))
    fs.write(f"W_{c.name}", int(c.width))


def _write_extri(fs, c: Camera, scale: float) -> None:
    fs.write(f"R_{c.name}", cv2.Rodrigues(np.asarray(c.R, dtype=np.float64))[0])
    fs.write(f"Rot_{c.name}", np.asarray(c.R, dtype=np.float64))
    fs.write(f"T_{c.name}", (np.asarray(c.t, dtype=np.float64) / scale).reshape(3, 1))


def read_toml(path: str | Path, *, units: str = "m") -> list[Camera]:
    """Anipose / Pose2Sim ``calibration.toml``: one ``[cam_*]`` table per camera.

    Keys: ``name`` (default the table's; Caliscope's ``port`` is used when there is no name),
    ``size = [w, h]``, ``matrix`` (3x3), ``distortions`` (4 or 5), ``rotation`` (Rodrigues 3, or a
    3x3 matrix as Caliscope writes), ``translation`` (3, in ``units``; Pose2Sim writes metres).
    ``fisheye = true`` is refused (the pinhole model would misplace every point off-centre).
    Other tables (``[metadata]``) are ignored.
    """
    path = Path(path)
    scale = _unit(units)
    if not path.is_file():
        raise InputError(path, "calibration file is missing")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, f"not valid TOML ({e})") from None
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
    names = [c.name for c in cams]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(path, f"camera name(s) {dupes} appear in more than one table")
    check_units(cams, path, units)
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
            from .fileio import media_size

            if not img.is_file():
                raise InputError(img, "image named in the calibration is missing or unreadable")
            size = media_size(img)
        else:
            size = image_size
        try:
            cams.append(Camera(Path(name).stem, K / K[2, 2], _orthonormalise(R), t * scale, size[0], size[1]))
        except ValueError as e:
            raise InputError(path, f"line {i}: {e}") from None
    return cams


def read_any(path: str | Path, *, units: str | None = None) -> list[Camera]:
    """Read a calibration by its kind: a folder with intri/extri.yml (image sizes from the images
    beside them when the files lack them), a .toml, or a Middlebury _par.txt."""
    path = Path(path)
    if path.is_dir() and not (path / "intri.yml").is_file():
        found = find_calibration(path)
        if found is None:
            raise InputError(path, "holds no calibration (intri.yml/extri.yml, *.toml or *_par.txt)")
        path = found
    if path.is_dir() or path.name in ("intri.yml", "extri.yml"):
        root = path if path.is_dir() else path.parent
        return read_easymocap(root / "intri.yml", root / "extri.yml", units=units or "m", image_size=image_sizes(root))
    if path.suffix == ".toml":
        return read_toml(path, units=units or "m")
    if path.name.endswith("_par.txt"):
        return read_middlebury(path, units=units or "m")
    raise InputError(path, "unknown calibration kind (want a folder with intri.yml/extri.yml, a .toml or a *_par.txt)")


def find_calibration(folder: str | Path) -> Path | None:
    """The calibration in ``folder``: its intri.yml (EasyMocap), else its one .toml (Anipose,
    Pose2Sim, FreeMoCap, Caliscope), else its *_par.txt (Middlebury); None when there is none."""
    folder = Path(folder)
    if (folder / "intri.yml").is_file():
        return folder / "intri.yml"
    tomls = sorted(p for p in folder.glob("*.toml") if p.is_file())
    if len(tomls) > 1:
        raise InputError(folder, f"holds several calibrations ({', '.join(p.name for p in tomls)}): give one with --calib")
    if tomls:
        return tomls[0]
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
