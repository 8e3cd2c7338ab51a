"""Coverage only: which pixels a mesh covers, for silhouette IoUs (``recon.quality``).

``rasterize_mask(cameras, vertices, faces)`` gives exactly ``recon.raster.rasterize(...).mask``
(the same triangle set-up and pixel test, inlined from ``recon.raster``) without a depth buffer or
colours: a pixel is covered when any triangle covers it, whatever lies in front.
"""
from __future__ import annotations

import functools
from typing import Sequence

import numba as nb
import numpy as np

from .arrays import checked
from .camera import Camera
from .raster import _triangle, _weights


@functools.cache
def _mask_kernel():
    """The coverage-only kernel: the same triangle set-up and pixel test as ``raster_batch``, no
    depth, no colour (a pixel is covered when any triangle covers it, whatever is in front)."""
    @nb.njit(parallel=True, cache=True, fastmath=False)
    def raster_mask(uv, z, faces, mask):
        B = uv.shape[0]
        H, W = mask.shape[1], mask.shape[2]
        F = faces.shape[0]
        for b in nb.prange(B):
            for f in range(F):
                i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
                ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                    _triangle(uv, z, b, i0, i1, i2, 0.0, H, W)
                if not ok:
                    continue
                for py in range(ymin, ymax + 1):
                    for px in range(xmin, xmax + 1):
                        if mask[b, py, px]:
                            continue
                        w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                        if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                            mask[b, py, px] = True

    return raster_mask


def rasterize_mask(cameras: Sequence[Camera] | Camera, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(B, H, W) bool: the pixels the meshes cover (vertices (B, V, 3) or (V, 3) world mm, one
    camera per batch item or one for all, of one image size); the same as ``rasterize(...).mask``
    without depths or colours."""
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
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= V.shape[1]:
        raise ValueError("faces must be (F, 3) indices into the vertices")
    uv = np.empty(V.shape[:2] + (2,))
    z = np.empty(V.shape[:2])
    for b, c in enumerate(cams):
        uv[b], z[b] = c.project(V[b], return_depth=True)
    mask = np.zeros((len(V), H, W), np.bool_)
    _mask_kernel()(uv, z, faces, mask)
    return mask
