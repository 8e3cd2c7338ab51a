"""Calibrations exported by marker-based systems whose video cameras film the subject: Qualisys
``.qca.txt`` and Vicon ``.xcp`` (both XML), read into ``Camera`` objects.

Conventions (as Pose2Sim's converters read these files, checked on Pose2Sim's Qualisys demo
calibration: every camera then looks at the capture volume with the image's "down" pointing
down the world's z):

* Qualisys: per ``cameras/camera`` (name ``serial``), ``fov_video`` gives the image window
  (``right - left + 1`` by ``bottom - top + 1`` pixels); ``intrinsic`` gives ``focalLengthU/V``
  and ``centerPointU/V`` in 1/64 pixel on the sensor (the centre then taken relative to the
  window's left/top), ``radialDistortion1..3`` and ``tangentalDistortion1..2`` (sic) as OpenCV's
  k1, k2, k3, p1, p2, taken as written (Pose2Sim divides them by 64 too; the same demo cameras
  calibrated by checkerboard give k1 -0.053, k2 0.151 against the file's -0.046, 0.140, so the
  written values are the coefficients), and ``skew``; ``transform`` gives the camera centre
  ``x, y, z`` in mm and ``r11..r33``, a rotation whose rows, after turning the camera half a turn
  about its x axis, are OpenCV's R.
* Vicon: per ``Camera`` (name ``DEVICEID``, image ``SENSOR_SIZE = "w h"``, ``PIXEL_ASPECT_RATIO``),
  the first ``KeyFrames/KeyFrame`` gives ``FOCAL_LENGTH`` (px), ``PRINCIPAL_POINT``,
  ``ORIENTATION`` (a quaternion ``x y z w``, the world-to-camera rotation) and ``POSITION`` (the
  centre, mm); ``VICON_RADIAL2 = "<model> cx cy k1 k2 [k3]"`` (or ``VICON_RADIAL = "k1 k2"``) is
  taken as OpenCV's radial k1, k2, k3. Vicon's radial model is centred on its own distortion
  centre, so with strong distortion this is an approximation; undistorted video is exact.

Cameras are kept in the file's order; marker-only cameras (Qualisys ``model`` without "video" where
another camera has it; Vicon ``TYPE`` without "video" where another has it) are left out.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .calib_units import _unit, check_calibration
from .camera import Camera, rotation_is_valid
from .easymocap import _orthonormalise
from .errors import InputError

_HALF_TURN_X = np.diag([1.0, -1.0, -1.0])


def _root(path: Path, tag: str) -> ET.Element:
    if not path.is_file():
        raise InputError(path, "calibration file is missing")
    try:
        root = ET.fromstring(path.read_bytes())
    except ET.ParseError as e:
        raise InputError(path, f"not valid XML ({e})") from None
    if root.tag != tag:
        raise InputError(path, f"is not a {'Qualisys' if tag == 'calibration' else 'Vicon'} calibration "
                               f"(its root element is <{root.tag}>, want <{tag}>)")
    return root


def _num(path: Path, el: ET.Element | None, key: str, where: str, default: float | None = None) -> float:
    v = None if el is None else el.get(key)
    if v is None:
        if default is not None:
            return default
        raise InputError(path, f"{where}: missing {key}")
    try:
        x = float(v)
    except ValueError:
        raise InputError(path, f"{where}: {key} is not a number ({v!r})") from None
    if not np.isfinite(x):
        raise InputError(path, f"{where}: {key} is not finite ({v!r})")
    return x


def _nums(path: Path, el: ET.Element, key: str, where: str, count: int | None = None) -> list[float]:
    v = el.get(key)
    if v is None:
        raise InputError(path, f"{where}: missing {key}")
    try:
        xs = [float(t) for t in v.split()]
    except ValueError:
        raise InputError(path, f"{where}: {key} must be numbers, got {v!r}") from None
    if (count is not None and len(xs) != count) or not xs or not np.all(np.isfinite(xs)):
        raise InputError(path, f"{where}: {key} must be {count or 'some'} finite numbers, got {v!r}")
    return xs


def _finish(path: Path, cams: list[Camera], units: str) -> list[Camera]:
    if not cams:
        raise InputError(path, "holds no camera")
    check_calibration(cams, path, units)
    return cams


def _camera(path: Path, where: str, name: str, K, R, centre, size, dist) -> Camera:
    if not rotation_is_valid(R, tol=1e-4):
        raise InputError(path, f"{where}: the rotation is not a rotation matrix")
    R = _orthonormalise(R)
    try:
        return Camera(name, K, R, -R @ np.asarray(centre, float), int(size[0]), int(size[1]), np.asarray(dist, float))
    except ValueError as e:
        raise InputError(path, f"{where}: {e}") from None


def _video_only(elements: list[ET.Element], key: str) -> list[ET.Element]:
    video = [e for e in elements if "video" in e.get(key, "").lower()]
    return video or elements


def read_qca(path: str | Path, *, units: str = "mm") -> list[Camera]:
    """The video cameras of a Qualisys ``.qca.txt`` (see the module docstring); positions in ``units``
    (QTM writes mm)."""
    path = Path(path)
    scale = _unit(units)
    root = _root(path, "calibration")
    cams = []
    for el in _video_only(root.findall("cameras/camera"), "model"):
        name = el.get("serial") or ""
        where = f"camera {name!r}"
        if not name:
            raise InputError(path, "a <camera> has no serial (its name)")
        fov, intr, tr = el.find("fov_video"), el.find("intrinsic"), el.find("transform")
        if fov is None or intr is None or tr is None:
            raise InputError(path, f"{where}: needs <fov_video>, <intrinsic> and <transform>")
        window = [_num(path, fov, k, where) for k in ("left", "top", "right", "bottom")]
        if any(v != int(v) for v in window):
            raise InputError(path, f"{where}: the fov_video window must be whole pixels, got {window}")
        left, top = window[0], window[1]
        size = (window[2] - left + 1, window[3] - top + 1)
        f = [_num(path, intr, k, where) / 64.0 for k in ("focalLengthU", "focalLengthV")]
        c = (_num(path, intr, "centerPointU", where) / 64.0 - left, _num(path, intr, "centerPointV", where) / 64.0 - top)
        K = np.array([[f[0], _num(path, intr, "skew", where, 0.0), c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]])
        k = [_num(path, intr, f"radialDistortion{i}", where, 0.0) for i in (1, 2, 3)]
        p = [_num(path, intr, f"tangentalDistortion{i}", where, 0.0) for i in (1, 2)]
        M = np.array([[_num(path, tr, f"r{i}{j}", where) for j in (1, 2, 3)] for i in (1, 2, 3)])
        centre = np.array([_num(path, tr, a, where) for a in "xyz"]) * scale
        cams.append(_camera(path, where, name, K, _HALF_TURN_X @ M, centre, size, [k[0], k[1], p[0], p[1], k[2]]))
    return _finish(path, cams, units)


def _quaternion_matrix(q: list[float]) -> np.ndarray:
    """The rotation of a unit quaternion ``(x, y, z, w)``."""
    q = np.asarray(q, float) / np.abs(q).max()          # scaled first: a norm of huge values would overflow
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_xcp(path: str | Path, *, units: str = "mm") -> list[Camera]:
    """The video cameras of a Vicon ``.xcp`` (see the module docstring); positions in ``units``
    (Nexus writes mm)."""
    path = Path(path)
    scale = _unit(units)
    root = _root(path, "Cameras")
    cams = []
    for el in _video_only(root.findall("Camera"), "TYPE"):
        name = el.get("DEVICEID") or el.get("USERID") or ""
        where = f"camera {name!r}"
        if not name:
            raise InputError(path, "a <Camera> has no DEVICEID (its name)")
        key = el.find("KeyFrames/KeyFrame")
        if key is None:
            raise InputError(path, f"{where}: has no <KeyFrames><KeyFrame>")
        size = _nums(path, el, "SENSOR_SIZE", where, 2)
        if any(v != int(v) for v in size):
            raise InputError(path, f"{where}: SENSOR_SIZE must be whole pixels, got {el.get('SENSOR_SIZE')!r}")
        fu = _nums(path, key, "FOCAL_LENGTH", where, 1)[0]
        aspect = _num(path, el, "PIXEL_ASPECT_RATIO", where, 1.0)
        if aspect <= 0:
            raise InputError(path, f"{where}: PIXEL_ASPECT_RATIO must be > 0, got {aspect}")
        cu, cv = _nums(path, key, "PRINCIPAL_POINT", where, 2)
        K = np.array([[fu, 0.0, cu], [0.0, fu / aspect, cv], [0.0, 0.0, 1.0]])
        if key.get("VICON_RADIAL2") is not None:
            fields = key.get("VICON_RADIAL2").split()
            try:
                k = [float(v) for v in fields[3:6]]
            except ValueError:
                raise InputError(path, f"{where}: VICON_RADIAL2 must be '<model> cx cy k1 k2 [k3]', got "
                                       f"{key.get('VICON_RADIAL2')!r}") from None
        elif key.get("VICON_RADIAL") is not None:
            k = _nums(path, key, "VICON_RADIAL", where)[:3]
        else:
            k = []
        k = (k + [0.0, 0.0, 0.0])[:3]
        q = _nums(path, key, "ORIENTATION", where, 4)
        if not np.abs(q).max() > 0:
            raise InputError(path, f"{where}: ORIENTATION is not a quaternion")
        centre = np.array(_nums(path, key, "POSITION", where, 3)) * scale
        cams.append(_camera(path, where, name, K, _quaternion_matrix(q), centre, size, [k[0], k[1], 0.0, 0.0, k[2]]))
    return _finish(path, cams, units)
