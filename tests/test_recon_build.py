"""Stage one on the synthetic benchmark: voxel colouring, registration, baking, mesh quality."""
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from recon.build import build, reconstruct_hull
from recon.capture import load_capture
from recon.cli import main as recon_main
from recon.errors import InputError
from recon.quality import compare
from recon.template import load
from recon.voxels import voxel_colouring

from conftest import ROOT, shared

BASELINE = ROOT / "tests" / "baselines" / "synth_seed7_4cams.json"


def _inside_truth(truth: trimesh.Trimesh):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)), o3d.core.Tensor(truth.faces.astype(np.uint32)))
    return lambda p: scene.compute_occupancy(o3d.core.Tensor(np.asarray(p, np.float32))).numpy() > 0


@pytest.fixture(scope="module")
def capture(synth_seq):
    root, _ = synth_seq
    return root, load_capture(root), trimesh.load(root / "gt" / "subject_tpose.ply", process=False)


def test_hull_contains_the_subject_and_photo_consistency_carves_more(capture):
    root, cap, truth = capture
    inside = _inside_truth(truth)
    sil = voxel_colouring(cap.cameras, cap.images, cap.masks, photo=False)
    pho = voxel_colouring(cap.cameras, cap.images, cap.masks, photo=True)
    # the silhouette hull keeps (nearly) all of the body: sample the true interior
    lo, hi = truth.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, (200_000, 3))
    pts = pts[inside(pts)]
    idx = np.rint((pts - sil.origin) / sil.voxel_mm).astype(int)
    ok = np.all((idx >= 0) & (idx < sil.occupied.shape), axis=1)
    assert ok.mean() > 0.99 and sil.occupied[tuple(idx[ok].T)].mean() > 0.97
    # photo-consistency removes volume that silhouettes alone keep, without eating the body
    false_sil = (~inside(sil.centres())).sum()
    false_pho = (~inside(pho.centres())).sum()
    true_sil = inside(sil.centres()).sum()
    true_pho = inside(pho.centres()).sum()
    assert false_pho < false_sil - 1000            # voxels of 1 cm^3: more than a litre
    assert true_pho > 0.98 * true_sil
    assert pho.stats["photo_carved_voxels"] > 1000


def test_build_meets_the_targets_and_writes_everything(capture, built, tmp_path):
    """The session's build of this capture (``built``: recon build with its defaults)."""
    root, cap, truth = capture
    t, out = built
    for suffix in (".npz", ".ply", ".glb", "_voxels.ply", "_hull.ply", "_contact.png", "_build.json"):
        assert Path(str(out.with_suffix("")) + suffix).is_file(), suffix
    report = json.loads(Path(str(out.with_suffix("")) + "_build.json").read_text())
    assert t.n_vertices == 4002 and len(report["registration"]) >= 3
    # the build runs articulated ICP and it lowers the distance to the hull (here the T-pose start is
    # already close: 35.018 -> 35.007 mm two-sided; its accuracy is tested in test_body_fit.py)
    steps = [(s["step"], s["two_sided_mean_mm"]) for s in report["registration"]]
    assert [n for n, _ in steps[:2]] == ["scale + rigid ICP", "articulated ICP"] and steps[1][1] < steps[0][1], steps
    # its reconstruction of the capture against the true mesh (pymeshlab Hausdorff)
    metrics_path = tmp_path / "m.json"
    assert recon_main(["check", str(out), "--reference", str(root / "gt" / "subject_tpose.ply"),
                       "--images", str(root), "-o", str(metrics_path)]) == 0
    m = json.loads(metrics_path.read_text())["metrics"]
    assert m["surface_mean_mm"] <= 15.0          # the target for 4 cameras
    assert m["watertight"] and m["silhouette_iou_min"] > 0.85
    assert m["colour_delta_e"] < 20.0 and m["colour_vertices"] == t.n_vertices     # every vertex, the fill too
    assert m["colour_seen_vertices"] < t.n_vertices and m["colour_delta_e_seen"] < 20.0
    # the mesh-quality regression test: no regression against the stored baseline
    assert compare(m, json.loads(BASELINE.read_text())) == []
    assert recon_main(["check", str(out), "--reference", str(root / "gt" / "subject_tpose.ply"),
                       "--images", str(root), "--baseline", str(BASELINE)]) == 0


