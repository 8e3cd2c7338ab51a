import json
import struct

import numpy as np
import pytest
import trimesh

from recon.errors import InputError
from recon.skeleton import JOINT_INDEX
from recon.export import export_glb, export_ply
from recon.template import Template, load, save

from conftest import shared


def test_generic_asset_is_a_t_posed_body(template):
    assert 6000 <= len(template.faces) <= 10000
    m = template.to_trimesh()
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    J = template.skeleton.rest_joints
    height = np.ptp(template.vertices[:, 2])
    assert 1500 < height < 2000                                   # mm
    assert template.vertices[:, 2].min() == pytest.approx(0, abs=1.0)  # stands on z = 0
    for side in "lr":  # T-pose: the arms are horizontal
        for j in ("elbow", "wrist"):
            assert abs(J[JOINT_INDEX[f"{side}_{j}"], 2] - J[JOINT_INDEX[f"{side}_shoulder"], 2]) < 1.0
    # left is -x, right +x, facing +y (the toes are in front of the ankles)
    assert J[JOINT_INDEX["l_wrist"], 0] < -500 < 500 < J[JOINT_INDEX["r_wrist"], 0]
    feet = template.vertices[template.vertices[:, 2] < 60]
    assert feet[:, 1].max() > J[JOINT_INDEX["l_ankle"], 1] + 100


def test_save_load_round_trip(template, tmp_path):
    p = tmp_path / "t.npz"
    save(template, p)
    t2 = load(p)
    assert np.allclose(t2.vertices, template.vertices, atol=1e-3)
    assert np.array_equal(t2.faces, template.faces)
    assert np.array_equal(t2.colors, template.colors)
    assert np.allclose(t2.weights, template.weights, atol=1e-6)
    assert np.allclose(t2.skeleton.rest_joints, template.skeleton.rest_joints)


def test_load_rejects_bad_files(template, tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load(bad)
    with pytest.raises(InputError, match="missing"):
        load(tmp_path / "absent.npz")
    # a skeleton with other joint names
    p = tmp_path / "other.npz"
    save(template, p)
    z = dict(np.load(p))
    z["joint_names"] = np.array(["a"] * 15)
    np.savez(p, **z)
    with pytest.raises(InputError, match="skeleton does not match"):
        load(p)


def test_ply_has_vertex_colours(template, tmp_path):
    t = Template(template.vertices, template.faces, np.tile([10, 200, 30], (template.n_vertices, 1)),
                 template.weights, template.skeleton)
    export_ply(t, tmp_path / "t.ply")
    m = trimesh.load(tmp_path / "t.ply", process=False)
    assert len(m.vertices) == t.n_vertices
    assert np.array_equal(m.visual.vertex_colors[:, :3], t.colors)


def test_glb_carries_the_skin(template, tmp_path):
    export_glb(template, tmp_path / "t.glb")
    raw = (tmp_path / "t.glb").read_bytes()
    magic, version, length = struct.unpack("<III", raw[:12])
    assert magic == 0x46546C67 and version == 2 and length == len(raw)
    jlen = struct.unpack("<I", raw[12:16])[0]
    doc = json.loads(raw[20:20 + jlen])
    assert len(doc["skins"][0]["joints"]) == 10
    prim = doc["meshes"][0]["primitives"][0]
    assert {"POSITION", "COLOR_0", "JOINTS_0", "WEIGHTS_0"} <= set(prim["attributes"])
    scene = trimesh.load(tmp_path / "t.glb")
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.vertices) == template.n_vertices
    # glTF is metres, Y up: the body is 1.5-2 m tall along Y
    assert 1.5 < np.ptp(mesh.vertices[:, 1]) < 2.0


def test_generic_asset_can_be_made_again(tmp_path, template):
    from recon.generic import make_assets

    mh = shared("makehuman")
    figures = make_assets(mh, tmp_path)
    again = load(tmp_path / "generic_template.npz")
    assert figures["body_vertices"] == 13380   # the MakeHuman body group, no helpers
    assert again.n_vertices == template.n_vertices and len(again.faces) == len(template.faces)
    assert np.abs(again.vertices - template.vertices).max() < 0.01


def test_a_template_is_frozen_and_a_changed_one_is_validated_again(template):
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        template.colors = np.zeros_like(template.colors)
    grey = dataclasses.replace(template, colors=np.full_like(template.colors, 128))
    assert (grey.colors == 128).all() and not (template.colors == 128).all()
    assert grey.meta is not template.meta                       # its own meta: changing one leaves the other
    with pytest.raises(ValueError, match="colors"):
        dataclasses.replace(template, colors=np.zeros((3, 3), np.uint8))
