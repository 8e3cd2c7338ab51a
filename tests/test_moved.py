"""Poses that move a few faces of a base pose: only those faces drawn (``recon.raster_moved``), only
the changed pixels swapped into the MI (``track.mi_covered.mutual_information_moved``), and the
full-image energies built on them (``track.moved``), each against drawing and scoring everything."""
import numpy as np
import pytest

from recon.camera import project_all, ring
from recon.raster_fragments import base_fragments
from recon.raster_moved import covered_lists, rasterize_moved
from recon.raster_points import rasterize_covered
from recon.skeleton import DOF_INDEX, SEGMENT_INDEX


def _moving(template, *segments):
    """(vertex mask, face mask) of what the segments carry."""
    verts = (template.weights[:, [SEGMENT_INDEX[s] for s in segments]] > 0).any(1)
    return verts, verts[template.faces].any(1)


@pytest.mark.parametrize("textured,cull", [(True, True), (False, True), (True, False)])
def test_drawing_only_the_moved_faces_gives_the_whole_raster_bit_for_bit(template, rng, textured, cull):
    """A forearm bent, an arm swung across the chest (over the torso in some views, behind it in
    others), a leg kicked partly out of the image, and the base pose itself: the changes applied
    to the base's covered lists are exactly ``rasterize_covered``'s lists of all faces."""
    from recon.texture import make_atlas

    cams = ring(3, width=160, height_px=120)
    uvs, uv_faces = make_atlas(template.vertices, template.faces, size=256)
    texture = (uvs[uv_faces], rng.uniform(0, 255, (256, 256, 3)).astype(np.float32)) if textured else None
    cols = template.colors.astype(np.float32)
    base = template.skeleton.rest_pose()
    groups = {"arm": _moving(template, "l_upperarm", "l_forearm"), "forearm": _moving(template, "l_forearm"),
              "leg": _moving(template, "r_thigh", "r_shin")}
    cands, names = [], []
    for name, dof, value in (("forearm", "l_elbow", 1.2), ("arm", "l_shoulder_rz", 1.4), ("arm", "l_shoulder_ry", -1.0),
                             ("leg", "r_hip_rx", -1.3), ("forearm", "l_elbow", 0.0)):
        p = base.copy()
        p[DOF_INDEX[dof]] = value
        cands.append(p)
        names.append(name)
    keys = list(groups)
    vb = template.posed_vertices(base[None])[0]
    V = template.posed_vertices(np.array(cands))
    for i, name in enumerate(names):                  # the fixed vertices are the base's own numbers
        V[i, ~groups[name][0]] = vb[~groups[name][0]]
    uvb, zb = project_all(cams, vb[None])
    uv, z = project_all(cams, V)
    n, C = len(cands), len(cams)
    frags = base_fragments(uvb[0], zb[0], template.faces, cols, 120, 160, cull_back_faces=cull, texture=texture)
    uv = np.ascontiguousarray(uv.transpose(1, 0, 2, 3)).reshape(C * n, -1, 2)      # view-major items
    z = np.ascontiguousarray(z.transpose(1, 0, 2)).reshape(C * n, -1)
    view, group = np.repeat(np.arange(C), n), np.tile([keys.index(k) for k in names], C)
    ch = rasterize_moved(frags, uv, z, template.faces, cols, np.stack([groups[k][1] for k in keys]), 120, 160,
                         view=view, group=group, cull_back_faces=cull, texture=texture)
    got = covered_lists(frags, ch, view)
    ref = rasterize_covered(uv, z, template.faces, cols, 120, 160, cull_back_faces=cull, texture=texture)
    base_ref = rasterize_covered(uvb[0], zb[0], template.faces, cols, 120, 160, cull_back_faces=cull, texture=texture)
    for c in range(C):
        assert np.array_equal(frags.covered.of(c)[0], base_ref.of(c)[0])
        assert np.array_equal(frags.covered.of(c)[1], base_ref.of(c)[1])
    for b in range(C * n):
        (pa, ca), (pb, cb) = ref.of(b), got.of(b)
        assert np.array_equal(pa, pb) and np.array_equal(ca, cb), (b, names[b % n])
    lost = [np.setdiff1d(base_ref.of(view[b])[0], ref.of(b)[0]).size for b in range(C * n)]
    assert min(lost[:n - 1]) >= 0 and max(lost) > 100                 # the limbs leave pixels and take others
    assert np.all(ch.count[np.arange(C) * n + n - 1] == 0)            # the base pose itself changes nothing
    assert np.all(ch.count[[b for b in range(C * n) if b % n != n - 1]] > 20)
    bad_uv, bad_z = uvb[0].copy(), zb[0].copy()       # a vertex at infinity in front of the camera: NaN weights
    bad_uv[0, 5] = np.inf
    bad = base_fragments(bad_uv, bad_z, template.faces, cols, 120, 160, cull_back_faces=cull, texture=texture)
    bad_ref = rasterize_covered(bad_uv, bad_z, template.faces, cols, 120, 160, cull_back_faces=cull, texture=texture)
    assert np.array_equal(bad.covered.of(0)[0], bad_ref.of(0)[0]) and np.array_equal(bad.covered.of(0)[1], bad_ref.of(0)[1])
    with pytest.raises(ValueError, match="moving"):
        rasterize_moved(frags, uv, z, template.faces, cols, np.ones(10, bool), 120, 160, view=view)
    with pytest.raises(ValueError, match="view"):
        rasterize_moved(frags, uv, z, template.faces, cols, groups["arm"][1], 120, 160, view=view + C)