def test_baseline_catches_a_worse_template(capture, built, tmp_path):
    root, _, _ = capture
    t, out = built                                  # passes the baseline (the test above)
    rng = np.random.default_rng(0)
    t = dataclasses.replace(t, vertices=t.vertices + rng.normal(0, 6.0, t.vertices.shape))   # rougher, less accurate
    from recon.template import save

    save(t, tmp_path / "worse.npz")
    assert recon_main(["check", str(tmp_path / "worse.npz"), "--reference", str(root / "gt" / "subject_tpose.ply"),
                       "--images", str(root), "--baseline", str(BASELINE)]) == 1
    # as smooth as before but 12 mm off: the surface distance alone must catch it
    shifted = load(out)
    shifted = dataclasses.replace(shifted, vertices=shifted.vertices + np.array([12.0, 0.0, 0.0]))
    save(shifted, tmp_path / "shifted.npz")
    m = tmp_path / "shifted.json"
    assert recon_main(["check", str(tmp_path / "shifted.npz"), "--reference", str(root / "gt" / "subject_tpose.ply"),
                       "-o", str(m)]) == 0
    problems = compare(json.loads(m.read_text())["metrics"], json.loads(BASELINE.read_text()))
    assert any(p.startswith("surface_mean_mm") for p in problems), problems


def test_middlebury_hull_matches_the_silhouettes():
    folder = shared("middlebury", "dinoSparseRing")
    cap = load_capture(folder)
    assert len(cap.cameras) == 15  # the views listed as good
    hull, _ = reconstruct_hull(cap, voxel_mm=0.5, quiet=True)
    ious = hull.stats["silhouette_iou"]
    assert min(ious.values()) >= 0.9, ious


