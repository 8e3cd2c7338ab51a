"""Rendering a synthetic frame with pyrender: the room, the light rig, the subject; camera gains and
lighting over time; the wall palette of the "wall" outfit."""
from __future__ import annotations


import numpy as np

from recon.camera import Camera, ring
from recon.mesh import vertex_normals
from recon.template import Template

from ..gl import ensure_gl_platform, gl_camera, vertex_colour_scale

from .config import SynthConfig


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
        self.width, self.height, self.shadows = width, height, shadows
        self.prop_nodes: list = []
        self._epoch = 0  # counts changes of the subject and lights: shadow maps are redrawn only then
        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[AMBIENT] * 3)
        for m in room:
            self.scene.add(_bounded(pyrender.Mesh.from_trimesh(m, smooth=False)))
        self.key, self.fill = (pyrender.DirectionalLight(color=[1.0, 1.0, 1.0], intensity=i) for i in (KEY, FILL))
        self.key_node = self.scene.add(self.key, pose=_light_pose(35, 55))
        self.fill_node = self.scene.add(self.fill, pose=_light_pose(-140, 30))
        self.subject_node = self.cam_node = self._renderer = None
        self._count = 0
        self.material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.85,
                                                           baseColorFactor=[1, 1, 1, 1])
        self.color_scale = vertex_colour_scale(pyrender)

    def set_lighting(self, factor: float, warmth: float, azimuth: float) -> None:
        """Scale every light by ``factor``, warm the key light's colour by ``warmth`` (0..1) and
        move it to ``azimuth`` degrees."""
        colour = np.array([1.0, 1.0 - 0.10 * warmth, 1.0 - 0.22 * warmth])
        self.key.intensity = KEY * factor
        self.key.color = colour
        self.fill.intensity = FILL * factor
        self.scene.ambient_light = np.array([AMBIENT] * 3) * factor
        self.scene.set_pose(self.key_node, _light_pose(azimuth, 55))
        self._epoch += 1

    def set_subject(self, vertices: np.ndarray | None, template: Template | None = None) -> None:
        """Show ``template``'s mesh posed as ``vertices`` (V, 3) mm, or no subject (None)."""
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

    def render(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) float RGB in [0, 255] and (H, W) depth in mm (0 where nothing)."""
        if cam.has_distortion:
            raise ValueError(f"camera {cam.name}: the pyrender backend cannot render lens distortion")
        if (cam.width, cam.height) != (self.width, self.height):
            raise ValueError("all cameras of one renderer must share an image size")
        pc, pose = gl_camera(self._pr, cam)
        if self.cam_node is not None:
            self.scene.remove_node(self.cam_node)
        self.cam_node = self.scene.add(pc, pose=pose)
        shadows = self.shadows and self.subject_node is not None
        flags = self._pr.RenderFlags.SHADOWS_DIRECTIONAL if shadows else self._pr.RenderFlags.NONE
        colour, depth = _current_renderer(self).render(self.scene, flags=flags)
        return colour.astype(np.float64), depth.astype(np.float64)

    def close(self) -> None:
        """Free the OpenGL renderer."""
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None


def _current_renderer(sr: SceneRenderer):
    """``sr``'s pyrender OffscreenRenderer, remade every ``RECREATE_EVERY`` renders (OSMesa leaks)."""
    if sr._renderer is None or sr._count >= sr.RECREATE_EVERY:
        if sr._renderer is not None:
            sr._renderer.delete()
        sr._renderer = sr._pr.OffscreenRenderer(sr.width, sr.height)
        if sr.shadows:
            _subject_only_shadows(sr)
        sr._count = 0
    sr._count += 1
    return sr._renderer


def _subject_only_shadows(sr: SceneRenderer) -> None:
    """Make ``sr``'s new renderer's shadow pass draw the subject alone (pyrender 0.1.45 has no
    per-mesh cast-shadow switch: the pass skips meshes that are not visible), and only when the
    subject or the lights changed since it last drew that light's map (the maps do not depend on
    the camera, so the cameras of one frame share them)."""
    inner = getattr(sr._renderer, "_renderer", None)
    original = getattr(inner, "_shadow_mapping_pass", None)
    if original is None:
        raise RuntimeError("this pyrender has no shadow mapping pass to restrict; shadows need pyrender 0.1.45")
    drawn: dict = {}  # light node -> the epoch its map shows

    def shadow_pass(scene, light_node, flags):
        if drawn.get(light_node) == sr._epoch:
            return None
        drawn[light_node] = sr._epoch
        hidden = [n.mesh for n in scene.mesh_nodes if n is not sr.subject_node and n.mesh.is_visible]
        for m in hidden:
            m.is_visible = False
        try:
            return original(scene, light_node, flags)
        finally:
            for m in hidden:
                m.is_visible = True

    inner._shadow_mapping_pass = shadow_pass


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
        for cam, room_depth in zip(cams, empty, strict=True):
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