def test_swapping_the_changed_pixels_into_the_base_histogram_gives_the_whole_view_mi(rng):
    """``mutual_information_moved`` of candidates given as changes to a base equals
    ``mutual_information_covered`` of their covered lists, on skewed colours, also with a
    padded view whose padding must be left out."""
    from track.mi import make_grid
    from track.mi_covered import full_image, moved_base, mutual_information_covered, mutual_information_moved

    K = 3000
    obs = np.c_[rng.gamma(2.0, 15.0, K), rng.normal(5, 20, K), rng.normal(-10, 8, K)].astype(np.float32)
    bg = np.c_[rng.uniform(20, 80, K), rng.normal(0, 5, K), rng.normal(0, 5, K)].astype(np.float32)
    sigma = np.array([6.0, 3.0, 3.0])
    go = make_grid(obs.min(0), obs.max(0), sigma)
    gs = make_grid(bg.min(0) - 30, bg.max(0) + 30, sigma)
    base_px = np.sort(rng.choice(K, 900, replace=False))
    base_lab = (bg[base_px] + rng.normal(0, 25, (900, 3))).astype(np.float32)
    cands = []
    for _ in range(6):                                # each: some base pixels lost, some recoloured, some new
        keep = base_px[rng.uniform(size=900) > 0.2]
        new = rng.choice(np.setdiff1d(np.arange(K), base_px), 150, replace=False)
        px = np.sort(np.r_[keep, new])
        lab = np.where(np.isin(px, base_px)[:, None], 0, 1).astype(np.float32) * rng.normal(0, 30, (len(px), 3))
        lab[np.isin(px, base_px)] = base_lab[np.searchsorted(base_px, px[np.isin(px, base_px)])]
        recol = rng.uniform(size=len(px)) < 0.1
        lab[recol] += rng.normal(0, 10, (recol.sum(), 3))
        cands.append((px, lab.astype(np.float32)))
    for valid in (None, np.arange(K) % 7 != 0):
        full = full_image(obs, bg, grid_obs=go, grid_syn=gs, valid=valid)
        count, start, pixel, hit, lab_c, cov = [], [], [], [], [], []
        for px, lab in cands:
            allp = np.union1d(px, base_px)
            before = dict(zip(base_px.tolist(), map(tuple, base_lab)))
            after = dict(zip(px.tolist(), map(tuple, lab)))
            changed = [p for p in allp if before.get(p) != after.get(p)]
            start.append(len(pixel))
            count.append(len(changed))
            pixel += changed
            hit += [p in after for p in changed]
            lab_c += [after.get(p, (0.0, 0.0, 0.0)) for p in changed]
            own = px if valid is None else px[valid[px]]
            cov.append((own, lab[np.isin(px, own)]))
        base = moved_base(full, base_px if valid is None else base_px[valid[base_px]],
                          base_lab if valid is None else base_lab[valid[base_px]], grid_syn=gs)
        got = mutual_information_moved(base, np.array(count), np.array(start), np.array(pixel), np.array(hit),
                                       np.array(lab_c, np.float32), sigma_lab=sigma, grid_obs=go, grid_syn=gs)
        c_count = np.array([len(p) for p, _ in cov])
        c_start = np.r_[0, np.cumsum(c_count)][:-1]
        ref = mutual_information_covered(full, c_count, c_start, np.concatenate([p for p, _ in cov]),
                                         np.concatenate([lab for _, lab in cov]), sigma_lab=sigma, grid_obs=go,
                                         grid_syn=gs)
        assert np.allclose(got, ref, rtol=1e-11, atol=0) and ref.std(0).min() > 1e-4
    with pytest.raises(ValueError, match="index"):
        mutual_information_moved(moved_base(full, base_px, base_lab, grid_syn=gs), np.array([1]), np.array([0]),
                                 np.array([K]), np.array([True]), np.zeros((1, 3), np.float32), sigma_lab=sigma, grid_obs=go,
                                 grid_syn=gs)
    with pytest.raises(ValueError, match="index"):
        moved_base(full, np.array([K]), np.zeros((1, 3), np.float32), grid_syn=gs)


