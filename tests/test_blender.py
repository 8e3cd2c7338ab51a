"""Blender opens our exports textured: the GLB (skinned, animated) and the OBJ/MTL+PNG, loaded back
by Blender itself (``scripts/blender_check.py``).

Blender is found as ``$BLENDER_PYTHON`` (a Python with the ``bpy`` module, e.g. a venv with
``pip install bpy``; bpy 4.x needs Python 3.11) or ``blender`` on PATH; without one the test
skips, saying so (it is not a dependency of the project)."""
import dataclasses
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from recon.export import export_glb, export_obj
from recon.skeleton import SEGMENTS
from recon.template import Texture
from recon.texture import make_atlas

ROOT = Path(__file__).resolve().parent.parent
CHECK = ROOT / "scripts" / "blender_check.py"


def _blender_command():
    py = os.environ.get("BLENDER_PYTHON")
    if py:
        return [py, str(CHECK)]
    exe = shutil.which("blender")
    if exe:
        return [exe, "--background", "--factory-startup", "--python", str(CHECK), "--"]
    pytest.skip("no Blender: set BLENDER_PYTHON to a Python with the bpy module (pip install bpy) or put blender on PATH")


def _textured(template):
    uvs, uv_faces = make_atlas(template.vertices, template.faces, size=256)
    y, x = np.mgrid[0:256, 0:256]
    image = np.stack([x, y, 255 - (x + y) // 2], axis=-1).astype(np.uint8)   # a gradient: any flip shows
    return dataclasses.replace(template, texture=Texture(uvs, uv_faces, image))


def test_blender_loads_the_glb_and_obj_textured(template, tmp_path):
    cmd = _blender_command()
    t = _textured(template)
    poses = np.repeat(template.skeleton.rest_pose()[None], 5, axis=0)
    poses[:, 0] += np.arange(5) * 10.0                                 # a root moving 10 mm a frame in x
    export_glb(t, tmp_path / "t.glb", poses=poses, fps=25.0)
    export_obj(t, tmp_path / "t.obj")
    out = subprocess.run(cmd + [str(tmp_path / "t.glb"), str(tmp_path / "t.obj")], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    reports = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [Path(r["file"]).suffix for r in reports] == [".glb", ".obj"]
    want_mean = t.texture.image.reshape(-1, 3).mean(axis=0)
    # the texture at every face corner's UV, nearest texel, our convention (v down the image)
    uv = t.texture.uvs[t.texture.uv_faces].reshape(-1, 2).astype(np.float64)
    col = np.clip((uv[:, 0] * 256).astype(int), 0, 255)
    row = np.clip((uv[:, 1] * 256).astype(int), 0, 255)
    want_corners = t.texture.image[row, col].mean(axis=0)
    for r in reports:
        assert len(r["meshes"]) == 1, r
        mesh = r["meshes"][0]
        assert mesh["faces"] == len(template.faces) and mesh["uv_layers"], r
        # seam vertices are copied once per UV, never more than the UVs there are
        assert template.n_vertices <= mesh["vertices"] <= len(t.texture.uvs), r
        # the surface shows our texture at our UVs (a flipped v or lost UVs would not)
        assert np.allclose(mesh["uv_sampled_mean_rgb"], want_corners, atol=1.5), (mesh["uv_sampled_mean_rgb"], want_corners)
        images = [im for m in r["materials"] for im in m["base_color_images"]]
        assert len(images) == 1 and images[0]["size"] == [256, 256], r
        # the pixels Blender loaded are ours (the mean of each channel, to rounding)
        assert np.allclose(images[0]["mean_rgb"], want_mean, atol=1.0), (images[0]["mean_rgb"], want_mean)
        # and the right way up: the file's top-left texel is row 0's first (v = 0 at the top)
        assert np.allclose(images[0]["top_left_rgb"], t.texture.image[0, 0], atol=1.0), images[0]
    glb = reports[0]
    assert glb["armatures"] and glb["armatures"][0]["bones"] == len(SEGMENTS), glb
    assert glb["actions"] and glb["actions"][0]["frames"][1] - glb["actions"][0]["frames"][0] == pytest.approx(4, abs=0.5)
