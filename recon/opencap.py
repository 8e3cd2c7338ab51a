"""OpenCap's camera calibrations: one ``cameraIntrinsicsExtrinsics.pickle`` per camera folder.

An OpenCap session keeps, per camera, ``Videos/<Cam>/cameraIntrinsicsExtrinsics.pickle``: a
dict of NumPy arrays with ``intrinsicMat`` (3, 3), ``distortion`` (1, 5) (OpenCV's k1, k2, p1,
p2, k3), ``rotation`` (3, 3) and ``translation`` (3, 1) (world to camera, the translation in
mm) and ``imageSize`` (2, 1) as rows then columns (height, width), as OpenCap's own code and
Pose2Sim's converter read them. The world is the calibration checkerboard's frame, which is
not z-up: give its vertical (``recon calib --up``, ``track import --up``) as for any other
calibration. Phone videos carry a rotation tag; the image size here must match the frames as
they are read, which the sequence checks refuse otherwise.

A pickle can run code when it is loaded, so these are read by an unpickler that calls nothing of
NumPy's: the names an array pickle uses (``_reconstruct``, ``dtype``, ``scalar``, ``_frombuffer``
for protocol 5 and ``_codecs.encode`` for protocols 0-2) are answered by stand-ins that only record their data, and
each array is then built afresh from its bytes, once its dtype (plain numbers only) and length
are checked; any other name is refused, and the file not run.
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
class _Dtype:
    """A stand-in for ``numpy.dtype``: records the type's name and, from its state, the byte
    order; only plain numbers (bool, int, uint, float; no fields, no sub-arrays) become a dtype."""
    def __init__(self, name, align=False, copy=False):
        self.name, self.order = name, "="

    def __setstate__(self, state):
        if not (isinstance(state, tuple) and len(state) >= 5 and state[2] is None and state[3] is None
                and state[4] is None and state[1] in ("<", ">", "|", "=")):
            raise pickle.UnpicklingError("a dtype with fields or sub-arrays, which a calibration does not hold")
        self.order = state[1]

    def real(self) -> np.dtype:
        if not isinstance(self.name, str):
            raise pickle.UnpicklingError("a dtype without a name")
        dt = np.dtype(self.name).newbyteorder(self.order if self.order in "<>" else "=")
        if dt.kind not in "biuf" or dt.fields is not None or dt.subdtype is not None:
            raise pickle.UnpicklingError(f"arrays of {dt}, which a calibration does not hold")
        return dt


class _Array:
    """A stand-in for an array under construction: its state (shape, dtype, order, raw bytes) is
    recorded, and ``real`` builds a fresh array from the bytes once their length is checked."""
    def __init__(self, *args):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def real(self) -> np.ndarray:
        st = self.state
        if not (isinstance(st, tuple) and len(st) == 5 and isinstance(st[2], _Dtype) and isinstance(st[4], bytes)
                and isinstance(st[1], tuple) and all(isinstance(n, int) and 0 <= n <= 1_000_000 for n in st[1])):
            raise pickle.UnpicklingError("an array whose state is not shape, dtype, order and bytes")
        dt = st[2].real()
        n = int(np.prod(st[1], dtype=np.int64))
        if len(st[4]) != n * dt.itemsize:
            raise pickle.UnpicklingError(f"an array of {n} values with {len(st[4])} bytes")
        return np.frombuffer(st[4], dt).reshape(st[1], order="F" if st[3] else "C").astype(dt.newbyteorder("="))


def _ndarray_class(*args):
    raise pickle.UnpicklingError("numpy.ndarray called directly, which a calibration does not do")


def _scalar(dtype, raw):
    if not (isinstance(dtype, _Dtype) and isinstance(raw, bytes)):
        raise pickle.UnpicklingError("a scalar that is not a dtype and bytes")
    dt = dtype.real()
    if len(raw) != dt.itemsize:
        raise pickle.UnpicklingError("a scalar of the wrong size")
    return np.frombuffer(raw, dt)[0].item()


def _frombuffer(raw, dtype, shape, order):
    """Protocol 5's array: the bytes, dtype, shape and order, built afresh once checked."""
    a = _Array()
    a.state = (1, tuple(shape) if isinstance(shape, (tuple, list)) else shape, dtype, order == "F",
               bytes(raw) if isinstance(raw, (bytes, bytearray)) else raw)
    return a


def _latin1(text, encoding="latin1"):
    if not (isinstance(text, str) and encoding == "latin1"):
        raise pickle.UnpicklingError("an encoding other than latin1")
    return text.encode("latin1")


# the names a calibration pickle may use, each answered by a stand-in that only records data
_STAND_INS = {("numpy", "dtype"): _Dtype, ("numpy", "ndarray"): _ndarray_class, ("_codecs", "encode"): _latin1}
for _m in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _STAND_INS[(_m, "_reconstruct")] = _Array
    _STAND_INS[(_m, "scalar")] = _scalar
for _m in ("numpy.core.numeric", "numpy._core.numeric"):
    _STAND_INS[(_m, "_frombuffer")] = _frombuffer


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _STAND_INS:
            return _STAND_INS[(module, name)]
        raise pickle.UnpicklingError(f"it would build {module}.{name}, which a calibration does not hold")


def _real(x):
    """The loaded structure with every array stand-in built (dicts, lists, tuples walked)."""
    if isinstance(x, _Array):
        return x.real()
    if isinstance(x, dict):
        return {k: _real(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_real(v) for v in x)
    if isinstance(x, _Dtype):
        raise pickle.UnpicklingError("a bare dtype where a value belongs")
    return x


def opencap_files(folder: str | Path) -> list[Path]:
    """The camera pickles of an OpenCap session folder, of its ``Videos`` folder or of a folder
    of camera folders, in the camera folders' name order ([] when there are none)."""
    folder = Path(folder)
    if (folder / FILE).is_file():                  # one camera's folder: its session's cameras
        folder = folder.parent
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
            d = _real(_ArraysOnly(f).load())
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError,
            KeyError, MemoryError, OverflowError, RecursionError) as e:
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
