"""Stage two: renderer, likelihoods, the annealed particle filter, run/resume, eval."""
import json
import shutil

import numpy as np
import pytest

from recon.template import load
from recon.colour import rgb_to_lab as to_lab
from track.apf import APFConfig, Tracker, partition_masks, perturb_particles
from track.likelihood import MutualInformation, make_likelihood
from track.mi import make_grid, mi_parzen_reference, mutual_information
from track.records import load_frames
from track.render import ParticleRenderer
from track.sequence import open_sequence


def _true_pose(seq, template):
    from track.motion import fit_poses

    p, _ = fit_poses(template.skeleton, seq.gt_joints[:1])
    return p[0]


def _lab3(v):
    return np.c_[np.clip(v + 50, 0, 100), v, v]


@pytest.mark.parametrize("kind", ["dependent", "independent", "skewed", "two-valued"])
def test_binned_parzen_mi_agrees_with_the_exact_parzen_estimate(rng, kind):
    n = 2500
    a = rng.normal(0, 12, n)
    if kind == "dependent":
        b = a * 0.7 + rng.normal(0, 6, n)
    elif kind == "independent":
        b = rng.normal(0, 12, n)
    elif kind == "skewed":   # most pixels one colour (background), a long tail (the body)
        a = rng.gamma(1.2, 9.0, n)
        b = np.where(rng.random(n) < 0.7, 4.0, 0.4 * a ** 1.2) + rng.normal(0, 1.0, n)
    else:                    # a silhouette-like pair: two colours, mostly aligned
        a = np.where(rng.random(n) < 0.8, -20.0, 30.0) + rng.normal(0, 2, n)
        b = np.where(rng.random(n) < 0.9, a, -a) + rng.normal(0, 2, n)
    A, B = _lab3(a), _lab3(b)
    sig = np.array([6.0, 3.0, 3.0])
    go = make_grid(A.min(0), A.max(0), sig)
    gs = make_grid(B.min(0), B.max(0), sig)
    ours = mutual_information(A, B[None], sigma_lab=sig, grid_obs=go, grid_syn=gs)[0]
    for ch, s in ((0, 6.0), (1, 3.0)):
        keep = slice(None) if ch else (a + 50 >= 0) & (a + 50 <= 100) & (b + 50 >= 0) & (b + 50 <= 100)
        if ch == 0 and not np.all(keep):
            continue
        ref = mi_parzen_reference(A[:, ch], B[:, ch], sigma_a=s)
        assert abs(ours[ch] - ref) < 0.08 * ref + 0.005, (kind, ch, ours[ch], ref)


def test_mi_rejects_mismatched_inputs(rng):
    g = make_grid(np.zeros(3), np.ones(3), np.ones(3))
    assert mutual_information(rng.normal(size=(10, 3)), np.zeros((0, 10, 3)), sigma_lab=[1, 1, 1],
                              grid_obs=g, grid_syn=g).shape == (0, 3)          # no particles: nothing to score
    with pytest.raises(ValueError):
        mutual_information(rng.normal(size=(10, 3)), rng.normal(size=(2, 9, 3)), sigma_lab=[1, 1, 1],
                           grid_obs=g, grid_syn=g)


def test_mi_told_where_the_surfaces_fall_equals_mi_that_compares_the_particles(rng):
    """``touched`` (where each particle's surface covers a pixel) spares the comparison of the
    particles' values; with the background elsewhere the MI is the same, bit for bit."""
    K, P = 3000, 7
    obs = rng.normal(50, 15, (K, 3))
    bg = rng.normal(40, 10, (K, 3))
    touched = np.zeros((P, K), bool)
    for p in range(P):                       # each particle covers a patch of its own
        touched[p, 200 * p:200 * p + 900] = True
    syn = np.where(touched[..., None], rng.normal(60, 20, (P, K, 3)), bg[None])
    g_o = make_grid(obs.min(0), obs.max(0), [6, 3, 3])
    g_s = make_grid(syn.min((0, 1)), syn.max((0, 1)), [6, 3, 3])
    kw = dict(sigma_lab=[6, 3, 3], grid_obs=g_o, grid_syn=g_s)
    compared = mutual_information(obs, syn, **kw)
    told = mutual_information(obs, syn, touched=touched, **kw)
    assert np.array_equal(told, compared) and compared.std(0).min() > 1e-4      # the particles differ
    wrong = mutual_information(obs, syn, touched=np.zeros((P, K), bool), **kw)  # a broken mask is not the same
    assert not np.allclose(wrong, compared)
    with pytest.raises(ValueError):
        mutual_information(obs, syn, touched=touched[:, :-1], **kw)

