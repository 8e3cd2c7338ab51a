"""A CPU z-buffer triangle rasteriser (numba), batched, with a plain NumPy reference.

``rasterize(cameras, vertices, faces, colors)`` draws posed meshes into images:
for each batch item ``b`` (a pose, a particle, a camera...), the vertices ``(B, V, 3)``
world mm are projected by camera ``b`` and the triangles filled with a z-buffer.
Outputs (``Raster``):

=========  ==============  ==============================================
``depth``  (B, H, W) f4    camera-frame depth of the nearest surface, mm (inf: empty)
``face``   (B, H, W) i4    index of the nearest triangle (-1: empty)
``image``  (B, H, W, 3) f4 perspective-correct interpolated vertex colour (0: empty)
=========  ==============  ==============================================

A pixel is covered when its centre (integer coordinates, OpenCV's convention) lies in
the projected triangle. Distortion is applied to the vertices (straight edges between
them), which is exact enough for triangles a few pixels across.
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import numba as nb
import numpy as np

from .arrays import checked
from .camera import Camera, project_meshes


class Raster(NamedTuple):
    """Rasterised meshes, B of them: ``depth`` (B, H, W) camera depth in mm (inf: empty), ``face`` (B, H, W) index
    of the visible face (-1: none) and ``image`` (B, H, W, 3) colours."""
    depth: np.ndarray
    face: np.ndarray
    image: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(B, H, W) bool: the pixels a face covers."""
        return self.face >= 0


# The triangle set-up and the pixel test that both kernels below share (inlined into each).
@nb.njit(cache=True, inline="always")
def _triangle(uv, z, b, i0, i1, i2, cull, H, W):
    """Triangle (i0, i1, i2) of batch item ``b``: whether it is drawn (in front of the camera, not
    degenerate, not culled, inside the image), its pixel bounding box, 1 / signed area, the
    vertices' 1 / depth and their pixel positions."""
    z0, z1, z2 = z[b, i0], z[b, i1], z[b, i2]
    x0, y0 = uv[b, i0, 0], uv[b, i0, 1]
    x1, y1 = uv[b, i1, 0], uv[b, i1, 1]
    x2, y2 = uv[b, i2, 0], uv[b, i2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    # a non-finite vertex gives a non-finite area and is skipped; the box is clamped to the image
    # in floating point before it becomes integers (no overflow for far-away vertices)
    if z0 <= 1e-6 or z1 <= 1e-6 or z2 <= 1e-6 or not abs(area) >= 1e-12 or area * cull > 0.0:
        return False, 0, -1, 0, -1, 0.0, 0.0, 0.0, 0.0, x0, y0, x1, y1, x2, y2
    fx0 = max(np.ceil(min(x0, min(x1, x2))), 0.0)
    fx1 = min(np.floor(max(x0, max(x1, x2))), W - 1.0)
    fy0 = max(np.ceil(min(y0, min(y1, y2))), 0.0)
    fy1 = min(np.floor(max(y0, max(y1, y2))), H - 1.0)
    if not (fx0 <= fx1 and fy0 <= fy1):
        return False, 0, -1, 0, -1, 0.0, 0.0, 0.0, 0.0, x0, y0, x1, y1, x2, y2
    return True, int(fx0), int(fx1), int(fy0), int(fy1), 1.0 / area, 1.0 / z0, 1.0 / z1, 1.0 / z2, \
        x0, y0, x1, y1, x2, y2


@nb.njit(cache=True, inline="always")
def _weights(px, py, x0, y0, x1, y1, x2, y2, inv):
    """Barycentric weights of pixel centre (px, py) in the triangle (all >= 0: covered)."""
    w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) * inv
    w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) * inv
    return w0, w1, 1.0 - w0 - w1


@nb.njit(cache=True, inline="always")
def _covers(w0, w1, w2):
    """Whether barycentric weights put the pixel centre in the triangle (no weight below 0: an edge
    counts, and so do NaN weights, as every kernel has always drawn them); the one test every
    kernel's pixel loop uses, so that a counting pass and its filling pass cannot disagree."""
    return not (w0 < 0.0 or w1 < 0.0 or w2 < 0.0)


