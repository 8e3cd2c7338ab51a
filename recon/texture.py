"""A texture for the template: a UV atlas by xatlas and an image baked from the views.

* ``make_atlas``: xatlas cuts the mesh into charts along natural seams and packs them into a
  square image with ``padding`` texels between charts (against bleeding when the texture is
  filtered or mip-mapped).
* ``uv_raster``: which face covers each texel centre, and where in it (barycentric
  coordinates); a numba kernel beside the slow reference ``uv_raster_reference``.
* ``bake_texture``: each texel is a point on the surface (its face's vertices blended by its
  barycentric coordinates, normal likewise), coloured by the same rules as the vertex bake
  (``recon.bake.bake_points``: z-buffer visibility, cos^2 weights, foreground only, gains
  divided out); a texel that no view sees takes the colour of the nearest seen texel on the
  surface (straight-line distance between surface points, the paper's nearest-visible rule in
  texture space); texels outside every chart take the colour of the nearest chart texel in the
  image, so filtering across a chart's edge reads the chart's own colour;
* ``mip_image``: coarser levels for the tracker, each averaging chart texels only.
* ``sample_texture``: bilinear texture lookup at UVs.
"""
from __future__ import annotations

from typing import Sequence

import numba as nb
import numpy as np

from .template import Template, Texture


