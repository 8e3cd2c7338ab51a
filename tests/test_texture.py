"""The textured template: UV atlas, texture baking, storage, exports."""
import numpy as np
import pytest
import trimesh

from recon.camera import ring
from recon.colour import rgb_to_lab
from recon.raster import rasterize
from recon.export import export_glb, export_obj
from recon.template import Texture, load, save
from recon.texture import bake_texture, make_atlas, sample_texture, surface_samples, uv_raster, uv_raster_reference


@pytest.fixture(scope="module")
def atlas(template):
    return make_atlas(template.vertices, template.faces, size=512)


def _uv_area(uvs, uv_faces):
    t = uvs[uv_faces].astype(np.float64)
    return 0.5 * np.abs(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])).sum()


def test_atlas_covers_every_face_without_overlap(template, atlas):
    uvs, uv_faces = atlas
    assert uv_faces.shape == template.faces.shape and uvs.min() >= 0 and uvs.max() <= 1
    t = uvs[uv_faces].astype(np.float64)
    area = 0.5 * np.abs(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    assert (area > 0).all()                                       # no face collapsed to a point
    face, _ = uv_raster(uvs, uv_faces, 1024, 1024)
    covered = (face >= 0).mean()
    # charts that overlapped would cover less than the sum of their areas
    assert covered == pytest.approx(_uv_area(uvs, uv_faces), rel=0.03)
    assert 0.3 < covered < 0.95
    # seams: a vertex on a chart boundary has several UVs, but fewer than 1.6 per vertex overall
    assert template.n_vertices < len(uvs) < 1.6 * template.n_vertices


def test_uv_raster_matches_its_reference(atlas):
    uvs, uv_faces = atlas
    f, b = uv_raster(uvs, uv_faces, 128, 128)
    fr, br = uv_raster_reference(uvs, uv_faces, 128, 128)
    assert np.array_equal(f, fr) and np.allclose(b, br, atol=1e-12)
    inside = f >= 0
    assert np.allclose(b[inside].sum(1), 1) and b[inside].min() > -1e-6


def _painted(template):
    """The template coloured by position (smooth, different everywhere) and its renders in 4 views."""
    v = template.vertices
    colours = np.clip(np.stack([60 + 140 * (v[:, 2] / v[:, 2].max()), 60 + 140 * (v[:, 0] - v[:, 0].min()) / np.ptp(v[:, 0]),
                                200 - 140 * (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])], axis=1), 0, 255)
    cams = ring(4)
    r = rasterize(cams, np.repeat(v[None], 4, 0), template.faces, colours.astype(np.float32))
    images = [np.clip(np.rint(r.image[k]), 0, 255).astype(np.uint8) for k in range(4)]
    return colours, cams, images, [r.mask[k] for k in range(4)]


def _true_colour(template, colours, pts):
    mesh = trimesh.Trimesh(template.vertices, template.faces, process=False)
    closest, _, tri = trimesh.proximity.closest_point(mesh, pts)
    b = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    return np.einsum("nk,nkc->nc", np.clip(b, 0, 1), colours[template.faces[tri]])


def _delta_e(a, b):
    return np.linalg.norm(rgb_to_lab(np.asarray(a, np.float32).reshape(-1, 3)) - rgb_to_lab(np.asarray(b, np.float32).reshape(-1, 3)), axis=1)


def test_baked_texture_reproduces_the_rendered_colours_and_divides_gains_out(template, atlas):
    uvs, uv_faces = atlas
    colours, cams, images, masks = _painted(template)
    tex, fig = bake_texture(template.vertices, template.faces, uvs, uv_faces, cams, images, masks, size=512)
    assert fig["seen_fraction"] > 0.9
    pts, col = surface_samples(template.vertices, template.faces, tex, 5000)
    err = _delta_e(col, _true_colour(template, colours, pts))
    assert np.median(err) < 2.0 and np.mean(err) < 4.0
    # a camera twice as bright, with its gain given, bakes the same texture
    gains = np.ones((4, 3))
    gains[1] = 1.6
    bright = [im if k != 1 else np.clip(im * 1.6, 0, 255).astype(np.uint8) for k, im in enumerate(images)]
    tex2, _ = bake_texture(template.vertices, template.faces, uvs, uv_faces, cams, bright, masks, size=512, gains=gains)
    pts2, col2 = surface_samples(template.vertices, template.faces, tex2, 5000)
    assert np.median(_delta_e(col2, _true_colour(template, colours, pts2))) < 2.5


