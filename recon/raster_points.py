"""The rasteriser at chosen pixels only (the tracker's path): ``rasterize_points``; and the pixels
a mesh covers in whole images, as lists: ``rasterize_covered`` (full-image energies).

The same triangles, z-buffer test and shading as ``recon.raster`` (its inlined ``_triangle``,
``_weights`` and ``_shade``), evaluated only at the pixels of each view that ``point_targets``
prepared, so a batch of many particles needs no whole-image buffers. ``recon.raster``'s whole-image
kernel is the reference of both (tests check that they draw the same pixels).
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import numba as nb
import numpy as np

from .arrays import checked
from .raster import _covers, _shade, _texture_args, _triangle, _weights, checked_mesh


class PointRaster(NamedTuple):
    """The mesh at chosen pixels only: ``colour (B, K, 3) f4``, ``mask (B, K) bool``, ``depth (B, K) f4``
    (``inf`` where no triangle covers the pixel; padded past each item's own pixel count)."""
    colour: np.ndarray
    mask: np.ndarray
    depth: np.ndarray


class PointTargets(NamedTuple):
    """Chosen pixels of ``C`` views prepared once for ``rasterize_points`` (``point_targets``) and
    reused for any number of batches: ``lookup (C, H, W)`` each pixel's index in its view's list
    (-1: not chosen), ``starts (C + 1,)`` where each view's pixels begin in ``background
    (sum K_c, 3)``, ``sizes (C,)``."""
    lookup: np.ndarray
    starts: np.ndarray
    background: np.ndarray
    sizes: np.ndarray


def point_targets(pixels: Sequence[np.ndarray], height: int, width: int, *,
                  background: Sequence[np.ndarray] | None = None) -> PointTargets:
    """``PointTargets`` of ``pixels[c]``, flat indices ``y * width + x`` of view ``c`` (distinct);
    ``background[c] (K_c, 3)`` fills the pixels no triangle covers (default 0)."""
    C = len(pixels)
    lookup = np.full((C, height, width), -1, np.int32)
    sizes = np.array([len(p) for p in pixels], np.int64)
    for c, p in enumerate(pixels):
        p = np.asarray(p, np.int64)
        if len(p) and (p.min() < 0 or p.max() >= height * width):
            raise ValueError(f"pixels of view {c} fall outside the {width}x{height} image")
        lookup[c].flat[p] = np.arange(len(p), dtype=np.int32)
        if np.count_nonzero(lookup[c] >= 0) != len(p):
            raise ValueError(f"pixels of view {c} are not distinct")
    starts = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    if background is None:
        bg = np.zeros((int(starts[-1]), 3), np.float32)
    else:
        if len(background) != C or any(np.shape(b) != (s, 3) for b, s in zip(background, sizes, strict=True)):
            raise ValueError("background must give one colour (K_c, 3) per pixel of each view")
        bg = np.concatenate([np.asarray(b, np.float32) for b in background]) if C else np.zeros((0, 3), np.float32)
    return PointTargets(lookup, starts, np.ascontiguousarray(bg, np.float32), sizes)


@functools.cache
def _points_kernel():
    """Compile the chosen-pixel kernel on first use."""
    @nb.njit(parallel=True, cache=True, fastmath=False)
    def raster_points(uv, z, faces, colors, corner_uv, tex, textured, view, lookup, starts, background, cull, colour,
                      depth, mask):
        B = uv.shape[0]
        H, W = lookup.shape[1], lookup.shape[2]
        F = faces.shape[0]
        for b in nb.prange(B):
            c = view[b]
            K = starts[c + 1] - starts[c]
            for k in range(K):
                depth[b, k] = np.inf
            for f in range(F):
                i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
                ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                    _triangle(uv, z, b, i0, i1, i2, cull, H, W)
                if not ok:
                    continue
                for py in range(ymin, ymax + 1):
                    for px in range(xmin, xmax + 1):
                        k = lookup[c, py, px]
                        if k < 0:
                            continue
                        w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                        if not _covers(w0, w1, w2):
                            continue
                        d = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                        if d < depth[b, k]:
                            depth[b, k] = d
                            r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors, corner_uv,
                                              tex, textured)
                            colour[b, k, 0] = r
                            colour[b, k, 1] = g
                            colour[b, k, 2] = bl
            for k in range(K):
                hit = depth[b, k] < np.inf
                mask[b, k] = hit
                if not hit:
                    for ch in range(3):
                        colour[b, k, ch] = background[starts[c] + k, ch]

    return raster_points


