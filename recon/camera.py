"""Pinhole cameras with OpenCV's radial/tangential distortion, in millimetres.

A world point X (mm) goes to the camera frame by ``Xc = R @ X + t`` (OpenCV
convention: x right, y down, z forward), then to pixels by the intrinsics ``K``
after distortion ``dist = (k1, k2, p1, p2[, k3])``. Pixel (0, 0) is the centre of
the top-left pixel, as in OpenCV.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from .arrays import checked


@dataclass(frozen=True)
class Camera:
    """One calibrated camera: intrinsics ``K`` (3, 3) in pixels, world -> camera rotation ``R``
    (3, 3), translation ``t`` (3,) mm, image size in pixels, OpenCV distortion ``dist`` (5,)
    (k1 k2 p1 p2 k3). Frozen; the arrays are read-only; checked on construction."""
    name: str
    K: np.ndarray                    # (3, 3)
    R: np.ndarray                    # (3, 3) world -> camera rotation
    t: np.ndarray                    # (3,) mm
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))  # (5,) k1 k2 p1 p2 k3

    def __post_init__(self):
        checked = _checked_calibration(self.name, self.K, self.R, self.t, self.dist, self.width, self.height)
        for k, v in checked.items():
            object.__setattr__(self, k, v)

    # -- derived -------------------------------------------------------------------
    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in world mm."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R t] (ignores distortion)."""
        return self.K @ np.c_[self.R, self.t]

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view in degrees."""
        return (float(np.degrees(2 * np.arctan(self.width / (2 * self.K[0, 0])))),
                float(np.degrees(2 * np.arctan(self.height / (2 * self.K[1, 1])))))

    def scaled(self, factor: float) -> "Camera":
        """The same camera for an image resized by ``factor`` (an image-pyramid level)."""
        K = self.K.copy()
        K[:2] *= factor
        # pixel centres: x' + 0.5 = (x + 0.5) * factor
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return replace(self, K=K, width=int(round(self.width * factor)), height=int(round(self.height * factor)))

    # -- projection ----------------------------------------------------------------
    def to_camera(self, points) -> np.ndarray:
        """World points (..., 3) mm -> camera-frame points (..., 3) mm."""
        return _points(points) @ self.R.T + self.t

    def project(self, points, *, return_depth: bool = False):
        """World points (..., 3) mm -> pixels (..., 2) [and depth (...,) mm along the optical axis].

        Points behind the camera get NaN pixels.
        """
        Xc = self.to_camera(points)
        uv = camera_pixels(self, Xc)
        return (uv, Xc[..., 2]) if return_depth else uv

    def undistort_pixels(self, uv) -> np.ndarray:
        """Pixels (..., 2) -> normalised, undistorted image coordinates (..., 2) (OpenCV's solver)."""
        return undistort(self.K, self.dist, uv)

    def backproject(self, uv) -> tuple[np.ndarray, np.ndarray]:
        """Rays through pixels (..., 2): origins (..., 3) mm (the centre) and unit directions (..., 3) in world."""
        xy = self.undistort_pixels(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R  # R^T d
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.broadcast_to(self.centre, d.shape).copy(), d

    def in_image(self, uv) -> np.ndarray:
        """(...) bool: pixel coordinates that fall inside the image."""
        uv = np.asarray(uv)
        return (uv[..., 0] >= -0.5) & (uv[..., 0] < self.width - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < self.height - 0.5)


def _checked_calibration(name, K, R, t, dist, width, height) -> dict:
    """A camera's fields as read-only float64 arrays of the right shapes (``dist`` padded to 5),
    or ValueError naming the camera and what is wrong."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    d = np.zeros(5)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    if dist.size in (1, 2, 3):
        raise ValueError(f"camera {name}: {dist.size} distortion coefficients; give 4 or 5 "
                         "(OpenCV's order k1 k2 p1 p2 [k3]), or none")
    if dist.size > 5:
        if np.any(dist[5:] != 0):
            raise ValueError(f"camera {name}: only 4 or 5 distortion coefficients are supported")
        dist = dist[:5]
    if not np.all(np.isfinite(dist)):
        raise ValueError(f"camera {name}: non-finite distortion coefficients")
    d[: dist.size] = dist
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError(f"camera {name}: non-finite calibration values")
    if not rotation_is_valid(R):
        raise ValueError(f"camera {name}: R is not a rotation matrix (R R^T != I or det != +1)")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or np.any(K[1:, 0] != 0) or K[2, 1] != 0:
        raise ValueError(f"camera {name}: K must be upper-triangular with positive focal lengths and K[2,2] = 1")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"camera {name}: image size must be positive, got {width}x{height}")
    for v in (K, R, t, d):
        v.setflags(write=False)
    return {"K": K, "R": R, "t": t, "dist": d, "width": int(width), "height": int(height)}


def camera_pixels(camera: Camera, camera_points) -> np.ndarray:
    """Camera-frame points (..., 3) mm (``Camera.to_camera``) -> pixels (..., 2) of ``camera``
    (its distortion and intrinsics); NaN behind the camera."""
    Xc = np.asarray(camera_points, dtype=np.float64)
    z = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = distort(camera.dist, Xc[..., 0] / z, Xc[..., 1] / z)
    K = camera.K
    uv = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)
    uv[z <= 0] = np.nan
    return uv


def distort(dist, x, y):
    """OpenCV's radial-tangential distortion of normalised image coordinates ``x``, ``y`` (any
    equal shapes) by ``dist`` (5,) = k1 k2 p1 p2 k3; unchanged when every coefficient is 0."""
    if not np.any(dist != 0):
        return x, y
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort(K, dist, uv) -> np.ndarray:
    """Pixels (..., 2) -> normalised, undistorted image coordinates (..., 2) for intrinsics ``K``
    (3, 3) and distortion ``dist`` (5,) (OpenCV's iterative solver)."""
    import cv2

    uv = checked("pixels", uv, (..., 2), dtype=np.float64)
    flat = uv.reshape(-1, 1, 2)
    if np.any(dist != 0):
        xy = cv2.undistortPoints(flat, K, dist, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    else:
        h = np.c_[flat[:, 0], np.ones(len(flat))] @ np.linalg.inv(K).T
        xy = (h[:, :2] / h[:, 2:])[:, None]
    return xy.reshape(uv.shape)


def project_all(cameras: Sequence[Camera], points) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(..., N, 3)`` mm seen by every camera: pixels ``(..., C, N, 2)`` and depths
    ``(..., C, N)`` mm, as ``Camera.project`` gives them (NaN pixels behind a camera), in one
    parallel numba kernel (the tracker's many particles x views; ``Camera.project`` is its reference)."""
    X = np.ascontiguousarray(_points(points))
    cams = list(cameras)
    lead, n = X.shape[:-2], X.shape[-2]
    P = np.array([np.c_[c.R, c.t] for c in cams])                       # (C, 3, 4)
    K = np.array([[c.K[0, 0], c.K[0, 1], c.K[0, 2], c.K[1, 1], c.K[1, 2]] for c in cams])
    D = np.array([c.dist for c in cams], float)
    flat = X.reshape(-1, n, 3)
    uv = np.empty((len(flat), len(cams), n, 2))
    z = np.empty((len(flat), len(cams), n))
    _project_kernel()(flat, P, K, D, uv, z)
    return uv.reshape(lead + uv.shape[1:]), z.reshape(lead + z.shape[1:])


@functools.cache
def _project_kernel():
    """Compile the projection kernel on first use."""
    import numba as nb

    @nb.njit(parallel=True, cache=True)
    def project_batch(X, P, K, D, uv, z):
        for b in nb.prange(X.shape[0]):
            for c in range(P.shape[0]):
                k1, k2, p1, p2, k3 = D[c, 0], D[c, 1], D[c, 2], D[c, 3], D[c, 4]
                distort = k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0
                for i in range(X.shape[1]):
                    x0, x1, x2 = X[b, i, 0], X[b, i, 1], X[b, i, 2]
                    xc = P[c, 0, 0] * x0 + P[c, 0, 1] * x1 + P[c, 0, 2] * x2 + P[c, 0, 3]
                    yc = P[c, 1, 0] * x0 + P[c, 1, 1] * x1 + P[c, 1, 2] * x2 + P[c, 1, 3]
                    zc = P[c, 2, 0] * x0 + P[c, 2, 1] * x1 + P[c, 2, 2] * x2 + P[c, 2, 3]
                    z[b, c, i] = zc
                    if zc <= 0.0:
                        uv[b, c, i, 0] = np.nan
                        uv[b, c, i, 1] = np.nan
                        continue
                    x, y = xc / zc, yc / zc
                    if distort:
                        r2 = x * x + y * y
                        radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
                        x, y = (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)
                    uv[b, c, i, 0] = K[c, 0] * x + K[c, 1] * y + K[c, 2]
                    uv[b, c, i, 1] = K[c, 3] * y + K[c, 4]

    return project_batch


def _points(points) -> np.ndarray:
    return checked("points", points, (..., 3), dtype=np.float64)


def rotation_is_valid(R, *, tol: float = 1e-6) -> bool:
    """Whether ``R`` is a (3, 3) rotation: orthonormal and det +1, within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    return R.shape == (3, 3) and np.allclose(R @ R.T, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol


def look_at(name: str, centre, target, *, width: int, height: int, fov_deg: float,
            up=(0.0, 0.0, 1.0)) -> Camera:
    """A distortion-free camera at ``centre`` (mm) looking at ``target``; ``fov_deg`` horizontal."""
    c = np.asarray(centre, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    f = width / (2 * np.tan(np.radians(fov_deg) / 2))
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    return Camera(name, K, R, -R @ c, width, height)


def ring(n: int = 4, *, radius: float = 4000.0, height: float = 2000.0, target=(0.0, 0.0, 800.0),
         width: int = 656, height_px: int = 490, fov_deg: float = 50.0, phase_deg: float = 45.0) -> list[Camera]:
    """``n`` cameras evenly on a circle of ``radius`` mm at ``height`` mm, all looking at ``target``."""
    if n < 1:
        raise ValueError("need at least one camera")
    cams = []
    for i in range(n):
        a = np.radians(phase_deg + 360.0 * i / n)
        cams.append(look_at(f"cam{i + 1}", (radius * np.cos(a), radius * np.sin(a), height), target,
                            width=width, height=height_px, fov_deg=fov_deg))
    return cams


def view_centre(cameras: Sequence[Camera]) -> np.ndarray:
    """The point nearest (least squares) to all the cameras' optical axes."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cameras:
        d = c.R[2]  # optical axis in world
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.centre
    return np.linalg.lstsq(A, b, rcond=None)[0]


def project_meshes(cameras: Sequence[Camera] | Camera, vertices: np.ndarray):
    """(uv (B, V, 2) px, z (B, V) mm, H, W): vertices (B, V, 3) or (V, 3) world mm projected by one
    camera per batch item (or one for all), all of one image size; ValueError otherwise."""
    V = np.asarray(vertices, dtype=np.float64)
    if V.ndim == 2:
        V = V[None]
    checked("vertices", V, ("B", "V", 3))
    cams = [cameras] * len(V) if isinstance(cameras, Camera) else list(cameras)
    if len(cams) != len(V):
        raise ValueError(f"{len(cams)} cameras for {len(V)} vertex sets")
    H, W = cams[0].height, cams[0].width
    if any((c.height, c.width) != (H, W) for c in cams):
        raise ValueError("all cameras must share an image size")
    uv = np.empty(V.shape[:2] + (2,))
    z = np.empty(V.shape[:2])
    for b, c in enumerate(cams):
        uv[b], z[b] = c.project(V[b], return_depth=True)
    return uv, z, H, W
