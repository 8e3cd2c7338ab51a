"""Synthesised views of many poses: the template skinned, projected and drawn over the mean
backgrounds, at chosen working-level pixels.

``ViewSynthesiser`` holds the template, the cameras at the working level, what the views paint
(``surface_texture``: the texture at one mip level, or the vertex colours) and the colour space
they are drawn in: ``"rgb"`` (the default: the rasteriser interpolates RGB and the energy
converts each particle's pixels to CIELab) or ``"lab"`` (vertex colours, texture and backgrounds
converted once; no conversion per particle). Two paths (``path``):

* ``"sampled"`` (the tracker's): only the needed pixels are rasterised
  (``recon.raster_points.rasterize_points``) after skinning all poses in one matrix product and
  projecting them into all cameras in one kernel; no whole-image buffer per particle; no blur.
* ``"images"`` (the slow reference, and the paper's blurred layers): whole images per particle
  and view (``track.render``), composited, blurred like the observation around the pixels.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from recon.camera import Camera, project_all
from recon.colour import rgb_to_lab
from recon.raster_points import Covered, PointRaster, PointTargets, point_targets, rasterize_covered, rasterize_points
from recon.skinning import blend_matrix, skin_blended
from recon.template import Template

from .clock import StageClock
from .padding import keep_covered, padded_shape, sizes_of, valid_masks
from .render import ParticleRenderer, can_cull

PATHS = ("sampled", "images")
COLOUR_SPACES = ("lab", "rgb")

APPEARANCES = ("auto", "texture", "vertex")


def surface_texture(template: Template, cameras: Sequence[Camera], appearance: str = "auto"):
    """(texture for the rasteriser or None, mip level): what the synthesised views paint.
    ``"vertex"``: vertex colours; ``"texture"``: the template's texture (an error without one);
    ``"auto"``: the texture when there is one. The texture is taken at the mip level whose texels
    are closest to one pixel of ``cameras`` (the working level) on a body at the capture volume's
    centre (the median camera distance to the point nearest all optical axes), since the levels
    above average working pixels."""
    from recon.camera import view_centre
    from recon.texture import chart_mask, mip_image, mip_level, texel_mm

    if appearance not in APPEARANCES:
        raise ValueError(f"appearance must be one of {APPEARANCES}, got {appearance!r}")
    tex = template.texture
    if appearance == "vertex" or (appearance == "auto" and tex is None):
        return None, None
    if tex is None:
        raise ValueError("appearance 'texture' needs a template with a texture (recon build --texture-size)")
    centre = view_centre(cameras)
    pixel = float(np.median([np.linalg.norm(c.centre - centre) / c.K[0, 0] for c in cameras]))
    n_levels = int(np.log2(min(tex.image.shape[:2]))) + 1
    charts = chart_mask(tex)
    level = mip_level(texel_mm(template.vertices, template.faces, charts), pixel, n_levels)
    return (tex.uvs[tex.uv_faces], mip_image(tex.image, level, charts)), level


def appearance_problem(template: Template, appearance: str) -> str | None:
    """Why ``template`` cannot be drawn with ``appearance``, or None."""
    if template.texture is None and appearance == "texture":
        return "appearance 'texture' needs a textured template (recon build --texture-size)"
    return None


def in_colour_space(colour_space: str, colors: np.ndarray, texture, backgrounds: np.ndarray):
    """(vertex colours (V, 3), texture (corner UVs, image) or None, backgrounds (C, H, W, 3)) in
    ``colour_space``: the RGB inputs themselves for "rgb", CIELab copies for "lab"."""
    if colour_space == "rgb":
        return colors, texture, backgrounds
    return (rgb_to_lab(colors), None if texture is None else (texture[0], rgb_to_lab(texture[1])),
            rgb_to_lab(backgrounds))


class ViewSynthesiser:
    """Views of poses of ``template`` seen by ``cameras`` (already at the working level) over
    ``backgrounds (C, H, W, 3)`` (RGB, float32, working level)."""

    def __init__(self, template: Template, cameras: Sequence[Camera], backgrounds: np.ndarray, *,
                 backend: str = "numba", path: str = "sampled", appearance: str = "auto", colour_space: str = "rgb",
                 clock: StageClock | None = None):
        for name, value, choices in (("energy path", path, PATHS), ("colour_space", colour_space, COLOUR_SPACES)):
            if value not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {value!r}")
        self.template, self.cameras, self.backgrounds, self.path, self.clock = \
            template, list(cameras), backgrounds, path, clock or StageClock()
        self.blend = blend_matrix(template.vertices, template.weights)     # skinning's fixed factor, once
        self.colors = template.colors.astype(np.float32)
        self.cull = can_cull(template)
        self.texture, self.mip = surface_texture(template, self.cameras, appearance)
        # what the rasteriser paints and the levels average: RGB (converted per particle) or Lab copies
        self.colour_space = colour_space
        self.synth_colors, self.synth_texture, self.synth_backgrounds = in_colour_space(
            colour_space, self.colors, self.texture, backgrounds)
        self.renderer = None
        if path == "images":   # pyrender draws RGB (converted after compositing); numba draws either
            draws = colour_space == "lab" and backend == "numba"
            self.renderer = ParticleRenderer(template, self.cameras, self.synth_backgrounds if draws else backgrounds,
                                             backend=backend, texture=self.synth_texture if draws else self.texture,
                                             colors=self.synth_colors if draws else None)

    @property
    def palette(self) -> np.ndarray:
        """(N, 3) RGB: every colour the views can paint on the body (texels or vertex colours)."""
        return self.colors if self.texture is None else self.texture[1].reshape(-1, 3)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) at the working level: the largest height and width (``track.padding``)."""
        return (len(self.cameras),) + padded_shape(self.cameras)

    def project(self, poses: np.ndarray) -> np.ndarray:
        """(P, C, V, 2) pixel positions of the posed template's vertices at the working level."""
        return project_all(self.cameras, self.posed_vertices(poses))[0]

    def posed_vertices(self, poses: np.ndarray) -> np.ndarray:
        """(P, V, 3) the template skinned to ``poses (P, 25)`` (``Template.posed_vertices``, with
        the blend matrix computed once)."""
        return skin_blended(self.template.skeleton, self.blend, np.atleast_2d(poses))

    def targets(self, pixels: list[np.ndarray]) -> PointTargets:
        """The rasteriser's prepared targets for working-level ``pixels`` (one array per view),
        over the backgrounds in the colour space."""
        C, H, W = self.shape
        return point_targets(pixels, H, W, background=[self.synth_backgrounds[c].reshape(-1, 3)[np.asarray(px)]
                                                        for c, px in enumerate(pixels)])

    def synthesise(self, poses: np.ndarray, pixels: list[np.ndarray], *, blur: float = 0.0) -> list:
        """Per view, the synthesised CIELab ``(P, K_c, 3)`` and silhouette ``(P, K_c)`` of ``poses``
        at working-level ``pixels`` (the path's way: only those pixels, or whole images blurred
        by ``blur`` px), over the mean backgrounds."""
        poses = np.atleast_2d(np.asarray(poses, float))
        if self.path == "images":
            views = whole_image_views(self, poses, blur, pixels)
        else:
            views = self.sampled(poses, self.targets(pixels), None)
        return views if self.colour_space == "lab" else [(rgb_to_lab(col), m) for col, m in views]

    def sampled(self, poses: np.ndarray, targets: PointTargets, out: PointRaster):
        """Per view, synthesised colours ``(n, K_c, 3)`` (in the colour space) and silhouette
        ``(n, K_c)`` at the working-level pixels of ``targets``: only those pixels rasterised (into
        ``out``)."""
        C, H, W = self.shape
        with self.clock("skinning"):
            V = self.posed_vertices(poses)                                     # (n, Vn, 3)
        n = len(V)
        with self.clock("projection"):
            uv, z = project_all(self.cameras, V)                               # (n, C, Vn, 2), (n, C, Vn)
        with self.clock("rasterising"):
            r = rasterize_points(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), self.template.faces, self.synth_colors,
                                 targets, view=np.tile(np.arange(C), n), cull_back_faces=self.cull,
                                 texture=self.synth_texture, out=out)
        col, mask = r.colour.reshape(n, C, -1, 3), r.mask.reshape(n, C, -1)
        return [(col[:, c, :k], mask[:, c, :k]) for c, k in enumerate(targets.sizes)]