def test_moved_segments_follow_the_skeleton():
    from track.moved import moved_segments

    def moved(*dofs):
        m = np.zeros(25, bool)
        m[[DOF_INDEX[d] for d in dofs]] = True
        s = moved_segments(m)
        return None if s is None else {k for k, v in SEGMENT_INDEX.items() if v in s}

    assert moved("l_elbow") == {"l_forearm"}
    assert moved("l_shoulder_rx") == {"l_upperarm", "l_forearm"}
    assert moved("neck_ry", "r_knee") == {"head", "r_shin"}
    assert moved("r_hip_rz") == {"r_thigh", "r_shin"}
    assert moved("root_ry") is None and moved("root_tx", "l_elbow") is None
    assert moved() == set()


@pytest.mark.parametrize("name,space", [("mi", "rgb"), ("mi+silhouette:0.5", "rgb"), ("mi", "lab")])
def test_full_image_energies_of_a_search_step_from_the_moved_faces_equal_drawing_everything(synth_seq, built, name,
                                                                                            space, monkeypatch):
    """A compass search's batch (every DOF one step up and down) and a limb's grid: the energies
    with the moved path equal those with every face drawn (to rounding), and the moved path did
    draw every candidate that keeps the root (the others went whole)."""
    import track.moved as moved
    from track.energy import ParticleEnergy
    from track.likelihood import make_likelihood
    from track.motion import fit_poses
    from track.sequence import open_sequence
    from track.temporal import reflect

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = fit_poses(template.skeleton, seq.gt_joints[:1])[0][0]
    bgs = np.stack([seq.background(i) for i in range(4)])
    E = ParticleEnergy(template, seq.cameras, bgs, make_likelihood(name), chunk=7, colour_space=space)
    level = E.level(seq.frame(0))
    step = np.r_[np.full(3, 15.0), np.full(22, 0.12)]
    search = reflect(np.concatenate([pose + np.diag(step), pose - np.diag(step)]))
    grid = np.repeat(pose[None], 9, 0)
    grid[:, DOF_INDEX["r_shoulder_rz"]] = np.linspace(-1.2, 1.2, 9)
    grid[:, DOF_INDEX["r_elbow"]] = np.linspace(0.0, 1.5, 9)
    drawn = []
    real = moved.rasterize_moved
    monkeypatch.setattr(moved, "rasterize_moved", lambda *a, **k: drawn.append(len(a[1])) or real(*a, **k))
    limbs = np.repeat(pose[None], 5, 0)                # every whole limb at once: most faces move, drawn whole
    for k, dof in enumerate(("l_shoulder_rz", "r_shoulder_rz", "l_hip_rx", "r_hip_rx")):
        limbs[:, DOF_INDEX[dof]] += 0.05 * (k + 1) * np.arange(5)
    for poses, n_moved in ((search, 38), (reflect(grid), 9), (reflect(limbs), 0)):
        E.moved = False
        ref = E.full(poses, level)
        E.moved = True
        drawn.clear()
        got = E.full(poses, level)
        assert sum(drawn) == 4 * n_moved
        assert np.allclose(got.per_view, ref.per_view, rtol=1e-12, atol=0) and ref.energies.std() > 1e-4
    # the refinement's form: the same batch on the pixels near the body only (errors off)
    from track.sampling import block_grid, body_region

    uv = E.project(pose)[0]
    region = [body_region(block_grid(E.shape[1], E.shape[2], 16), uv[c], 8.0) for c in range(4)]
    E.moved = False
    ref = E(search, level, region, errors=False)
    E.moved = True
    drawn.clear()
    got = E(search, level, region, errors=False)
    if name == "mi":
        assert sum(drawn) == 4 * 38
        assert np.allclose(got.per_view, ref.per_view, rtol=1e-12, atol=0) and ref.energies.std() > 1e-4
    else:                                              # no changes form for the sum: every face drawn
        assert sum(drawn) == 0 and np.array_equal(got.per_view, ref.per_view)
    assert 1000 < min(map(len, region)) < 0.5 * E.shape[1] * E.shape[2]
    if name == "mi":                                   # a view with no pixel near the body scores 0, as the reference
        region[0] = region[0][:0]
        got, ref = E(search, level, region, errors=False), E._sampled(search, level, region, False)
        assert not got.per_view[:, 0].any() and np.allclose(got.per_view, ref.per_view, rtol=1e-12, atol=0)
        with pytest.raises(ValueError, match="distinct"):  # not a set: the reference's own refusal
            E(search, level, [np.r_[region[1], region[1][:3]]] * 4, errors=False)
