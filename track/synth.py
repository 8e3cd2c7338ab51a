"""`track synth`: a synthetic multi-view benchmark with exact ground truth.

The subject is the full-resolution MakeHuman body reshaped to other proportions (longer
legs and arms, broader torso and limbs) and dressed by vertex colour (striped shirt,
trousers with side stripes and a belt, skin, hair, shoes), so it is *not* the generic
template. It moves by a retargeted BVH clip or the procedural walk, and is rendered
with pyrender (lit, shaded; OpenGL offscreen, OSMesa or EGL) inside a textured room,
with per-camera gain and colour cast, a slow change of illumination, sensor noise and
JPEG compression, each switchable. For a harder, more varied benchmark: other bodies
(``BODIES``: short and slim, tall, heavy, loose clothing), outfits (``OUTFITS``: plain, in the
room's colours), the subject's shadows, and a live room that differs from the background
images (boxes added or moved, gain drift). The output is the layout read by
``track.sequence.open_sequence``, plus ``gt/masks`` (the subject's true silhouettes),
``gt/subject_tpose.ply`` and ``gt/subject.npz`` (the true mesh and rest skeleton).

Everything random is drawn from ``numpy.random.default_rng`` seeded by ``seed``;
sensor noise of frame ``k``, camera ``c`` uses the seed ``(seed, k, c)``, so a resumed
run writes the same bytes as an uninterrupted one.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from recon.camera import Camera, ring
from recon.calibration import write_easymocap
from recon.errors import InputError
from recon.fileio import atomic_temp_target, folder_lock, write_image, write_text
from recon.mesh import vertex_normals
from recon.skeleton import JOINT_INDEX, SEGMENTS, Skeleton
from recon.shape import reshape
from recon.template import Template, export_ply, save

from . import posefile
from .gl import ensure_gl_platform, vertex_colour_scale


@dataclass
class SynthConfig:
    frames: int = 60
    cameras: int = 4
    width: int = 656
    height: int = 490
    fov_deg: float = 50.0
    radius: float = 4000.0          # mm, camera ring
    camera_height: float = 2000.0   # mm
    fps: float = 60.0
    motion: str = "walk"            # "walk" or a BVH path
    motion_start: float | str = "auto"  # s skipped at the start of a BVH clip, or "auto": its walk
    seed: int = 0
    illumination_change: bool = True
    camera_gain: bool = True
    noise_sigma: float = 2.0        # grey levels; 0 switches noise off
    jpeg_quality: int = 90          # 0 writes PNG frames instead
    # added later; at their defaults they leave the digest and every written byte as before
    body: str = "default"           # a name in BODIES
    outfit: str = "default"         # a name in OUTFITS
    shadow: bool = False            # the subject casts shadows (not in background/*.png)
    background_change: bool = False  # props absent from / moved in background/*.png, gain drift
    capture_pose: str = "t"         # the pose of the capture for recon build (tpose/): "t" or "a" (arms hanging)

    def check(self) -> None:
        if self.frames < 1 or self.cameras < 1:
            raise ValueError("frames and cameras must be at least 1")
        if self.width < 16 or self.height < 16:
            raise ValueError("image size must be at least 16x16")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError("jpeg_quality must be 0 (PNG) to 100")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be a positive number, got {self.fps}")
        if not (np.isfinite(self.fov_deg) and 5.0 <= self.fov_deg <= 150.0):
            raise ValueError(f"fov must be between 5 and 150 degrees (a pinhole camera), got {self.fov_deg}")
        if not (np.isfinite(self.radius) and self.radius >= 1000.0):
            raise ValueError(f"camera ring radius must be at least 1000 mm (the subject must fit), got {self.radius}")
        if not (np.isfinite(self.camera_height) and 0.0 < self.camera_height <= 10000.0):
            raise ValueError(f"camera height must be in (0, 10000] mm, got {self.camera_height}")
        if not (np.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise must be >= 0 grey levels, got {self.noise_sigma}")
        if self.body not in BODIES:
            raise ValueError(f"unknown body {self.body!r}; choose one of {', '.join(BODIES)}")
        if self.capture_pose not in CAPTURE_POSES:
            raise ValueError(f"unknown capture pose {self.capture_pose!r}; choose one of {', '.join(CAPTURE_POSES)}")
        if self.outfit not in OUTFITS:
            raise ValueError(f"unknown outfit {self.outfit!r}; choose one of {', '.join(OUTFITS)}")
        if self.motion != "walk" and not Path(self.motion).is_file():
            raise InputError(self.motion, "motion must be 'walk' or an existing BVH file")

    def as_dict(self) -> dict:
        """The settings, less the later fields that are at their defaults (so a default
        config gives the same digest, .synth-config.json and meta.json as before they existed)."""
        d = asdict(self)
        for k, v in LATER_DEFAULTS.items():
            if d[k] == v:
                del d[k]
        return d

    def digest(self) -> str:
        d = self.as_dict()
        if d["motion"] != "walk":
            p = Path(d["motion"])
            d["motion"] = hashlib.sha1(p.read_bytes()).hexdigest()
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


LATER_DEFAULTS = {"body": "default", "outfit": "default", "shadow": False, "background_change": False,
                  "capture_pose": "t"}

# The capture's pose: "t" the rest T-pose; "a" arms hanging 50 degrees below the horizontal,
# elbows a little bent, feet a little apart (as many people stand for a scan)
CAPTURE_POSES = ("t", "a")
A_POSE_DEG = {"l_shoulder_ry": -50.0, "r_shoulder_ry": 50.0, "l_elbow": 12.0, "r_elbow": 12.0,
              "l_hip_ry": 4.0, "r_hip_ry": -4.0}


def capture_pose(skeleton: Skeleton, kind: str = "t") -> np.ndarray:
    """(25,) the pose of the subject in the capture for recon build (see CAPTURE_POSES)."""
    from recon.skeleton import DOF_INDEX

    p = skeleton.rest_pose()
    if kind == "a":
        for name, deg in A_POSE_DEG.items():
            p[DOF_INDEX[name]] = np.radians(deg)
    elif kind != "t":
        raise ValueError(f"unknown capture pose {kind!r}")
    return p


# --- the subject ---------------------------------------------------------------------
# per segment: (length factor along the bone, girth factor across it)
SUBJECT_SHAPE = {
    "torso": (1.05, 1.12), "head": (1.02, 1.04),
    "l_upperarm": (1.07, 1.12), "r_upperarm": (1.07, 1.12),
    "l_forearm": (1.05, 1.08), "r_forearm": (1.05, 1.08),
    "l_thigh": (1.07, 1.12), "r_thigh": (1.07, 1.12),
    "l_shin": (1.05, 1.06), "r_shin": (1.05, 1.06),
}


def _both(shape: dict) -> dict:
    """Per-limb factors given once ("upperarm") for both sides ("l_upperarm", "r_upperarm")."""
    out = {}
    for k, v in shape.items():
        if k in ("torso", "head"):
            out[k] = v
        else:
            out["l_" + k] = out["r_" + k] = v
    return out


@dataclass(frozen=True)
class Body:
    """A body preset: reshape factors (relative to the MakeHuman body), then optionally a
    uniform scale to a standing height, and optionally loose clothing (see ``loosen``)."""
    shape: dict
    height_mm: float | None = None  # None: the height the reshape gives
    loose: bool = False
    about: str = ""
    hair_mm: float = 0.0            # long hair / a hat: volume on the top and back of the head (see add_hair)


BODIES = {
    "default": Body(SUBJECT_SHAPE, None, False, "legs and arms 5-7 % longer, torso and limbs 6-12 % thicker"),
    "short-slim": Body(_both({"torso": (1.0, 0.90), "head": (1.0, 0.97), "upperarm": (1.0, 0.86),
                              "forearm": (1.0, 0.88), "thigh": (1.02, 0.86), "shin": (1.02, 0.90)}),
                       1570.0, False, "short, narrow torso, thin limbs"),
    "tall": Body(_both({"torso": (1.04, 1.0), "head": (1.0, 1.0), "upperarm": (1.06, 0.96),
                        "forearm": (1.05, 0.96), "thigh": (1.08, 0.96), "shin": (1.08, 0.96)}),
                 1950.0, False, "tall, long-legged, lean"),
    "heavy": Body(_both({"torso": (1.0, 1.45), "head": (1.0, 1.08), "upperarm": (1.0, 1.38),
                         "forearm": (1.0, 1.22), "thigh": (1.0, 1.42), "shin": (1.0, 1.22)}),
                  1680.0, False, "broad torso, thick limbs"),
    "loose": Body(SUBJECT_SHAPE, None, True, "the default body in loose clothing: wide shirt, flared trousers"),
    # a child's proportions: a large head, short legs, a narrow build, 1.2 m
    "child": Body(_both({"torso": (0.92, 0.96), "head": (1.28, 1.26), "upperarm": (0.92, 0.92),
                         "forearm": (0.92, 0.92), "thigh": (0.86, 0.96), "shin": (0.86, 0.96)}),
                  1200.0, False, "a child of 1.2 m: large head, short legs, narrow build"),
    "hair": Body(SUBJECT_SHAPE, None, False, "the default body with long hair gathered at the back and on top",
                 hair_mm=45.0),
}

# Outfits: every one dresses both legs alike (the default's seam stripe runs down the outer
# side of each leg). "wall" takes its colours from the room (see wall_palette).
OUTFITS = ("default", "plain", "wall")

# Loose clothing: mm added outward from the bone axis (before any blending by skin weights)
LOOSE_MM = {"shirt": 26.0, "sleeve": 18.0, "hips": 22.0, "thigh": 24.0, "shin_knee": 24.0, "shin_hem": 45.0}


def _regions(template: Template) -> dict:
    """Where each garment is on ``template`` (rest pose): boolean (V,) masks and the shirt's checks."""
    v = template.vertices
    J = template.skeleton.rest_joints
    seg = np.argmax(template.weights, axis=1)
    names = np.array([SEGMENTS[s].name for s in seg])
    z = v[:, 2]
    pelvis_z = J[JOINT_INDEX["pelvis"], 2]
    belt_z = pelvis_z + 70
    legs = np.isin(names, ["l_thigh", "r_thigh", "l_shin", "r_shin"]) | ((names == "torso") & (z < belt_z))
    normals = vertex_normals(v, template.faces)
    outward = normals[:, 0] * np.sign(v[:, 0])          # lateral component, away from the midline
    side = legs & (outward > 0.98) & (z < belt_z - 40)  # a stripe down the outer seam of each leg
    belt = (names == "torso") & (z >= belt_z - 30) & (z < belt_z)
    # shirt: torso above the belt and the upper half of the upper arms (short sleeves)
    shirt = (names == "torso") & (z >= belt_z)
    for sname, sh in (("l_upperarm", "l_shoulder"), ("r_upperarm", "r_shoulder")):
        o = J[JOINT_INDEX[sh]]
        e = J[JOINT_INDEX[sname[0] + "_elbow"]]
        t = ((v - o) @ (e - o)) / np.dot(e - o, e - o)
        shirt |= (names == sname) & (t < 0.55)
    # a checked shirt (bands in height and around the body), so that colour carries structure
    # across the body as well as along it; the sleeves check along and around the arm
    thorax = J[JOINT_INDEX["thorax"]]
    around = np.degrees(np.arctan2(v[:, 1] - thorax[1], v[:, 0] - thorax[0]))
    along = z - belt_z
    for sname, sh in (("l_upperarm", "l_shoulder"), ("r_upperarm", "r_shoulder")):
        arm = names == sname
        o = J[JOINT_INDEX[sh]]
        along[arm] = np.abs(v[arm, 0] - o[0])
        around[arm] = np.degrees(np.arctan2(v[arm, 2] - o[2], v[arm, 1] - o[1]))
    checks = ((np.floor(along / 45.0) + np.floor((around + 180.0) / 30.0)).astype(int) % 2) == 0
    # hair: top and back of the head
    head = names == "head"
    top = J[JOINT_INDEX["head"], 2]
    neck_y = J[JOINT_INDEX["thorax"], 1]
    hair = head & ((z > top - 95) | ((v[:, 1] < neck_y - 20) & (z > top - 190)))
    ankle_z = max(J[JOINT_INDEX["l_ankle"], 2], J[JOINT_INDEX["r_ankle"], 2])
    shoes = np.isin(names, ["l_shin", "r_shin"]) & (z < ankle_z + 25)
    return {"names": names, "legs": legs, "side": side, "belt": belt, "shirt": shirt, "checks": checks,
            "hair": hair, "shoes": shoes, "trousers": legs & ~shoes}


