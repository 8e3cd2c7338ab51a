"""What changes in the views when a pose moves a few faces of a base pose: only those faces drawn.

A pose that turns one limb of a base pose (a local search's step, a limb's grid) changes the view
only where the limb's faces fall, before or after. Given the base's every fragment
(``recon.raster_fragments.base_fragments``), ``rasterize_moved`` draws only the ``moving`` faces at
each candidate's vertices and, at each pixel that a moving face touches in the base or in the
candidate, runs the z-buffer over the base's fixed fragments and the candidate's moving ones in
face order; it lists the pixels where the result differs from the base (``Changes``: covered or
not, and the colour). ``covered_lists`` applies them to the base's covered lists: exactly what
``rasterize_covered`` (the reference, and the tests') gives with all faces, provided the fixed
faces' vertices are the base's (the caller's part: the same numbers, not merely close), since the
z-test is the same (a fragment replaces the current one only if strictly nearer than its float32
depth): the same pixels, in order, and the same colours, bit for bit.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .raster import _covers, _shade, _texture_args, _triangle, _weights, checked_mesh
from .raster_fragments import Fragments, touched_pixels
from .raster_points import Covered


class Changes(NamedTuple):
    """Per candidate ``b``, the ``count[b]`` pixels from ``start[b]`` (flat indices, increasing)
    where its view differs from the base's: ``hit`` whether a face covers it, ``colour`` there
    (meaningless where not hit)."""
    count: np.ndarray     # (B,) int64
    start: np.ndarray     # (B,) int64
    pixel: np.ndarray     # (S,) int64
    hit: np.ndarray       # (S,) bool
    colour: np.ndarray    # (S, 3) float32


@nb.njit(parallel=True, cache=True)
def _count_moved(uv, z, faces, g_first, g_faces, group, H, W, cull, counts):
    for b in nb.prange(uv.shape[0]):
        n = 0
        for t in range(g_first[group[b]], g_first[group[b] + 1]):
            f = g_faces[t]
            ok, xmin, xmax, ymin, ymax, inv, iz0, iz1, iz2, x0, y0, x1, y1, x2, y2 = \
                _triangle(uv, z, b, faces[f, 0], faces[f, 1], faces[f, 2], cull, H, W)
            if not ok:
                continue
            for py in range(ymin, ymax + 1):
                for px in range(xmin, xmax + 1):
                    w0, w1, w2 = _weights(px, py, x0, y0, x1, y1, x2, y2, inv)
                    if _covers(w0, w1, w2):
                        n += 1
        counts[b] = n


@nb.njit(cache=True)
def _winner(bface, bdepth, bcolour, a, hi, is_moving, g, mf, md, mc, order, s, e, fixed_only):
    """The z-buffer over the base's fragments ``a:hi`` (with ``fixed_only``, less those of the faces
    ``is_moving[g]`` marks) and the moved fragments ``order[s:e]``, merged in face order: whether
    one covers the pixel, and the winner's colour."""
    cur, cr, cg, cb, hit = np.float32(np.inf), 0.0, 0.0, 0.0, False
    while True:
        while fixed_only and a < hi and is_moving[g, bface[a]]:
            a += 1
        if a < hi and (s >= e or bface[a] < mf[order[s]]):
            d, r0, g0, b0 = bdepth[a], bcolour[a, 0], bcolour[a, 1], bcolour[a, 2]
            a += 1
        elif s < e:
            u = order[s]
            d, r0, g0, b0 = md[u], mc[u, 0], mc[u, 1], mc[u, 2]
            s += 1
        else:
            break
        if d < cur:
            cur, cr, cg, cb, hit = np.float32(d), r0, g0, b0, True
    return hit, cr, cg, cb


@nb.njit(parallel=True, cache=True)
def _changes_kernel(uv, z, faces, colors, corner_uv, tex, textured, g_first, g_faces, is_moving, group, view, H, W,
                    cull, counts, box, qoff, first, bface, bdepth, bcolour, t_start, t_pixel, starts,
                    out_count, out_pixel, out_hit, out_colour):
    C = box.shape[0]
    for b in nb.prange(uv.shape[0]):
        c, g, n = view[b], group[b], counts[b]
        mp, mf = np.empty(n, np.int64), np.empty(n, np.int32)
        md, mc = np.empty(n), np.empty((n, 3), np.float32)
        m = 0
        for t in range(g_first[g], g_first[g + 1]):  # the moving faces' fragments, in face order
            f = g_faces[t]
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
                    d = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                    mp[m], mf[m], md[m] = py * W + px, f, d
                    mc[m, 0], mc[m, 1], mc[m, 2] = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2,
                                                          colors, corner_uv, tex, textured)
                    m += 1
        order = np.argsort(mp, kind="mergesort")      # by pixel, face order kept within a pixel
        bx0, bx1, by0, by1 = box[c, 0], box[c, 1], box[c, 2], box[c, 3]
        bw = bx1 - bx0 + 1
        i, j, jend = 0, t_start[g * C + c], t_start[g * C + c + 1]
        o, cnt = starts[b], 0
        while i < n or j < jend:                      # each pixel a moving face touches, in increasing order
            p = t_pixel[j] if j < jend else mp[order[i]]
            if i < n and mp[order[i]] < p:
                p = mp[order[i]]
            py, px = p // W, p % W
            a = hi = 0
            if bx0 <= px <= bx1 and by0 <= py <= by1:
                q = qoff[c] + (py - by0) * bw + px - bx0
                a, hi = first[q], first[q + 1]
            e = i
            while e < n and mp[order[e]] == p:
                e += 1
            hit, cr, cg, cb = _winner(bface, bdepth, bcolour, a, hi, is_moving, g, mf, md, mc, order, i, e, True)
            was, br, bg, bb = _winner(bface, bdepth, bcolour, a, hi, is_moving, g, mf, md, mc, order, 0, 0, False)
            if hit != was or (hit and (cr != br or cg != bg or cb != bb)):
                out_pixel[o + cnt], out_hit[o + cnt] = p, hit
                out_colour[o + cnt, 0], out_colour[o + cnt, 1], out_colour[o + cnt, 2] = cr, cg, cb
                cnt += 1
            i = e
            if j < jend and t_pixel[j] == p:
                j += 1
        out_count[b] = cnt


