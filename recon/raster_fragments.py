"""Every fragment a pose draws (an A-buffer), kept so that poses moving a few of its faces need
draw only those (``recon.raster_moved``).

``base_fragments`` draws projected vertices once, keeping every fragment (pixel, face, depth,
colour) their faces draw, grouped by pixel in face order over each item's box, and the covered
lists (``recon.raster_points.Covered``) the z-buffer makes of them: the same lists as
``rasterize_covered``, bit for bit (the same z-test: a fragment replaces the current one only if
strictly nearer than its float32 depth). ``touched_pixels`` lists where some faces draw.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .raster import _covers, _shade, _texture_args, _triangle, _weights, checked_mesh
from .raster_points import Covered, _boxes


class Fragments(NamedTuple):
    """Every fragment that one pose's faces draw, per batch item (view) ``b``: its box ``box[b] =
    (x0, x1, y0, y1)``; the box's pixel ``q`` (row-major) has the fragments
    ``first[qoff[b] + q]:first[qoff[b] + q + 1]``, in face order (``face``, the float64 ``depth``
    the kernels compute, ``colour``, the flat image ``pixel``); ``covered`` the pose's own covered
    lists (the z-buffer's)."""
    box: np.ndarray        # (B, 4) int64
    qoff: np.ndarray       # (B + 1,) int64
    first: np.ndarray      # (sum of box areas + 1,) int64
    face: np.ndarray       # (n,) int32
    depth: np.ndarray      # (n,) float64
    colour: np.ndarray     # (n, 3) float32
    pixel: np.ndarray      # (n,) int64: each fragment's flat image pixel
    covered: Covered


@nb.njit(parallel=True, cache=True)
def _count_fragments(uv, z, faces, boxes, qoff, H, W, cull, count):
    for b in nb.prange(uv.shape[0]):
        bx0, bx1, by0, by1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
        bw = bx1 - bx0 + 1
        for f in range(faces.shape[0]):
            ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                _triangle(uv, z, b, faces[f, 0], faces[f, 1], faces[f, 2], cull, H, W)
            if not ok:
                continue
            for py in range(max(ymin, by0), min(ymax, by1) + 1):
                for px in range(max(xmin, bx0), min(xmax, bx1) + 1):
                    w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                    if _covers(w0, w1, w2):
                        count[qoff[b] + (py - by0) * bw + px - bx0] += 1


@nb.njit(parallel=True, cache=True)
def _fill_fragments(uv, z, faces, colors, corner_uv, tex, textured, boxes, qoff, first, H, W, cull,
                    face, depth, colour, cov_start, cov_count, cov_pixel, cov_colour):
    for b in nb.prange(uv.shape[0]):
        bx0, bx1, by0, by1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
        bw = bx1 - bx0 + 1
        a, e = qoff[b], qoff[b + 1]
        cursor = first[a:e].copy()
        for f in range(faces.shape[0]):
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                _triangle(uv, z, b, i0, i1, i2, cull, H, W)
            if not ok:
                continue
            for py in range(max(ymin, by0), min(ymax, by1) + 1):
                for px in range(max(xmin, bx0), min(xmax, bx1) + 1):
                    w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                    if not _covers(w0, w1, w2):
                        continue
                    q = (py - by0) * bw + px - bx0
                    d = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                    m = cursor[q]
                    cursor[q] += 1
                    face[m], depth[m] = f, d
                    r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors, corner_uv,
                                      tex, textured)
                    colour[m, 0], colour[m, 1], colour[m, 2] = r, g, bl
        n, o = 0, cov_start[b]
        for q in range(e - a):                        # each pixel's z-buffer winner, in pixel order
            best, cur = -1, np.float32(np.inf)
            for m in range(first[a + q], first[a + q + 1]):
                if depth[m] < cur:
                    best, cur = m, np.float32(depth[m])
            if best >= 0:
                cov_pixel[o + n] = (by0 + q // bw) * W + bx0 + q % bw
                cov_colour[o + n, 0], cov_colour[o + n, 1], cov_colour[o + n, 2] = \
                    colour[best, 0], colour[best, 1], colour[best, 2]
                n += 1
        cov_count[b] = n


def base_fragments(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colors: np.ndarray, height: int, width: int, *,
                   cull_back_faces: bool = False, texture=None) -> Fragments:
    """Every fragment of projected vertices ``uv (B, V, 2)``, ``z (B, V)`` (as
    ``rasterize_covered``; one item per view of the base pose), and the covered lists they make."""
    uv, z, faces, col = checked_mesh(uv, z, faces, colors)
    B, cull = uv.shape[0], 1.0 if cull_back_faces else 0.0
    boxes = _boxes(uv, z, height, width) if B else np.zeros((0, 4), np.int64)
    area = np.maximum(boxes[:, 1] - boxes[:, 0] + 1, 0) * np.maximum(boxes[:, 3] - boxes[:, 2] + 1, 0)
    qoff = np.r_[0, np.cumsum(area)].astype(np.int64)
    count = np.zeros(int(qoff[-1]), np.int64)
    _count_fragments(uv, z, faces, boxes, qoff, height, width, cull, count)
    first = np.r_[0, np.cumsum(count)].astype(np.int64)
    n = int(first[-1])
    face, depth, colour = np.empty(n, np.int32), np.empty(n), np.empty((n, 3), np.float32)
    cov_count, cov_start = np.zeros(B, np.int64), qoff[:-1].copy()
    cov_pixel, cov_colour = np.zeros(int(qoff[-1]), np.int32), np.zeros((int(qoff[-1]), 3), np.float32)
    cuv, tex, textured = _texture_args(texture, len(faces))
    _fill_fragments(uv, z, faces, col, cuv, tex, textured, boxes, qoff, first, height, width, cull,
                    face, depth, colour, cov_start, cov_count, cov_pixel, cov_colour)
    q = np.repeat(np.arange(int(qoff[-1])), count)                  # each fragment's box pixel, all items
    item = np.repeat(np.arange(B), area) if B else np.zeros(0, np.int64)
    q_item = item[q] if n else np.zeros(0, np.int64)
    local = q - qoff[q_item]
    bw = (boxes[:, 1] - boxes[:, 0] + 1)[q_item]
    pixel = (boxes[q_item, 2] + local // np.maximum(bw, 1)) * width + boxes[q_item, 0] + local % np.maximum(bw, 1)
    return Fragments(boxes, qoff, first, face, depth, colour, pixel.astype(np.int64),
                     Covered(cov_count, cov_start, cov_pixel, cov_colour))


def touched_pixels(base: Fragments, moving: np.ndarray, width: int) -> list[np.ndarray]:
    """Per item of ``base``, the flat pixels (increasing) where a face that ``moving (F,)`` marks
    draws a fragment."""
    out = []
    for b in range(len(base.box)):
        a, e = base.first[base.qoff[b]], base.first[base.qoff[b + 1]]
        out.append(np.unique(base.pixel[a:e][moving[base.face[a:e]]]))
    return out
