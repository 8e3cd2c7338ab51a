"""EasyMocap's calibration files, read and written: intri.yml / extri.yml (OpenCV FileStorage).

    intri.yml: names (seq of str), K_<cam> (3x3), dist_<cam> or D_<cam> (1x5), H_<cam>, W_<cam> (image size)
    extri.yml: names, R_<cam> (3x1 Rodrigues), Rot_<cam> (3x3), T_<cam> (3x1)

EasyMocap writes T in metres; so does this module (units="m"), and converts to the toolkit's
millimetres on reading. Rot wins over R when both are present. Image sizes (H_/W_) are an
extension EasyMocap ignores; without them the size must be given or comes from the images.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from .camera import Camera, rotation_is_valid
from .errors import InputError
from .fileio import write_text
from .calib_units import _unit, check_optics, check_units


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
                   image_size=None, units_from: str = "--units") -> list[Camera]:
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
            if not (np.all(np.isfinite(Rot)) and np.all(np.isfinite(T))):
                raise InputError(extri, f"camera {n!r}: Rot / R or T holds a value that is not a finite number")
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
    check_optics(cams, intri)
    check_units(cams, extri, units, units_from=units_from)
    return cams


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
