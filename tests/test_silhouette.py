"""Background subtraction: clothes close to the room's colours, strong edges, props in one view."""
import cv2
import numpy as np

from recon.silhouette import iou, subtract_background, supported_masks


def _room(h=240, w=320):
    """A tiled grey floor with some colour patches and sensor noise (grey levels, sigma 2)."""
    yy, xx = np.mgrid[:h, :w]
    tiles = ((yy // 24 + xx // 24) % 2) * 18.0 + 100.0
    room = np.repeat(tiles[..., None], 3, axis=2)
    room[:60, :160] = (60, 110, 150)
    room[:60, 160:] = (150, 90, 70)
    return room


def _noisy(img, rng):
    return np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)


def test_low_contrast_clothes_are_found_and_strong_edges_do_not_grow():
    rng = np.random.default_rng(3)
    room = _room()
    live = room.copy()
    truth = np.zeros(room.shape[:2], bool)
    # "trousers" a few Delta E from the floor they stand before (a slightly warmer grey)
    cv2.rectangle(truth.view(np.uint8), (120, 110), (170, 230), 1, -1)
    live[truth] = room[truth] + np.array([15.0, 8.0, 0.0])      # about 6.5 Delta E
    # a "shirt" that stands out, above them
    shirt = np.zeros_like(truth)
    cv2.circle(shirt.view(np.uint8), (145, 80), 30, 1, -1)
    live[shirt] = (40, 160, 60)
    truth |= shirt
    bg, img = _noisy(room, rng), _noisy(live, rng)
    fixed = subtract_background(img, bg, contrast=0.0)
    adaptive = subtract_background(img, bg)
    assert iou(fixed, truth) < 0.6                 # the fixed threshold loses the trousers
    assert iou(adaptive, truth) > 0.95
    # where the contrast is strong the mask is no wider than the fixed threshold's (within a pixel ring)
    ring = cv2.dilate(shirt.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    top = np.zeros_like(truth)
    top[:100] = True
    assert (adaptive & top & ~ring).sum() <= 5
    assert (adaptive & top).sum() <= 1.03 * (fixed & top).sum()
    # an empty room is empty: noise alone is not foreground
    assert subtract_background(_noisy(room, rng), bg).sum() == 0


def test_props_only_one_view_sees_are_dropped_and_the_body_kept():
    h, w = 120, 160
    body = np.zeros((h, w), bool)
    body[30:100, 60:90] = True
    prop = np.zeros((h, w), bool)
    prop[10:30, 5:25] = True
    hull = body.copy()
    hull[30:100, 58:60] = True                     # the hull is a little larger than the body
    masks = supported_masks([body | prop, body], [hull, body], margin_px=3)
    assert not (masks[0] & prop).any()
    assert (masks[0] == body).all() and (masks[1] == body).all()


def test_the_hull_keeps_the_subject_and_a_cut_off_hand_but_not_a_prop():
    from recon.voxels import keep_subject

    occ = np.zeros((120, 60, 60), bool)
    occ[10:90, 20:40, 20:40] = True                # the body, 10 mm voxels
    occ[95:100, 28:32, 28:32] = True               # a hand 50 mm beyond it, cut off by a mask's hole
    occ[100:115, 0:10, 50:60] = True               # a box ~190 mm away that the background images lack
    kept, stats = keep_subject(occ, 10.0)
    assert kept[10:90, 20:40, 20:40].all() and kept[95:100, 28:32, 28:32].all()
    assert not kept[100:115, 0:10, 50:60].any()
    assert stats == {"stray_parts": 1, "stray_voxels": 15 * 10 * 10}
    one, none = keep_subject(occ[:90], 10.0)
    assert one.sum() == occ[:90].sum() and none["stray_parts"] == 0
