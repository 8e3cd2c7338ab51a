"""`track synth`: a synthetic multi-view benchmark with exact ground truth.

The subject is the full-resolution MakeHuman body reshaped to other proportions (longer
legs and arms, broader torso and limbs) and dressed by vertex colour (striped shirt,
trousers with side stripes and a belt, skin, hair, shoes), so it is *not* the generic
template. It moves by a retargeted BVH clip or the procedural walk, and is rendered
with pyrender (lit, shaded; OpenGL offscreen, OSMesa or EGL) inside a textured room,
with per-camera gain and colour cast, a slow change of illumination, sensor noise and
JPEG compression, each switchable. The output is the layout read by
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
import re
import shutil
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from recon.camera import Camera, ring
from recon.calibration import write_easymocap
from recon.errors import InputError
from recon.fileio import folder_lock, write_image, write_text
from recon.mesh import vertex_normals
from recon.skeleton import JOINT_INDEX, SEGMENTS, Skeleton
from recon.shape import reshape
from recon.template import Template, export_ply, save

from . import posefile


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

    def check(self) -> None:
        if self.frames < 1 or self.cameras < 1:
            raise ValueError("frames and cameras must be at least 1")
        if self.width < 16 or self.height < 16:
            raise ValueError("image size must be at least 16x16")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError("jpeg_quality must be 0 (PNG) to 100")
        if self.motion != "walk" and not Path(self.motion).is_file():
            raise InputError(self.motion, "motion must be 'walk' or an existing BVH file")

    def digest(self) -> str:
        d = asdict(self)
        if d["motion"] != "walk":
            p = Path(d["motion"])
            d["motion"] = hashlib.sha1(p.read_bytes()).hexdigest()
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


# --- the subject ---------------------------------------------------------------------
# per segment: (length factor along the bone, girth factor across it)
SUBJECT_SHAPE = {
    "torso": (1.05, 1.12), "head": (1.02, 1.04),
    "l_upperarm": (1.07, 1.12), "r_upperarm": (1.07, 1.12),
    "l_forearm": (1.05, 1.08), "r_forearm": (1.05, 1.08),
    "l_thigh": (1.07, 1.12), "r_thigh": (1.07, 1.12),
    "l_shin": (1.05, 1.06), "r_shin": (1.05, 1.06),
}


def dress(template: Template, rng: np.random.Generator) -> np.ndarray:
    """Clothing-like vertex colours (V, 3) uint8 with stripes, so colour carries structure."""
    v = template.vertices
    J = template.skeleton.rest_joints
    seg = np.argmax(template.weights, axis=1)
    names = np.array([SEGMENTS[s].name for s in seg])
    z = v[:, 2]
    skin = np.array([214, 170, 140])
    shirt_a, shirt_b = np.array([170, 35, 45]), np.array([235, 225, 195])
    trousers, seam = np.array([38, 52, 98]), np.array([200, 200, 210])
    belt, shoes, hair = np.array([90, 55, 30]), np.array([35, 28, 26]), np.array([55, 38, 22])
    out = np.tile(skin, (len(v), 1)).astype(np.float64)

    pelvis_z = J[JOINT_INDEX["pelvis"], 2]
    belt_z = pelvis_z + 70
    legs = np.isin(names, ["l_thigh", "r_thigh", "l_shin", "r_shin"]) | ((names == "torso") & (z < belt_z))
    out[legs] = trousers
    import trimesh

    normals = vertex_normals(v, template.faces)
    outward = normals[:, 0] * np.sign(v[:, 0])          # lateral component, away from the midline
    side = legs & (outward > 0.98) & (z < belt_z - 40)  # a stripe down the outer seam of each leg
    out[side] = seam
    out[(names == "torso") & (z >= belt_z - 30) & (z < belt_z)] = belt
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
    out[shirt & checks] = shirt_a
    out[shirt & ~checks] = shirt_b
    # hair: top and back of the head
    head = names == "head"
    top = J[JOINT_INDEX["head"], 2]
    neck_y = J[JOINT_INDEX["thorax"], 1]
    out[head & ((z > top - 95) | ((v[:, 1] < neck_y - 20) & (z > top - 190)))] = hair
    # shoes
    ankle_z = max(J[JOINT_INDEX["l_ankle"], 2], J[JOINT_INDEX["r_ankle"], 2])
    out[np.isin(names, ["l_shin", "r_shin"]) & (z < ankle_z + 25)] = shoes
    out += rng.normal(0, 1.5, out.shape)  # a little fabric grain; more would be finer than the cameras resolve
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def make_subject(seed: int = 0, *, subdivide: bool = True) -> Template:
    """The synthetic subject: MakeHuman body, reshaped, dressed, optionally subdivided once."""
    from recon.generic import default_body

    body = reshape(default_body(), SUBJECT_SHAPE)
    body.name = "synthetic-subject"
    if subdivide:
        import trimesh

        v, f, attr = trimesh.remesh.subdivide(body.vertices, body.faces, vertex_attributes={"w": body.weights})
        w = attr["w"] / attr["w"].sum(1, keepdims=True)
        body = Template(v, f, np.zeros((len(v), 3), np.uint8), w, body.skeleton, name=body.name, meta=body.meta)
    body.colors = dress(body, np.random.default_rng([seed, 1]))
    return body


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


# --- rendering -----------------------------------------------------------------------
def _ensure_gl_platform() -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


# The light rig: a key and a fill directional light and ambient light (pyrender units). Soft,
# like a capture studio: shading still shows the shape, without deep shadowed sides.
KEY, FILL, AMBIENT = 2.2, 1.5, 0.9


class SceneRenderer:
    """pyrender scene of the room, a light rig and (optionally) the subject mesh."""

    RECREATE_EVERY = 40  # pyrender under OSMesa leaks unless the renderer is remade now and then

    def __init__(self, room: list, width: int, height: int):
        _ensure_gl_platform()
        import pyrender

        self._pr = pyrender
        self.width, self.height = width, height
        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[AMBIENT] * 3)
        for m in room:
            self.scene.add(pyrender.Mesh.from_trimesh(m, smooth=False))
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

    def set_subject(self, vertices: np.ndarray | None, template: Template | None = None) -> None:
        import trimesh

        if self.subject_node is not None:
            self.scene.remove_node(self.subject_node)
            self.subject_node = None
        if vertices is None:
            return
        normals = vertex_normals(vertices, template.faces)
        prim = self._pr.Primitive(positions=vertices.astype(np.float32), normals=normals.astype(np.float32),
                                  color_0=_srgb_to_linear(template.colors) * self.color_scale,
                                  indices=template.faces.astype(np.uint32), material=self.material)
        self.subject_node = self.scene.add(self._pr.Mesh([prim]))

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
            self._count = 0
        self._count += 1
        colour, depth = self._renderer.render(self.scene)
        return colour.astype(np.float64), depth.astype(np.float64)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None


def vertex_colour_scale(pr) -> float:
    """pyrender 0.1.45 with PyOpenGL 3.1.10 divides COLOR_0 by 255 on the way to the shader.

    Render a quad of vertex colour 0.5 under pure ambient light once and return the factor
    that makes it come out as 0.5 (1.0 where vertex colours work as documented)."""
    quad = np.array([[-1, -1, -5], [1, -1, -5], [1, 1, -5], [-1, 1, -5]], np.float32)
    scene = pr.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
    mat = pr.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=1.0, baseColorFactor=[1, 1, 1, 1])
    prim = pr.Primitive(positions=quad, normals=np.tile([0, 0, 1.0], (4, 1)).astype(np.float32),
                        color_0=np.full((4, 3), 0.5, np.float32), indices=np.array([[0, 1, 2], [0, 2, 3]], np.uint32),
                        material=mat)
    scene.add(pr.Mesh([prim]))
    scene.add(pr.PerspectiveCamera(yfov=1.0), pose=np.eye(4))
    r = pr.OffscreenRenderer(8, 8)
    try:
        colour, _ = r.render(scene)
    finally:
        r.delete()
    linear = (colour[4, 4, 0] / 255.0) ** 2.2 / 0.96  # the shader's gamma and (1 - min_roughness)
    return 255.0 if linear < 0.05 else 1.0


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
_TEMP = re.compile(r"\.(?P<stem>.+)\.[a-z0-9_]+(?P<suffix>\.[A-Za-z]+)")  # recon.fileio.atomic_path's names


def _is_temp(name: str) -> bool:
    """Whether ``name`` is an atomic-write temporary of one of SYNTH_ENTRIES."""
    m = _TEMP.fullmatch(name)
    return m is not None and m["stem"] + m["suffix"] in SYNTH_ENTRIES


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


def prepare(cfg: SynthConfig) -> Inputs:
    """Subject, camera ring, gains, room and motion of ``cfg`` (a bad or too short BVH fails here)."""
    subject = make_subject(cfg.seed)
    cams = ring(cfg.cameras, radius=cfg.radius, height=cfg.camera_height, width=cfg.width,
                height_px=cfg.height, fov_deg=cfg.fov_deg)
    gains = camera_gains(cfg.cameras, np.random.default_rng([cfg.seed, 2]), cfg.camera_gain)
    room = make_room(np.random.default_rng([cfg.seed, 3]))
    poses = make_motion(cfg, subject.skeleton)
    return Inputs(subject, cams, gains, room, poses, subject.skeleton.joint_centres(poses))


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
    write_text(out / STATE, json.dumps({"tool": TOOL, "digest": digest, "config": asdict(cfg)}, indent=1))
    subject, cams, gains, poses = inputs.subject, inputs.cameras, inputs.gains, inputs.poses

    write_easymocap(cams, out)
    posefile.write_poses(out / "gt" / "poses.csv", range(cfg.frames), poses)
    posefile.write_joints(out / "gt" / "joints.csv", range(cfg.frames), inputs.joints)
    save(subject, out / "gt" / "subject.npz")
    export_ply(subject, out / "gt" / "subject_tpose.ply")

    ext = ".jpg" if cfg.jpeg_quality > 0 else ".png"
    r = SceneRenderer(inputs.room, cfg.width, cfg.height)
    try:
        # empty room: background images and the depth that tells the subject's silhouette
        r.set_lighting(*lighting_at(SynthConfig(illumination_change=False), 0))
        room_depth = []
        for c, cam in enumerate(cams):
            colour, depth = r.render(cam)
            room_depth.append(depth)
            bg = out / "background" / f"{cam.name}.png"
            if not bg.is_file():
                write_image(bg, finish(colour, gains[c], 0.0, None))
        # T-pose capture (for recon build)
        r.set_subject(subject.vertices, subject)
        for c, cam in enumerate(cams):
            p = out / "tpose" / f"{cam.name}.png"
            if p.is_file():
                continue
            colour, depth = r.render(cam)
            write_image(out / "gt" / "tpose_masks" / f"{cam.name}.png", subject_mask(depth, room_depth[c]).astype(np.uint8) * 255)
            write_image(p, finish(colour, gains[c], cfg.noise_sigma, np.random.default_rng([cfg.seed, 10**6, c])))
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
                img = finish(colour, gains[c], cfg.noise_sigma, np.random.default_rng([cfg.seed, f, c]))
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
        "synthetic": {"config": asdict(cfg), "subject": subject.name, "gains": gains.tolist()},
    }
    write_text(out / "meta.json", json.dumps(meta, indent=1))
    return {"resumed": len(todo) < cfg.frames, "frames_rendered": len(todo), "clipped": clipped,
            "s_per_frame": elapsed / max(len(todo), 1),
            "median_s_per_frame": float(np.median(frame_seconds)) if frame_seconds else 0.0}