def make_atlas(vertices: np.ndarray, faces: np.ndarray, *, size: int = 1024, padding: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(uvs (U, 2) float32 in [0, 1], uv_faces (F, 3) int64): a UV atlas of the mesh for a
    ``size`` x ``size`` texture (xatlas; charts ``padding`` texels apart).

    The charts' scale (texels per unit length) is set so that they pack into one atlas of
    exactly ``size`` x ``size``; xatlas's UVs are in units of that atlas."""
    import xatlas

    if size < 16:
        raise ValueError(f"texture size must be at least 16 texels, got {size}")
    V, F = np.asarray(vertices, np.float32), np.asarray(faces, np.uint32)

    def pack(texels_per_unit: float, padding: int):
        atlas = xatlas.Atlas()
        atlas.add_mesh(V, F)
        opts = xatlas.PackOptions()
        opts.resolution = int(size)
        opts.padding = int(padding)
        opts.bilinear = True
        opts.texels_per_unit = float(texels_per_unit)
        atlas.generate(pack_options=opts)
        return atlas

    # xatlas's own estimate of the scale misses the size (1455 x 1233 for 1024); rescaled, it
    # packs into exactly size x size, in one atlas once the scale is small enough; the padding
    # takes room of its own, so a small texture halves it until the charts fit
    first = pack(0.0, padding)
    tpu = first.texels_per_unit * 0.97 * size / max(first.width, first.height)
    pad = int(padding)
    while True:
        for _ in range(8):
            atlas = pack(tpu, pad)
            if atlas.atlas_count == 1 and (atlas.width, atlas.height) == (size, size):
                break
            tpu *= 0.9
        else:
            if pad <= 1:
                raise ValueError(f"the mesh's {first.chart_count} charts do not fit a {size}x{size} texture")
            pad //= 2
            continue
        break
    vmap, idx, uvs = atlas[0]
    if idx.shape != np.shape(faces) or not np.array_equal(vmap[idx], faces):
        raise RuntimeError("xatlas changed the faces' order or corners")  # its output is face for face
    uv = np.asarray(uvs, np.float64)
    uv[:, 1] = 1.0 - uv[:, 1]   # xatlas's v runs up the atlas; ours (glTF's) down the image
    return np.clip(uv, 0.0, 1.0).astype(np.float32), np.asarray(idx, np.int64)


@nb.njit(cache=True)
def _uv_raster(tri, H, W, face, bary):
    eps = 1e-7
    for f in range(tri.shape[0]):
        x0, y0 = tri[f, 0, 0], tri[f, 0, 1]
        x1, y1 = tri[f, 1, 0], tri[f, 1, 1]
        x2, y2 = tri[f, 2, 0], tri[f, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        xmin = max(int(np.floor(min(x0, x1, x2) - 0.5)), 0)
        xmax = min(int(np.ceil(max(x0, x1, x2) - 0.5)), W - 1)
        ymin = max(int(np.floor(min(y0, y1, y2) - 0.5)), 0)
        ymax = min(int(np.ceil(max(y0, y1, y2) - 0.5)), H - 1)
        for y in range(ymin, ymax + 1):
            py = y + 0.5
            for x in range(xmin, xmax + 1):
                px = x + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 >= -eps and w1 >= -eps and w2 >= -eps:
                    face[y, x] = f
                    bary[y, x, 0] = w0
                    bary[y, x, 1] = w1
                    bary[y, x, 2] = w2


def _texel_triangles(uvs, uv_faces, H, W):
    uv = np.asarray(uvs, np.float64)[np.asarray(uv_faces)]          # (F, 3, 2)
    return np.ascontiguousarray(uv * np.array([W, H], np.float64))


def uv_raster(uvs: np.ndarray, uv_faces: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(face (H, W) int64, -1 where no chart; barycentric (H, W, 3) float64): the face whose UV
    triangle covers each texel centre, and where (on a chart edge, the later face wins)."""
    face = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 3))
    _uv_raster(_texel_triangles(uvs, uv_faces, height, width), height, width, face, bary)
    return face, bary


def uv_raster_reference(uvs, uv_faces, height, width):
    """Slow reference of ``uv_raster``: every face tested against every texel of its box, in NumPy."""
    tri = _texel_triangles(uvs, uv_faces, height, width)
    face = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 3))
    for f, t in enumerate(tri):
        (x0, y0), (x1, y1), (x2, y2) = t
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        xs = np.arange(max(int(np.floor(t[:, 0].min() - 0.5)), 0), min(int(np.ceil(t[:, 0].max() - 0.5)), width - 1) + 1)
        ys = np.arange(max(int(np.floor(t[:, 1].min() - 0.5)), 0), min(int(np.ceil(t[:, 1].max() - 0.5)), height - 1) + 1)
        X, Y = np.meshgrid(xs + 0.5, ys + 0.5)
        w0 = ((x1 - X) * (y2 - Y) - (x2 - X) * (y1 - Y)) / area
        w1 = ((x2 - X) * (y0 - Y) - (x0 - X) * (y2 - Y)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-7) & (w1 >= -1e-7) & (w2 >= -1e-7)
        yy, xx = np.nonzero(inside)
        face[ys[yy], xs[xx]] = f
        bary[ys[yy], xs[xx]] = np.stack([w0[inside], w1[inside], w2[inside]], axis=1)
    return face, bary


def texel_points(vertices, faces, face, bary, normals=None):
    """(points (T, 3), unit normals (T, 3) or None, texel indices (T,) into the flat image) of the
    texels that a chart covers."""
    idx = np.flatnonzero(face.ravel() >= 0)
    f = face.ravel()[idx]
    b = bary.reshape(-1, 3)[idx]
    corners = np.asarray(faces)[f]
    P = np.einsum("tk,tkc->tc", b, np.asarray(vertices)[corners])
    N = None
    if normals is not None:
        N = np.einsum("tk,tkc->tc", b, np.asarray(normals)[corners])
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    return P, N, idx


def bake_texture(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, uv_faces: np.ndarray,
                 cameras: Sequence, images: Sequence[np.ndarray], masks: Sequence[np.ndarray] | None = None, *,
                 size: int = 1024, gains: np.ndarray | None = None, min_cos: float = 0.15,
                 power: float = 2.0, offset_mm: float = 0.0, offset_step_mm: float = 1.0,
                 offset_smooth_mm: float = 100.0) -> tuple[Texture, dict]:
    """(Texture, figures): the views baked into a ``size`` x ``size`` image over the atlas
    (``vertices`` posed as captured; see the module docstring). With ``offset_mm`` > 0, each texel
    takes its colour where the views agree best within ``offset_mm`` along its normal
    (``recon.bake_offsets``). Figures: texels on charts, the fraction of them that some view saw,
    and the offsets' figures."""
    from .bake import bake_points, fill_unseen, view_weights
    from .bake_offsets import photo_offsets
    from .mesh import vertex_normals
    from .raster import rasterize

    V = np.asarray(vertices, np.float64)
    face, bary = uv_raster(uvs, uv_faces, size, size)
    P, N, idx = texel_points(V, faces, face, bary, vertex_normals(V, faces))
    rasters = [rasterize(cam, V, faces) for cam in cameras]
    offsets, figures, W = None, {}, None
    if offset_mm > 0:
        W = view_weights(P, N, cameras, masks, rasters, min_cos=min_cos, power=power)
        offsets, figures = photo_offsets(V, faces, P, N, face.ravel()[idx], bary.reshape(-1, 3)[idx], W, cameras, images,
                                         gains=gains, max_mm=offset_mm, step_mm=offset_step_mm,
                                         smooth_mm=offset_smooth_mm)
    colours, seen = bake_points(P, N, cameras, images, masks, rasters, gains=gains, min_cos=min_cos, power=power,
                                offsets=offsets, weights=W)
    colours = fill_unseen(P, colours, seen)
    img = np.zeros((size * size, 3))
    img[idx] = colours
    img = fill_from_nearest(img.reshape(size, size, 3), face < 0)
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return Texture(uvs, uv_faces, image), {"texels": int(len(idx)), "seen_fraction": float(seen.mean()) if len(seen) else 0.0,
                                           **figures}


def transfer_texture(source: Template, vertices: np.ndarray, faces: np.ndarray, *, size: int | None = None) -> Texture:
    """A texture for another mesh of the same surface (``vertices (V, 3)``, ``faces (F, 3)``, e.g.
    a decimation of ``source``): a new atlas (``make_atlas``, ``size`` x ``size``, default the
    source's), each texel given the source texture's colour at the closest point of the source
    surface (Open3D's closest points), texels off the charts the nearest chart texel's."""
    import open3d as o3d

    from .mesh import surface_barycentrics

    if source.texture is None:
        raise ValueError("the source template has no texture")
    size = int(size or source.texture.image.shape[0])
    V = np.asarray(vertices, np.float64)
    uvs, uv_faces = make_atlas(V, faces, size=size)
    face, bary = uv_raster(uvs, uv_faces, size, size)
    P, _, idx = texel_points(V, faces, face, bary)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(source.vertices.astype(np.float32)),
                        o3d.core.Tensor(source.faces.astype(np.uint32)))
    hit = scene.compute_closest_points(o3d.core.Tensor(P.astype(np.float32)))
    tri = hit["primitive_ids"].numpy().astype(np.int64)
    b = surface_barycentrics(source.vertices, source.faces, tri, hit["points"].numpy())
    uv = np.einsum("tk,tkc->tc", b, source.texture.uvs[source.texture.uv_faces[tri]].astype(np.float64))
    img = np.zeros((size * size, 3))
    img[idx] = sample_texture(source.texture.image, uv)
    img = fill_from_nearest(img.reshape(size, size, 3), face < 0)
    return Texture(uvs, uv_faces, np.clip(np.rint(img), 0, 255).astype(np.uint8))


def fill_from_nearest(image: np.ndarray, empty: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) with each ``empty`` texel given the colour of the nearest texel that is
    not (in the image plane; in place)."""
    from scipy.ndimage import distance_transform_edt

    if empty.any() and (~empty).any():
        _, (iy, ix) = distance_transform_edt(empty, return_indices=True)
        image[empty] = image[iy[empty], ix[empty]]
    return image


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(..., 3) float: bilinear samples of ``image`` at ``uv`` (..., 2) (see Texture's convention)."""
    from .bake import bilinear_samples

    H, W = image.shape[:2]
    uv = np.asarray(uv, np.float64)
    px = np.stack([uv[..., 0] * W - 0.5, uv[..., 1] * H - 0.5], axis=-1).reshape(-1, 2)
    return bilinear_samples(np.asarray(image, np.float32), px).reshape(uv.shape[:-1] + (3,))


def surface_samples(template_vertices, faces, texture: Texture, n: int = 20_000, seed: int = 0):
    """(points (n, 3), colours (n, 3) float): area-uniform points on the surface and the
    texture's colour at each."""
    import trimesh

    mesh = trimesh.Trimesh(template_vertices, faces, process=False)
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=seed)
    b = trimesh.triangles.points_to_barycentric(mesh.triangles[fi], pts)
    uv = np.einsum("nk,nkc->nc", np.clip(b, 0, 1), texture.uvs[texture.uv_faces[fi]].astype(np.float64))
    return pts, sample_texture(texture.image, uv)


def texel_mm(vertices: np.ndarray, faces: np.ndarray, charts: np.ndarray) -> float:
    """The side of one texel on the surface, mm: sqrt(surface area / texels the charts cover),
    ``charts`` the (H, W) mask of chart texels (``chart_mask``)."""
    import trimesh

    covered = max(int(np.count_nonzero(charts)), 1)
    return float(np.sqrt(trimesh.Trimesh(vertices, faces, process=False).area / covered))


def mip_level(texel: float, pixel: float, levels: int) -> int:
    """The mip level (0: full size, each next one half as wide) whose texels are closest to
    ``pixel`` mm on the surface, for texels of ``texel`` mm at level 0; in [0, levels - 1]."""
    if not (texel > 0 and pixel > 0):
        return 0
    return int(np.clip(np.round(np.log2(pixel / texel)), 0, levels - 1))


def chart_mask(texture: Texture) -> np.ndarray:
    """(H, W) bool: the texels a chart covers."""
    face, _ = uv_raster(texture.uvs, texture.uv_faces, *texture.image.shape[:2])
    return face >= 0


def mip_image(image: np.ndarray, level: int, mask: np.ndarray | None = None) -> np.ndarray:
    """``image`` box-filtered to 1 / 2**level of its size (each texel the mean of the 2x2 below).
    With ``mask`` (the chart texels), a texel is the mean of the chart texels below it only, and
    texels with none take the nearest chart texel's colour, so that no colour bleeds from one
    chart into another however coarse the level."""
    import cv2

    out = np.asarray(image, np.float32)
    w = np.ones(out.shape[:2], np.float32) if mask is None else np.asarray(mask, np.float32)
    for _ in range(int(level)):
        if min(out.shape[:2]) < 2:
            break
        size = (out.shape[1] // 2, out.shape[0] // 2)
        num = cv2.resize(out * w[..., None], size, interpolation=cv2.INTER_AREA)
        w = cv2.resize(w, size, interpolation=cv2.INTER_AREA)
        out = np.where(w[..., None] > 0, num / np.maximum(w[..., None], 1e-12), 0.0).astype(np.float32)
    if mask is not None:
        out = fill_from_nearest(np.array(out), w <= 0)
    return out