def rasterize_moved(base: Fragments, uv: np.ndarray, z: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                    moving: np.ndarray, height: int, width: int, *, view: np.ndarray, group: np.ndarray | None = None,
                    cull_back_faces: bool = False, texture=None) -> Changes:
    """Where candidates ``uv (B, V, 2)``, ``z (B, V)`` differ from ``base``'s item ``view[b]``, when
    their faces outside ``moving[group[b]]`` (``moving (G, F)`` bool, or ``(F,)`` for one group)
    are the base's (the same vertices, the same numbers): only the moving faces drawn (the module
    docstring). ``texture`` and ``cull_back_faces`` as for ``base_fragments``, and the same."""
    uv, z, faces, col = checked_mesh(uv, z, faces, colors)
    moving = np.atleast_2d(np.asarray(moving, bool))
    B, C, G = uv.shape[0], len(base.box), len(moving)
    view = np.asarray(view, np.int64)
    group = np.zeros(B, np.int64) if group is None else np.asarray(group, np.int64)
    if moving.shape[1:] != (len(faces),):
        raise ValueError(f"moving must mark the {len(faces)} faces, got shape {moving.shape}")
    for name, v, n in (("view", view, C), ("group", group, G)):
        if v.shape != (B,) or (B and (v.min() < 0 or v.max() >= n)):
            raise ValueError(f"{name} must be ({B},) indices into {n}")
    cull = 1.0 if cull_back_faces else 0.0
    which = [np.flatnonzero(m) for m in moving]
    g_first = np.r_[0, np.cumsum([len(w) for w in which])].astype(np.int64)
    g_faces = np.concatenate(which).astype(np.int64)
    counts = np.zeros(B, np.int64)
    _count_moved(uv, z, faces, g_first, g_faces, group, height, width, cull, counts)
    touched = [t for m in moving for t in touched_pixels(base, m, width)]            # (group, view) order
    t_start = np.r_[0, np.cumsum([len(t) for t in touched])].astype(np.int64)
    t_pixel = np.concatenate(touched) if touched else np.zeros(0, np.int64)
    starts = np.r_[0, np.cumsum(np.diff(t_start)[group * C + view] + counts)].astype(np.int64)
    S = int(starts[-1])
    out_count, out_pixel = np.zeros(B, np.int64), np.zeros(S, np.int64)       # unused slots: pixel 0, not hit
    out_hit, out_colour = np.zeros(S, bool), np.zeros((S, 3), np.float32)
    cuv, tex, textured = _texture_args(texture, len(faces))
    _changes_kernel(uv, z, faces, col, cuv, tex, textured, g_first, g_faces, moving, group, view, height, width, cull,
                    counts, base.box, base.qoff, base.first, base.face, base.depth, base.colour, t_start, t_pixel,
                    starts[:-1], out_count, out_pixel, out_hit, out_colour)
    return Changes(out_count, starts[:-1], out_pixel, out_hit, out_colour)


@nb.njit(parallel=True, cache=True)
def _apply(bstart, bcount, bpixel, bcolour, view, count, start, pixel, hit, colour, out_start, out_count, out_pixel,
           out_colour):
    for b in nb.prange(count.shape[0]):
        c = view[b]
        k, kend = bstart[c], bstart[c] + bcount[c]
        o, n = out_start[b], 0
        for i in range(start[b], start[b] + count[b]):
            p = pixel[i]
            while k < kend and bpixel[k] < p:
                out_pixel[o + n] = bpixel[k]
                out_colour[o + n] = bcolour[k]
                n += 1
                k += 1
            if k < kend and bpixel[k] == p:
                k += 1
            if hit[i]:
                out_pixel[o + n] = p
                out_colour[o + n] = colour[i]
                n += 1
        while k < kend:
            out_pixel[o + n] = bpixel[k]
            out_colour[o + n] = bcolour[k]
            n += 1
            k += 1
        out_count[b] = n


def covered_lists(base: Fragments, changes: Changes, view: np.ndarray) -> Covered:
    """The candidates' covered lists (``Covered``; each item may be followed by unused slots): the
    base's item ``view[b]`` with candidate ``b``'s ``changes`` applied."""
    view = np.asarray(view, np.int64)
    cov = base.covered
    starts = np.r_[0, np.cumsum(cov.count[view] + changes.count)].astype(np.int64)
    out_count = np.zeros(len(view), np.int64)
    out_pixel, out_colour = np.zeros(int(starts[-1]), np.int32), np.zeros((int(starts[-1]), 3), np.float32)
    _apply(cov.start, cov.count, cov.pixel, cov.colour, view, changes.count, changes.start, changes.pixel, changes.hit,
           changes.colour, starts[:-1], out_count, out_pixel, out_colour)
    return Covered(out_count, starts[:-1], out_pixel, out_colour)
