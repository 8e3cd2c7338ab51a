"""What the tracker's OpenGL renderer and the synthetic benchmark share about pyrender."""
from __future__ import annotations

import os

import numpy as np


def ensure_gl_platform() -> None:
    """Off-screen OpenGL: OSMesa unless PYOPENGL_PLATFORM says otherwise (e.g. egl on a GPU)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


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


def gl_camera(pr, cam):
    """(pyrender IntrinsicsCamera, (4, 4) camera-to-world pose) of the OpenCV camera ``cam``.
    pyrender's principal point is in window coordinates (OpenCV's + 0.5: pixel centres) and its
    camera looks down -z with y up (OpenCV: +z, y down)."""
    K = cam.K
    pc = pr.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=50.0, zfar=40000.0)
    pose = np.eye(4)
    pose[:3, :3] = cam.R.T @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = cam.centre
    return pc, pose
