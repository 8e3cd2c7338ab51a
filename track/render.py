"""Synthesised views of the template for many particles and cameras at once.

Batch layout (one place, as STYLE.md asks): **particles x cameras x height x width**.
``ParticleRenderer.render(poses)`` returns ``Rendered(images (P, C, H, W, 3) float32 RGB 0..255,
masks (P, C, H, W) bool)``: the posed, vertex-coloured template drawn with a z-buffer over each
camera's mean background, and its silhouette. Two backends behind one interface:

* ``"numba"`` — ``recon.raster`` on the CPU (the tracker's default: ~1 ms a view at 328x245);
* ``"pyrender"`` — OpenGL (EGL on a GPU machine, OSMesa otherwise), unlit so it shows the same
  vertex colours or texture; slow on a CPU, kept for GPU machines and to check the numba rasteriser.

Cameras and backgrounds are those of one image level (``Camera.scaled``).
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import cv2
import numpy as np

from recon.arrays import checked
from recon.camera import Camera
from recon.raster import rasterize_projected
from recon.template import Template

from .padding import padded_shape, sizes_of


class Rendered(NamedTuple):
    """What ``ParticleRenderer.render`` draws: images and silhouettes per pose and camera."""
    images: np.ndarray   # (P, C, H, W, 3) float32
    masks: np.ndarray    # (P, C, H, W) bool


def scale_image(img: np.ndarray, scale: float) -> np.ndarray:
    """``img`` (H, W[, 3]) resized by ``scale`` with area averaging (itself at 1)."""
    if scale == 1.0:
        return img
    h, w = img.shape[:2]
    return cv2.resize(img, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)


def can_cull(template: Template) -> bool:
    """Whether back faces can be skipped: the mesh is closed and oriented outward."""
    m = template.to_trimesh()
    return bool(m.is_watertight and m.is_winding_consistent and m.volume > 0)


class ParticleRenderer:
    """Render poses (P, 25) of ``template`` in ``cameras`` over ``backgrounds`` (C, H, W, 3)."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds: np.ndarray, *,
                 backend: str = "numba", texture=None, colors: np.ndarray | None = None):
        """``texture`` (corner UVs (F, 3, 2), image): paint it instead of the vertex colours;
        ``colors (V, 3)``: vertex colours other than the template's (the numba backend draws any
        three channels, e.g. CIELab with a Lab texture and Lab backgrounds; uint8 compositing and
        pyrender need RGB 0..255)."""
        if backend not in ("numba", "pyrender"):
            raise ValueError(f"unknown renderer backend {backend!r} (use 'numba' or 'pyrender')")
        self.texture = texture
        self.template = template
        self.cameras = list(cameras)
        (H, W), C = padded_shape(self.cameras), len(self.cameras)     # views of different sizes: padded (track.padding)
        if backend == "pyrender" and sizes_of(self.cameras) is not None:
            raise ValueError("the pyrender backend draws cameras of one image size; use the numba backend")
        self.backgrounds = checked("backgrounds", backgrounds, (C, H, W, 3), dtype=np.float32)
        self.backend = backend
        self.colors = checked("colors", template.colors if colors is None else colors, (len(template.vertices), 3),
                              dtype=np.float32)
        self.cull = can_cull(template)
        self._gl = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(cameras, height, width) of what it draws (the largest height and width)."""
        return (len(self.cameras),) + padded_shape(self.cameras)

    @functools.cached_property
    def _backgrounds_uint8(self) -> np.ndarray:
        """The backgrounds rounded to uint8, for ``render(uint8=True)`` (made on first use)."""
        return np.clip(np.rint(self.backgrounds), 0, 255).astype(np.uint8)

    def render(self, poses: np.ndarray, *, composite: bool = True, uint8: bool = False) -> Rendered:
        """``composite=False`` leaves the template's colours over zeros (cheaper; the caller
        takes the background where ``masks`` is False, at the pixels it needs); ``uint8=True``
        composites into uint8 images (a quarter of the memory traffic; the tracker's choice)."""
        poses = np.atleast_2d(poses)
        V = self.template.posed_vertices(poses)                           # (P, Vn, 3)
        if self.backend == "pyrender":
            return render_gl(self, V)
        P, C = len(V), len(self.cameras)
        uv = np.empty((P, C, V.shape[1], 2))
        z = np.empty((P, C, V.shape[1]))
        for c, cam in enumerate(self.cameras):
            uv[:, c], z[:, c] = cam.project(V, return_depth=True)
        _, H, W = self.shape
        bg = None
        if composite:
            src = self._backgrounds_uint8 if uint8 else self.backgrounds
            bg = np.broadcast_to(src[None], (P,) + src.shape).reshape(P * C, H, W, 3)
        r = rasterize_projected(uv.reshape(P * C, -1, 2), z.reshape(P * C, -1), self.template.faces,
                                self.colors, H, W, background=bg, cull_back_faces=self.cull, texture=self.texture)
        return Rendered(r.image.reshape(P, C, H, W, 3), r.mask.reshape(P, C, H, W))

    def close(self) -> None:
        """Free the OpenGL context (pyrender backend), if one was made."""
        if self._gl is not None:
            self._gl.delete()
            self._gl = None


def render_gl(renderer: ParticleRenderer, V: np.ndarray) -> Rendered:
    """``ParticleRenderer.render`` with pyrender (OpenGL): posed vertices ``V`` (P, Vn, 3) mm drawn
    unlit in every camera over the backgrounds; the slow reference of the numba backend."""
    from .gl import ensure_gl_platform, gl_camera, vertex_colour_scale

    ensure_gl_platform()
    import pyrender

    C, H, W = renderer.shape
    if renderer._gl is None:
        renderer._gl = pyrender.OffscreenRenderer(W, H)
    out = np.zeros((len(V), C, H, W, 3), np.float32)
    masks = np.zeros((len(V), C, H, W), bool)
    scale = vertex_colour_scale(pyrender)
    faces = renderer.template.faces
    if renderer.texture is not None:
        # one vertex per face corner, each with its UV; OpenGL's v runs up the image
        corner_uv, image = renderer.texture
        tex_uv = corner_uv.reshape(-1, 2).astype(np.float32) * np.array([1.0, -1.0], np.float32) + [0.0, 1.0]
        tex = pyrender.Texture(source=np.clip(np.rint(image), 0, 255).astype(np.uint8), source_channels="RGB",
                               sampler=pyrender.Sampler(magFilter=9729, minFilter=9729, wrapS=33071, wrapT=33071))
    for p in range(len(V)):
        if renderer.texture is None:
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1, 1, 1, 1], metallicFactor=0.0)
            prim = pyrender.Primitive(positions=V[p].astype(np.float32), indices=faces.astype(np.uint32),
                                      color_0=(renderer.colors / 255.0) * scale, material=mat)
        else:
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1, 1, 1, 1], metallicFactor=0.0,
                                                     baseColorTexture=tex)
            # a white COLOR_0 (with pyrender's scale, see vertex_colour_scale): without one the
            # texture comes out divided by 255
            prim = pyrender.Primitive(positions=V[p][faces.ravel()].astype(np.float32),
                                      indices=np.arange(faces.size, dtype=np.uint32).reshape(-1, 3),
                                      texcoord_0=tex_uv, color_0=np.full((faces.size, 3), scale, np.float32),
                                      material=mat)
        scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
        scene.add(pyrender.Mesh([prim]))
        for c, cam in enumerate(renderer.cameras):
            pc, pose = gl_camera(pyrender, cam)
            node = scene.add(pc, pose=pose)
            # FLAT: unlit, the colour buffer holds the interpolated vertex colours (gamma-encoded)
            colour, depth = renderer._gl.render(scene, flags=pyrender.RenderFlags.FLAT)
            scene.remove_node(node)
            m = depth > 0
            masks[p, c] = m
            out[p, c] = np.where(m[..., None], colour.astype(np.float32), renderer.backgrounds[c])
    return Rendered(out, masks)
