"""Photo-consistency carving, stage two of voxel colouring: surface voxels splatted into every view
(a numba z-buffer) find the views that see them; a voxel whose colour (chromaticity, gains divided
out: ``estimate_gains``) disagrees across those views by more than the threshold is carved, and the
carving repeats until nothing changes.
"""
from __future__ import annotations

import functools

import numpy as np

from .settings import BUILD


def surface_mask(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour."""
    p = np.pad(occ, 1)
    inner = p[2:, 1:-1, 1:-1] & p[:-2, 1:-1, 1:-1] & p[1:-1, 2:, 1:-1] & p[1:-1, :-2, 1:-1] \
        & p[1:-1, 1:-1, 2:] & p[1:-1, 1:-1, :-2]
    return occ & ~inner


# --- stage 2: photo-consistency -------------------------------------------------------
@functools.cache
def _splat_kernel():
    import numba as nb

    @nb.njit(cache=True)
    def splat(u, v, z, r, H, W, zbuf, idbuf):
        for i in range(u.shape[0]):
            if not np.isfinite(u[i]) or z[i] <= 0:
                continue
            x0 = max(int(np.floor(u[i] - r[i] + 0.5)), 0)
            x1 = min(int(np.floor(u[i] + r[i] + 0.5)), W - 1)
            y0 = max(int(np.floor(v[i] - r[i] + 0.5)), 0)
            y1 = min(int(np.floor(v[i] + r[i] + 0.5)), H - 1)
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    if z[i] < zbuf[y, x]:
                        zbuf[y, x] = z[i]
                        idbuf[y, x] = i

    return splat


def observe_voxels(centres, voxel_mm, cameras, images, masks):
    """Per view: mean colour (N, 3) of the pixels each voxel owns in the z-buffer, and their count (N,)."""
    N = len(centres)
    cols = np.zeros((len(cameras), N, 3))
    cnt = np.zeros((len(cameras), N))
    for k, (c, img, m) in enumerate(zip(cameras, images, masks, strict=True)):
        uv, z = c.project(centres, return_depth=True)
        r = 0.5 * voxel_mm * c.K[0, 0] / np.maximum(z, 1e-6)
        zbuf = np.full((c.height, c.width), np.inf)
        idbuf = np.full((c.height, c.width), -1, np.int64)
        _splat_kernel()(np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1]), z, r,
                        c.height, c.width, zbuf, idbuf)
        own = (idbuf >= 0) & m            # only silhouette pixels carry the subject's colour
        ids = idbuf[own]
        cnt[k] = np.bincount(ids, minlength=N)
        for ch in range(3):
            cols[k, :, ch] = np.bincount(ids, weights=img[..., ch][own].astype(np.float64), minlength=N)
        cols[k] /= np.maximum(cnt[k], 1)[:, None]
    return cols, cnt


def estimate_gains(cols: np.ndarray, seen: np.ndarray, iterations: int = 5) -> np.ndarray:
    """(C, 3) per-camera, per-channel gains that best explain colours (C, N, 3) seen (C, N) by
    one albedo per voxel (alternating least squares in log space; geometric mean gain 1)."""
    logc = np.log(np.maximum(cols, 1.0))
    g = np.zeros((cols.shape[0], 3))
    for _ in range(iterations):
        w = seen[..., None].astype(float)
        a = ((logc - g[:, None]) * w).sum(0) / np.maximum(w.sum(0), 1)
        both = seen.sum(0) >= 2
        for k in range(cols.shape[0]):
            sel = seen[k] & both
            if sel.sum() > 20:
                g[k] = np.median(logc[k, sel] - a[sel], axis=0)
        g -= g.mean(0)
    return np.exp(g)


def carve_photo(origin, voxel_mm, occ, cameras, images, masks, *, threshold: float = BUILD.photo_threshold, measure: str = "chroma",
                min_views: int = 2, min_pixels: int = 2, max_iterations: int = 20, max_depth_voxels: float = 6.0,
                gains=None, say=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Space carving by photo-consistency; returns (occupancy, per-voxel colour grid, stats).

    A surface voxel is inconsistent when the RMS deviation of its (gain-corrected) colours
    exceeds ``threshold`` even after dropping its most deviant view (one outlier view, from a
    texture edge or a specular highlight, is tolerated when it is seen three or more times).
    Voxels deeper than ``max_depth_voxels`` inside the silhouette hull are kept, which stops the
    cascade that makes space carving eat into the true surface once it has made a hole.
    """
    from scipy.ndimage import distance_transform_edt

    occ = occ.copy()
    depth = distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1] * voxel_mm
    deep = depth > max_depth_voxels * voxel_mm
    colors = np.zeros(occ.shape + (3,), np.uint8)
    carved_total = 0
    history = []
    for it in range(max_iterations):
        idx = np.argwhere(surface_mask(occ))
        centres = origin + idx * voxel_mm
        cols, cnt = observe_voxels(centres, voxel_mm, cameras, images, masks)
        seen = cnt >= min_pixels
        if gains is None:
            gains = estimate_gains(cols, seen)
        norm = cols / gains[:, None, :]
        if measure == "chroma":  # colour without brightness: shadows and shading change only the latter
            lum = norm.sum(2, keepdims=True)
            norm = 255.0 * norm / np.maximum(lum, 1.0)
            seen = seen & (lum[..., 0] > 60)  # too dark for a reliable hue
        elif measure != "rgb":
            raise ValueError(f"measure must be 'rgb' or 'chroma', got {measure!r}")
        nview = seen.sum(0)
        mean = (norm * seen[..., None]).sum(0) / np.maximum(nview, 1)[:, None]
        sq = ((norm - mean) ** 2).sum(2) * seen                      # (C, N)
        dev = np.sqrt(sq.sum(0) / np.maximum(nview, 1))
        # drop the most deviant view and measure again
        worst = np.argmax(sq, axis=0)
        keep = seen.copy()
        keep[worst, np.arange(len(idx))] = False
        nk = keep.sum(0)
        mean2 = (norm * keep[..., None]).sum(0) / np.maximum(nk, 1)[:, None]
        dev2 = np.sqrt((((norm - mean2) ** 2).sum(2) * keep).sum(0) / np.maximum(nk, 1))
        robust = np.where(nview >= 3, dev2, dev)
        rgb = cols / gains[:, None, :]
        cnt_rgb = np.maximum((cnt >= min_pixels).sum(0), 1)
        colors[tuple(idx.T)] = np.clip(np.rint((rgb * (cnt >= min_pixels)[..., None]).sum(0) / cnt_rgb[:, None]),
                                       0, 255).astype(np.uint8)
        protected = deep[tuple(idx.T)]
        bad = (nview >= min_views) & (robust > threshold) & ~protected
        history.append({"iteration": it, "surface_voxels": len(idx), "carved": int(bad.sum())})
        if say is not None:
            say(f"  photo-consistency pass {it + 1}: {len(idx)} surface voxels, {int(bad.sum())} carved")
        if not bad.any():
            break
        occ[tuple(idx[bad].T)] = False
        carved_total += int(bad.sum())
    return occ, colors, {"photo_carved_voxels": carved_total, "photo_iterations": history,
                         "camera_gains": np.round(gains, 4).tolist()}
