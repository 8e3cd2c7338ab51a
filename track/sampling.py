"""Gradual sampling (the paper's section 3.2, eq. 4-5): which pixels each layer evaluates.

Each view's image (at the working level, ``H x W``) is cut into square blocks (``BlockGrid``).
After a layer, the per-pixel errors of the pixels it evaluated (averaged over the particles) give
each block an error; a block no pixel of which was evaluated keeps the error it had (errors are
carried forward, not zeroed). The next layer evaluates, in block ``i``,

    NEP_i = N_i * eta_i * decay(d_i),      eta_i = beta_m * err_i / max_j err_j          (eq. 4-5)

pixels, drawn without replacement. ``d_i`` is the distance of the block from the body and
``decay`` is 1 up to ``sigma`` and a Gaussian beyond it, continuous at ``sigma``:
``exp(-(d^2 - sigma^2) / (2 sigma^2))``. (Eq. 4 as printed multiplies by the density
``1 / sqrt(2 pi sigma^2)``, which in pixel units drops every block beyond sigma to ~0.5 % and
starves the extremities; the continuous form keeps the paper's intent.) Two ways to measure
``d_i`` (``distance``):

* ``"silhouette"`` (default): the distance from the block to the nearest block that the
  particles' projected bodies touch, ``sigma`` a margin in pixels;
* ``"centroid"`` (the paper): the distance from the body's projected centroid ``C_bo``, with
  ``sigma`` per view the radius that encloses the projected body.

Floors keep every body part seen: each block the body touches gets at least ``min_block``
pixels, and each view at least ``min_view`` pixels in all (scaled up in proportion).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class BlockGrid:
    """Square blocks over an ``height x width`` image; pixels are flat indices ``y * width + x``.

    ``block_of (H*W,)`` block of each pixel; ``order (H*W,)`` pixels sorted by block, block ``i``'s
    being ``order[starts[i]:starts[i + 1]]``; ``centres (nb, 2)`` x, y of each block's centre;
    ``sizes (nb,)`` pixels per block."""
    height: int
    width: int
    block: int
    rows: int
    cols: int
    block_of: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    centres: np.ndarray
    sizes: np.ndarray

    @property
    def n_blocks(self) -> int:
        """The number of blocks, rows x cols."""
        return self.rows * self.cols


def block_grid(height: int, width: int, block: int) -> BlockGrid:
    """The grid of ``block`` x ``block`` pixel blocks over an image (the last row/column may be smaller)."""
    if height < 1 or width < 1 or block < 1:
        raise ValueError(f"need a positive image size and block, got {height}x{width}, block {block}")
    rows, cols = -(-height // block), -(-width // block)
    yy, xx = np.mgrid[0:height, 0:width]
    block_of = ((yy // block) * cols + xx // block).ravel()
    order = np.argsort(block_of, kind="stable")
    sizes = np.bincount(block_of, minlength=rows * cols)
    starts = np.r_[0, np.cumsum(sizes)]
    k = np.arange(rows * cols)
    x0, y0 = (k % cols) * block, (k // cols) * block
    centres = np.c_[(x0 + np.minimum(x0 + block, width)) / 2.0, (y0 + np.minimum(y0 + block, height)) / 2.0]
    return BlockGrid(height, width, block, rows, cols, block_of, order, starts, centres, sizes)


def decay(distance: np.ndarray, sigma: float) -> np.ndarray:
    """1 for ``distance < sigma``, ``exp(-(d^2 - sigma^2) / (2 sigma^2))`` beyond (continuous at sigma)."""
    d = np.asarray(distance, float)
    s = max(float(sigma), 1e-9)
    return np.where(d < s, 1.0, np.exp(-(d * d - s * s) / (2 * s * s)))


def touched_blocks(grid: BlockGrid, uv: np.ndarray) -> np.ndarray:
    """(rows, cols) bool: blocks holding any of the projected points ``uv (..., 2)`` (x, y pixels)."""
    p = np.asarray(uv, float).reshape(-1, 2)
    ok = np.isfinite(p).all(1) & (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] < grid.width) & (p[:, 1] < grid.height)
    occ = np.zeros((grid.rows, grid.cols), bool)
    b = grid.block
    occ[(p[ok, 1] // b).astype(int), (p[ok, 0] // b).astype(int)] = True
    return occ


def silhouette_distance(grid: BlockGrid, uv: np.ndarray) -> np.ndarray:
    """(nb,) distance in pixels from each block to the nearest block touched by ``uv (..., 2)``
    (0 for a touched block; ``inf`` when no point falls in the image)."""
    occ = touched_blocks(grid, uv)
    if not occ.any():
        return np.full(grid.n_blocks, np.inf)
    d = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return d.ravel().astype(float) * grid.block


def centroid_distance(grid: BlockGrid, uv: np.ndarray) -> tuple[np.ndarray, float]:
    """The paper's form: (nb,) distance from each block centre to the centroid ``C_bo`` of the
    projected points ``uv (M, 2)``, and the radius that encloses 95 % of them."""
    p = np.asarray(uv, float).reshape(-1, 2)
    c = p.mean(0)
    r = float(np.quantile(np.linalg.norm(p - c, axis=1), 0.95))
    return np.linalg.norm(grid.centres - c, axis=1), r


def nep(grid: BlockGrid, block_errors: np.ndarray | None, beta: float, distance: np.ndarray, sigma: float, *,
        min_block: int = 0, min_view: int = 0) -> np.ndarray:
    """Pixels to draw per block ``(nb,)`` int, from eq. (4)-(5) and the floors.

    ``block_errors (nb,)`` last layer's errors (``None``: the first layer, every block alike);
    ``distance (nb,)`` each block's distance from the body (px); blocks at distance 0 are the
    body's and get at least ``min_block`` pixels; the view gets at least ``min_view`` in all."""
    n = grid.sizes.astype(float)
    if block_errors is None:
        ratio = np.ones(grid.n_blocks)
    else:
        e = np.asarray(block_errors, float)
        ratio = e / e.max() if e.max() > 0 else np.ones(grid.n_blocks)
    want = n * beta * ratio * decay(distance, sigma)
    k = np.floor(want + 0.5)
    k = np.where(np.asarray(distance) <= 0, np.maximum(k, min_block), k)
    k = np.minimum(k, n)
    if k.sum() < min_view and np.any(want > 0):
        # scale the wanted counts up until the view has min_view pixels (blocks fill to their size)
        def count(f):
            return np.minimum(np.maximum(k, np.floor(want * f + 0.5)), n)
        lo, hi = 0.0, 60.0                        # log of the scale factor
        if count(np.exp(hi)).sum() < min_view:
            return count(np.exp(hi)).astype(np.int64)
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if count(np.exp(mid)).sum() < min_view else (lo, mid)
        k = count(np.exp(hi))
    return k.astype(np.int64)


