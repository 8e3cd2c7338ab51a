"""Octree voxel colouring: a coloured visual hull from calibrated views.

1. **Silhouette carving, coarse to fine.** The bounding volume is the cube around the point
   nearest to all optical axes, as large as the cameras' mean distance; it is cut into cubes
   and each is tested against every silhouette with distance transforms: a cube whose projected
   disc misses a silhouette is carved, one whose disc lies inside every silhouette is kept
   whole, and the rest are split in eight, down to the finest size (``voxel_mm``, 10 mm).
2. **Photo-consistency (Seitz & Dyer's voxel colouring, iterated as in space carving).**
   Surface voxels are splatted into a z-buffer per view, so each voxel sees the pixels it
   owns; its colours in the views that see it are compared (after removing a per-camera
   gain estimated from all surface voxels) by default as chromaticity, colour without
   brightness, which shadows and shading do not change; a voxel whose colours disagree by
   more than ``photo_threshold`` is carved. Carving uncovers voxels behind it and changes visibility,
   so this repeats until nothing more is carved.
3. The result is a dense occupancy grid with a colour per surface voxel; ``to_mesh`` turns it
   into a surface mesh by marching cubes (scikit-image).

Views that do not see a voxel (it projects outside the image) neither carve nor colour it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from .camera import Camera, view_centre
from .errors import InputError
from .settings import BUILD


@dataclass
class Hull:
    origin: np.ndarray          # (3,) mm, centre of voxel (0, 0, 0)
    voxel_mm: float
    occupied: np.ndarray        # (X, Y, Z) bool
    colors: np.ndarray          # (X, Y, Z, 3) uint8, meaningful on the surface
    stats: dict = field(default_factory=dict)

    def centres(self, index: np.ndarray | None = None) -> np.ndarray:
        idx = np.argwhere(self.occupied) if index is None else index
        return self.origin + idx * self.voxel_mm

    @property
    def volume_mm3(self) -> float:
        return float(self.occupied.sum()) * self.voxel_mm ** 3

    def surface_index(self) -> np.ndarray:
        return np.argwhere(surface_mask(self.occupied))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        idx = np.argwhere(self.occupied)
        return self.origin + idx.min(0) * self.voxel_mm, self.origin + idx.max(0) * self.voxel_mm


def surface_mask(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour."""
    p = np.pad(occ, 1)
    inner = p[2:, 1:-1, 1:-1] & p[:-2, 1:-1, 1:-1] & p[1:-1, 2:, 1:-1] & p[1:-1, :-2, 1:-1] \
        & p[1:-1, 1:-1, 2:] & p[1:-1, 1:-1, :-2]
    return occ & ~inner


# --- stage 1: silhouettes -------------------------------------------------------------


def _classify(centres: np.ndarray, half: float, cameras, dt_out, dt_in, *, final: bool, min_views: int):
    """Per cube: 0 carved, 1 inside every silhouette, 2 on a boundary (split it).

    A cube is carved when a view that sees it finds it outside the silhouette, or when fewer
    than ``min_views`` views see it at all."""
    n = len(centres)
    out = np.zeros(n, bool)
    seen = np.zeros(n, int)
    inside_all = np.ones(n, bool)
    centre_in = np.ones(n, bool)
    for c, do, di in zip(cameras, dt_out, dt_in):
        uv, z = c.project(centres, return_depth=True)
        ok = c.in_image(uv) & (z > 0)
        seen += ok
        r = np.where(ok, half * np.sqrt(3) * c.K[0, 0] / np.maximum(z, 1e-6) + 0.75, 0)
        px = np.rint(np.nan_to_num(uv[ok])).astype(int)
        d_out = np.zeros(n)
        d_in = np.full(n, np.inf)
        d_out[ok] = do[px[:, 1], px[:, 0]]
        d_in[ok] = di[px[:, 1], px[:, 0]]
        out |= ok & (d_out > r)
        inside_all &= ~ok | (d_in > r)
        centre_in &= ~ok | (d_out == 0)
    out |= seen < min_views
    cls = np.where(out, 0, np.where(inside_all, 1, 2))
    if final:  # at the finest size a boundary cube is kept when its centre is in every silhouette
        cls = np.where(cls == 2, np.where(centre_in, 1, 0), cls)
    return cls


