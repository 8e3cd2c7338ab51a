"""Cameras of different image sizes in one tracker: each view padded to one size, and its own pixels.

The tracker holds its views as one ``(C, H, W)`` stack at the working level. When the cameras'
images differ in size, each view is padded with zeros at the right and the bottom to the largest
height and width (``pad_views``); a camera's intrinsics are unchanged by that (pixel ``(x, y)``
is the same pixel, its principal point where it was), and each camera keeps its own image size,
scaled by the working scale like its image (``recon.camera.Camera.scaled``). A padded pixel is
nobody's and counts nowhere:

* gradual sampling draws each view from a block grid of the view's own size
  (``track.sampling.GradualSampler``), so no layer samples one;
* ``track.energy.ParticleEnergy`` drops any from the pixel sets it is given (the refinement's
  region is made on the padded grid) and scores each view on its own pixels only: the
  likelihoods' density grids and whole-image histograms leave them out (``Observation.sizes``),
  the pixels a body covers beyond a view's own image are dropped (``keep_covered``), and a
  coarser level averages each of its pixels over the view's own working pixels (``own_average``,
  ``own_members``; a level's own size is ``level_sizes``);
* silhouettes and their IoUs are made on each view's own image (``crop``).

A view's own pixels are the top-left ``h x w`` rectangle of the stack at every level, so a view's
energy in a tracker of cameras of different sizes equals, bit for bit, its energy in a tracker of
that camera alone (painting the same colours: a texture is taken at one mip level for all the
views, ``track.views.surface_texture``). With cameras of one size none of this runs: ``sizes_of``
is None and every caller takes the path it took before (the same energies, bit for bit).
"""
from __future__ import annotations

import numpy as np

from recon.raster_points import Covered


def sizes_of(cameras) -> np.ndarray | None:
    """(C, 2) int64 height and width of each camera's image, or None when they are all one size."""
    s = np.array([(c.height, c.width) for c in cameras], np.int64).reshape(-1, 2)
    return None if len({tuple(v) for v in s}) <= 1 else s


def padded_shape(cameras) -> tuple[int, int]:
    """(H, W): the largest height and width of the cameras' images."""
    return max(c.height for c in cameras), max(c.width for c in cameras)


def pad_views(images, shape: tuple[int, int], sizes: np.ndarray | None = None) -> np.ndarray:
    """``(C, H, W, ...)``: images ``(h_c, w_c, ...)`` each at the top left of zeros of ``shape``
    ``(H, W)``; ValueError for one larger than ``shape`` or (``sizes (C, 2)``) not of its size."""
    H, W = shape
    first = np.asarray(images[0])
    out = np.zeros((len(images), H, W) + first.shape[2:], first.dtype)
    for c, im in enumerate(images):
        h, w = np.shape(im)[:2]
        if h > H or w > W or (sizes is not None and (h, w) != tuple(sizes[c])):
            want = f"{sizes[c][1]}x{sizes[c][0]}" if sizes is not None else f"at most {W}x{H}"
            raise ValueError(f"view {c} is {w}x{h}, must be {want}")
        out[c, :h, :w] = im
    return out


def per_view(fn, images: np.ndarray, backgrounds: np.ndarray, sizes: np.ndarray | None) -> np.ndarray:
    """``(C, H, W, ...)``: ``fn(image, background)`` of each view, on the view's own top-left
    ``h x w`` (``sizes (C, 2)``) and padded back with zeros, so that a padded view's padding never
    takes part (a background subtraction, a dilation); on the whole images when ``sizes`` is None."""
    if sizes is None:
        return np.stack([fn(a, b) for a, b in zip(images, backgrounds, strict=True)])
    return pad_views([fn(crop(a, s), crop(b, s)) for a, b, s in zip(images, backgrounds, sizes, strict=True)],
                     images.shape[1:3])


def valid_masks(sizes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(C, H * W) bool: each view's own pixels (its top-left ``h x w``) in the padded flat indices."""
    H, W = shape
    yy, xx = np.divmod(np.arange(H * W), W)
    return np.stack([(yy < h) & (xx < w) for h, w in np.asarray(sizes)])


def level_sizes(sizes: np.ndarray, factor: float) -> np.ndarray:
    """(C, 2): each view's own size at a level ``factor`` times coarser than the working level
    (``track.levels.level_map``'s pixels: working row ``y`` falls in level row ``int((y + 0.5) / factor)``)."""
    s = np.asarray(sizes, np.int64)
    return s if factor == 1.0 else ((s - 0.5) / factor).astype(np.int64) + 1


def crop(image: np.ndarray, size) -> np.ndarray:
    """The view's own ``size`` (h, w) of a padded ``image (H, W, ...)`` (the top-left rectangle)."""
    return image[:int(size[0]), :int(size[1])]


def own_pixels(pixels: list[np.ndarray], valid: np.ndarray | None) -> tuple[list[np.ndarray], list | None]:
    """``pixels`` (flat indices per view) without the padded ones, and per view the mask of those
    kept (None: ``valid`` is None, nothing to drop)."""
    if valid is None:
        return pixels, None
    keep = [v[np.asarray(p, np.int64)] for p, v in zip(pixels, valid, strict=True)]
    return [np.asarray(p)[k] for p, k in zip(pixels, keep, strict=True)], keep


def restore(values: list[np.ndarray], keep: list | None) -> list[np.ndarray]:
    """Per-pixel ``values`` of the kept pixels (``own_pixels``) put back at the pixels given, zero
    at the dropped ones."""
    if keep is None:
        return values
    out = []
    for v, k in zip(values, keep, strict=True):
        full = np.zeros(len(k), np.asarray(v).dtype)
        full[k] = v
        out.append(full)
    return out


def own_members(members: tuple[np.ndarray, np.ndarray], valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A view's level pixels' working pixels (``LevelMap.members``: grouped, their starts) without
    the padded ones; each group keeps at least the own pixel it was found from."""
    work, first = members
    keep = valid[work]
    return work[keep], np.r_[0, np.cumsum(keep)][first]


def own_average(level_map, values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``LevelMap.average`` of one view's ``values (H*W, D)`` over its own working pixels only
    (``valid (H*W,)``): ``(h*w, D)`` float32, zero at level pixels with none of them."""
    sel = level_map.order[valid[level_map.order]]
    n = np.bincount(level_map.of[sel], minlength=level_map.height * level_map.width)
    starts = np.r_[0, np.cumsum(n)][:-1]
    out = np.zeros((len(n), values.shape[-1]), np.float32)
    some = n > 0
    out[some] = np.add.reduceat(np.asarray(values, np.float32)[sel], starts[some], axis=0) / n[some, None].astype(np.float32)
    return out


def keep_covered(covered: Covered, valid: np.ndarray) -> Covered:
    """``covered`` (one view's items, packed: ``Covered.items``) without the pixels outside the
    view's own image (``valid (H*W,)``), each item's pixels still in order."""
    keep = valid[covered.pixel]
    item = np.repeat(np.arange(len(covered.count)), covered.count)
    count = np.bincount(item[keep], minlength=len(covered.count)).astype(np.int64)
    return Covered(count, np.r_[0, np.cumsum(count)][:-1].astype(np.int64), covered.pixel[keep], covered.colour[keep])