def rasterize_points(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                     pixels: Sequence[np.ndarray] | PointTargets, height: int | None = None, width: int | None = None, *,
                     view: np.ndarray | None = None, background: Sequence[np.ndarray] | None = None,
                     cull_back_faces: bool = False, texture=None, out: PointRaster | None = None) -> PointRaster:
    """Rasterise already-projected vertices (``uv (B, V, 2)``, ``z (B, V)``, as ``rasterize_projected``)
    at chosen pixels only, with no whole-image buffers: ``pixels[c]`` flat indices ``y * width + x``
    of view ``c`` (distinct), or the ``PointTargets`` prepared from them once (``point_targets``,
    which then holds the size and the background), ``view (B,)`` the view of each batch item
    (default all 0). ``background[c] (K_c, 3)`` fills the pixels no triangle covers (default 0).
    Pixel ``k`` of item ``b`` is ``pixels[view[b]][k]``; the same triangles, depths and colours
    (``texture`` too) as ``rasterize_projected``. ``out``: a ``PointRaster`` of at least ``B``
    items and ``max K_c`` pixels to write into (its first ``B`` items are returned), so that a
    caller looping over batches allocates once."""
    uv, z, faces, col = checked_mesh(uv, z, faces, colors)
    if isinstance(pixels, PointTargets):
        if background is not None:
            raise ValueError("prepared targets hold their background (give it to point_targets)")
        t = pixels
    else:
        t = point_targets(pixels, height, width, background=background)
    B, C = uv.shape[0], len(t.sizes)
    view = np.zeros(B, np.int64) if view is None else np.asarray(view, np.int64)
    if view.shape != (B,) or (B and (view.min() < 0 or view.max() >= C)):
        raise ValueError(f"view must be ({B},) indices into the {C} pixel sets")
    K = int(t.sizes.max()) if C else 0
    if out is None:
        out = PointRaster(np.zeros((B, K, 3), np.float32), np.zeros((B, K), bool), np.full((B, K), np.inf, np.float32))
    elif not (all(len(v) >= B and v.flags.c_contiguous for v in out)
              and out.colour.shape[1:] == (K, 3) and out.mask.shape[1:] == (K,) and out.depth.shape[1:] == (K,)
              and out.colour.dtype == np.float32 and out.depth.dtype == np.float32 and out.mask.dtype == np.bool_):
        raise ValueError(f"out must hold at least {B} items of {K} pixels (colour float32, mask bool, depth float32, "
                         "C-contiguous)")
    out = PointRaster(out.colour[:B], out.mask[:B], out.depth[:B])
    if B and K:
        cuv, tex, textured = _texture_args(texture, len(faces))
        _points_kernel()(uv, z, faces, col, cuv, tex, textured, view, t.lookup, t.starts, t.background,
                         1.0 if cull_back_faces else 0.0, out.colour, out.depth, out.mask)
    return out


class Covered(NamedTuple):
    """What a mesh covers in whole images, as lists (``rasterize_covered``): batch item ``b``
    covers ``count[b]`` pixels, their flat indices ``pixel[start[b]:start[b] + count[b]]``
    (``y * width + x``, in order) and colours ``colour[...]`` at the same places (the slots
    between one item's last pixel and the next item's start are unused)."""
    count: np.ndarray     # (B,) int64
    start: np.ndarray     # (B,) int64
    pixel: np.ndarray     # (S,) int32
    colour: np.ndarray    # (S, 3) float32

    def of(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """(pixels (n,), colours (n, 3)) of item ``b``."""
        a, n = self.start[b], self.count[b]
        return self.pixel[a:a + n], self.colour[a:a + n]

    def items(self, which) -> "Covered":
        """The items ``which`` (indices or a slice) alone, their lists packed end to end."""
        count, start = self.count[which], self.start[which]
        first = np.r_[0, np.cumsum(count)].astype(np.int64)
        idx = np.repeat(start - first[:-1], count) + np.arange(first[-1])
        return Covered(count, first[:-1], self.pixel[idx], self.colour[idx])


@nb.njit(parallel=True, cache=True)
def _boxes_kernel(uv, z, H, W, boxes):
    for b in nb.prange(uv.shape[0]):
        x0 = y0 = np.inf
        x1 = y1 = -np.inf
        for i in range(uv.shape[1]):
            u, v = uv[b, i, 0], uv[b, i, 1]
            if z[b, i] > 1e-6 and np.isfinite(u) and np.isfinite(v):     # a vertex a drawn triangle may have
                x0, x1, y0, y1 = min(x0, u), max(x1, u), min(y0, v), max(y1, v)
        if x0 > x1:                                    # no finite vertex: an empty box
            boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3] = 0, -1, 0, -1
        else:
            boxes[b, 0] = int(max(np.ceil(x0), 0.0)) if x0 < W else W
            boxes[b, 1] = int(min(np.floor(x1), W - 1.0)) if x1 >= 0 else -1
            boxes[b, 2] = int(max(np.ceil(y0), 0.0)) if y0 < H else H
            boxes[b, 3] = int(min(np.floor(y1), H - 1.0)) if y1 >= 0 else -1