def test_mi_from_the_covered_pixels_equals_mi_over_the_whole_view(rng):
    """``mutual_information_covered`` (the background's histogram made once, each particle's
    covered pixels swapped in) gives the MI of every pixel of the view."""
    from track.mi_covered import full_image, mutual_information_covered

    K, P = 5000, 6
    obs = rng.normal(50, 15, (K, 3)).astype(np.float32)
    bg = rng.normal(40, 10, (K, 3)).astype(np.float32)
    lists = [np.sort(rng.choice(K, n, replace=False)) for n in (0, 10, 400, 1200, 2500, K)]
    syn = np.repeat(bg[None], P, 0)
    lab = [(0.8 * obs[px] + rng.normal(0, 3, (len(px), 3))).astype(np.float32) for px in lists]   # follows the view
    for p, px in enumerate(lists):
        syn[p, px] = lab[p]
    g_o = make_grid(obs.min(0), obs.max(0), [6, 3, 3])
    g_s = make_grid(syn.min((0, 1)), syn.max((0, 1)), [6, 3, 3])
    kw = dict(sigma_lab=[6, 3, 3], grid_obs=g_o, grid_syn=g_s)
    dense = mutual_information(obs, syn, **kw)
    count = np.array([len(px) for px in lists])
    start = np.r_[0, np.cumsum(count)[:-1]]
    full = full_image(obs, bg, grid_obs=g_o, grid_syn=g_s)
    covered = mutual_information_covered(full, count, start, np.concatenate(lists), np.concatenate(lab), **kw)
    assert np.allclose(covered, dense, rtol=1e-9, atol=1e-12) and dense.std(0).min() > 0.05
    with pytest.raises(ValueError, match="index"):
        mutual_information_covered(full, count, start, np.concatenate(lists) + 1, np.concatenate(lab), **kw)
    twice = np.concatenate(lists)
    twice[start[3] + 1] = twice[start[3]]                 # a pixel listed twice would be taken out twice
    with pytest.raises(ValueError, match="distinct"):
        mutual_information_covered(full, count, start, twice, np.concatenate(lab), **kw)


def test_each_channel_weight_matters(rng):
    """The energy depends on L, a and b through kL, ka, kb: a particle that matches in a and b but
    not in L is preferred when L's weight is small, and not when it is large."""
    from track.likelihood import observation

    obs = rng.uniform(30, 220, (1, 12, 12, 3)).astype(np.float32)
    bg = np.zeros_like(obs)
    lab = to_lab(obs[0].reshape(-1, 3))
    like_lo = MutualInformation(kL=0.01, ka=1, kb=1).with_template(lab).frame(observation(obs, bg))
    like_hi = MutualInformation(kL=10.0, ka=0.01, kb=0.01).with_template(lab).frame(observation(obs, bg))
    px = np.arange(144)
    same_ab = lab.copy()
    same_ab[:, 0] = rng.permutation(lab[:, 0])          # L scrambled, a and b kept
    same_l = lab.copy()
    same_l[:, 1:] = rng.permutation(lab[:, 1:])         # a and b scrambled, L kept
    syn = np.stack([same_ab, same_l])
    e_lo = like_lo.view_energy(0, syn, None, px)
    e_hi = like_hi.view_energy(0, syn, None, px)
    assert e_lo[0] < e_lo[1] and e_hi[0] > e_hi[1]


def test_mi_is_unchanged_by_gain_and_offset_where_rgb_difference_is_not(synth_seq, built):
    from track.likelihood import observation

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    cams = seq.cameras[:2]
    bgs = np.stack([seq.background(i) for i in range(2)]).astype(np.float32)
    r = ParticleRenderer(template, cams, bgs)
    syn = r.render(pose[None]).images[0]                                       # (2, H, W, 3)
    obs = np.stack([seq.image(i, 0) for i in range(2)]).astype(np.float32)
    changed = np.clip(obs * 0.8 + 20, 0, 255)                                  # a global gain and offset
    px = np.arange(0, obs.shape[1] * obs.shape[2], 3)
    like = MutualInformation()
    e = []
    for o in (obs, changed):
        f = like.frame(observation(o, bgs))
        e.append(f.view_energy(0, to_lab(syn[0].reshape(-1, 3)[px])[None], None, px)[0])
    rgb = [np.abs(o[0].reshape(-1, 3)[px] - syn[0].reshape(-1, 3)[px]).mean() for o in (obs, changed)]
    assert abs(e[1] - e[0]) / e[0] < 0.1          # MI energy: within 10 %
    assert rgb[1] > 1.5 * rgb[0]                   # plain RGB difference: much worse


@pytest.mark.parametrize("name", ["mi", "silhouette"])
def test_energy_is_lowest_at_the_true_pose(synth_seq, built, name):
    from recon.skeleton import DOF_INDEX

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    bgs = np.stack([seq.background(i) for i in range(4)])
    tr = Tracker(template, seq.cameras, bgs, make_likelihood(name), APFConfig(particles=8, layers=1, gradual=False))
    level = tr.energy.level(seq.frame(0))
    offsets = [0.0, 30.0, 80.0, 160.0]       # mm sideways
    P = np.repeat(pose[None], len(offsets), 0)
    P[:, DOF_INDEX["root_tx"]] += offsets
    E = tr.energy.full(P, level).energies
    assert np.all(np.diff(E) > 0), E          # rises as the pose moves off the truth
    Q = np.repeat(pose[None], 3, 0)
    Q[:, DOF_INDEX["r_elbow"]] = pose[DOF_INDEX["r_elbow"]] + np.array([0.0, 0.6, 1.2])
    Q[:, DOF_INDEX["r_shoulder_rz"]] += np.array([0.0, 0.5, 1.0])
    E2 = tr.energy.full(Q, level).energies
    assert E2[0] < E2[1] < E2[2], E2


def test_silhouette_energy_terms_apart():
    from track.likelihood import SilhouetteOverlap
    from track.likelihood import _SilhouetteFrame

    obs = np.zeros(100, bool)
    obs[:40] = True
    f = _SilhouetteFrame([obs])
    px = np.arange(100)
    half = np.zeros(100, bool)
    half[:20] = True                                   # inside, covers half: misses 50 %, no extra
    wide = np.zeros(100, bool)
    wide[:80] = True                                   # covers it all and as much again outside
    miss, extra = f.terms(0, np.stack([half, wide]), px)
    assert np.allclose(miss, [0.5, 0.0]) and np.allclose(extra, [0.0, 0.5])
    assert np.allclose(f.view_energy(0, None, np.stack([half, wide]), px), [0.25, 0.25])
    assert SilhouetteOverlap().with_template(None).threshold == 14.0


