"""The synthetic room: textured walls and floor, and the props of a changed live room; gain drift."""
from __future__ import annotations


import numpy as np


from .config import SynthConfig


# --- the room ------------------------------------------------------------------------
def _texture(kind: str, rng: np.random.Generator, size: int = 512) -> np.ndarray:
    import cv2

    img = np.zeros((size, size, 3), np.float64)
    if kind == "floor":
        n = 4
        t = size // n
        for i in range(n):
            for j in range(n):
                img[i * t:(i + 1) * t, j * t:(j + 1) * t] = rng.uniform(120, 170) * np.array([1.0, 0.97, 0.9])
        img[::t, :] = img[:, ::t] = 60
        for k in range(1, 3):
            img[k::t, :] = img[:, k::t] = 70
    else:
        base = rng.uniform(90, 200, 3)
        img[:] = base
        x = 0
        while x < size:  # vertical panels
            w = int(rng.integers(30, 120))
            img[:, x:x + w] = np.clip(base + rng.normal(0, 25, 3), 0, 255)
            x += w
        for _ in range(6):  # posters
            h, w = rng.integers(40, 140, 2)
            y0, x0 = rng.integers(0, size - 140, 2)
            img[y0:y0 + h, x0:x0 + w] = rng.uniform(20, 240, 3)
    img += rng.normal(0, 8, img.shape)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img, 0, 255).astype(np.uint8)


def _quad(corners: np.ndarray, uv_repeat: tuple[float, float], image: np.ndarray):
    import trimesh
    from PIL import Image

    uv = np.array([[0, 0], [uv_repeat[0], 0], [uv_repeat[0], uv_repeat[1]], [0, uv_repeat[1]]], dtype=np.float64)
    m = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    return m


def make_room(rng: np.random.Generator, *, half: float = 6000.0, height: float = 3200.0) -> list:
    """Floor and four walls (trimesh meshes with tiled textures), mm."""
    h = half
    floor = _quad(np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float), (6, 6), _texture("floor", rng))
    walls = []
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    for k in range(4):
        (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
        # counter-clockwise seen from inside the room
        c = np.array([[x1, y1, 0], [x0, y0, 0], [x0, y0, height], [x1, y1, height]], float)
        walls.append(_quad(c, (2, 0.5 * height / h * 2), _texture("wall", rng)))
    return [floor] + walls


# --- the changed scene (background_change): props and gain drift --------------------
def _prop_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A crate-like texture: a saturated colour, a dark frame, a diagonal band and a label."""
    import colorsys

    import cv2

    hue = rng.uniform(0, 1)
    base = np.array(colorsys.hsv_to_rgb(hue, rng.uniform(0.6, 0.9), rng.uniform(0.6, 0.9))) * 255
    img = np.tile(base, (size, size, 1))
    b = size // 10
    img[:b], img[-b:], img[:, :b], img[:, -b:] = 0.35 * base, 0.35 * base, 0.35 * base, 0.35 * base
    yy, xx = np.mgrid[:size, :size]
    img[np.abs(yy - xx) < b // 2] = 0.5 * base
    label = np.array(colorsys.hsv_to_rgb((hue + 0.5) % 1.0, 0.3, 0.95)) * 255
    y0, x0 = rng.integers(2 * b, size // 2, 2)
    img[y0:y0 + size // 4, x0:x0 + size // 3] = label
    img += rng.normal(0, 6, img.shape)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img, 0, 255).astype(np.uint8)


def _box(centre_xy: np.ndarray, size: np.ndarray, yaw: float, image: np.ndarray):
    """A textured box standing on the floor: four sides and a top, outward-facing, each face
    showing the whole ``image``; one trimesh mesh (one draw call), mm."""
    import trimesh
    from PIL import Image

    w, d, h = size
    c, s = np.cos(yaw), np.sin(yaw)
    ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    o = np.array([centre_xy[0], centre_xy[1], 0.0])
    up = np.array([0.0, 0.0, h])
    quads = []
    for n, t, half_n, half_t in ((ex, ey, w / 2, d / 2), (ey, -ex, d / 2, w / 2),
                                 (-ex, -ey, w / 2, d / 2), (-ey, ex, d / 2, w / 2)):
        base = o + n * half_n
        quads.append(np.array([base - t * half_t, base + t * half_t, base + t * half_t + up, base - t * half_t + up]))
    top = o + up
    quads.append(np.array([top - ex * w / 2 - ey * d / 2, top + ex * w / 2 - ey * d / 2,
                           top + ex * w / 2 + ey * d / 2, top - ex * w / 2 + ey * d / 2]))
    uv = np.tile([[0, 0], [1, 0], [1, 1], [0, 1]], (len(quads), 1)).astype(np.float64)
    faces = np.concatenate([[[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]] for k in range(len(quads))])
    m = trimesh.Trimesh(np.concatenate(quads), faces, process=False)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    return m


def make_props(cams: list, rng: np.random.Generator, *, half: float = 6000.0) -> tuple[list, list, list]:
    """Boxes for a changed scene: one per camera, far behind the capture volume as that camera
    sees it and 13-17 degrees to one side of its view of the centre (so away from the subject).
    About half are new (absent from the background images), the others were moved there
    (the background images show them 0.5-0.8 m further out).

    Returns (live meshes, background meshes, a description of each box)."""
    live, back, info = [], [], []
    for cam in cams:
        c = cam.centre[:2]
        dist = max(float(np.linalg.norm(c)), 1.0)
        u = -c / dist                           # towards the centre
        v = np.array([-u[1], u[0]])             # to the side
        side = float(rng.choice([-1.0, 1.0]))
        alpha = np.radians(rng.uniform(13.0, 17.0))
        depth = dist + rng.uniform(3500.0, 4500.0)
        size = rng.uniform([450.0, 400.0, 450.0], [650.0, 600.0, 750.0])
        yaw = float(rng.uniform(0, np.pi))
        moved = bool(rng.random() < 0.5)
        shift = float(rng.uniform(500.0, 800.0))
        turn = float(rng.uniform(-0.5, 0.5))
        tex = _prop_texture(rng)
        lim = half - 0.5 * np.hypot(size[0], size[1]) - 50.0
        p = np.clip(c + u * depth + v * side * depth * np.tan(alpha), -lim, lim)
        live.append(_box(p, size, yaw, tex))
        entry = {"camera": cam.name, "centre_mm": p.round(1).tolist(), "size_mm": size.round(1).tolist(),
                 "in_background": "moved" if moved else "absent"}
        if moved:
            q = np.clip(p + v * side * shift, -lim, lim)
            back.append(_box(q, size, yaw + turn, tex))
            entry["background_centre_mm"] = q.round(1).tolist()
        info.append(entry)
    return live, back, info


def gain_drift(cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """(frames, cameras, 3) slow per-camera gain drift (x the camera's gain): 5-8 % in amplitude
    with a 4-10 s period and random phase, plus up to 2 % per channel (white balance)."""
    n = cfg.cameras
    amp = rng.uniform(0.05, 0.08, (n, 1))
    period = rng.uniform(4.0, 10.0, (n, 1))
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    wb, wb_phase = rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(0, 2 * np.pi, (n, 3))
    t = (np.arange(cfg.frames) / cfg.fps)[:, None, None]
    return 1.0 + amp * np.sin(2 * np.pi * t / period + phase) + wb * np.sin(2 * np.pi * t / period + wb_phase)