def _srgb(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 255] (the inverse of _srgb_to_linear)."""
    c = np.clip(linear, 0.0, 1.0)
    return 255.0 * np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def wall_palette(room: list, cams: list, probe: Template) -> dict:
    """Vertex colours (sRGB, 0-255) for a shirt that renders like the room's walls and trousers
    that render like its floor, as ``cams`` see them under the fixed light of the background
    images: the median rendered wall and floor colour, divided (in linear light) by the
    rendering of a mid-grey ``probe`` body standing at rest in the centre. (The room and the
    body have different materials, so the textures' own colours would not do.)"""
    grey = 128.0
    probe = Template(probe.vertices, probe.faces, np.full((probe.n_vertices, 3), grey, np.uint8), probe.weights,
                     probe.skeleton)
    r = SceneRenderer(room, cams[0].width, cams[0].height)
    walls, floors, body = [], [], []
    try:
        r.set_lighting(*lighting_at(SynthConfig(illumination_change=False), 0))
        empty = []
        for cam in cams:
            colour, depth = r.render(cam)
            v, u = np.nonzero(depth > 0)
            xy1 = np.c_[u, v, np.ones(len(u))] @ np.linalg.inv(cam.K).T
            z = (cam.centre + (xy1 * depth[v, u, None]) @ cam.R)[:, 2]   # world height of what each pixel sees
            walls.append(colour[v[z > 5.0], u[z > 5.0]])
            floors.append(colour[v[z <= 5.0], u[z <= 5.0]])
            empty.append(depth)
        r.set_subject(probe.vertices, probe)
        for cam, room_depth in zip(cams, empty):
            colour, depth = r.render(cam)
            body.append(colour[subject_mask(depth, room_depth)])
    finally:
        r.close()
    lin = lambda c: (np.median(np.concatenate(c), axis=0) / 255.0) ** 2.2  # noqa: E731 (the shader's gamma)
    gain = lin(body) / _srgb_to_linear(np.array([grey] * 3))                 # body colour -> rendered, linear
    return {"wall": _srgb(lin(walls) / gain), "floor": _srgb(lin(floors) / gain)}


def calibration_cameras(n: int = 4, *, radius: float = 4000.0, height: float = 2000.0, fov_deg: float = 50.0,
                        aspect: float = 490 / 656) -> list:
    """Small (160 pixels wide) versions of the camera ring, for wall_palette."""
    return ring(n, radius=radius, height=height, width=160, height_px=max(16, round(160 * aspect)), fov_deg=fov_deg)


def dress(template: Template, rng: np.random.Generator, outfit: str = "default",
          palette: dict | None = None) -> np.ndarray:
    """Clothing-like vertex colours (V, 3) uint8.

    ``default``: a checked shirt, trousers with side stripes and a belt, so colour carries
    structure. ``plain``: one flat, muted shirt over flat trousers of a close shade (low
    contrast). ``wall``: flat shirt and trousers that render like the room's walls and floor
    (``palette``, from wall_palette), so the subject blends into the room."""
    g = _regions(template)
    skin = np.array([214, 170, 140])
    shoes, hair = np.array([35, 28, 26]), np.array([55, 38, 22])
    out = np.tile(skin, (len(template.vertices), 1)).astype(np.float64)
    if outfit == "default":
        shirt_a, shirt_b = np.array([170, 35, 45]), np.array([235, 225, 195])
        trousers, seam, belt = np.array([38, 52, 98]), np.array([200, 200, 210]), np.array([90, 55, 30])
        out[g["legs"]] = trousers
        out[g["side"]] = seam
        out[g["belt"]] = belt
        out[g["shirt"] & g["checks"]] = shirt_a
        out[g["shirt"] & ~g["checks"]] = shirt_b
    else:
        if outfit == "plain":
            shirt, trousers = np.array([112, 120, 108]), np.array([88, 94, 102])
        elif outfit == "wall":
            if palette is None:
                raise ValueError("the 'wall' outfit needs the room's palette")
            shirt, trousers = palette["wall"], palette["floor"]
        else:
            raise ValueError(f"unknown outfit {outfit!r}; choose one of {', '.join(OUTFITS)}")
        out[g["legs"]] = trousers
        out[g["shirt"]] = shirt
    out[g["hair"]] = hair
    out[g["shoes"]] = shoes
    out += rng.normal(0, 1.5, out.shape)  # a little fabric grain; more would be finer than the cameras resolve
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def loosen(template: Template, regions: dict | None = None, mm: dict | None = None) -> np.ndarray:
    """Rest vertices (V, 3) of ``template`` in loose clothing: shirt and trousers pushed out from
    each segment's bone axis (``LOOSE_MM``), the trousers flaring towards the hem; less on the
    inner side of the legs, so the legs do not swallow each other. Skin, hair, shoes stay."""
    g = _regions(template) if regions is None else regions
    mm = LOOSE_MM if mm is None else mm
    v = template.vertices
    J = template.skeleton.rest_joints
    names = g["names"]
    extra = np.zeros(len(v))
    shirt, trousers = g["shirt"], g["trousers"]
    extra[shirt & (names == "torso")] = mm["shirt"]
    extra[shirt & (names != "torso")] = mm["sleeve"]
    extra[trousers & (names == "torso")] = mm["hips"]
    extra[trousers & np.isin(names, ["l_thigh", "r_thigh"])] = mm["thigh"]
    for side in "lr":
        shin = trousers & (names == f"{side}_shin")
        k, a = J[JOINT_INDEX[f"{side}_knee"]], J[JOINT_INDEX[f"{side}_ankle"]]
        t = np.clip(((v[shin] - k) @ (a - k)) / np.dot(a - k, a - k), 0.0, 1.0)
        extra[shin] = mm["shin_knee"] + (mm["shin_hem"] - mm["shin_knee"]) * t
    disp = np.zeros_like(v)
    for s, seg in enumerate(SEGMENTS):
        w = template.weights[:, s]
        use = (w > 0) & (extra > 0)
        if not use.any():
            continue
        o, e = J[JOINT_INDEX[seg.origin]], J[JOINT_INDEX[seg.end]]
        d = (e - o) / np.linalg.norm(e - o)
        r = v[use] - o
        perp = r - (r @ d)[:, None] * d
        unit = perp / np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), 1e-9)
        amount = extra[use]
        if seg.name[2:] in ("thigh", "shin"):  # the inner side of a leg gets a third as much
            lateral = unit[:, 0] * np.sign(o[0])
            amount = amount * (2.0 + np.clip(lateral, -1.0, 1.0)) / 3.0
        disp[use] += w[use, None] * amount[:, None] * unit
    return v + disp