def test_mi_plus_silhouette_is_the_sum_of_its_parts(rng):
    """Per view, the combined energy is the MI energy plus the weight times the silhouette energy
    of the same pixels; the name gives the weight; bad names and weights are refused."""
    from recon.colour import rgb_to_lab
    from track.likelihood import MISilhouette, observation

    H, W = 12, 16
    bg = rng.uniform(40, 60, (1, H, W, 3)).astype(np.float32)
    img = bg.copy()
    img[0, 3:9, 4:12] = rng.uniform(150, 220, (6, 8, 3))         # a bright subject on a dark room
    obs = observation(img, bg)
    px = np.arange(H * W)
    mask = np.zeros((3, H * W), bool)
    mask[0] = (np.arange(H * W) // W >= 3) & (np.arange(H * W) // W < 9)   # three candidate silhouettes
    mask[1, : H * W // 2] = True
    syn = np.where(mask[..., None], 180.0, 50.0).astype(np.float32) + rng.normal(0, 2, (3, H * W, 3)).astype(np.float32)
    syn_lab = rgb_to_lab(syn.reshape(-1, 3)).reshape(3, -1, 3)
    parts = [make_likelihood(n).frame(obs).view_energy(0, syn_lab, mask, px) for n in ("mi", "silhouette")]
    for w in (0.5, 2.0):
        both = make_likelihood(f"mi+silhouette:{w}").frame(obs).view_energy(0, syn_lab, mask, px)
        assert np.allclose(both, parts[0] + w * parts[1]) and np.ptp(parts[1]) > 0.1
    assert make_likelihood("mi+silhouette").weight == 1.0 and isinstance(make_likelihood("mi+silhouette"), MISilhouette)
    for bad in ("mi+silhouette:x", "mi+silhouette:-1", "mi+edges"):
        with pytest.raises(ValueError):
            make_likelihood(bad)


@pytest.mark.parametrize("appearance", ["vertex", "texture"])
def test_numba_and_pyrender_backends_agree(synth_seq, built, appearance):
    from track.views import surface_texture

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    cams = [c.scaled(0.5) for c in seq.cameras[:2]]
    tex, _ = surface_texture(template, cams, appearance)
    bgs = np.zeros((2, cams[0].height, cams[0].width, 3), np.float32)
    a = ParticleRenderer(template, cams, bgs, backend="numba", texture=tex).render(pose[None])
    gl = ParticleRenderer(template, cams, bgs, backend="pyrender", texture=tex)
    b = gl.render(pose[None])
    gl.close()
    for c in range(2):
        ma, mb = a.masks[0, c], b.masks[0, c]
        assert (ma & mb).sum() / (ma | mb).sum() >= 0.98
        both = ma & mb
        assert np.abs(a.images[0, c][both] - b.images[0, c][both]).mean() < 12.0   # grey levels
        assert np.abs(a.images[0, c][both] - 128).mean() > 20                       # a picture, not grey


@pytest.mark.parametrize("name,appearance,space", [("mi", "texture", "lab"), ("mi", "vertex", "lab"),
                                                  ("silhouette", "texture", "lab"), ("mi", "texture", "rgb")])
@pytest.mark.parametrize("factor", [1.0, 1.5, 2.0])
def test_sampled_energy_path_equals_the_whole_image_reference(synth_seq, built, name, appearance, space, factor):
    """The fast path (only the sampled pixels rasterised) gives the reference's energies and
    per-pixel errors on the same pixels, at the working level and at coarser pyramid levels,
    with the texture or the vertex colours."""
    from track.energy import ParticleEnergy

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    bgs = np.stack([seq.background(i) for i in range(4)])
    rng = np.random.default_rng(3)
    poses = pose[None] + rng.normal(0, 0.05, (6, 25)) * (np.arange(25) >= 3)
    like = make_likelihood(name)
    fast = ParticleEnergy(template, seq.cameras, bgs, like, chunk=4, path="sampled", appearance=appearance,
                          colour_space=space)
    ref = ParticleEnergy(template, seq.cameras, bgs, like, chunk=4, path="images", appearance=appearance,
                         colour_space=space)
    assert (fast.views.texture is None) == (appearance == "vertex") and template.texture is not None
    C, H, W = fast.shape
    pixels = [np.sort(rng.choice(H * W, 5000, replace=False)) for _ in range(C)]
    frame = seq.frame(0)
    a = fast(poses, fast.level(frame, factor=factor), pixels)
    b = ref(poses, ref.level(frame, factor=factor), pixels)
    assert np.allclose(a.per_view, b.per_view, rtol=1e-4, atol=1e-6)
    assert a.energies.std() > 0                           # the poses differ, and so do their energies
    for ea, eb, px in zip(a.pixel_errors, b.pixel_errors, pixels):
        assert ea.shape == px.shape and np.allclose(ea, eb, atol=1e-3)
    with pytest.raises(ValueError, match="images path"):
        fast.level(frame, blur=1.0)


@pytest.mark.parametrize("name,space,appearance", [("mi", "rgb", "texture"), ("silhouette", "rgb", "texture"),
                                                  ("mi+silhouette:0.5", "lab", "vertex")])
def test_full_image_energy_from_the_covered_pixels_equals_the_reference(synth_seq, built, name, space, appearance):
    """``ParticleEnergy.full`` (each pose's covered pixels, the background elsewhere) gives the
    energies of every pixel of every view as the sampled path computes them on all pixels."""
    from track.energy import ParticleEnergy

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    bgs = np.stack([seq.background(i) for i in range(4)])
    poses = pose[None] + np.random.default_rng(5).normal(0, 0.05, (7, 25)) * (np.arange(25) >= 3)
    E = ParticleEnergy(template, seq.cameras, bgs, make_likelihood(name), chunk=3, colour_space=space,
                       appearance=appearance)
    level = E.level(seq.frame(0))
    fast = E.full(poses, level)
    ref = E(poses, level, E.all_pixels(), errors=False)
    assert np.allclose(fast.per_view, ref.per_view, rtol=1e-9) and ref.energies.std() > 1e-4
    coarse = E.level(seq.frame(0), factor=2.0)               # other levels: the reference itself
    assert np.array_equal(E.full(poses, coarse).energies, E(poses, coarse, E.all_pixels()).energies)


def test_the_tracker_paints_the_texture_at_a_mip_level_near_one_pixel(synth_seq, built):
    """The synthesised views show the texture (at the level whose texels are about a working
    pixel), and they match the observed frame at the true pose at least as well as the vertex
    colours do."""
    from recon.texture import chart_mask, texel_mm
    from track.energy import ParticleEnergy

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    bgs = np.stack([seq.background(i) for i in range(4)])
    like = make_likelihood("mi")
    tex = ParticleEnergy(template, seq.cameras, bgs, like, path="sampled", appearance="texture")
    vert = ParticleEnergy(template, seq.cameras, bgs, like, path="sampled", appearance="vertex")
    pixel = np.median([np.linalg.norm(c.centre) / c.K[0, 0] for c in tex.cameras])
    texel = texel_mm(template.vertices, template.faces, chart_mask(template.texture)) * 2 ** tex.views.mip
    assert 0.5 < texel / pixel < 2.0
    pose = _true_pose(seq, template)
    frame = seq.frame(0)
    pixels = tex.all_pixels()
    r_tex = tex.synthesise(pose[None], pixels)
    r_vert = vert.synthesise(pose[None], pixels)
    obs = tex.working_images(frame)
    err = {}
    for name, r in (("texture", r_tex), ("vertex", r_vert)):
        e = []
        for c, (lab, m) in enumerate(r):
            lab_s, lab_o = lab[0][m[0]], to_lab(obs[c].reshape(-1, 3)[pixels[c]][m[0]])
            e.append(np.linalg.norm(lab_s - lab_o, axis=1).mean())
        err[name] = float(np.mean(e))
    body = np.concatenate([m[0] for _, m in r_tex])
    diff = np.abs(np.concatenate([r[0] for r, _ in r_tex]) - np.concatenate([r[0] for r, _ in r_vert]))[body]
    assert diff.mean() > 2.0                                       # Delta E: the texture is what is drawn
    assert err["texture"] <= err["vertex"] + 0.2, err
    with pytest.raises(ValueError, match="needs a template with a texture"):
        ParticleEnergy(load(built[1]).__class__(template.vertices, template.faces, template.colors, template.weights,
                                                template.skeleton), seq.cameras, bgs, like, appearance="texture")


def test_a_level_map_covers_the_working_pixels_once_and_averages_over_areas():
    from track.levels import level_map

    m = level_map(10, 7, 2.0)
    assert (m.height, m.width) == (5, 4)
    assert sorted(m.order.tolist()) == list(range(70))                 # every working pixel once
    assert np.array_equal(m.of[[0, 1, 7, 8, 2, 69]], [0, 0, 0, 0, 1, 19])
    members, first = m.members(np.array([0, 19]))
    assert sorted(members[first[0]:first[1]].tolist()) == [0, 1, 7, 8]
    assert sorted(members[first[1]:first[2]].tolist()) == [62, 69]       # the last column is 1 px wide
    v = np.arange(70, dtype=float)[:, None]
    avg = m.average(v)
    assert avg.shape == (20, 1) and avg[0, 0] == 4.0 and avg[19, 0] == 65.5
    m15 = level_map(9, 9, 1.5)
    assert (m15.height, m15.width) == (6, 6) and set(np.diff(m15.starts)) <= {1, 2, 4}
    with pytest.raises(ValueError):
        level_map(10, 10, 0.5)


def test_pyramid_levels_follow_the_blur_schedule():
    from track.apf import level_factor

    cfg = APFConfig()
    factors = [cfg.level_of(cfg.schedule(m)[1]) for m in range(cfg.layers)]
    assert factors[0] == (2.0, 0.0) and factors[-1] == (1.0, 0.0)
    assert all(a[0] >= b[0] for a, b in zip(factors, factors[1:]))      # coarse to fine
    assert APFConfig(resolution="blur").level_of(2.0) == (1.0, 2.0)
    assert level_factor(0.9) == 1.5
    with pytest.raises(ValueError, match="resolution"):
        APFConfig(resolution="mip").check()


def test_tracking_follows_the_subject_and_resumes_identically(synth_seq, built, tmp_path):
    from track.cli import main as track_main

    root, _ = synth_seq
    _, tpath = built
    args = ["run", str(root), "--template", str(tpath), "--particles", "80", "--layers", "8", "--frames", "3",
            "--quiet"]
    assert track_main(args + ["-o", str(tmp_path / "a")]) == 0
    # a run stopped after frame 1 (the same run with its last frame's record deleted), then resumed
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    (tmp_path / "b" / "frames" / "000002.json").unlink()
    for name in ("poses.csv", "joints.csv", "motion.bvh"):
        (tmp_path / "b" / name).write_text("left by the stopped run\n")
    assert track_main(args + ["-o", str(tmp_path / "b")]) == 2            # not empty, no --resume
    assert track_main(args + ["-o", str(tmp_path / "b"), "--resume"]) == 0
    pa = json.loads((tmp_path / "a" / "frames" / "000002.json").read_text())["pose"]
    pb = json.loads((tmp_path / "b" / "frames" / "000002.json").read_text())["pose"]
    assert np.allclose(pa, pb)
    assert (tmp_path / "a" / "poses.csv").read_text() == (tmp_path / "b" / "poses.csv").read_text()
    for name in ("poses.csv", "poses.json", "joints.csv", "motion.bvh", "diagnostics.json"):
        assert (tmp_path / "a" / name).is_file()
    diag = json.loads((tmp_path / "a" / "diagnostics.json").read_text())
    assert len(diag) == 3 and len(diag[0]["layers"]) == 8
    assert all(abs(l["survival"] - 0.5) < 0.01 for l in diag[1]["layers"])
    # eval: errors, plot, overlays; the subject is followed, better than holding the start pose
    assert track_main(["eval", str(tmp_path / "a"), "--gt", str(root)]) == 0
    s = json.loads((tmp_path / "a" / "eval" / "summary.json").read_text())
    seq = open_sequence(root)
    template = load(tpath)
    start = template.skeleton.joint_centres(_true_pose(seq, template)[None])[0]
    held = np.linalg.norm(seq.gt_joints[:3] - start[None], axis=2).mean()
    # over three seeds: one 80 x 8 run can lose a wrist by chance. Measured (seventh session):
    # 21.3 (seed 0, the left wrist lost in frame 1), 8.6 and 9.7 mm against 21.6 for holding the start pose
    means = [s["mean_mm"]]
    for k in (1, 2):
        assert track_main(args + ["-o", str(tmp_path / f"seed{k}"), "--seed", str(k)]) == 0
        other = load_frames(tmp_path / f"seed{k}")
        assert len(other) == 3
        means.append(np.mean([r["diagnostics"]["mean_mm"]["estimate"] for r in other]))
    assert s["frames"] == 3 and np.median(means) < 0.8 * held and np.median(means) < 20.0, (means, held)
    recs = [json.loads((tmp_path / "a" / "frames" / f"{f:06d}.json").read_text()) for f in range(3)]
    assert recs[0]["diagnostics"]["mean_mm"]["estimate"] < 18.0            # frame 0 stays near the start
    # not a frozen tracker: the pelvis moves with the subject (the walk covers ~40 mm in 2 frames)
    moved = np.array(recs[2]["joints"][0]) - np.array(recs[0]["joints"][0])
    truth = seq.gt_joints[2, 0] - seq.gt_joints[0, 0]
    assert np.linalg.norm(moved - truth) < 0.5 * np.linalg.norm(truth), (moved, truth)
    assert all(set(r["diagnostics"]["energy"]) == {"estimate", "truth", "prediction"} for r in recs)
    assert (tmp_path / "a" / "eval" / "errors.png").is_file()
    assert len(list((tmp_path / "a" / "eval").glob("overlay_*.png"))) >= 2


def test_a_corrupt_frame_is_skipped_with_a_warning(synth_seq, built, tmp_path):
    from track.run import run

    root, _ = synth_seq
    template, tpath = built
    seq_dir = tmp_path / "seq"
    shutil.copytree(root, seq_dir)
    (seq_dir / "images" / "cam2" / "000001.jpg").write_bytes(b"\xff\xd8broken")
    seq = open_sequence(seq_dir)
    with pytest.warns(UserWarning, match=r"frame 1 skipped: .*000001\.jpg"):
        run(seq, template, tmp_path / "o", config=APFConfig(particles=20, layers=2), frames=range(3), progress=False,
            template_path=str(tpath))
    frames = json.loads((tmp_path / "o" / "poses.json").read_text())["frames"]
    assert [f["frame"] for f in frames] == [0, 1, 2] and "truncated" in frames[1]["skipped"]


def test_a_skipped_frame_is_counted_and_retried_by_resume(synth_seq, built, tmp_path):
    from recon.errors import InputError
    from track.run import initial_pose, run

    root, _ = synth_seq
    template, tpath = built
    seq_dir = tmp_path / "seq"
    shutil.copytree(root, seq_dir)
    good = (seq_dir / "images" / "cam2" / "000001.jpg").read_bytes()
    (seq_dir / "images" / "cam2" / "000001.jpg").write_bytes(b"\xff\xd8broken")
    kw = dict(config=APFConfig(particles=12, layers=2), frames=range(3), progress=False, template_path=str(tpath),
              diagnostics=False)
    with pytest.warns(UserWarning, match="frame 1 skipped"):
        s = run(open_sequence(seq_dir), template, tmp_path / "o", **kw)
    assert s["frames_skipped"] == 1 and s["frames_tracked"] == 2
    from track import posefile
    from track.cli import main as track_main

    fr, P = posefile.read_poses(tmp_path / "o" / "poses.csv")          # the skipped frame has no estimate
    assert list(fr) == [0, 1, 2] and np.isnan(P[1]).all() and np.isfinite(P[[0, 2]]).all()
    with pytest.raises(InputError, match="frame 1 has no estimate"):
        initial_pose(open_sequence(seq_dir), template, str(tmp_path / "o" / "poses.csv"), 1)

    (tmp_path / "o" / "frames" / "000002.json").rename(tmp_path / "frame2.json")      # as if the run had stopped
    assert track_main(["eval", str(tmp_path / "o"), "--gt", str(seq_dir), "--frames", "0"]) == 0
    summary = json.loads((tmp_path / "o" / "eval" / "summary.json").read_text())
    assert summary["frames"] == 1 and summary["skipped_frames"] == [1] and summary["missing_frames"] == [2]
    assert track_main(["eval", str(tmp_path / "o"), "--gt", str(seq_dir), "--frames", "0,x"]) == 2
    (tmp_path / "frame2.json").rename(tmp_path / "o" / "frames" / "000002.json")
    (seq_dir / "images" / "cam2" / "000001.jpg").write_bytes(good)          # the user mends the file
    s = run(open_sequence(seq_dir), template, tmp_path / "o", resume=True, **kw)
    assert s["frames_skipped"] == 0 and s["frames_tracked"] == 1              # only frame 1 was tracked again
    rec = json.loads((tmp_path / "o" / "frames" / "000001.json").read_text())
    assert "skipped" not in rec and len(rec["layers"]) == 2
    fr, P = posefile.read_poses(tmp_path / "o" / "poses.csv")
    assert list(fr) == [0, 1, 2] and np.allclose(P[1], rec["pose"])


def test_start_frame_begins_from_its_own_ground_truth(synth_seq, built):
    from track.run import initial_pose

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    J = template.skeleton.joint_centres
    p0, p2 = initial_pose(seq, template, None, 0), initial_pose(seq, template, None, 2)
    assert np.linalg.norm(J(p2[None])[0] - seq.gt_joints[2], axis=1).mean() < 15.0
    assert np.linalg.norm(J(p0[None])[0] - seq.gt_joints[2], axis=1).mean() > 20.0   # frame 0 is elsewhere


def test_run_refuses_bad_frame_ranges_and_a_changed_template_on_resume(synth_seq, built, tmp_path, capsys):
    from recon.template import Template, save
    from track.cli import main as track_main

    root, _ = synth_seq
    template, tpath = built
    tcopy = tmp_path / "t.npz"
    shutil.copy(tpath, tcopy)
    base = ["run", str(root), "--template", str(tcopy), "--particles", "8", "--layers", "1", "--quiet"]
    assert track_main(base + ["-o", str(tmp_path / "x"), "--start", "999"]) == 2
    assert "--start 999" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert track_main(base + ["-o", str(tmp_path / "x"), "--frames", "0"]) == 2
    assert not (tmp_path / "x").exists()
    assert track_main(base + ["-o", str(tmp_path / "x"), "--cameras", "cam1,cam9"]) == 2
    assert "unknown camera(s) ['cam9']" in capsys.readouterr().err and not (tmp_path / "x").exists()
    from track import posefile

    frames, poses = posefile.read_poses(root / "gt" / "poses.csv")
    posefile.write_poses(tmp_path / "init.csv", frames[:2], poses[:2])            # rows for frames 0 and 1 only
    assert track_main(base + ["-o", str(tmp_path / "x"), "--start", "2", "--init", str(tmp_path / "init.csv")]) == 2
    assert "init.csv: has no row for frame 2" in capsys.readouterr().err and not (tmp_path / "x").exists()

    assert track_main(base + ["-o", str(tmp_path / "r"), "--frames", "1"]) == 0
    t = template
    save(Template(t.vertices, t.faces, 255 - t.colors, t.weights, t.skeleton), tcopy)    # rebuilt at the same path
    assert track_main(base + ["-o", str(tmp_path / "r"), "--frames", "1", "--resume"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_group_means_kernel_equals_numpy():
    from track.levels import group_means

    rng = np.random.default_rng(1)
    first = np.r_[0, np.cumsum(rng.integers(1, 5, 40))]
    rgb = rng.uniform(0, 255, (3, first[-1], 3)).astype(np.float32)
    mask = rng.random((3, first[-1])) < 0.5
    col, m = group_means(rgb, mask, first)
    cnt = np.diff(first)
    ref = np.add.reduceat(rgb, first[:-1], axis=1) / cnt[None, :, None]
    cov = np.add.reduceat(mask.astype(float), first[:-1], axis=1) / cnt[None]
    assert np.allclose(col, ref, atol=1e-3) and np.array_equal(m, cov >= 0.5)
    wide, wmask = np.stack([rgb[::-1], rgb], 1), np.stack([mask[::-1], mask], 1)     # strided, as a batch's view
    col2, m2 = group_means(wide[:, 1], wmask[:, 1], first)
    assert not wide[:, 1].flags.c_contiguous and np.array_equal(col2, col) and np.array_equal(m2, m)
    with pytest.raises(ValueError):
        group_means(rgb, mask, np.r_[0, 0, first[1:]])


def test_touched_to_lab_kernels_equal_boolean_indexing():
    from recon.colour import rgb_to_lab
    from track.energy import touched_to_lab, touched_to_lab_reference

    rng = np.random.default_rng(4)
    n, K = 5, 700
    rgb = rng.uniform(0, 255, (n, K, 3)).astype(np.float32)
    untouched = rgb_to_lab(rng.uniform(0, 255, (K, 3)).astype(np.float32))
    runs = np.zeros((n, K), bool)                   # a body's footprint: runs of pixels, as in a view
    for p in range(n):
        a = rng.integers(0, K - 200)
        runs[p, a:a + rng.integers(1, 200)] = True
    for touched in (rng.random((n, K)) < 0.3, runs, np.zeros((n, K), bool), np.ones((n, K), bool)):
        got = touched_to_lab(rgb, touched, untouched)
        assert np.array_equal(got, touched_to_lab_reference(rgb, touched, untouched))
        assert np.array_equal(got[~touched], np.broadcast_to(untouched, (n, K, 3))[~touched])
        assert np.array_equal(got[touched], rgb_to_lab(rgb[touched]))
    wide = np.stack([rgb, rgb[::-1]], 1)                    # one view of several: strided, as the tracker passes it
    got = touched_to_lab(wide[:, 1], runs, untouched)
    assert not wide[:, 1].flags.c_contiguous and np.array_equal(got, touched_to_lab_reference(rgb[::-1], runs, untouched))
    assert touched_to_lab(rgb[:0], runs[:0], untouched).shape == (0, K, 3)
    with pytest.raises(ValueError):
        touched_to_lab(rgb, runs[:, :-1], untouched)


def test_lab_distance_sums_kernel_equals_numpy():
    from track.energy import lab_distance_sums

    rng = np.random.default_rng(2)
    lab = rng.normal(0, 30, (7, 500, 3)).astype(np.float32)
    obs = rng.normal(0, 30, (500, 3)).astype(np.float32)
    ref = np.linalg.norm(lab - obs[None], axis=2).sum(0)
    assert np.allclose(lab_distance_sums(lab, obs), ref, rtol=1e-5)
    with pytest.raises(ValueError):
        lab_distance_sums(lab, obs[:10])


def test_rgb_to_lab_is_per_pixel_whatever_the_shape():
    """One row of pixels for OpenCV (fast) gives each pixel's own Lab, as converting pixels one at
    a time does; an empty input gives an empty output."""
    rng = np.random.default_rng(4)
    rgb = rng.uniform(0, 255, (3, 50, 3))
    lab = to_lab(rgb)
    one = np.stack([to_lab(p) for p in rgb.reshape(-1, 3)]).reshape(lab.shape)
    assert lab.shape == (3, 50, 3) and np.allclose(lab, one, atol=1e-4)
    assert np.allclose(to_lab(np.array([255.0, 255.0, 255.0])), [100, 0, 0], atol=0.05)
    assert to_lab(np.zeros((0, 3))).shape == (0, 3)


def test_a_decimated_template_keeps_its_outline_and_texture(synth_seq, built):
    """``decimate`` halves the faces and gives the new mesh a texture sampled from the old one:
    drawn in a view, the same outline and the same colours (a texture transferred to the wrong
    places would change them by tens of Delta E)."""
    from recon.decimate import decimate
    from recon.raster import rasterize

    template, _ = built
    root, _ = synth_seq
    cam = open_sequence(root).cameras[0].scaled(0.5)
    small = decimate(template, len(template.faces) // 2)
    assert len(small.faces) <= 0.55 * len(template.faces) and small.texture is not None
    pose = _true_pose(open_sequence(root), template)
    draws = [rasterize(cam, t.posed_vertices(pose[None])[0], t.faces,
                       texture=(t.texture.uvs[t.texture.uv_faces], t.texture.image.astype(np.float32)))
             for t in (template, small)]
    a, b = draws
    both = a.mask[0] & b.mask[0]
    assert both.sum() / (a.mask[0] | b.mask[0]).sum() > 0.97
    de = np.linalg.norm(to_lab(a.image[0][both]) - to_lab(b.image[0][both]), axis=1)
    assert np.median(de) < 2.0 and de.mean() < 4.0, (np.median(de), de.mean())


def test_refinement_lowers_the_energy_of_the_estimate_and_moves_the_particles(synth_seq, built):
    from track.annealing import weighted_mean

    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    bgs = np.stack([seq.background(i) for i in range(4)])
    frame = seq.frame(1)
    out = {}
    for it in (0, 6):
        tr = Tracker(template, seq.cameras, bgs, make_likelihood("mi"),
                     APFConfig(particles=24, layers=2, refine_iterations=it, limb_hold=False, polish_iterations=0))
        out[it] = tr.track_frame(frame, pose, np.random.default_rng(5))
    plain, refined = out[0], out[6]
    assert plain.refine is None and refined.refine["evaluations"] == 1 + 6 * (2 * 25 + 2)
    assert refined.refine["energy"] < refined.refine["energy_start"] and refined.refine["accepted"] >= 1
    # the same annealing (same seed), then the local search moved the estimate and the set with it
    assert np.allclose(weighted_mean(plain.particles.particles, plain.particles.weights), plain.pose)
    shift = refined.pose - plain.pose
    assert np.abs(shift).max() > 0
    moved = refined.particles.particles - plain.particles.particles
    assert np.median(np.abs(moved - shift)) < 1e-9                  # (particles folded at a limit differ)
    level = tr.energy.level(frame)
    E = tr.energy.full(np.stack([plain.pose, refined.pose]), level).energies
    assert E[1] < E[0]                                  # lower on the full image too
    # the last polish works on the full-image energy itself, from where the annealing left off
    tr = Tracker(template, seq.cameras, bgs, make_likelihood("mi"),
                 APFConfig(particles=24, layers=2, refine_iterations=0, limb_hold=False, polish_iterations=3))
    polished = tr.track_frame(frame, pose, np.random.default_rng(5))
    rec = polished.refine["polish"]
    assert rec["evaluations"] == 1 + 3 * (2 * 25 + 2) and rec["accepted"] >= 1
    assert rec["energy_start"] == pytest.approx(E[0], abs=1e-12)       # it started at the plain estimate
    E2 = tr.energy.full(polished.pose[None], level).energies[0]
    assert E2 == pytest.approx(rec["energy"], abs=1e-12) and E2 < E[0] - 1e-4


def test_the_perturbation_resamples_by_weight_then_diffuses(synth_seq, built):
    """After a layer, the particles are drawn by their weights (all from the one that holds the
    weight, here) and then diffused with the survivors' spread (floored): not kept in place."""
    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    tr = Tracker(template, seq.cameras, np.stack([seq.background(i) for i in range(4)]), make_likelihood("mi"),
                 APFConfig(particles=50, layers=3))
    rng = np.random.default_rng(0)
    x = _true_pose(seq, template)[None] + rng.normal(0, 0.2, (50, 25)) * (np.arange(25) >= 6)
    w = np.zeros(50)
    w[7] = 1.0
    out = perturb_particles(x, w, rng, tr.config, tr.config.sigma_vector(), partition_masks(tr.config.partitions), layer=1)
    assert out.shape == x.shape
    joints = np.arange(25) >= 6                                         # (the root's noise is in mm)
    assert np.abs(out - x[7])[:, joints].max() < 0.25 * np.abs(x - x[7])[:, joints].max()   # all from particle 7
    assert np.abs(out - x[7]).max() > 0                                 # and diffused


def test_eval_scores_known_poses_exactly(synth_seq, tmp_path):
    """``track eval`` on a run whose records hold the true poses of the true subject gives 0 mm,
    and with the root moved 100 mm along x exactly 100 mm, frame by frame."""
    from track.cli import main as track_main
    from track.evaluate import evaluate

    root, _ = synth_seq
    seq = open_sequence(root)
    truth = root / "gt" / "subject.npz"
    (tmp_path / "quick.json").write_text(json.dumps({"refine_iterations": 0, "polish_iterations": 0}))
    assert track_main(["run", str(root), "--template", str(truth), "-o", str(tmp_path / "run"), "--frames", "3",
                       "--particles", "10", "--layers", "1", "--config", str(tmp_path / "quick.json"), "--quiet"]) == 0
    for shift, want in ((0.0, 0.0), (100.0, 100.0)):
        for rec in sorted((tmp_path / "run" / "frames").glob("*.json")):
            r = json.loads(rec.read_text())
            pose = seq.gt_poses[r["frame"]].copy()
            pose[0] += shift
            r["pose"] = pose.tolist()
            rec.write_text(json.dumps(r))
        s = evaluate(tmp_path / "run", seq, dest=tmp_path / f"eval{shift:.0f}")
        per_frame = np.loadtxt(tmp_path / f"eval{shift:.0f}" / "errors_per_frame.csv", delimiter=",", skiprows=1)[:, 1]
        assert s["frames"] == 3 and np.allclose(per_frame, want, atol=0.01), (shift, per_frame)


def test_profile_lists_the_stages_of_a_run(synth_seq, built, tmp_path):
    from track.outputs import stage_profile
    from track.run import run

    root, _ = synth_seq
    template, tpath = built
    run(open_sequence(root), template, tmp_path / "o", config=APFConfig(particles=10, layers=2, refine_iterations=1),
        frames=range(2), progress=False, diagnostics=False)
    prof = stage_profile(tmp_path / "o")
    assert prof["frames"] == 2 and prof["seconds_per_frame"] > 0
    assert {"skinning", "projection", "rasterising", "likelihood", "sampling", "resampling", "refining",
            "output", "other"} <= set(prof["stages"])
    assert prof["stages"]["other"] >= -0.005     # nested stages are counted once (up to rounding)


def test_stage_clock_counts_nested_stages_once():
    import time

    from track.clock import StageClock

    clock = StageClock()
    with clock("outer"):
        time.sleep(0.02)
        with clock("inner"):
            time.sleep(0.03)
    s = clock.take()
    assert 0.025 <= s["inner"] < 0.06 and 0.015 <= s["outer"] < 0.04
    assert clock.take() == {}


def test_appended_outputs_equal_the_rewrite_from_the_records(built, tmp_path):
    from track import posefile
    from track.records import write_record
    from track.outputs import append_outputs, write_outputs

    template, _ = built
    rest = template.skeleton.rest_pose()
    for f in range(5):
        pose = rest + 0.01 * f
        rec = ({"frame": f, "skipped": "bad image", "pose": pose.tolist()} if f == 2 else
               {"frame": f, "pose": pose.tolist(), "layers": [], "seconds": 1.0})
        write_record(tmp_path, rec)
        append_outputs(tmp_path, template, rec)
    appended = {n: (tmp_path / n).read_text() for n in ("poses.csv", "joints.csv")}
    write_outputs(tmp_path, template, 30.0)
    assert appended == {n: (tmp_path / n).read_text() for n in appended}
    fr, J = posefile.read_joints(tmp_path / "joints.csv")
    assert list(fr) == list(range(5)) and np.isnan(J[2]).all() and np.isfinite(J[[0, 1, 3, 4]]).all()