@nb.njit(cache=True, inline="always")
def _bilinear(tex, u, v):
    """Bilinear sample (r, g, b) of ``tex`` (Ht, Wt, 3) at texture coordinates (u, v) in [0, 1] (v down)."""
    Ht, Wt = tex.shape[0], tex.shape[1]
    x = min(max(u * Wt - 0.5, 0.0), Wt - 1.0)
    y = min(max(v * Ht - 0.5, 0.0), Ht - 1.0)
    xa, ya = int(x), int(y)
    xb, yb = min(xa + 1, Wt - 1), min(ya + 1, Ht - 1)
    fx, fy = x - xa, y - ya
    w00, w01, w10, w11 = (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy
    return (w00 * tex[ya, xa, 0] + w01 * tex[ya, xb, 0] + w10 * tex[yb, xa, 0] + w11 * tex[yb, xb, 0],
            w00 * tex[ya, xa, 1] + w01 * tex[ya, xb, 1] + w10 * tex[yb, xa, 1] + w11 * tex[yb, xb, 1],
            w00 * tex[ya, xa, 2] + w01 * tex[ya, xb, 2] + w10 * tex[yb, xa, 2] + w11 * tex[yb, xb, 2])


@nb.njit(cache=True, inline="always")
def _shade(a0, a1, a2, f, i0, i1, i2, colors, corner_uv, tex, textured):
    """The colour at perspective-correct weights (a0, a1, a2) of face ``f``: its vertex colours
    blended, or its texture sampled at its corners' UVs blended."""
    if textured:
        u = a0 * corner_uv[f, 0, 0] + a1 * corner_uv[f, 1, 0] + a2 * corner_uv[f, 2, 0]
        v = a0 * corner_uv[f, 0, 1] + a1 * corner_uv[f, 1, 1] + a2 * corner_uv[f, 2, 1]
        return _bilinear(tex, u, v)
    return (a0 * colors[i0, 0] + a1 * colors[i1, 0] + a2 * colors[i2, 0],
            a0 * colors[i0, 1] + a1 * colors[i1, 1] + a2 * colors[i2, 1],
            a0 * colors[i0, 2] + a1 * colors[i1, 2] + a2 * colors[i2, 2])


def _texture_args(texture, n_faces: int):
    """(corner_uv (F, 3, 2) f4, image (Ht, Wt, 3) f4, textured) for the kernels; ``texture`` is
    None or (corner_uv, image)."""
    if texture is None:
        return np.zeros((1, 3, 2), np.float32), np.zeros((1, 1, 3), np.float32), False
    corner_uv, image = texture
    corner_uv = np.ascontiguousarray(corner_uv, dtype=np.float32)
    image = np.ascontiguousarray(image, dtype=np.float32)
    if corner_uv.shape != (n_faces, 3, 2):
        raise ValueError(f"corner UVs must be ({n_faces}, 3, 2), got {corner_uv.shape}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"texture image must be (H, W, 3), got {image.shape}")
    return corner_uv, image, True


@functools.cache
def _kernel():
    """Compile the numba kernel on first use (importing recon compiles nothing)."""
    @nb.njit(parallel=True, cache=True, fastmath=False)
    def raster_batch(uv, z, faces, colors, corner_uv, tex, textured, depth, face_id, image, offset, cull):
        B = uv.shape[0]
        H, W = depth.shape[1], depth.shape[2]
        F = faces.shape[0]
        for b in nb.prange(B):
            for f in range(F):
                i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
                ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                    _triangle(uv, z, b, i0, i1, i2, cull, H, W)
                if not ok:
                    continue
                for py in range(ymin, ymax + 1):
                    for px in range(xmin, xmax + 1):
                        w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                        if not _covers(w0, w1, w2):
                            continue
                        izp = w0 * iz0 + w1 * iz1 + w2 * iz2
                        d = 1.0 / izp
                        if d < depth[b, py, px]:
                            depth[b, py, px] = d
                            face_id[b, py, px] = f
                            r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors, corner_uv,
                                              tex, textured)
                            image[b, py, px, 0] = r + offset
                            image[b, py, px, 1] = g + offset
                            image[b, py, px, 2] = bl + offset

    return raster_batch


def rasterize_projected(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
                        height: int, width: int, *, background: np.ndarray | None = None,
                        cull_back_faces: bool = False, texture=None) -> Raster:
    """Rasterise already-projected vertices: uv (B, V, 2) pixels, z (B, V) mm depth.

    ``background`` (B, H, W, 3), float32 or uint8, initialises the image (then of that dtype, the
    mesh drawn over it, uint8 rounded); without it the image is float32 zeros where empty.
    ``cull_back_faces`` skips triangles facing away from the camera: the same picture for a
    closed, consistently oriented (outward, counter-clockwise) mesh, in about half the time.
    ``texture`` = (corner UVs (F, 3, 2), image (Ht, Wt, 3)) samples the image (bilinear, at the
    perspective-correct blend of the corners' UVs; see ``recon.template.Texture``) instead of
    blending vertex colours."""
    uv, z, faces, col = checked_mesh(uv, z, faces, np.zeros((np.shape(uv)[1], 3)) if colors is None else colors)
    B = uv.shape[0]
    depth = np.full((B, height, width), np.inf, np.float32)
    face = np.full((B, height, width), -1, np.int32)
    if background is None:
        image = np.zeros((B, height, width, 3), np.float32)
    else:
        if background.shape != (B, height, width, 3) or background.dtype not in (np.uint8, np.float32):
            raise ValueError(f"background must be ({B}, {height}, {width}, 3) uint8 or float32")
        image = np.ascontiguousarray(background).copy()
    # with y down, an outward counter-clockwise triangle facing the camera has negative area
    cuv, tex, textured = _texture_args(texture, len(faces))
    _kernel()(uv, z, faces, col, cuv, tex, textured, depth, face, image, 0.5 if image.dtype == np.uint8 else 0.0,
              1.0 if cull_back_faces else 0.0)
    return Raster(depth, face, image)


def checked_mesh(uv, z, faces, colors=None):
    """The projected mesh as the kernels take it: ``uv (B, V, 2)``, ``z (B, V)`` float64, faces (F, 3)
    int32 indexing the vertices, colours (V, 3) float32 (None stays None); ValueError naming what is wrong."""
    dims: dict = {}
    uv = checked("uv", uv, ("B", "V", 2), dtype=np.float64, contiguous=True, sizes=dims)
    z = checked("z", z, ("B", "V"), dtype=np.float64, contiguous=True, sizes=dims)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= uv.shape[1]:
        raise ValueError("faces must be (F, 3) indices into the vertices")
    return uv, z, faces, None if colors is None else checked("colors", colors, ("V", 3), dtype=np.float32,
                                                             contiguous=True, sizes=dims)


def rasterize(cameras: Sequence[Camera] | Camera, vertices: np.ndarray, faces: np.ndarray,
              colors: np.ndarray | None = None, *, texture=None) -> Raster:
    """Rasterise meshes: vertices (B, V, 3) or (V, 3) world mm, one camera per batch item
    (or one camera for all). All cameras must share an image size. ``texture``: see
    ``rasterize_projected``."""
    uv, z, H, W = project_meshes(cameras, vertices)
    return rasterize_projected(uv, z, faces, colors, H, W, texture=texture)


def rasterize_reference(camera: Camera, vertices: np.ndarray, faces: np.ndarray,
                        colors: np.ndarray | None = None, *, texture=None) -> Raster:
    """The same as :func:`rasterize` for one mesh, in plain NumPy (slow; for tests)."""
    uv, z = camera.project(np.asarray(vertices, dtype=np.float64), return_depth=True)
    H, W = camera.height, camera.width
    depth = np.full((H, W), np.inf)
    face = np.full((H, W), -1, np.int64)
    image = np.zeros((H, W, 3))
    col = np.zeros((len(uv), 3)) if colors is None else np.asarray(colors, dtype=np.float64)
    for f, (i0, i1, i2) in enumerate(np.asarray(faces)):
        if min(z[i0], z[i1], z[i2]) <= 1e-6:
            continue
        p = uv[[i0, i1, i2]]
        xs = np.arange(max(int(np.ceil(p[:, 0].min())), 0), min(int(np.floor(p[:, 0].max())), W - 1) + 1)
        ys = np.arange(max(int(np.ceil(p[:, 1].min())), 0), min(int(np.floor(p[:, 1].max())), H - 1) + 1)
        if len(xs) == 0 or len(ys) == 0:
            continue
        X, Y = np.meshgrid(xs, ys)
        T = np.array([[p[0, 0] - p[2, 0], p[1, 0] - p[2, 0]], [p[0, 1] - p[2, 1], p[1, 1] - p[2, 1]]])
        if abs(np.linalg.det(T)) < 1e-12:
            continue
        l01 = np.linalg.solve(T, np.stack([X.ravel() - p[2, 0], Y.ravel() - p[2, 1]]))
        w = np.vstack([l01, 1 - l01.sum(0)])  # barycentrics of vertices 0, 1, 2
        inside = np.all(w >= 0, axis=0)
        iz = w[0] / z[i0] + w[1] / z[i1] + w[2] / z[i2]
        d = 1.0 / iz
        for k in np.flatnonzero(inside):
            y, x = Y.ravel()[k], X.ravel()[k]
            if d[k] < depth[y, x]:
                depth[y, x] = d[k]
                face[y, x] = f
                a = w[:, k] / np.array([z[i0], z[i1], z[i2]]) * d[k]
                if texture is None:
                    image[y, x] = a @ col[[i0, i1, i2]]
                else:
                    u, v = a @ np.asarray(texture[0], np.float64)[f]
                    image[y, x] = _bilinear_reference(np.asarray(texture[1], np.float64), u, v)
    return Raster(depth[None], face[None], image[None])


def _bilinear_reference(tex: np.ndarray, u: float, v: float) -> np.ndarray:
    Ht, Wt = tex.shape[:2]
    x, y = np.clip(u * Wt - 0.5, 0, Wt - 1), np.clip(v * Ht - 0.5, 0, Ht - 1)
    xa, ya = int(x), int(y)
    xb, yb = min(xa + 1, Wt - 1), min(ya + 1, Ht - 1)
    fx, fy = x - xa, y - ya
    return ((tex[ya, xa] * (1 - fx) + tex[ya, xb] * fx) * (1 - fy) + (tex[yb, xa] * (1 - fx) + tex[yb, xb] * fx) * fy)


def vertex_visibility(camera: Camera, vertices: np.ndarray, faces: np.ndarray, *, tol_mm: float = 8.0,
                      raster: Raster | None = None) -> np.ndarray:
    """(V,) bool: vertices not hidden by the mesh itself from ``camera`` (z-buffer test)."""
    V = np.asarray(vertices, dtype=np.float64)
    return points_visible(camera, V, rasterize(camera, V, faces) if raster is None else raster, tol_mm=tol_mm)


def points_visible(camera: Camera, points: np.ndarray, raster: Raster, *, tol_mm: float = 8.0) -> np.ndarray:
    """(N,) bool: points on a mesh surface that the mesh (``raster``, its rasterisation in
    ``camera``) does not hide from ``camera``."""
    P = np.asarray(points, dtype=np.float64)
    r = raster
    uv, z = camera.project(P, return_depth=True)
    ok = camera.in_image(uv) & (z > 0)
    vis = np.zeros(len(P), bool)
    px = np.rint(uv[ok]).astype(int)
    px[:, 0] = np.clip(px[:, 0], 0, camera.width - 1)
    px[:, 1] = np.clip(px[:, 1], 0, camera.height - 1)
    # the farthest surface in the 3x3 neighbourhood: a point rounds to a pixel of a steep
    # neighbouring triangle, while a real occluder covers the whole neighbourhood; an empty
    # pixel (inf, at a silhouette edge) counts as visible
    d = r.depth[0]
    best = np.full(len(px), -np.inf)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            yy = np.clip(px[:, 1] + dy, 0, camera.height - 1)
            xx = np.clip(px[:, 0] + dx, 0, camera.width - 1)
            best = np.maximum(best, d[yy, xx])
    vis[np.flatnonzero(ok)] = z[ok] <= best + tol_mm
    return vis
