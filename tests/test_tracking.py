"""Stage two: renderer, likelihoods, the annealed particle filter, run/resume, eval."""
import json
import shutil

import numpy as np
import pytest

from recon.template import load
from track.apf import APFConfig, Tracker, solve_lambda, systematic_resample
from track.likelihood import (MutualInformation, make_likelihood, mi_parzen_reference,
                              mutual_information, to_lab)
from track.render import ParticleRenderer
from track.sequence import open_sequence


@pytest.fixture(scope="module")
def built(synth_seq, tmp_path_factory):
    """The template recon build makes from the synthetic sequence's T-pose capture."""
    from recon.build import build

    root, _ = synth_seq
    out = tmp_path_factory.mktemp("tmpl") / "subject.npz"
    build(root, out, quiet=True)
    return load(out), out


def _true_pose(seq, template):
    from track.motion import fit_poses

    p, _ = fit_poses(template.skeleton, seq.gt_joints[:1])
    return p[0]


def test_binned_parzen_mi_agrees_with_the_exact_parzen_estimate(rng):
    a = rng.normal(0, 20, 3000)
    for b, label in ((a * 0.7 + rng.normal(0, 8, 3000), "dependent"), (rng.normal(0, 20, 3000), "independent")):
        lab_a = np.c_[np.clip(a + 50, 0, 100), a, a]
        lab_b = np.c_[np.clip(b + 50, 0, 100), b, b]
        ours = mutual_information(lab_a, lab_b[None], bins=32, sigma_bins=1.0)[0, 1]
        bin_width = 220.0 / 32
        ref = mi_parzen_reference(a, b, sigma=bin_width)
        assert abs(ours - ref) < 0.1 * max(ref, 0.1), (label, ours, ref)
    assert mutual_information(lab_a, lab_a[None])[0, 1] > 5 * mutual_information(lab_a, lab_b[None])[0, 1]


def test_mi_is_unchanged_by_gain_and_offset_where_rgb_difference_is_not(synth_seq, built):
    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    cams = seq.cameras[:2]
    bgs = np.stack([seq.background(i) for i in range(2)])
    r = ParticleRenderer(template, cams, bgs)
    syn = r.render(pose[None]).images[0]                                       # (2, H, W, 3)
    obs = np.stack([seq.image(i, 0) for i in range(2)]).astype(np.float32)
    changed = np.clip(obs * 0.8 + 20, 0, 255)                                  # a global gain and offset
    px = np.arange(0, obs.shape[1] * obs.shape[2], 3)
    like = MutualInformation()
    e = []
    for o in (obs, changed):
        like.set_frame(o, bgs)
        e.append(like.view_energy(0, to_lab(syn[0].reshape(-1, 3)[px])[None], None, px)[0])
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
    obs = tr._observe(seq.frame(0), 0.0)
    lab = [to_lab(o).reshape(-1, 3) for o in obs]
    tr.likelihood.set_frame(obs, tr.backgrounds)
    offsets = [0.0, 30.0, 80.0, 160.0]       # mm sideways
    P = np.repeat(pose[None], len(offsets), 0)
    P[:, DOF_INDEX["root_tx"]] += offsets
    E, _ = tr.energies(P, obs, tr._all_pixels(), 0.0, lab)
    assert np.all(np.diff(E) > 0), E          # rises as the pose moves off the truth
    Q = np.repeat(pose[None], 3, 0)
    Q[:, DOF_INDEX["r_elbow"]] = pose[DOF_INDEX["r_elbow"]] + np.array([0.0, 0.6, 1.2])
    Q[:, DOF_INDEX["r_shoulder_rz"]] += np.array([0.0, 0.5, 1.0])
    E2, _ = tr.energies(Q, obs, tr._all_pixels(), 0.0, lab)
    assert E2[0] < E2[1] < E2[2], E2


def test_lambda_gives_the_survival_rate(rng):
    E = rng.gamma(2.0, 1.0, 200)
    for alpha in (0.3, 0.5, 0.8):
        lam = solve_lambda(E, alpha)
        w = np.exp(-lam * (E - E.min()))
        assert abs(w.sum() ** 2 / (len(w) * (w * w).sum()) - alpha) < 1e-6
    idx = systematic_resample(np.r_[np.zeros(50), np.ones(50)], rng)
    assert np.all(idx >= 50) and len(idx) == 100


def test_numba_and_pyrender_backends_agree(synth_seq, built):
    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = _true_pose(seq, template)
    cams = [c.scaled(0.5) for c in seq.cameras[:2]]
    bgs = np.zeros((2, cams[0].height, cams[0].width, 3), np.float32)
    a = ParticleRenderer(template, cams, bgs, backend="numba").render(pose[None])
    gl = ParticleRenderer(template, cams, bgs, backend="pyrender")
    b = gl.render(pose[None])
    gl.close()
    for c in range(2):
        ma, mb = a.masks[0, c], b.masks[0, c]
        assert (ma & mb).sum() / (ma | mb).sum() >= 0.98
        both = ma & mb
        assert np.abs(a.images[0, c][both] - b.images[0, c][both]).mean() < 12.0   # grey levels


def test_tracking_follows_the_subject_and_resumes_identically(synth_seq, built, tmp_path):
    from track.cli import main as track_main

    root, _ = synth_seq
    _, tpath = built
    args = ["run", str(root), "--template", str(tpath), "--particles", "40", "--layers", "4", "--frames", "3",
            "--quiet"]
    assert track_main(args + ["-o", str(tmp_path / "a")]) == 0
    # stop after frame 1 (delete the later frames), then resume
    assert track_main(args + ["-o", str(tmp_path / "b")]) == 0
    for f in ("000002.json",):
        (tmp_path / "b" / "frames" / f).unlink()
    assert track_main(args + ["-o", str(tmp_path / "b")]) == 2            # not empty, no --resume
    assert track_main(args + ["-o", str(tmp_path / "b"), "--resume"]) == 0
    pa = json.loads((tmp_path / "a" / "frames" / "000002.json").read_text())["pose"]
    pb = json.loads((tmp_path / "b" / "frames" / "000002.json").read_text())["pose"]
    assert np.allclose(pa, pb)
    assert (tmp_path / "a" / "poses.csv").read_text() == (tmp_path / "b" / "poses.csv").read_text()
    for name in ("poses.csv", "poses.json", "joints.csv", "motion.bvh", "diagnostics.json"):
        assert (tmp_path / "a" / name).is_file()
    diag = json.loads((tmp_path / "a" / "diagnostics.json").read_text())
    assert len(diag) == 3 and len(diag[0]["layers"]) == 4
    assert all(abs(l["survival"] - 0.5) < 0.01 for l in diag[1]["layers"])
    # eval: errors, plot, overlays; the subject is followed (short run, few particles)
    assert track_main(["eval", str(tmp_path / "a"), "--gt", str(root)]) == 0
    s = json.loads((tmp_path / "a" / "eval" / "summary.json").read_text())
    assert s["frames"] == 3 and s["mean_mm"] < 80.0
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
    assert [f["frame"] for f in frames] == [0, 1, 2] and "cannot be decoded" in frames[1]["skipped"]