def test_texels_no_view_sees_take_the_nearest_seen_colour(template, atlas):
    uvs, uv_faces = atlas
    colours, cams, images, masks = _painted(template)
    tex, fig = bake_texture(template.vertices, template.faces, uvs, uv_faces, cams[:1], images[:1], masks[:1], size=512)
    assert 0.2 < fig["seen_fraction"] < 0.7                 # one view sees the front only
    pts, col = surface_samples(template.vertices, template.faces, tex, 5000)
    assert col.sum(1).min() > 100                            # nothing left black (the colours are >= 60 each)
    # the unseen back is coloured like the seen side nearest to it, not averaged over the body
    err = _delta_e(col, _true_colour(template, colours, pts))
    assert np.median(err) < 20.0


def test_texture_is_stored_validated_and_exported(template, atlas, tmp_path):
    uvs, uv_faces = atlas
    colours, cams, images, masks = _painted(template)
    tex, _ = bake_texture(template.vertices, template.faces, uvs, uv_faces, cams, images, masks, size=512)
    from recon.template import Template

    t = Template(template.vertices, template.faces, colours.astype(np.uint8), template.weights, template.skeleton,
                 name="painted", texture=tex)
    save(t, tmp_path / "t.npz")
    back = load(tmp_path / "t.npz")
    assert np.array_equal(back.texture.image, tex.image) and np.array_equal(back.texture.uv_faces, tex.uv_faces)
    assert np.allclose(back.texture.uvs, tex.uvs)
    with pytest.raises(ValueError, match="uv_faces"):
        Texture(uvs, uv_faces + len(uvs), tex.image)
    with pytest.raises(ValueError, match="uint8"):
        Texture(uvs, uv_faces, tex.image.astype(np.float32))
    # an incomplete texture in a file is refused, naming the file
    z = dict(np.load(tmp_path / "t.npz"))
    del z["uv_faces"]
    np.savez(tmp_path / "broken.npz", **z)
    from recon.errors import InputError

    with pytest.raises(InputError, match="broken.npz.*incomplete"):
        load(tmp_path / "broken.npz")
    # GLB and OBJ load back textured, with the same colours at the same surface points
    export_glb(t, tmp_path / "t.glb")
    export_obj(t, tmp_path / "t.obj")
    for name in ("t.glb", "t.obj"):
        m = trimesh.load(tmp_path / name, force="mesh")
        assert m.visual.kind == "texture", name
        img = np.asarray(m.visual.material.baseColorTexture if name.endswith("glb") else m.visual.material.image)[..., :3]
        assert np.array_equal(img, tex.image), name
        # what a viewer shows at each vertex (trimesh samples the texture at the file's UVs) is
        # our texture's colour at that surface point
        shown = np.asarray(m.visual.to_color().vertex_colors)[:, :3]
        P = m.vertices * 1000.0 if name.endswith("glb") else m.vertices
        if name.endswith("glb"):   # glTF: metres, x left, y up, z forward
            P = np.c_[-P[:, 0], P[:, 2], P[:, 1]]
        _, vi = __import__("scipy.spatial", fromlist=["cKDTree"]).cKDTree(template.vertices).query(P)
        corner = {v: u for v, u in zip(template.faces.ravel(), uv_faces.ravel())}
        ours = sample_texture(tex.image, tex.uvs[[corner[v] for v in vi]])
        assert np.median(_delta_e(shown, ours)) < 3.0, name
    # the GLB's vertices, less seam copies, are the template's (in metres, y up)
    m = trimesh.load(tmp_path / "t.glb", force="mesh")
    assert abs(np.ptp(m.vertices[:, 1]) * 1000 - np.ptp(template.vertices[:, 2])) < 1.0


def _plane(z: float, n: int = 20, size: float = 600.0):
    """A square of (n+1)^2 vertices facing +z at height ``z`` (mm)."""
    g = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(g, g)
    v = np.c_[X.ravel(), Y.ravel(), np.full(X.size, z)]
    i = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    f = np.r_[np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]]
    return v, f


