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

from .camera import Camera, project_meshes
from .raster import _triangle, _weights, checked_mesh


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
    uv, z, H, W = project_meshes(cameras, vertices)
    uv, z, faces, _ = checked_mesh(uv, z, faces)
    mask = np.zeros((len(uv), H, W), np.bool_)
    _mask_kernel()(uv, z, faces, mask)
    return mask
