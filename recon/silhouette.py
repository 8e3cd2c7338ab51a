"""Foreground silhouettes: background subtraction, or a threshold recipe for dark backgrounds."""
from __future__ import annotations

import cv2
import numpy as np

from .colour import rgb_to_lab


def _clean(mask: np.ndarray, *, min_area_frac: float = 0.0005, close_px: int = 2) -> np.ndarray:
    m = mask.astype(np.uint8)
    if close_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_frac * m.size
    m = keep[lab]
    # fill holes: background not connected to the border is foreground
    inv = (~m).astype(np.uint8)
    n, lab = cv2.connectedComponents(inv, connectivity=4)
    border = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    return m | ~np.isin(lab, border)


NOISE_FLOOR_DE = 2.5


def subtract_background(image: np.ndarray, background: np.ndarray, *, threshold: float = 14.0,
                        noise_factor: float = 4.0, contrast: float = 0.4, window: int = 5,
                        min_area_frac: float = 0.0005) -> np.ndarray:
    """(H, W) bool: pixels whose CIELab colour differs from the background by more than a
    threshold that follows the local contrast.

    A per-image gain between image and background (a change of exposure) is removed first,
    from the median ratio of the two, so that a brighter or darker frame is not all foreground.
    Then a pixel is foreground when its Delta E from the background exceeds

        max(noise_factor x noise, min(threshold, contrast x the largest Delta E within ``window`` px))

    where noise is the median Delta E of the pixels below ``threshold`` (the room's noise; the
    first term at least NOISE_FLOOR_DE, a just noticeable difference). Where
    the subject stands out from the room the threshold is ``threshold`` (a strong edge's blurred
    rim stays out); where its clothes are close to the room's colours it falls towards the noise,
    so that grey trousers before a grey floor are not lost (``contrast=0`` gives the plain fixed
    ``threshold``).
    """
    img = np.asarray(image, dtype=np.float32)
    bg = np.asarray(background, dtype=np.float32)
    if img.shape != bg.shape or img.ndim != 3:
        raise ValueError(f"image {img.shape} and background {bg.shape} must be the same (H, W, 3)")
    gain = np.median((img + 1) / (bg + 1), axis=(0, 1))
    bg = np.clip(bg * gain, 0, 255)
    lab_i = rgb_to_lab(img)
    lab_b = rgb_to_lab(bg)
    diff = np.linalg.norm(cv2.GaussianBlur(lab_i, (3, 3), 0) - cv2.GaussianBlur(lab_b, (3, 3), 0), axis=2)
    if contrast <= 0:
        return _clean(diff > threshold, min_area_frac=min_area_frac)
    quiet = diff[diff < threshold]
    noise = float(np.median(quiet)) if quiet.size else 0.0
    local = cv2.dilate(diff, np.ones((window, window), np.uint8))
    floor = min(max(noise_factor * noise, NOISE_FLOOR_DE), threshold)
    thr = np.maximum(floor, np.minimum(threshold, contrast * local))
    return _clean(diff > thr, min_area_frac=min_area_frac)


def supported_masks(masks: list[np.ndarray], hull_masks: list[np.ndarray], *, margin_px: int = 3) -> list[np.ndarray]:
    """Each view's foreground less what the other views do not support: ``masks[k]`` kept only
    within ``margin_px`` of ``hull_masks[k]``, the projection of the visual hull carved from all
    the masks. The subject's shadow, or a prop that one view shows, is foreground there but its
    cone misses the other views' silhouettes, so the hull does not hold it; nor does it hold a prop
    that every view shows once ``recon.voxels.keep_subject`` has dropped that prop's own hull."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
    return [np.asarray(m, bool) & (cv2.dilate(np.asarray(h, np.uint8), k) > 0)
            for m, h in zip(masks, hull_masks, strict=True)]


def threshold_recipe(image: np.ndarray, *, threshold: float = 0.19, dilate: int = 10, erode: int = 7) -> np.ndarray:
    """(H, W) bool: the Middlebury recipe for a dark background — brightness above ``threshold``
    (0..1), dilated by ``dilate`` px then eroded by ``erode`` px."""
    img = np.asarray(image)
    fg = (img.max(axis=2) / 255.0 > threshold).astype(np.uint8)
    if dilate:
        fg = cv2.dilate(fg, np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
    if erode:
        fg = cv2.erode(fg, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    return fg.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks of the same shape (bool-like); 1.0 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def outline_distances(mask) -> tuple[np.ndarray, np.ndarray]:
    """(outside, inside): (H, W) float32 distances in pixels from each pixel to the mask (0 on
    it) and to the mask's outside (0 off it), OpenCV's exact L2 transform (5x5)."""
    m8 = np.asarray(mask, np.uint8)
    return cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5), cv2.distanceTransform(m8, cv2.DIST_L2, 5)


def signed_distance_maps(masks) -> list[np.ndarray]:
    """Per mask (H, W) float32: distance in pixels to its outline, positive outside, negative inside."""
    out = []
    for m in masks:
        outside, inside = outline_distances(m)
        out.append(outside - inside)
    return out