def test_bake_rules_visibility_cos2_weights_gains_and_masks():
    """Two views of a floor tile: straight down (cos 1) and at 60 degrees (cos 0.5)."""
    from recon.bake import bake_points
    from recon.camera import look_at

    top, ftop = _plane(1000.0, size=4000.0)
    low, flow = _plane(0.0)                                    # hidden under the top tile from above
    V = np.r_[top, low]
    F = np.r_[ftop, flow + len(top)]
    a = look_at("a", (0, 0, 5000), (0, 0, 0), width=200, height=200, fov_deg=40, up=(0, 1, 0))
    b = look_at("b", (0, 4000 * np.sin(np.radians(60)), 1000 + 4000 * np.cos(np.radians(60))), (0, 0, 1000),
                width=200, height=200, fov_deg=40)
    red = np.zeros((200, 200, 3), np.uint8)
    red[..., 0] = 200
    blue = np.zeros((200, 200, 3), np.uint8)
    blue[..., 2] = 160
    rasters = [rasterize(c, V, F) for c in (a, b)]
    pts = np.array([[0.0, 0.0, 1000.0], [50.0, -40.0, 1000.0], [0.0, 0.0, 0.0]])
    nrm = np.array([[0.0, 0, 1]] * 3)
    col, seen = bake_points(pts, nrm, [a, b], [red, blue], None, rasters)
    assert seen.tolist() == [True, True, False]                 # the lower tile is hidden from both views
    cos_b = np.cos(np.radians(60))
    want = (1.0 * np.array([200, 0, 0]) + cos_b ** 2 * np.array([0, 0, 160])) / (1 + cos_b ** 2)
    assert np.allclose(col[0], want, atol=1.0) and np.allclose(col[1], want, atol=1.0)
    # gains divide each view's colours; a mask leaves a view out
    col_g, _ = bake_points(pts, nrm, [a, b], [red, blue], None, rasters, gains=np.array([[2.0, 1, 1], [1, 1, 2.0]]))
    assert np.allclose(col_g[0], want / np.array([2.0, 1, 2.0]), atol=1.0)
    no_b = [np.ones((200, 200), bool), np.zeros((200, 200), bool)]
    col_m, _ = bake_points(pts, nrm, [a, b], [red, blue], no_b, rasters)
    assert np.allclose(col_m[0], [200, 0, 0], atol=1.0)


def test_vertices_no_view_sees_take_the_nearest_seen_vertex_colour(template):
    from scipy.spatial import cKDTree

    from recon.bake import bake_colours

    colours, cams, images, masks = _painted(template)
    out, seen = bake_colours(template.vertices, template.faces, cams[:1], images[:1], masks[:1])
    assert 0.2 < seen.mean() < 0.7
    _, nn = cKDTree(template.vertices[seen]).query(template.vertices[~seen])
    assert np.array_equal(out[~seen], out[seen][nn])             # exactly the nearest seen vertex's
    assert np.median(_delta_e(out[seen], colours[seen])) < 2.0


def test_grazing_views_do_not_colour_the_surface():
    """A plate seen head-on by a red view and at 70 degrees by a blue one: with the build's rule
    (``BUILD.bake_min_cos`` 0.5, 60 degrees) only the head-on view colours it; with the old 0.15
    the grazing view's blue is mixed in."""
    from recon.bake import bake_points
    from recon.camera import look_at
    from recon.raster import rasterize
    from recon.settings import BUILD

    xs = np.linspace(-200, 200, 9)
    gx, gy = np.meshgrid(xs, xs)
    V = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    n = len(xs)
    faces = np.array([[i * n + j, i * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
                     + [[i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)])
    if np.cross(V[faces[0, 1]] - V[faces[0, 0]], V[faces[0, 2]] - V[faces[0, 0]])[2] < 0:
        faces = faces[:, ::-1]
    a = np.radians(70)
    cams = [look_at("front", (0, 0, 3000), (0, 0, 0), width=160, height=120, fov_deg=40, up=(0, 1, 0)),
            look_at("graze", (3000 * np.sin(a), 0, 3000 * np.cos(a)), (0, 0, 0), width=160, height=120, fov_deg=40,
                    up=(0, 1, 0))]
    images = [np.full((120, 160, 3), (200, 40, 40), np.uint8), np.full((120, 160, 3), (40, 40, 200), np.uint8)]
    rasters = [rasterize(c, V, faces) for c in cams]
    inner = (np.abs(V[:, 0]) < 150) & (np.abs(V[:, 1]) < 150)
    normals = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    col, seen = bake_points(V[inner], normals[inner], cams, images, None, rasters, min_cos=BUILD.bake_min_cos)
    assert seen.all() and np.abs(col - [200, 40, 40]).max() < 1.0
    col_old, _ = bake_points(V[inner], normals[inner], cams, images, None, rasters, min_cos=0.15)
    assert col_old[:, 2].min() > 50                       # about a tenth of the weight is the grazing blue