def frame_permutation(grid: BlockGrid, rng: np.random.Generator) -> np.ndarray:
    """``order`` with each block's pixels in a random order (once per frame and view)."""
    keys = rng.random(grid.height * grid.width)
    perm = np.lexsort((keys[grid.order], grid.block_of[grid.order]))
    return grid.order[perm]


def draw(grid: BlockGrid, counts: np.ndarray, perm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sorted flat pixel indices: ``counts[i]`` distinct pixels of block ``i``, a random run of
    the block's pixels in ``perm`` (see ``frame_permutation``) from a random start."""
    counts = np.asarray(counts, np.int64)
    if counts.shape != (grid.n_blocks,) or np.any(counts < 0) or np.any(counts > grid.sizes):
        raise ValueError("counts must be (n_blocks,) between 0 and each block's size")
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    blk = np.repeat(np.arange(grid.n_blocks), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    j = np.arange(total) - first
    size = grid.sizes[blk]
    off = rng.integers(0, np.maximum(grid.sizes, 1))[blk]
    return np.sort(perm[grid.starts[blk] + (off + j) % size])


def block_errors(grid: BlockGrid, pixels: np.ndarray, errors: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """(nb,) mean error of each block over ``pixels (K,)`` with ``errors (K,)``; a block with no
    evaluated pixel keeps its ``previous`` error (0 when there is none)."""
    blk = grid.block_of[np.asarray(pixels, np.int64)]
    s = np.bincount(blk, weights=np.asarray(errors, float), minlength=grid.n_blocks)
    c = np.bincount(blk, minlength=grid.n_blocks)
    prev = np.zeros(grid.n_blocks) if previous is None else np.asarray(previous, float)
    return np.where(c > 0, s / np.maximum(c, 1), prev)


def body_region(grid: BlockGrid, uv: np.ndarray, margin_px: float) -> np.ndarray:
    """Sorted flat pixels of the blocks within ``margin_px`` of the blocks that the projected
    points ``uv (..., 2)`` touch: where a pose near them can change the synthesised view."""
    near = np.flatnonzero(silhouette_distance(grid, uv) <= margin_px)
    return np.sort(np.concatenate([grid.order[grid.starts[b]:grid.starts[b + 1]] for b in near])) \
        if len(near) else np.zeros(0, np.int64)


@dataclass(frozen=True)
class SamplingConfig:
    """Gradual sampling's settings (pixels at the working level)."""
    block: int = 16
    beta_first: float = 1.0          # beta_m falls linearly over the layers
    beta_last: float = 0.2
    blur_first: float = 2.0          # Gaussian blur sigma (px), first layer -> last
    blur_last: float = 0.0
    distance: str = "silhouette"     # "silhouette" or "centroid" (the paper's C_bo)
    sigma_px: float = 24.0           # silhouette distance: the margin kept at full weight
    min_block: int = 4               # floor per block the body touches
    min_view: int = 600              # floor per view

    def check(self) -> None:
        """ValueError for a setting out of range."""
        if self.block < 2:
            raise ValueError("block must be at least 2 pixels")
        if not (0 < self.beta_last <= 1 and 0 < self.beta_first <= 1):
            raise ValueError("beta_first and beta_last must be in (0, 1]")
        if self.blur_first < 0 or self.blur_last < 0:
            raise ValueError("blur must be >= 0")
        if self.distance not in ("silhouette", "centroid"):
            raise ValueError(f"distance must be 'silhouette' or 'centroid', got {self.distance!r}")
        if self.sigma_px <= 0 or self.min_block < 0 or self.min_view < 0:
            raise ValueError("sigma_px must be > 0, min_block and min_view >= 0")

    def schedule(self, m: int, layers: int) -> tuple[float, float]:
        """(beta_m, blur_m) of layer ``m`` (0-based) of ``layers``."""
        t = m / max(layers - 1, 1)
        return (self.beta_first + (self.beta_last - self.beta_first) * t,
                self.blur_first + (self.blur_last - self.blur_first) * t)


class GradualSampler:
    """Per frame: the pixels of every view for each layer, and the block errors between layers.
    Pixels are flat indices into ``height x width`` images; with ``sizes (C, 2)`` (views of
    different sizes padded to ``height x width`` at the right and bottom: ``track.padding``) view
    ``c`` is drawn from a grid of its own ``h x w`` (``grids[c]``), so no padded pixel is ever drawn.
    ``grid`` is the ``height x width`` one."""

    def __init__(self, config: SamplingConfig, height: int, width: int, n_views: int, sizes=None):
        config.check()
        self.config = config
        self.grid = block_grid(height, width, config.block)
        self.grids = [self.grid] * n_views if sizes is None else [block_grid(int(h), int(w), config.block)
                                                                 for h, w in sizes]
        self.n_views = n_views
        self._errors: list[np.ndarray | None] = [None] * n_views
        self._perm: list[np.ndarray] = []

    def start_frame(self, rng: np.random.Generator) -> None:
        """Forget the last frame's errors; new random pixel orders."""
        self._errors = [None] * self.n_views
        self._perm = [frame_permutation(g, rng) for g in self.grids]

    def pixels(self, beta: float, uv: list[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
        """Flat pixel indices per view for a layer; ``uv[c] (..., 2)`` the particles' projected
        body points in view ``c`` (any subset of particles and vertices)."""
        cfg, out = self.config, []
        for c, g in enumerate(self.grids):
            if cfg.distance == "silhouette":
                d, sigma = silhouette_distance(g, uv[c]), cfg.sigma_px
            else:
                d, sigma = centroid_distance(g, uv[c])
            k = nep(g, self._errors[c], beta, d, sigma, min_block=cfg.min_block, min_view=cfg.min_view)
            out.append(self._padded(g, draw(g, k, self._perm[c], rng)))
        return out

    def update(self, pixels: list[np.ndarray], errors: list[np.ndarray]) -> None:
        """Record the per-pixel errors ``errors[c] (K_c,)`` measured at ``pixels[c]``."""
        for c, (px, e) in enumerate(zip(pixels, errors, strict=True)):
            g = self.grids[c]
            self._errors[c] = block_errors(g, self._reindex(px, self.grid, g), e, self._errors[c])

    def _padded(self, g: BlockGrid, px: np.ndarray) -> np.ndarray:
        """Flat pixels ``px`` of a view's own grid ``g`` as indices into the ``height x width`` images."""
        return self._reindex(px, g, self.grid)

    @staticmethod
    def _reindex(px, src: BlockGrid, dst: BlockGrid) -> np.ndarray:
        """Flat pixel indices ``px`` in ``src``'s image as indices into ``dst``'s (the same rows and
        columns: both grids start at the top left); unchanged when they are the same grid."""
        if src is dst:
            return px
        px = np.asarray(px)
        return (px // src.width) * dst.width + px % src.width

    @property
    def errors(self) -> list[np.ndarray | None]:
        """Per view, the (n_blocks,) block errors of its grid recorded this frame (None before the first
        ``update``), as a new list."""
        return list(self._errors)