def carve_silhouettes(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, voxel_mm: float = BUILD.voxel_mm,
                      names: Sequence[str] | None = None, min_views: int | None = None,
                      bounds: tuple | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """Octree carving: (origin (3,), voxel_mm, occupancy (X, Y, Z) bool).

    ``min_views`` (default: all) is how many views must see a voxel for it to be kept;
    ``bounds`` ((3,), (3,)) mm limits the volume searched (default: around the cameras' focus)."""
    min_views = len(cameras) if min_views is None else int(min_views)
    names = list(names or [c.name for c in cameras])
    if len(cameras) < 2:
        raise InputError(None, "voxel colouring needs at least two calibrated views")
    dt_out, dt_in = [], []
    for c, m, name in zip(cameras, masks, names):
        m = np.asarray(m, bool)
        if m.shape != (c.height, c.width):
            raise InputError(name, f"silhouette is {m.shape[1]}x{m.shape[0]}, calibration says {c.width}x{c.height}")
        if not m.any():
            raise InputError(name, "the foreground of this view is empty (nothing differs from the background)")
        dt_out.append(cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5))
        dt_in.append(cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 5))
    if bounds is not None:
        blo, bhi = (np.asarray(b, dtype=np.float64) for b in bounds)
        centre, reach = (blo + bhi) / 2, float(np.max(bhi - blo)) / 2
    else:
        centre = view_centre(cameras)
        reach = np.mean([np.linalg.norm(c.centre - centre) for c in cameras])
    levels = int(np.ceil(np.log2(2 * reach / (voxel_mm * 32))))
    size = voxel_mm * 2 ** max(levels, 0)
    n0 = int(np.ceil(2 * reach / size))
    g = (np.arange(n0) - (n0 - 1) / 2) * size
    cubes = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + centre
    kept: list[tuple[np.ndarray, float]] = []
    while True:
        final = size <= voxel_mm * 1.0001
        cls = _classify(cubes, size / 2, cameras, dt_out, dt_in, final=final, min_views=min_views)
        kept.append((cubes[cls == 1], size))
        split = cubes[cls == 2]
        if final or len(split) == 0:
            break
        q = size / 4
        offs = np.array([[sx, sy, sz] for sx in (-q, q) for sy in (-q, q) for sz in (-q, q)])
        cubes = (split[:, None, :] + offs[None]).reshape(-1, 3)
        size /= 2
    if sum(len(k) for k, _ in kept) == 0:
        raise InputError(None, "the silhouettes do not intersect: the cameras see no common volume "
                               "(check the calibration units and the foreground)")
    # rasterise the octree cells into a dense grid at the finest size
    lo = np.min([k.min(0) - s / 2 for k, s in kept if len(k)], axis=0) + voxel_mm / 2
    hi = np.max([k.max(0) + s / 2 for k, s in kept if len(k)], axis=0) - voxel_mm / 2
    shape = np.rint((hi - lo) / voxel_mm).astype(int) + 1
    occ = np.zeros(shape, bool)
    for k, s in kept:
        if not len(k):
            continue
        m = int(round(s / voxel_mm))
        start = np.rint((k - s / 2 + voxel_mm / 2 - lo) / voxel_mm).astype(int)
        for dx in range(m):
            for dy in range(m):
                for dz in range(m):
                    occ[start[:, 0] + dx, start[:, 1] + dy, start[:, 2] + dz] = True
    return lo, voxel_mm, occ


# --- stage 2: photo-consistency -------------------------------------------------------
_splat = None


def _splat_kernel():
    global _splat
    if _splat is not None:
        return _splat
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

    _splat = splat
    return splat