def make_subject(seed: int = 0, *, subdivide: bool = True, body: str = "default", outfit: str = "default",
                 room: list | None = None, cams: list | None = None) -> Template:
    """The synthetic subject: MakeHuman body reshaped (``BODIES[body]``), optionally subdivided
    once, dressed (``outfit``; "wall" matches the colours of ``room``, by default the seed's, as
    ``cams`` see it, by default the default ring: see wall_palette) and, for a loose preset, in
    loose clothing."""
    from recon.generic import default_body

    preset = BODIES[body]
    body_t = reshape(default_body(), preset.shape)
    body_t.name = "synthetic-subject" if body == "default" else f"synthetic-subject-{body}"
    if preset.height_mm is not None:
        s = preset.height_mm / height_mm(body_t)
        body_t = Template(body_t.vertices * s, body_t.faces, body_t.colors, body_t.weights,
                          Skeleton(body_t.skeleton.rest_joints * s), name=body_t.name,
                          meta=dict(body_t.meta, scale=float(s)))
    if body != "default":
        body_t.meta = dict(body_t.meta, body=body)
    if subdivide:
        import trimesh

        v, f, attr = trimesh.remesh.subdivide(body_t.vertices, body_t.faces, vertex_attributes={"w": body_t.weights})
        w = attr["w"] / attr["w"].sum(1, keepdims=True)
        body_t = Template(v, f, np.zeros((len(v), 3), np.uint8), w, body_t.skeleton, name=body_t.name,
                          meta=body_t.meta)
    palette = None
    if outfit == "wall":
        palette = wall_palette(room if room is not None else make_room(np.random.default_rng([seed, 3])),
                               cams if cams is not None else calibration_cameras(), body_t)
    body_t.colors = dress(body_t, np.random.default_rng([seed, 1]), outfit, palette)
    if outfit != "default":
        body_t.meta = dict(body_t.meta, outfit=outfit)
    if preset.loose:
        body_t.vertices = loosen(body_t)
        body_t.meta = dict(body_t.meta, loose_mm=LOOSE_MM)
    if preset.hair_mm > 0:
        body_t.vertices, body_t.colors = add_hair(body_t, preset.hair_mm)
        body_t.meta = dict(body_t.meta, hair_mm=preset.hair_mm)
    return body_t