def whole_image_views(views: ViewSynthesiser, poses: np.ndarray, blur: float, pixels: list[np.ndarray]):
    """``ViewSynthesiser.sampled`` from whole rendered images (the ``path="images"`` reference):
    composited and blurred by ``blur`` px when > 0, in the colour space, as the observation is
    blurred; per view colours (n, K_c, 3) float32 and silhouette (n, K_c) at ``pixels``."""
    C, H, W = views.shape
    with views.clock("rendering"):
        r = views.renderer.render(poses, composite=blur > 0)
    drawn_rgb = views.colour_space == "rgb" or views.renderer.backend != "numba"
    rgb_out = drawn_rgb and views.colour_space == "lab"     # pyrender's RGB converted here for the Lab space
    bgs = views.backgrounds if drawn_rgb else views.synth_backgrounds
    out = []
    for c, px in enumerate(pixels):
        ys, xs = np.divmod(px, W)
        m = r.masks[:, c, ys, xs]                                           # (n, K)
        if blur > 0 and len(px):   # blur the composited view around the chosen pixels (in its own image), then take them
            m3, cam = int(np.ceil(3 * blur)) + 1, views.cameras[c]
            y0, y1 = max(ys.min() - m3, 0), min(ys.max() + m3 + 1, cam.height)
            x0, x1 = max(xs.min() - m3, 0), min(xs.max() + m3 + 1, cam.width)
            with views.clock("blurring"):
                ims = r.images[:, c, y0:y1, x0:x1]
                if rgb_out:
                    ims = rgb_to_lab(ims)
                col = np.stack([cv2.GaussianBlur(im, (0, 0), blur)[ys - y0, xs - x0] for im in ims])
        else:
            col = np.where(m[..., None], r.images[:, c, ys, xs], bgs[c][ys, xs][None])
            if rgb_out:
                col = rgb_to_lab(col)
        out.append((col.astype(np.float32), m))
    return out


def covered_views(views: ViewSynthesiser, poses: np.ndarray) -> list[Covered]:
    """Per view, the pixels each pose's surface covers in the whole working-level image and
    their colours (in the colour space; ``recon.raster_points.rasterize_covered``): in the view's
    own image when the views are padded to one size (``track.padding``)."""
    C, H, W = views.shape
    with views.clock("skinning"):
        V = views.posed_vertices(poses)
    n = len(V)
    with views.clock("projection"):
        uv, z = project_all(views.cameras, V)
    with views.clock("rasterising"):
        r = rasterize_covered(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), views.template.faces, views.synth_colors,
                              H, W, cull_back_faces=views.cull, texture=views.synth_texture)
    sizes = sizes_of(views.cameras)
    if sizes is None:
        return [r.items(slice(c, None, C)) for c in range(C)]
    return [keep_covered(r.items(slice(c, None, C)), ok) for c, ok in enumerate(valid_masks(sizes, (H, W)))]