def _observe(centres, voxel_mm, cameras, images, masks):
    """Per view: mean colour (N, 3) of the pixels each voxel owns in the z-buffer, and their count (N,)."""
    N = len(centres)
    cols = np.zeros((len(cameras), N, 3))
    cnt = np.zeros((len(cameras), N))
    for k, (c, img, m) in enumerate(zip(cameras, images, masks)):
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
                gains=None, progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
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
        cols, cnt = _observe(centres, voxel_mm, cameras, images, masks)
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
        if progress is not None:
            progress(it, len(idx), int(bad.sum()))
        if not bad.any():
            break
        occ[tuple(idx[bad].T)] = False
        carved_total += int(bad.sum())
    return occ, colors, {"photo_carved_voxels": carved_total, "photo_iterations": history,
                         "camera_gains": np.round(gains, 4).tolist()}


def voxel_colouring(cameras: Sequence[Camera], images: Sequence[np.ndarray], masks: Sequence[np.ndarray], *,
                    voxel_mm: float = BUILD.voxel_mm, photo: bool = BUILD.photo, photo_threshold: float = BUILD.photo_threshold,
                    photo_measure: str = "chroma", names: Sequence[str] | None = None, min_views: int | None = None,
                    bounds=None, progress=None) -> Hull:
    """The coloured visual hull of the silhouettes, photo-consistent unless ``photo=False``."""
    origin, vs, occ = carve_silhouettes(cameras, masks, voxel_mm=voxel_mm, names=names, min_views=min_views,
                                        bounds=bounds)
    stats = {"silhouette_voxels": int(occ.sum()), "voxel_mm": vs}
    imgs = [np.asarray(i) for i in images]
    if photo:
        occ, colors, st = carve_photo(origin, vs, occ, cameras, imgs, masks, threshold=photo_threshold,
                                      measure=photo_measure, progress=progress)
        stats.update(st)
    else:
        idx = np.argwhere(surface_mask(occ))
        cols, cnt = _observe(origin + idx * vs, vs, cameras, imgs, masks)
        seen = cnt >= 2
        gains = estimate_gains(cols, seen)
        norm = cols / gains[:, None, :]
        mean = (norm * seen[..., None]).sum(0) / np.maximum(seen.sum(0), 1)[:, None]
        colors = np.zeros(occ.shape + (3,), np.uint8)
        colors[tuple(idx.T)] = np.clip(np.rint(mean), 0, 255).astype(np.uint8)
    if not occ.any():
        raise InputError(None, "photo-consistency carved every voxel: the views disagree everywhere "
                               "(wrong calibration, or --photo-threshold too low)")
    stats["voxels"] = int(occ.sum())
    return Hull(origin, vs, occ, colors, stats)


# --- outputs ---------------------------------------------------------------------------
def to_mesh(hull: Hull, *, smooth_iterations: int = 10):
    """Surface mesh (trimesh) of the hull by marching cubes, Taubin-smoothed, vertex-coloured
    from the nearest surface voxel."""
    import trimesh
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    grid = np.pad(hull.occupied, 1).astype(np.float32)
    verts, faces, _, _ = marching_cubes(grid, level=0.5, spacing=(hull.voxel_mm,) * 3)
    verts = verts + hull.origin - hull.voxel_mm
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    if smooth_iterations:
        trimesh.smoothing.filter_taubin(mesh, iterations=smooth_iterations)
    if mesh.volume < 0:
        mesh.invert()
    sidx = hull.surface_index()
    _, nn = cKDTree(hull.centres(sidx)).query(mesh.vertices)
    rgb = hull.colors[tuple(sidx[nn].T)]
    mesh.visual.vertex_colors = np.c_[rgb, np.full(len(rgb), 255, np.uint8)]
    return mesh


def export_voxels_ply(hull: Hull, path, *, surface_only: bool = True) -> None:
    """Coloured voxel centres as a PLY point cloud (MeshLab, Open3D)."""
    import trimesh

    from .fileio import atomic_path

    idx = hull.surface_index() if surface_only else np.argwhere(hull.occupied)
    pts = trimesh.PointCloud(hull.centres(idx), colors=np.c_[hull.colors[tuple(idx.T)], np.full(len(idx), 255, np.uint8)])
    with atomic_path(path) as tmp:
        pts.export(tmp, file_type="ply")
