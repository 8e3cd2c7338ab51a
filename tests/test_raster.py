import numpy as np
import pytest
import trimesh

from recon.camera import look_at, ring
from recon.raster import rasterize, rasterize_reference, vertex_visibility


@pytest.fixture(scope="module")
def scene(template):
    cam = ring(4, width=160, height=120)[1]
    V = template.posed_vertices(template.skeleton.rest_pose())[0]
    return cam, V


def test_numba_matches_numpy_reference(template, scene):
    cam, V = scene
    cols = template.colors / 255.0
    fast = rasterize(cam, V, template.faces, cols)
    ref = rasterize_reference(cam, V, template.faces, cols)
    assert fast.mask.sum() > 500
    assert np.array_equal(fast.mask, ref.mask)
    m = fast.mask
    assert np.abs(fast.depth[m] - ref.depth[m]).max() < 1e-2
    assert np.abs(fast.image[m] - ref.image[m]).max() < 1e-5


def test_square_covers_its_area_and_depth():
    cam = look_at("c", (0, -2000, 0), (0, 0, 0), width=200, height=200, fov_deg=60)
    sq = np.array([[-300, 0, -300], [300, 0, -300], [300, 0, 300], [-300, 0, 300]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    r = rasterize(cam, sq, faces, np.tile([1.0, 0.5, 0.25], (4, 1)))
    uv = cam.project(sq)
    area = np.ptp(uv[:, 0]) * np.ptp(uv[:, 1])
    assert abs(r.mask.sum() - area) / area < 0.03
    assert np.allclose(r.depth[r.mask], 2000, atol=1e-2)
    assert np.allclose(r.image[r.mask], [1.0, 0.5, 0.25], atol=1e-6)
    # batched: two cameras at once, one item each
    cam2 = look_at("d", (0, -4000, 0), (0, 0, 0), width=200, height=200, fov_deg=60)
    rb = rasterize([cam, cam2], np.stack([sq, sq]), faces)
    assert rb.mask[0].sum() > 3.5 * rb.mask[1].sum()


def test_visibility_of_a_sphere():
    s = trimesh.creation.icosphere(subdivisions=3, radius=500.0)
    cam = look_at("c", (0, -3000, 0), (0, 0, 0), width=320, height=240, fov_deg=50)
    vis = vertex_visibility(cam, s.vertices, s.faces)
    facing = (s.vertex_normals @ (cam.centre / np.linalg.norm(cam.centre))) > 0.3
    behind = (s.vertex_normals @ (cam.centre / np.linalg.norm(cam.centre))) < -0.3
    assert vis[facing].mean() > 0.98 and vis[behind].mean() < 0.02


def test_back_face_culling_changes_nothing_on_a_closed_mesh(template, scene):
    from recon.raster import rasterize_projected

    cam, V = scene
    uv, z = cam.project(V, return_depth=True)
    a = rasterize_projected(uv[None], z[None], template.faces, template.colors / 255.0, cam.height, cam.width)
    b = rasterize_projected(uv[None], z[None], template.faces, template.colors / 255.0, cam.height, cam.width,
                            cull_back_faces=True)
    assert a.mask.sum() > 500 and np.array_equal(a.face, b.face)
    bg = np.full((1, cam.height, cam.width, 3), 7, np.uint8)
    c = rasterize_projected(uv[None], z[None], template.faces, template.colors.astype(np.float32), cam.height,
                            cam.width, background=bg)
    assert c.image.dtype == np.uint8 and np.all(c.image[~c.mask] == 7)
    assert np.abs(c.image[c.mask].astype(float) - a.image[a.mask] * 255.0).max() <= 0.5 + 1e-3


def test_chosen_pixel_raster_matches_the_whole_image_raster(template, rng):
    """``rasterize_points`` gives, at the chosen pixels, exactly the whole-image raster's coverage,
    depth and colour, with the background where nothing covers them, for several views at once."""
    from recon.raster import rasterize_projected
    from recon.raster_points import rasterize_points

    cams = ring(3, width=160, height_px=120)
    poses = np.repeat(template.skeleton.rest_pose()[None], 2, 0)
    poses[1, 2] += 60.0                                        # second particle moved 60 mm
    V = template.posed_vertices(poses)                          # (2, V, 3)
    uv = np.stack([c.project(V, return_depth=True)[0] for c in cams], 1).reshape(6, -1, 2)
    z = np.stack([c.project(V, return_depth=True)[1] for c in cams], 1).reshape(6, -1)
    cols = template.colors.astype(np.float32)
    full = rasterize_projected(uv, z, template.faces, cols, 120, 160, cull_back_faces=True)
    pix = [np.sort(rng.choice(120 * 160, n, replace=False)) for n in (500, 4000, 120 * 160)]
    bg = [rng.uniform(0, 255, (len(p), 3)).astype(np.float32) for p in pix]
    view = np.tile(np.arange(3), 2)
    pts = rasterize_points(uv, z, template.faces, cols, pix, 120, 160, view=view, background=bg, cull_back_faces=True)
    assert pts.colour.shape == (6, 120 * 160, 3)
    for b in range(6):
        c, px = view[b], pix[view[b]]
        m = full.mask[b].ravel()[px]
        assert m.sum() > 0.01 * len(px)
        assert np.array_equal(pts.mask[b, :len(px)], m)
        ref = np.where(m[:, None], full.image[b].reshape(-1, 3)[px], bg[c])
        assert np.abs(pts.colour[b, :len(px)] - ref).max() < 1e-3
        assert np.array_equal(pts.depth[b, :len(px)][m], full.depth[b].ravel()[px][m])
        assert np.all(np.isinf(pts.depth[b, :len(px)][~m]))
    with pytest.raises(ValueError, match="one colour"):
        rasterize_points(uv, z, template.faces, cols, pix, 120, 160, view=view,
                         background=[np.zeros((len(p), 2)) for p in pix])
    with pytest.raises(ValueError, match="distinct"):
        rasterize_points(uv, z, template.faces, cols, [np.array([5, 5])] * 3, 120, 160, view=view)
    with pytest.raises(ValueError, match="outside"):
        rasterize_points(uv, z, template.faces, cols, [np.array([120 * 160])] * 3, 120, 160, view=view)


def test_textured_raster_matches_its_reference_and_the_chosen_pixel_kernel(template, rng):
    """A texture is sampled at the perspective-correct blend of each face's corner UVs, the
    same in the numba kernels (whole image and chosen pixels) and in the NumPy reference."""
    from recon.raster import rasterize_projected, rasterize_reference
    from recon.raster_points import rasterize_points
    from recon.texture import make_atlas

    uvs, uv_faces = make_atlas(template.vertices, template.faces, size=512)
    image = rng.uniform(0, 255, (512, 512, 3)).astype(np.float32)        # every texel different
    tex = (uvs[uv_faces], image)
    cam = look_at("c", (600, -2600, 1200), (0, 0, 900), width=80, height=60, fov_deg=50)
    V = template.vertices
    ref = rasterize_reference(cam, V, template.faces, texture=tex)
    fast = rasterize(cam, V, template.faces, texture=tex)
    assert np.array_equal(fast.face, ref.face) and fast.mask.sum() > 300
    assert np.abs(fast.image[fast.mask] - ref.image[ref.mask]).max() < 1e-2
    plain = rasterize(cam, V, template.faces, template.colors.astype(np.float32))
    assert np.abs(fast.image[fast.mask] - plain.image[plain.mask]).mean() > 20   # the texture, not the vertex colours
    uv, z = cam.project(V, return_depth=True)
    pix = [np.sort(rng.choice(80 * 60, 900, replace=False))]
    pts = rasterize_points(uv[None], z[None], template.faces, template.colors, pix, 60, 80, texture=tex)
    full = rasterize_projected(uv[None], z[None], template.faces, template.colors, 60, 80, texture=tex)
    m = full.mask[0].ravel()[pix[0]]
    assert np.array_equal(pts.mask[0], m)
    assert np.abs(pts.colour[0][m] - full.image[0].reshape(-1, 3)[pix[0]][m]).max() < 1e-3
    with pytest.raises(ValueError, match="corner UVs"):
        rasterize(cam, V, template.faces, texture=(uvs[uv_faces][:10], image))


def test_covered_pixel_lists_equal_the_whole_image_raster(template, rng):
    """``rasterize_covered`` lists exactly the pixels the whole-image raster covers, in order, with
    its colours (textured, back faces culled), for poses inside, partly outside and wholly
    outside the image; ``items`` packs some items' lists end to end."""
    from recon.raster import rasterize_projected
    from recon.raster_points import rasterize_covered
    from recon.texture import make_atlas

    uvs, uv_faces = make_atlas(template.vertices, template.faces, size=256)
    tex = (uvs[uv_faces], rng.uniform(0, 255, (256, 256, 3)).astype(np.float32))
    cams = ring(3, width=160, height_px=120)
    poses = np.repeat(template.skeleton.rest_pose()[None], 3, 0)
    poses[1, 0] += 700.0                                       # half out of the images
    poses[2, 2] -= 50000.0                                     # 50 m below the floor: in no image
    V = template.posed_vertices(poses)
    uv = np.stack([c.project(V, return_depth=True)[0] for c in cams], 1).reshape(9, -1, 2)
    z = np.stack([c.project(V, return_depth=True)[1] for c in cams], 1).reshape(9, -1)
    cols = template.colors.astype(np.float32)
    for texture in (None, tex):
        full = rasterize_projected(uv, z, template.faces, cols, 120, 160, cull_back_faces=True, texture=texture)
        cov = rasterize_covered(uv, z, template.faces, cols, 120, 160, cull_back_faces=True, texture=texture)
        for b in range(9):
            px, col = cov.of(b)
            assert np.array_equal(px, np.flatnonzero(full.mask[b])), b
            assert np.array_equal(col, full.image[b].reshape(-1, 3)[px]), b
        assert cov.count[:3].min() > 300 and 0 < cov.count[3:6].max() and cov.count[6:].sum() == 0
        some = cov.items([4, 1])
        assert np.array_equal(some.of(0)[0], cov.of(4)[0]) and np.array_equal(some.of(1)[1], cov.of(1)[1])
        assert some.start[1] == cov.count[4] and len(some.pixel) == cov.count[[4, 1]].sum()


def test_prepared_targets_and_reused_buffers_give_the_same_raster(template, rng):
    """Chosen pixels prepared once (``point_targets``) and output buffers reused across batches
    give what the one-off call gives; a buffer too small is refused."""
    from recon.raster_points import PointRaster, point_targets, rasterize_points

    cams = ring(2, width=120, height_px=90)
    poses = np.repeat(template.skeleton.rest_pose()[None], 3, 0)
    poses[1, 2] += 40.0
    poses[2, 0] -= 70.0
    V = template.posed_vertices(poses)
    uv = np.stack([c.project(V, return_depth=True)[0] for c in cams], 1).reshape(6, -1, 2)
    z = np.stack([c.project(V, return_depth=True)[1] for c in cams], 1).reshape(6, -1)
    cols = template.colors.astype(np.float32)
    pix = [np.sort(rng.choice(90 * 120, n, replace=False)) for n in (700, 2500)]
    bg = [rng.uniform(0, 255, (len(p), 3)).astype(np.float32) for p in pix]
    view = np.tile(np.arange(2), 3)
    once = rasterize_points(uv, z, template.faces, cols, pix, 90, 120, view=view, background=bg, cull_back_faces=True)
    t = point_targets(pix, 90, 120, background=bg)
    buf = PointRaster(np.full((4, 2500, 3), -7, np.float32), np.ones((4, 2500), bool), np.zeros((4, 2500), np.float32))
    for s in (0, 4):                                   # two batches through one buffer
        part = rasterize_points(uv[s:s + 4], z[s:s + 4], template.faces, cols, t, view=view[s:s + 4],
                                cull_back_faces=True, out=buf)
        for b in range(len(part.mask)):
            k = len(pix[view[s + b]])
            assert np.array_equal(part.mask[b, :k], once.mask[s + b, :k])
            assert np.array_equal(part.colour[b, :k], once.colour[s + b, :k])
            assert np.array_equal(part.depth[b, :k], once.depth[s + b, :k])
    assert once.mask[:, :700].sum() > 40                    # the bodies are drawn
    with pytest.raises(ValueError, match="at least"):
        rasterize_points(uv, z, template.faces, cols, t, view=view, out=buf)
    with pytest.raises(ValueError, match="point_targets"):
        rasterize_points(uv, z, template.faces, cols, t, view=view, background=bg)


def test_both_kernels_skip_a_triangle_with_a_non_finite_or_far_vertex():
    """A NaN, infinite or absurdly far vertex: the whole-image and chosen-pixel kernels agree
    (the triangle is skipped, or drawn clipped to the image without integer overflow)."""
    from recon.raster import rasterize_projected
    from recon.raster_points import PointRaster, rasterize_covered, rasterize_points

    faces = np.array([[0, 1, 2]])
    pix = [np.arange(20 * 20)]
    for bad in (np.nan, np.inf, -np.inf, 1e19, -1e200):
        uv = np.array([[[2.0, 2.0], [17.0, 3.0], [bad, 15.0]]])
        z = np.full((1, 3), 1000.0)
        full = rasterize_projected(uv, z, faces, None, 20, 20)
        pts = rasterize_points(uv, z, faces, np.zeros((3, 3), np.float32), pix, 20, 20)
        assert np.array_equal(full.mask[0].ravel(), pts.mask[0]), bad
        cov = rasterize_covered(uv, z, faces, np.zeros((3, 3), np.float32), 20, 20)
        assert np.array_equal(np.flatnonzero(full.mask[0]), cov.of(0)[0]), bad
        if not np.isfinite(bad):
            assert not full.mask.any()
    with pytest.raises(ValueError, match="at least"):
        rasterize_points(uv, z, faces, np.zeros((3, 3), np.float32), pix, 20, 20,
                         out=PointRaster(np.zeros((1, 400, 3), np.float32), np.zeros((0, 400), bool),
                                         np.zeros((1, 400), np.float32)))
    # a vertex on the camera's plane (z ~ 0, a huge position): its triangle is skipped by both, and
    # it does not stretch the covered list's box over the whole image
    uv4 = np.array([[[2.0, 2.0], [17.0, 3.0], [1e12, 15.0], [5.0, 16.0]]])
    z4 = np.array([[1000.0, 1000.0, 1e-7, 1000.0]])
    cov = rasterize_covered(uv4, z4, np.array([[0, 1, 2], [0, 1, 3]]), np.zeros((4, 3), np.float32), 20, 20)
    full = rasterize_projected(uv4, z4, np.array([[0, 1, 2], [0, 1, 3]]), None, 20, 20)
    assert np.array_equal(np.flatnonzero(full.mask[0]), cov.of(0)[0]) and len(cov.pixel) <= 16 * 15


def test_the_coverage_kernel_equals_the_whole_image_raster_s_mask(template, rng):
    """``rasterize_mask`` covers exactly the pixels where ``rasterize`` draws a face, for poses
    inside, partly outside, wholly outside the image and partly behind the camera, and the
    silhouette IoUs built on it are those of the whole-image raster's mask."""
    from recon.quality import silhouette_ious_many
    from recon.raster_mask import rasterize_mask
    from recon.silhouette import iou

    cams = ring(3, width=160, height=120)
    poses = np.repeat(template.skeleton.rest_pose()[None], 5, 0)
    poses[1, 0] += 700.0                                        # half out of the images
    poses[2, 2] -= 50000.0                                      # in no image
    poses[3, 6:] += rng.normal(0, 0.4, 19)                      # limbs anywhere
    poses[4, 1] -= 2900.0                                       # at the first camera: partly behind it
    V = template.posed_vertices(poses)
    for c in cams:
        full = rasterize(c, V, template.faces).mask
        assert np.array_equal(rasterize_mask(c, V, template.faces), full)
    assert rasterize_mask(cams[0], V[:1], template.faces).sum() > 300
    masks = [rasterize(c, V[3], template.faces).mask[0] for c in cams]           # the limbs-anywhere pose's own
    got = silhouette_ious_many(V, template.faces, cams, masks, images_per_call=4)
    want = np.array([[iou(rasterize(c, V[p], template.faces).mask[0], m) for c, m in zip(cams, masks)] for p in range(5)])
    assert np.array_equal(got, want) and np.all(got[3] == 1.0) and np.all(got[2] == 0.0)