def add_hair(template: Template, mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(rest vertices, colours) with a volume of hair: the back and the top of the head pushed out
    along their normals by up to ``mm`` (none on the face), and the hair falling down the back of the
    neck to the shoulder blades; the hair's vertices take the hair colour."""
    v = template.vertices
    J = template.skeleton.rest_joints
    n = vertex_normals(v, template.faces)
    seg = np.argmax(template.weights, axis=1)
    head = seg == [s.name for s in SEGMENTS].index("head")
    neck_z = J[JOINT_INDEX["thorax"], 2]  # the head segment's origin
    amount = np.zeros(len(v))
    # on the head: the back (normal towards -y) and the top, fading towards the face
    amount[head] = mm * np.clip(0.45 - 0.8 * n[head, 1] + 0.35 * n[head, 2], 0.0, 1.0)
    # down the back of the neck and the upper back: fading out 180 mm below the neck joint
    back = (~head) & (v[:, 2] > neck_z - 180.0) & (n[:, 1] < -0.3) & (np.abs(v[:, 0] - J[JOINT_INDEX["thorax"], 0]) < 90)
    fall = np.clip((v[back, 2] - (neck_z - 180.0)) / 180.0, 0.0, 1.0)
    amount[back] = 0.7 * mm * fall * np.clip(-n[back, 1], 0.0, 1.0)
    colours = template.colors.copy()
    colours[amount > 0.25 * mm] = (55, 38, 22)
    return v + amount[:, None] * n, colours


def height_mm(template: Template) -> float:
    """Standing height of a template at rest (the z extent of its mesh), mm."""
    return float(np.ptp(template.vertices[:, 2]))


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


# --- rendering -----------------------------------------------------------------------
# The light rig: a key and a fill directional light and ambient light (pyrender units). Soft,
# like a capture studio: shading still shows the shape, without deep shadowed sides.
KEY, FILL, AMBIENT = 2.2, 1.5, 0.9


class SceneRenderer:
    """pyrender scene of the room, a light rig, (optionally) props and the subject mesh.

    With ``shadows`` the subject, and nothing else, casts shadows of the two directional lights
    (pyrender's shadow maps; the room and props are hidden from its shadow pass, so an empty
    room renders as without shadows)."""

    RECREATE_EVERY = 40  # pyrender under OSMesa leaks unless the renderer is remade now and then

    def __init__(self, room: list, width: int, height: int, *, shadows: bool = False):
        ensure_gl_platform()
        import pyrender

        self._pr = pyrender
        self.width, self.height = width, height
        self.shadows = shadows
        self.prop_nodes: list = []
        self._epoch = 0  # counts changes of the subject and lights: shadow maps are redrawn only then
        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[AMBIENT] * 3)
        for m in room:
            self.scene.add(_bounded(pyrender.Mesh.from_trimesh(m, smooth=False)))
        self.key = pyrender.DirectionalLight(color=[1.0, 1.0, 1.0], intensity=KEY)
        self.fill = pyrender.DirectionalLight(color=[1.0, 1.0, 1.0], intensity=FILL)
        self.key_node = self.scene.add(self.key, pose=_light_pose(35, 55))
        self.fill_node = self.scene.add(self.fill, pose=_light_pose(-140, 30))
        self.subject_node = None
        self.cam_node = None
        self._renderer = None
        self._count = 0
        self.material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.85,
                                                           baseColorFactor=[1, 1, 1, 1])
        self.color_scale = vertex_colour_scale(pyrender)

    def set_lighting(self, factor: float, warmth: float, azimuth: float) -> None:
        colour = np.array([1.0, 1.0 - 0.10 * warmth, 1.0 - 0.22 * warmth])
        self.key.intensity = KEY * factor
        self.key.color = colour
        self.fill.intensity = FILL * factor
        self.scene.ambient_light = np.array([AMBIENT] * 3) * factor
        self.scene.set_pose(self.key_node, _light_pose(azimuth, 55))
        self._epoch += 1

    def set_subject(self, vertices: np.ndarray | None, template: Template | None = None) -> None:
        self._epoch += 1
        if self.subject_node is not None:
            self.scene.remove_node(self.subject_node)
            self.subject_node = None
        if vertices is None:
            return
        normals = vertex_normals(vertices, template.faces)
        prim = self._pr.Primitive(positions=vertices.astype(np.float32), normals=normals.astype(np.float32),
                                  color_0=_srgb_to_linear(template.colors) * self.color_scale,
                                  indices=template.faces.astype(np.uint32), material=self.material)
        self.subject_node = self.scene.add(_bounded(self._pr.Mesh([prim])))

    def set_props(self, meshes: list) -> None:
        """Replace the props (trimesh meshes standing in the room) by ``meshes``."""
        for n in self.prop_nodes:
            self.scene.remove_node(n)
        self.prop_nodes = [self.scene.add(_bounded(self._pr.Mesh.from_trimesh(m, smooth=False))) for m in meshes]

    def _subject_only_shadows(self) -> None:
        """Make the new renderer's shadow pass draw the subject alone (pyrender 0.1.45 has no
        per-mesh cast-shadow switch: the pass skips meshes that are not visible), and only when
        the subject or the lights changed since it last drew that light's map (the maps do not
        depend on the camera, so the cameras of one frame share them)."""
        inner = getattr(self._renderer, "_renderer", None)
        original = getattr(inner, "_shadow_mapping_pass", None)
        if original is None:
            raise RuntimeError("this pyrender has no shadow mapping pass to restrict; shadows need pyrender 0.1.45")
        drawn: dict = {}  # light node -> the epoch its map shows

        def shadow_pass(scene, light_node, flags):
            if drawn.get(light_node) == self._epoch:
                return None
            drawn[light_node] = self._epoch
            hidden = [n.mesh for n in scene.mesh_nodes if n is not self.subject_node and n.mesh.is_visible]
            for m in hidden:
                m.is_visible = False
            try:
                return original(scene, light_node, flags)
            finally:
                for m in hidden:
                    m.is_visible = True

        inner._shadow_mapping_pass = shadow_pass

    def render(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) float RGB in [0, 255] and (H, W) depth in mm (0 where nothing)."""
        if cam.has_distortion:
            raise ValueError(f"camera {cam.name}: the pyrender backend cannot render lens distortion")
        if (cam.width, cam.height) != (self.width, self.height):
            raise ValueError("all cameras of one renderer must share an image size")
        pr = self._pr
        K = cam.K
        # pyrender's principal point is in window coordinates: OpenCV's + 0.5 (pixel centres)
        pc = pr.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=50.0, zfar=40000.0)
        pose = np.eye(4)
        pose[:3, :3] = cam.R.T @ np.diag([1.0, -1.0, -1.0])  # OpenCV -> OpenGL camera axes
        pose[:3, 3] = cam.centre
        if self.cam_node is not None:
            self.scene.remove_node(self.cam_node)
        self.cam_node = self.scene.add(pc, pose=pose)
        if self._renderer is None or self._count >= self.RECREATE_EVERY:
            if self._renderer is not None:
                self._renderer.delete()
            self._renderer = pr.OffscreenRenderer(self.width, self.height)
            if self.shadows:
                self._subject_only_shadows()
            self._count = 0
        self._count += 1
        if self.shadows and self.subject_node is not None:
            colour, depth = self._renderer.render(self.scene, flags=pr.RenderFlags.SHADOWS_DIRECTIONAL)
        else:
            colour, depth = self._renderer.render(self.scene)
        return colour.astype(np.float64), depth.astype(np.float64)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None


def _bounded(mesh):
    """``mesh`` (a pyrender Mesh) with its bounds set: pyrender 0.1.45 computes them with
    ``np.infty``, which NumPy 2 removed, and its shadow pass needs them (the scene's extent)."""
    mesh._bounds = np.array([np.min([p.bounds[0] for p in mesh.primitives], axis=0),
                             np.max([p.bounds[1] for p in mesh.primitives], axis=0)])
    return mesh


def _srgb_to_linear(colors: np.ndarray) -> np.ndarray:
    """pyrender multiplies the *linear* shaded colour by COLOR_0, then gamma-encodes: so pass linear."""
    c = colors.astype(np.float32) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _light_pose(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Pose of a directional light shining down towards the centre from (azimuth, elevation)."""
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    d = -np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])  # direction of travel
    z = -d
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    p = np.eye(4)
    p[:3, :3] = np.stack([x, y, z], axis=1)
    return p


# --- the pipeline --------------------------------------------------------------------
def camera_gains(n: int, rng: np.random.Generator, enabled: bool) -> np.ndarray:
    """(n, 3) per-camera, per-channel gain (a different sensor and white balance each)."""
    if not enabled:
        return np.ones((n, 3))
    return rng.uniform(0.82, 1.15, (n, 1)) * rng.uniform(0.93, 1.07, (n, 3))


def lighting_at(cfg: SynthConfig, frame: int) -> tuple[float, float, float]:
    """(intensity factor, warmth, key-light azimuth) of a frame: a slow change over ~8 s."""
    if not cfg.illumination_change:
        return 1.0, 0.0, 35.0
    t = frame / cfg.fps
    return (1.0 - 0.3 * np.sin(2 * np.pi * t / 8.0) ** 2,
            0.5 + 0.5 * np.sin(2 * np.pi * t / 11.0),
            35.0 + 25.0 * np.sin(2 * np.pi * t / 9.0))


def finish(image: np.ndarray, gain: np.ndarray, noise_sigma: float, rng: np.random.Generator | None) -> np.ndarray:
    """Camera response: gain, sensor noise, quantisation -> uint8."""
    img = image * gain
    if rng is not None and noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def subject_mask(depth: np.ndarray, room_depth: np.ndarray) -> np.ndarray:
    """Pixels where the subject is in front of the room."""
    return (depth > 0) & ((room_depth == 0) | (depth < room_depth - 1.0))


def make_motion(cfg: SynthConfig, skeleton: Skeleton, progress=None) -> np.ndarray:
    """(frames, 25) poses of ``cfg.motion``: the procedural walk or the retargeted, placed BVH clip.

    InputError if the clip is unreadable or gives fewer than ``cfg.frames`` frames."""
    from .motion import place, retarget, walk

    if cfg.motion == "walk":
        return walk(skeleton, cfg.frames, fps=cfg.fps, seed=cfg.seed)
    poses, fps, _ = retarget(cfg.motion, skeleton, fps=cfg.fps, start=cfg.motion_start,
                             n_frames=cfg.frames, progress=progress)
    if len(poses) < cfg.frames:
        raise InputError(cfg.motion, f"clip gives only {len(poses)} frames at {fps:.0f} fps from "
                                     f"start {cfg.motion_start}; {cfg.frames} asked")
    return place(poses, skeleton)


# --- the output folder ---------------------------------------------------------------
TOOL = "track synth"                 # the marker in STATE that says a folder is ours
STATE = ".synth-config.json"
# every top-level entry of a sequence folder that `track synth` writes (overview.png:
# `track overview` writes it there by default)
SYNTH_ENTRIES = frozenset({"meta.json", STATE, "intri.yml", "extri.yml", "images", "background", "tpose", "gt",
                           "overview.png"})


def _is_temp(name: str) -> bool:
    """Whether ``name`` is an atomic-write temporary of one of SYNTH_ENTRIES."""
    return atomic_temp_target(name) in SYNTH_ENTRIES


@dataclass
class Folder:
    """What an output path holds: ``kind`` 'absent', 'empty' or 'synth' (made by track synth)."""
    kind: str
    digest: str | None = None   # settings digest of a 'synth' folder
    complete: bool = False      # meta.json, written last, is there


def _marker_digest(state: Path) -> str | None:
    """The settings digest in a .synth-config.json that marks its folder as ours, else None.

    Accepts ``{"tool": "track synth", "digest", "config"}`` and the older ``{"digest", "config"}``."""
    try:
        d = json.loads(state.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if (isinstance(d, dict) and d.get("tool", TOOL) == TOOL and isinstance(d.get("digest"), str)
            and isinstance(d.get("config"), dict)):
        return d["digest"]
    return None


def inspect_folder(path: Path) -> Folder:
    """Classify ``path`` as an output folder; InputError if it is not ``track synth``'s to write.

    A non-empty folder is ours only if its .synth-config.json carries the marker and every
    top-level entry is one synth writes (atomic-write temporaries of those included); such
    temporaries alone count as empty. Reads only; touches nothing.
    """
    if not path.exists():
        return Folder("absent")
    if not path.is_dir():
        raise InputError(path, "exists and is not a folder; choose another output folder")
    entries = sorted(e for e in os.listdir(path) if not _is_temp(e))
    if not entries:
        return Folder("empty")
    foreign = [e for e in entries if e not in SYNTH_ENTRIES]
    if foreign:
        listed = ", ".join(foreign[:8]) + (f" and {len(foreign) - 8} more" if len(foreign) > 8 else "")
        raise InputError(path, f"holds files track synth did not write: {listed}; move them or choose another folder")
    digest = _marker_digest(path / STATE)
    if digest is None:
        raise InputError(path, f"folder is not empty and was not made by track synth (no valid {STATE}); "
                               "move its contents or choose another folder")
    return Folder("synth", digest, (path / "meta.json").is_file())


def _output_path(out: str | Path) -> Path:
    """``out`` made absolute (a symlink to a folder: the folder); InputError if it or a parent is a file."""
    out = Path(os.path.abspath(out))
    if out.is_symlink():
        out = out.resolve()
    p = out
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise InputError(p, "exists and is not a folder; choose another output folder")
    return out


def _sibling(out: Path, role: str) -> Path:
    """The fixed-name folder beside ``out`` for a replacement: role 'new' (being rendered) or 'old' (moved aside)."""
    return out.parent / f".{out.name}.synth-{role}"


def _plan(out: Path, digest: str, overwrite: bool) -> str:
    """What to do with ``out``: 'done' (complete with these settings), 'write' (render into it,
    resuming what is there) or 'replace' (render beside it, then swap it in); InputError if the
    folder is not ours, or holds other settings and ``overwrite`` is off."""
    f = inspect_folder(out)
    if f.kind != "synth":
        return "write"
    if overwrite:
        return "replace"
    if f.digest != digest:
        raise InputError(out, "folder holds a sequence made with other settings; use --overwrite to replace it, "
                              "or choose another folder")
    return "done" if f.complete else "write"


def _remove_synth_folder(path: Path) -> None:
    """Remove a folder that inspect_folder accepts as ours (InputError otherwise), its marker last,
    so that a removal that is killed leaves a folder still recognisably ours."""
    inspect_folder(path)
    for name in sorted(os.listdir(path), key=lambda e: e == STATE):
        p = path / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    path.rmdir()


def _recover_swap(out: Path) -> None:
    """Undo the remains of a replacement killed while swapping folders (see _swap).

    Killed after the old sequence was moved aside: it is moved back (the complete new one stays
    beside it, and a rerun swaps it in without rendering); killed while the old one was being
    removed: the rest of it is removed."""
    old = _sibling(out, "old")
    if not old.exists():
        return
    if not out.exists():
        os.rename(old, out)
    else:
        _remove_synth_folder(old)


def _swap(new: Path, out: Path) -> None:
    """Put the complete sequence ``new`` in the place of ``out``: old aside, new in, old removed."""
    old = _sibling(out, "old")
    os.rename(out, old)
    os.rename(new, out)
    _remove_synth_folder(old)


def _nothing_rendered() -> dict:
    """synthesize's figures when the sequence was already complete."""
    return {"resumed": True, "frames_rendered": 0, "clipped": {}, "s_per_frame": 0.0, "median_s_per_frame": 0.0}


# --- the pipeline, end to end --------------------------------------------------------
@dataclass
class Inputs:
    """Everything a sequence is rendered from, made (and so checked) before any output is touched."""
    subject: Template
    cameras: list
    gains: np.ndarray
    room: list
    poses: np.ndarray
    joints: np.ndarray
    props: list | None = None            # live-room props (background_change), trimesh meshes
    background_props: list | None = None  # the props as the background images show them
    props_info: list | None = None
    drift: np.ndarray | None = None      # (frames, cameras, 3) gain drift (background_change)


def prepare(cfg: SynthConfig) -> Inputs:
    """Subject, camera ring, gains, room, props and motion of ``cfg`` (a bad or too short BVH fails here)."""
    cams = ring(cfg.cameras, radius=cfg.radius, height=cfg.camera_height, width=cfg.width,
                height_px=cfg.height, fov_deg=cfg.fov_deg)
    gains = camera_gains(cfg.cameras, np.random.default_rng([cfg.seed, 2]), cfg.camera_gain)
    room = make_room(np.random.default_rng([cfg.seed, 3]))
    calib = None
    if cfg.outfit == "wall":
        calib = calibration_cameras(cfg.cameras, radius=cfg.radius, height=cfg.camera_height, fov_deg=cfg.fov_deg,
                                    aspect=cfg.height / cfg.width)
    subject = make_subject(cfg.seed, body=cfg.body, outfit=cfg.outfit, room=room, cams=calib)
    poses = make_motion(cfg, subject.skeleton)
    inputs = Inputs(subject, cams, gains, room, poses, subject.skeleton.joint_centres(poses))
    if cfg.background_change:
        props = make_props(cams, np.random.default_rng([cfg.seed, 5]))
        inputs.props, inputs.background_props, inputs.props_info = props
        inputs.drift = gain_drift(cfg, np.random.default_rng([cfg.seed, 6]))
    return inputs


def synthesize(cfg: SynthConfig, out: str | Path, *, progress: bool = True, overwrite: bool = False) -> dict:
    """Write a synthetic sequence to the folder ``out``; resumes a stopped run with the same settings.

    All settings and the motion are checked before any output is touched. ``out`` may be absent,
    empty or a folder made by ``track synth`` (marker in .synth-config.json, nothing but synth's
    own entries); anything else is refused with InputError and left alone, ``overwrite`` or not.
    With the same settings a complete sequence is left as it is and a stopped one is finished
    (same bytes as an uninterrupted run); other settings are refused unless ``overwrite``. With
    ``overwrite`` the new sequence is rendered into ``.<name>.synth-new`` beside ``out`` (a rerun
    after a kill resumes it) and only when complete swapped in for the old one, which is then
    removed; until then the old sequence is untouched. One writer at a time: a second process
    gets InputError (recon.fileio.folder_lock).

    Returns timing figures: seconds per frame for rendering and writing.
    """
    cfg.check()
    out = _output_path(out)
    digest = cfg.digest()
    if _plan(out, digest, overwrite) == "done" and not _sibling(out, "old").exists():
        return _nothing_rendered()  # read-only so far: refusals come before any work
    inputs = prepare(cfg)
    with folder_lock(out):
        _recover_swap(out)
        plan = _plan(out, digest, overwrite)  # again, now that no one else can write
        if plan == "done":
            return _nothing_rendered()
        if plan == "write":
            return render_sequence(cfg, inputs, out, digest, progress=progress)
        new = _sibling(out, "new")
        f = inspect_folder(new)
        if f.kind == "synth" and f.digest != digest:
            _remove_synth_folder(new)  # an earlier, stopped replacement with other settings
        figures = (_nothing_rendered() if f.kind == "synth" and f.digest == digest and f.complete
                   else render_sequence(cfg, inputs, new, digest, progress=progress))
        _swap(new, out)
        return figures


def render_sequence(cfg: SynthConfig, inputs: Inputs, out: Path, digest: str, *, progress: bool = True) -> dict:
    """Render the sequence into the folder ``out`` (ours, see synthesize), skipping what is already there."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    write_text(out / STATE, json.dumps({"tool": TOOL, "digest": digest, "config": cfg.as_dict()}, indent=1))
    subject, cams, gains, poses = inputs.subject, inputs.cameras, inputs.gains, inputs.poses

    write_easymocap(cams, out)
    posefile.write_poses(out / "gt" / "poses.csv", range(cfg.frames), poses)
    if cfg.capture_pose != "t":  # the T-pose capture is the rest pose (gt/subject.npz)
        posefile.write_poses(out / "gt" / "capture_pose.csv", [0], capture_pose(subject.skeleton, cfg.capture_pose)[None])
    posefile.write_joints(out / "gt" / "joints.csv", range(cfg.frames), inputs.joints)
    save(subject, out / "gt" / "subject.npz")
    export_ply(subject, out / "gt" / "subject_tpose.ply")

    ext = ".jpg" if cfg.jpeg_quality > 0 else ".png"
    drift = inputs.drift

    def gain(f: int, c: int) -> np.ndarray:
        return gains[c] if drift is None else gains[c] * drift[f, c]

    r = SceneRenderer(inputs.room, cfg.width, cfg.height, shadows=cfg.shadow)
    try:
        # empty room: background images and the depth that tells the subject's silhouette
        r.set_lighting(*lighting_at(SynthConfig(illumination_change=False), 0))
        room_depth = []
        if inputs.props is not None:
            r.set_props(inputs.background_props)  # the room as it was when the backgrounds were taken
        for c, cam in enumerate(cams):
            colour, depth = r.render(cam)
            room_depth.append(depth)
            bg = out / "background" / f"{cam.name}.png"
            if not bg.is_file():
                write_image(bg, finish(colour, gains[c], 0.0, None))
        if inputs.props is not None:
            # the live room: the silhouette is what is in front of it (a prop may hide the subject)
            r.set_props(inputs.props)
            room_depth = [r.render(cam)[1] for cam in cams]
        # T-pose capture (for recon build), in the live room at the start of the take
        r.set_subject(subject.vertices if cfg.capture_pose == "t" else
                      subject.posed_vertices(capture_pose(subject.skeleton, cfg.capture_pose))[0], subject)
        for c, cam in enumerate(cams):
            p = out / "tpose" / f"{cam.name}.png"
            if p.is_file():
                continue
            colour, depth = r.render(cam)
            write_image(out / "gt" / "tpose_masks" / f"{cam.name}.png", subject_mask(depth, room_depth[c]).astype(np.uint8) * 255)
            write_image(p, finish(colour, gain(0, c), cfg.noise_sigma, np.random.default_rng([cfg.seed, 10**6, c])))
        # the sequence
        todo = [f for f in range(cfg.frames)
                if not all((out / "images" / cam.name / f"{f:06d}{ext}").is_file() for cam in cams)]
        t0 = time.perf_counter()
        clipped: dict[str, list[int]] = {}
        bar = tqdm(todo, desc="synth", unit="frame", disable=not progress, initial=cfg.frames - len(todo),
                   total=cfg.frames)
        frame_seconds = []
        for f in bar:
            tf = time.perf_counter()
            verts = subject.posed_vertices(poses[f:f + 1])[0]
            r.set_lighting(*lighting_at(cfg, f))
            r.set_subject(verts, subject)
            for c, cam in enumerate(cams):
                colour, depth = r.render(cam)
                mask = subject_mask(depth, room_depth[c])
                if mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
                    clipped.setdefault(cam.name, []).append(f)
                write_image(out / "gt" / "masks" / cam.name / f"{f:06d}.png", mask.astype(np.uint8) * 255)
                img = finish(colour, gain(f, c), cfg.noise_sigma, np.random.default_rng([cfg.seed, f, c]))
                # the frame goes last: its presence marks the (frame, camera) as done
                write_image(out / "images" / cam.name / f"{f:06d}{ext}", img, jpeg_quality=cfg.jpeg_quality)
            frame_seconds.append(time.perf_counter() - tf)
        elapsed = time.perf_counter() - t0
        for name, frames in clipped.items():
            warnings.warn(f"the subject touches the edge of {name}'s image in {len(frames)} frame(s) "
                          f"({frames[0]}..{frames[-1]}); move the cameras out or shorten the motion")
    finally:
        r.close()
    meta = {
        "format": "gsmocap-sequence", "version": 1, "fps": cfg.fps, "units": "mm", "calibration_units": "m",
        "cameras": [c.name for c in cams], "frames": cfg.frames, "image_ext": ext,
        "synthetic": {"config": cfg.as_dict(), "subject": subject.name, "gains": gains.tolist(),
                      "height_mm": round(height_mm(subject), 1)},
    }
    if inputs.props is not None:
        meta["synthetic"]["props"] = inputs.props_info
        meta["synthetic"]["gain_drift"] = np.round(drift, 5).tolist()
    write_text(out / "meta.json", json.dumps(meta, indent=1))
    return {"resumed": len(todo) < cfg.frames, "frames_rendered": len(todo), "clipped": clipped,
            "s_per_frame": elapsed / max(len(todo), 1),
            "median_s_per_frame": float(np.median(frame_seconds)) if frame_seconds else 0.0}
