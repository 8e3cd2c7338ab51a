"""OpenCap's camera calibrations: one ``cameraIntrinsicsExtrinsics.pickle`` per camera folder.

An OpenCap session keeps, per camera, ``Videos/<Cam>/cameraIntrinsicsExtrinsics.pickle``: a
dict of NumPy arrays with ``intrinsicMat`` (3, 3), ``distortion`` (1, 5) (OpenCV's k1, k2, p1,
p2, k3), ``rotation`` (3, 3) and ``translation`` (3, 1) (world to camera, the translation in
mm) and ``imageSize`` (2, 1) as rows then columns (height, width), as OpenCap's own code and
Pose2Sim's converter read them. The world is the calibration checkerboard's frame, which is
not z-up: give its vertical (``recon calib --up``, ``track import --up``) as for any other
calibration. Phone videos carry a rotation tag; the image size here must match the frames as
they are read, which the sequence checks refuse otherwise.

A pickle can run code when it is loaded, so these are read by an unpickler that builds only
dicts, lists, numbers and NumPy arrays, and refuses anything else by name.
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from .calib_units import _unit, check_calibration
from .camera import Camera, rotation_is_valid
from .easymocap import _orthonormalise
from .errors import InputError

FILE = "cameraIntrinsicsExtrinsics.pickle"
# what a calibration pickle may build: NumPy arrays and their dtypes, nothing else
_ALLOWED = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
            ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
            ("numpy", "ndarray"), ("numpy", "dtype")}


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"it would build {module}.{name}, which a calibration does not hold")


def opencap_files(folder: str | Path) -> list[Path]:
    """The camera pickles of an OpenCap session folder, of its ``Videos`` folder or of a folder
    of camera folders, in the camera folders' name order ([] when there are none)."""
    folder = Path(folder)
    for base in (folder / "Videos", folder):
        found = sorted(p for p in base.glob(f"*/{FILE}") if p.is_file())
        if found:
            return found
    return []


def _array(path: Path, d: dict, key: str, size: int) -> np.ndarray:
    if key not in d:
        raise InputError(path, f"missing {key!r} (an OpenCap camera holds intrinsicMat, distortion, rotation, "
                               "translation and imageSize)")
    try:
        a = np.asarray(d[key], float).ravel()
    except (TypeError, ValueError):
        raise InputError(path, f"{key} is not numbers") from None
    if a.size != size or not np.isfinite(a).all():
        raise InputError(path, f"{key} must be {size} finite numbers, got {a.size}")
    return a


def _read_one(path: Path, scale: float) -> Camera:
    try:
        with open(path, "rb") as f:
            d = _ArraysOnly(f).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError) as e:
        raise InputError(path, f"not an OpenCap calibration pickle ({e})") from None
    if not isinstance(d, dict):
        raise InputError(path, f"not an OpenCap calibration (it holds a {type(d).__name__}, not a dict)")
    K = _array(path, d, "intrinsicMat", 9).reshape(3, 3)
    dist = _array(path, d, "distortion", 5)
    R = _array(path, d, "rotation", 9).reshape(3, 3)
    t = _array(path, d, "translation", 3)
    h, w = _array(path, d, "imageSize", 2)
    if not rotation_is_valid(R, tol=1e-4):
        raise InputError(path, "rotation is not a rotation matrix")
    if h != int(h) or w != int(w) or h < 1 or w < 1:
        raise InputError(path, f"imageSize must be whole pixels (height, width), got {h:g} x {w:g}")
    try:
        return Camera(path.parent.name, K, _orthonormalise(R), t * scale, int(w), int(h), dist)
    except ValueError as e:
        raise InputError(path, str(e)) from None


def read_opencap(folder: str | Path, *, units: str = "mm") -> list[Camera]:
    """The cameras of an OpenCap session (``opencap_files``), each named by its folder; the
    translations in ``units`` (OpenCap's: mm)."""
    folder = Path(folder)
    files = opencap_files(folder)
    if not files:
        raise InputError(folder, f"holds no OpenCap calibration (<Cam>/{FILE} or Videos/<Cam>/{FILE})")
    scale = _unit(units)
    cams = [_read_one(p, scale) for p in files]
    check_calibration(cams, files[0].parent.parent, units)
    return cams