def test_bad_captures_are_refused_and_nothing_is_written(synth_seq, tmp_path):
    root, _ = synth_seq
    bad = tmp_path / "cap"
    shutil.copytree(root, bad, ignore=shutil.ignore_patterns("images", "masks"))
    # a view whose foreground is empty: its T-pose image is the background
    shutil.copy(bad / "background" / "cam2.png", bad / "tpose" / "cam2.png")
    out = tmp_path / "o" / "t.npz"
    with pytest.raises(InputError, match=r"cam2\.png: the foreground of this view is empty"):
        build(bad, out, quiet=True)
    assert not out.exists()
    # an image of another size than the calibration
    import cv2

    shutil.copy(root / "tpose" / "cam2.png", bad / "tpose" / "cam2.png")
    cv2.imwrite(str(bad / "tpose" / "cam3.png"), np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(InputError, match=r"cam3\.png: image is 100x100"):
        build(bad, out, quiet=True)
    # cameras that see no common volume: shift one camera's calibration far away
    shutil.copy(root / "tpose" / "cam3.png", bad / "tpose" / "cam3.png")
    from recon.calibration import read_easymocap, write_easymocap
    from dataclasses import replace

    cams = read_easymocap(bad / "intri.yml", bad / "extri.yml")
    cams[0] = replace(cams[0], t=cams[0].t + np.array([20000.0, 0, 0]))
    write_easymocap(cams, bad)
    with pytest.raises(InputError, match="no common volume"):
        build(bad, out, quiet=True)
    # calibration in the wrong units (millimetres read as metres): a hull far too large or none
    cams = read_easymocap(root / "intri.yml", root / "extri.yml")
    write_easymocap([replace(c, t=c.t * 0.5) for c in cams], bad)
    with pytest.raises(InputError, match="for a person|no common volume"):
        build(bad, out, quiet=True)
    assert not out.exists() and not list((tmp_path / "o").glob("*.npz"))


def test_a_baseline_gate_cannot_pass_on_nothing(tmp_path, capsys):
    """An empty or unrelated baseline is refused, and a baseline metric that was not measured
    (no --reference) is a regression, not a silent pass."""
    from recon.quality import compare

    (tmp_path / "empty.json").write_text("{}")
    (tmp_path / "other.json").write_text(json.dumps({"name": "not metrics", "values": [1, 2]}))
    for name in ("empty.json", "other.json"):
        assert recon_main(["check", "default", "--baseline", str(tmp_path / name)]) == 2
        assert f"{name}: holds none of the metrics" in capsys.readouterr().err
    base = json.loads(BASELINE.read_text())
    assert any("not measured" in p for p in compare({"watertight": True}, base))
    assert recon_main(["check", "default", "--baseline", str(BASELINE)]) == 1
    assert "surface_mean_mm: in the baseline but not measured" in capsys.readouterr().err


def test_a_failed_or_killed_build_leaves_the_previous_outputs_alone(synth_seq, tmp_path, monkeypatch):
    import recon.build as rb

    root, _ = synth_seq
    folder = tmp_path / "subj"
    folder.mkdir()
    before = {}
    for name in ("subject.npz", "subject.ply", "subject.glb", "subject_build.json", "notes.txt"):
        (folder / name).write_bytes(name.encode() * 3)
        before[name] = (folder / name).read_bytes()
    # a killed build's staging folder is ours: it is cleared; one we did not make is refused
    stale = folder / ".subject.build-tmp"
    stale.mkdir()
    (stale / rb.STAGING_MARK).write_text("x")
    (stale / "subject.ply").write_text("half written")

    def boom(*a, **k):
        raise RuntimeError("simulated failure in the middle of the build")

    monkeypatch.setattr(rb, "register", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        build(root, folder / "subject.npz", quiet=True)
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before
    assert not stale.exists()                              # no staging folder left behind either
    stale.mkdir()
    (stale / "mine.txt").write_text("a user's")
    with pytest.raises(InputError, match="build-tmp: is in the way"):
        build(root, folder / "subject.npz", quiet=True)
    assert (stale / "mine.txt").read_text() == "a user's"
    # an output that is a folder, or under a file, or a voxel size of 0: refused before any work
    assert recon_main(["build", str(root), "-o", str(folder)]) == 2
    assert recon_main(["build", str(root), "-o", str(folder / "notes.txt" / "t.npz")]) == 2
    assert recon_main(["build", str(root), "-o", str(tmp_path / "x" / "t.npz"), "--voxel-mm", "0"]) == 2
    assert recon_main(["build", str(root), "-o", str(tmp_path / "x" / "t.npz"), "--texture-size", "100"]) == 2
    assert not (tmp_path / "x").exists()
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before


def test_the_same_capture_builds_the_same_template_bytes(synth_seq, built, tmp_path):
    """recon build is reproducible: a second build of the capture writes the same template file,
    byte for byte (vertices, colours, texture, capture pose)."""
    root, _ = synth_seq
    _, first = built
    build(root, tmp_path / "again.npz", quiet=True)
    assert (tmp_path / "again.npz").read_bytes() == Path(first).read_bytes()


@pytest.fixture(scope="module")
def hard_room(tmp_path_factory):
    """A T-pose capture in the hard room: the subject's shadow, a box that the background
    images lack, gain drift, clothes in the wall's and floor's colours; and its build."""
    from track.synth import SynthConfig, synthesize
    from track.synth.config import SCENES

    root = tmp_path_factory.mktemp("hard") / "seq"
    synthesize(SynthConfig(frames=1, cameras=4, seed=0, **SCENES["hard"]), root, progress=False)
    out = root.parent / "tpl" / "subject.npz"
    return root, build(root, out, quiet=True), load(out)


def test_a_template_from_the_hard_room_fits_the_true_silhouettes(hard_room):
    from recon.images import read_image
    from recon.quality import silhouette_ious

    root, report, t = hard_room
    cap = load_capture(root)
    true_masks = [read_image(root / "gt" / "tpose_masks" / f"{c.name}.png")[..., 0] > 127 for c in cap.cameras]
    V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
    ious = silhouette_ious(V, t.faces, cap.cameras, true_masks)
    # measured (seventh session): 0.75-0.89 per view; 0.56-0.57 with the fixed threshold, 0.58-0.67 with props in the hull
    assert min(ious.values()) > 0.7, ious
    assert report["hull"]["stray_parts"] >= 1                      # the box has a hull of its own, dropped
    assert sum(v > 500 for v in report["hull"]["unsupported_mask_pixels"].values()) >= 2
    truth = trimesh.load(root / "gt" / "subject_tpose.ply", process=False)
    assert abs(np.ptp(V[:, 2]) - np.ptp(truth.vertices[:, 2])) < 30.0


def test_hull_distance_is_a_surface_distance():
    """``recon check --hull``'s distances: a mesh against itself is ~0 (the sample spacing, ~3 mm
    on these spheres, was the floor of the old point-to-point measure), and a sphere against one
    10 mm larger is 10 mm both ways."""
    from recon.quality import hull_distance

    s = trimesh.creation.icosphere(subdivisions=5, radius=300.0)
    same = hull_distance(s.vertices, s.faces, s.vertices, s.faces, samples=20_000)
    assert max(same.values()) < 0.3, same
    big = trimesh.creation.icosphere(subdivisions=5, radius=310.0)
    d = hull_distance(s.vertices, s.faces, big.vertices, big.faces, samples=20_000)
    assert all(9.5 < v < 10.5 for v in d.values()), d


def test_compare_flags_each_metric_just_beyond_its_tolerance_and_none_within():
    """``recon.quality.compare`` judges every metric of its tolerance table: each one moved just
    past its tolerance in the worse direction is reported (by name, and alone), moved just inside
    it or in the better direction is not."""
    from recon.quality import DEFAULT_TOLERANCES

    base = {k: (1.0 if k == "watertight" else 10.0) for k in DEFAULT_TOLERANCES}
    assert compare(dict(base), {"metrics": base}) == []
    for key, (better, tol) in DEFAULT_TOLERANCES.items():
        sign = 1.0 if better == "lower" else -1.0
        worse = {**base, key: base[key] + sign * (tol + 0.5)}
        problems = compare(worse, {"metrics": base})
        assert len(problems) == 1 and problems[0].startswith(f"{key}:"), (key, problems)
        if tol > 0:
            assert compare({**base, key: base[key] + sign * 0.9 * tol}, {"metrics": base}) == [], key
        assert compare({**base, key: base[key] - sign * (tol + 5.0)}, {"metrics": base}) == [], key
