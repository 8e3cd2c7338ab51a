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
3. **One subject.** A prop that the background images lack is foreground in every view and so
   has a hull of its own; the hull keeps its largest connected part and whatever lies within
   ``gap_mm`` of it (a hand the silhouettes cut off), and drops the rest (``keep_subject``).
4. The result is a dense occupancy grid with a colour per surface voxel; ``to_mesh`` turns it
   into a surface mesh by marching cubes (scikit-image).

Views that do not see a voxel (it projects outside the image) neither carve nor colour it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .camera import Camera, view_centre
from .errors import InputError
from .photo import carve_photo, estimate_gains, observe_voxels, surface_mask
from .settings import BUILD
from .silhouette import outline_distances


@dataclass
class Hull:
    """A coloured visual hull: ``occupied`` (X, Y, Z) bool grid of cubes ``voxel_mm`` wide, voxel (0, 0, 0) centred
    at ``origin`` (3,) mm, ``colors`` (X, Y, Z, 3) uint8 (meaningful on the surface) and the build's ``stats``."""
    origin: np.ndarray          # (3,) mm, centre of voxel (0, 0, 0)
    voxel_mm: float
    occupied: np.ndarray        # (X, Y, Z) bool
    colors: np.ndarray          # (X, Y, Z, 3) uint8, meaningful on the surface
    stats: dict = field(default_factory=dict)

    def centres(self, index: np.ndarray | None = None) -> np.ndarray:
        """Centres (N, 3) mm of the voxels at grid indices ``index`` (N, 3) (default: every occupied voxel)."""
        idx = np.argwhere(self.occupied) if index is None else index
        return self.origin + idx * self.voxel_mm

    @property
    def volume_mm3(self) -> float:
        """The occupied volume in mm^3."""
        return float(self.occupied.sum()) * self.voxel_mm ** 3

    def surface_index(self) -> np.ndarray:
        """Grid indices (N, 3) of the surface voxels (occupied, with an empty 6-neighbour)."""
        return np.argwhere(surface_mask(self.occupied))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) centre of the occupied voxels, each (3,) mm; the hull must hold a voxel."""
        idx = np.argwhere(self.occupied)
        return self.origin + idx.min(0) * self.voxel_mm, self.origin + idx.max(0) * self.voxel_mm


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
    for c, do, di in zip(cameras, dt_out, dt_in, strict=True):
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
    for c, m, name in zip(cameras, masks, names, strict=True):
        m = np.asarray(m, bool)
        if m.shape != (c.height, c.width):
            raise InputError(name, f"silhouette is {m.shape[1]}x{m.shape[0]}, calibration says {c.width}x{c.height}")
        if not m.any():
            raise InputError(name, "the foreground of this view is empty (nothing differs from the background)")
        outside, inside = outline_distances(m)
        dt_out.append(outside)
        dt_in.append(inside)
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


def keep_subject(occ: np.ndarray, voxel_mm: float, *, gap_mm: float = 150.0) -> tuple[np.ndarray, dict]:
    """(occupancy, stats): the largest 26-connected part of ``occ`` and every part within
    ``gap_mm`` of it; the stats count the parts and voxels dropped."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    lab, n = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    if n <= 1:
        return occ, {"stray_parts": 0, "stray_voxels": 0}
    sizes = np.bincount(lab.ravel())[1:]
    main = int(np.argmax(sizes)) + 1
    surf = surface_mask(occ)
    tree = cKDTree(np.argwhere(surf & (lab == main)))
    keep = np.zeros(n + 1, bool)
    keep[main] = True
    idx = np.argwhere(surf & (lab != main))
    d, _ = tree.query(idx, distance_upper_bound=gap_mm / voxel_mm + 1e-6)
    near = np.unique(lab[tuple(idx[np.isfinite(d)].T)])
    keep[near] = True
    dropped = ~keep[1:]
    return keep[lab], {"stray_parts": int(dropped.sum()), "stray_voxels": int(sizes[dropped].sum())}


def voxel_colouring(cameras: Sequence[Camera], images: Sequence[np.ndarray], masks: Sequence[np.ndarray], *,
                    voxel_mm: float = BUILD.voxel_mm, photo: bool = BUILD.photo, photo_threshold: float = BUILD.photo_threshold,
                    photo_measure: str = "chroma", names: Sequence[str] | None = None, min_views: int | None = None,
                    bounds=None, say=None, subject_only: bool = True) -> Hull:
    """The coloured visual hull of the silhouettes, photo-consistent unless ``photo=False``;
    ``subject_only``: without the parts far from the largest one (``keep_subject``)."""
    origin, vs, occ = carve_silhouettes(cameras, masks, voxel_mm=voxel_mm, names=names, min_views=min_views,
                                        bounds=bounds)
    stats = {"silhouette_voxels": int(occ.sum()), "voxel_mm": vs}
    if subject_only:
        occ, st = keep_subject(occ, vs)
        stats.update(st)
    imgs = [np.asarray(i) for i in images]
    if photo:
        occ, colors, st = carve_photo(origin, vs, occ, cameras, imgs, masks, threshold=photo_threshold,
                                      measure=photo_measure, say=say)
        stats.update(st)
    else:
        idx = np.argwhere(surface_mask(occ))
        cols, cnt = observe_voxels(origin + idx * vs, vs, cameras, imgs, masks)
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
