"""Pinhole cameras with OpenCV's radial/tangential distortion, in millimetres.

A world point X (mm) goes to the camera frame by ``Xc = R @ X + t`` (OpenCV
convention: x right, y down, z forward), then to pixels by the intrinsics ``K``
after distortion ``dist = (k1, k2, p1, p2[, k3])``. Pixel (0, 0) is the centre of
the top-left pixel, as in OpenCV.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Camera:
    name: str
    K: np.ndarray                    # (3, 3)
    R: np.ndarray                    # (3, 3) world -> camera rotation
    t: np.ndarray                    # (3,) mm
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))  # (5,) k1 k2 p1 p2 k3

    def __post_init__(self):
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        d = np.zeros(5)
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size in (1, 2, 3):
            raise ValueError(f"camera {self.name}: {dist.size} distortion coefficients; give 4 or 5 "
                             "(OpenCV's order k1 k2 p1 p2 [k3]), or none")
        if dist.size > 5:
            if np.any(dist[5:] != 0):
                raise ValueError(f"camera {self.name}: only 4 or 5 distortion coefficients are supported")
            dist = dist[:5]
        if not np.all(np.isfinite(dist)):
            raise ValueError(f"camera {self.name}: non-finite distortion coefficients")
        d[: dist.size] = dist
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError(f"camera {self.name}: non-finite calibration values")
        if not rotation_is_valid(R):
            raise ValueError(f"camera {self.name}: R is not a rotation matrix (R R^T != I or det != +1)")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or np.any(K[1:, 0] != 0) or K[2, 1] != 0:
            raise ValueError(f"camera {self.name}: K must be upper-triangular with positive focal lengths and K[2,2] = 1")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera {self.name}: image size must be positive, got {self.width}x{self.height}")
        for k, v in (("K", K), ("R", R), ("t", t), ("dist", d)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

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
        X = _points(points)
        return X @ self.R.T + self.t

    def project(self, points, *, return_depth: bool = False):
        """World points (..., 3) mm -> pixels (..., 2) [and depth (...,) mm along the optical axis].

        Points behind the camera get NaN pixels.
        """
        Xc = self.to_camera(points)
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = Xc[..., 0] / z
            y = Xc[..., 1] / z
        x, y = self._distort(x, y)
        u = self.K[0, 0] * x + self.K[0, 1] * y + self.K[0, 2]
        v = self.K[1, 1] * y + self.K[1, 2]
        uv = np.stack([u, v], axis=-1)
        uv[z <= 0] = np.nan
        return (uv, z) if return_depth else uv

    def _distort(self, x, y):
        if not self.has_distortion:
            return x, y
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def undistort_pixels(self, uv) -> np.ndarray:
        """Pixels (..., 2) -> normalised, undistorted image coordinates (..., 2) (OpenCV's solver)."""
        import cv2

        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape[-1] != 2:
            raise ValueError(f"pixels must be (..., 2), got {uv.shape}")
        flat = uv.reshape(-1, 1, 2)
        if self.has_distortion:
            xy = cv2.undistortPoints(flat, self.K, self.dist,
                                     criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
        else:
            Kinv = np.linalg.inv(self.K)
            h = np.c_[flat[:, 0], np.ones(len(flat))] @ Kinv.T
            xy = (h[:, :2] / h[:, 2:])[:, None]
        return xy.reshape(uv.shape)

    def backproject(self, uv) -> tuple[np.ndarray, np.ndarray]:
        """Rays through pixels (..., 2): origins (..., 3) mm (the centre) and unit directions (..., 3) in world."""
        xy = self.undistort_pixels(uv)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        d = d_cam @ self.R  # R^T d
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.broadcast_to(self.centre, d.shape).copy(), d

    def in_image(self, uv) -> np.ndarray:
        """(...) bool: pixel coordinates that fall inside the image."""
        uv = np.asarray(uv)
        return (uv[..., 0] >= -0.5) & (uv[..., 0] < self.width - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < self.height - 0.5)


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


def _project_kernel():
    """Compile the projection kernel on first use."""
    global _project_batch
    if _project_batch is not None:
        return _project_batch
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

    _project_batch = project_batch
    return project_batch


_project_batch = None


def _points(points) -> np.ndarray:
    X = np.asarray(points, dtype=np.float64)
    if X.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3), got {X.shape}")
    return X


def rotation_is_valid(R, *, tol: float = 1e-6) -> bool:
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