def _boxes(uv: np.ndarray, z: np.ndarray, height: int, width: int) -> np.ndarray:
    """(B, 4) int64 [x0, x1, y0, y1] of each item's projected vertices, clamped to the image
    (empty where x1 < x0 or y1 < y0); vertices no drawn triangle can have (non-finite, or at or
    behind the camera's plane: ``_triangle`` skips their triangles) are left out."""
    boxes = np.empty((len(uv), 4), np.int64)
    _boxes_kernel(uv, z, height, width, boxes)
    return boxes


@functools.cache
def _covered_kernel():
    """Compile the covered-pixel kernel on first use."""
    @nb.njit(parallel=True, cache=True, fastmath=False)
    def raster_covered(uv, z, faces, colors, corner_uv, tex, textured, boxes, starts, H, W, cull, count, pixel, colour):
        B = uv.shape[0]
        F = faces.shape[0]
        for b in nb.prange(B):
            bx0, bx1, by0, by1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
            bw, bh = bx1 - bx0 + 1, by1 - by0 + 1
            n = 0
            if bw > 0 and bh > 0:
                # a z-buffer over the item's own box only (the body, not the image)
                depth = np.full(bw * bh, np.inf, np.float32)
                col = np.empty((bw * bh, 3), np.float32)
                for f in range(F):
                    i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
                    ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                        _triangle(uv, z, b, i0, i1, i2, cull, H, W)
                    if not ok:
                        continue
                    for py in range(max(ymin, by0), min(ymax, by1) + 1):
                        q0 = (py - by0) * bw - bx0
                        for px in range(max(xmin, bx0), min(xmax, bx1) + 1):
                            w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                            if not _covers(w0, w1, w2):
                                continue
                            d = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                            q = q0 + px
                            if d < depth[q]:
                                depth[q] = d
                                r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors,
                                                  corner_uv, tex, textured)
                                col[q, 0] = r
                                col[q, 1] = g
                                col[q, 2] = bl
                o = starts[b]
                for q in range(bw * bh):
                    if depth[q] < np.inf:
                        pixel[o + n] = (by0 + q // bw) * W + bx0 + q % bw
                        colour[o + n, 0] = col[q, 0]
                        colour[o + n, 1] = col[q, 1]
                        colour[o + n, 2] = col[q, 2]
                        n += 1
            count[b] = n

    return raster_covered


def rasterize_covered(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colors: np.ndarray, height: int, width: int, *,
                      cull_back_faces: bool = False, texture=None) -> Covered:
    """The pixels of whole ``height x width`` images that the mesh covers, listed per batch item
    (``Covered``), with the same triangles, depths and colours as ``rasterize_projected``
    (its reference; projected vertices ``uv (B, V, 2)``, ``z (B, V)`` as there): each item's
    z-buffer spans only the box of its projected vertices, so the cost follows the body's size,
    not the image's."""
    uv, z, faces, col = checked_mesh(uv, z, faces, colors)
    B = uv.shape[0]
    boxes = _boxes(uv, z, height, width) if B else np.zeros((0, 4), np.int64)
    area = np.maximum(boxes[:, 1] - boxes[:, 0] + 1, 0) * np.maximum(boxes[:, 3] - boxes[:, 2] + 1, 0)
    starts = np.r_[0, np.cumsum(area)].astype(np.int64)
    count = np.zeros(B, np.int64)
    pixel = np.zeros(int(starts[-1]), np.int32)
    colour = np.zeros((int(starts[-1]), 3), np.float32)
    if B:
        cuv, tex, textured = _texture_args(texture, len(faces))
        _covered_kernel()(uv, z, faces, col, cuv, tex, textured, boxes, starts, height, width,
                          1.0 if cull_back_faces else 0.0, count, pixel, colour)
    return Covered(count, starts[:-1], pixel, colour)
