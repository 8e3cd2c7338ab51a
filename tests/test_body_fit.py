"""Stage one on bodies unlike the generic one: proportions and free shape from the silhouettes."""
import json

import numpy as np
import pytest

from recon.camera import ring
from recon.lsq import fit_subset
from recon.quality import silhouette_ious, surface_distance
from recon.raster import rasterize
from recon.shape import SHAPE_PARTS, reshape, reshape_points, shape_from_vector
from recon.nonrigid import self_intersections, silhouette_nonrigid
from recon.silhouette_fit import fit_pose_and_shape


def test_fit_subset_moves_only_the_chosen_columns_and_keeps_bounds():
    def residuals(X):  # minimum at (2, 5, 7); x0 bounded below by 2.5
        return np.stack([X[:, 0] ** 2 - 4, 3 * (X[:, 1] - 5) ** 3 + (X[:, 1] - 5), X[:, 2] - 7], axis=1)

    x = fit_subset(residuals, np.array([4.0, 0.0, 1.0]), [0, 1], np.array([2.5, -10, -10]), np.array([10, 10, 10]))
    assert x[0] == pytest.approx(2.5, abs=1e-6)    # on its bound, not at the free minimum 2
    assert x[1] == pytest.approx(5.0, abs=1e-3)
    assert x[2] == 1.0                              # held


def test_shape_vector_and_subset_reshape_agree_with_reshape(template):
    q = np.linspace(-0.2, 0.25, 2 * len(SHAPE_PARTS))
    shape = shape_from_vector(q)
    assert shape["l_thigh"] == shape["r_thigh"] and shape["torso"][1] == pytest.approx(np.exp(q[1]))
    full = reshape(template, shape)
    idx = np.arange(0, template.n_vertices, 7)
    v, joints = reshape_points(template, shape, template.vertices[idx], template.weights[idx])
    floor = full.vertices[:, 2].min() - v[:, 2].min() + (v[:, 2].min() - full.vertices[idx, 2].min())
    shift = full.vertices[idx] - v
    assert np.allclose(shift, shift[0], atol=1e-9)                      # the same up to the floor shift
    assert np.allclose(full.skeleton.rest_joints - joints, shift[0], atol=1e-9)
    assert np.isfinite(floor)


def _masks(cams, V, faces):
    return [rasterize(c, V, faces).mask[0] for c in cams]


TRUE_SHAPE = {"torso": (1.0, 1.25), "head": (1.15, 1.15), "upperarm": (0.9, 1.1), "forearm": (1.0, 1.0),
              "thigh": (1.1, 1.2), "shin": (1.05, 1.0)}


def test_pose_and_proportions_are_recovered_from_four_silhouettes(template):
    q_true = np.log(np.array([TRUE_SHAPE[p] for p in SHAPE_PARTS]).ravel())
    truth = reshape(template, shape_from_vector(q_true))
    cams = ring(4)
    p_true = truth.skeleton.rest_pose()
    p_true[2] += 0.0
    masks = _masks(cams, truth.posed_vertices(p_true)[0], truth.faces)
    start = template.skeleton.rest_pose()
    start[:2] += (40.0, -30.0)
    start[3] += np.radians(8)
    pose, q = fit_pose_and_shape(template, start, cams, masks, shape=True)
    err = np.abs(np.exp(q) / np.exp(q_true) - 1)
    assert np.median(err) < 0.03 and err.max() < 0.10, dict(zip([f"{p}_{k}" for p in SHAPE_PARTS for k in "LG"], err.round(3)))
    fitted = reshape(template, shape_from_vector(q))
    V = fitted.posed_vertices(pose)[0]
    ious = silhouette_ious(V, fitted.faces, cams, masks)
    assert min(ious.values()) > 0.93
    # the pose alone (generic proportions) cannot fit this body
    pose0, _ = fit_pose_and_shape(template, start, cams, masks, shape=False)
    ious0 = silhouette_ious(template.posed_vertices(pose0)[0], template.faces, cams, masks)
    assert min(ious0.values()) < min(ious.values()) - 0.05


def test_silhouette_nonrigid_grows_what_the_template_lacks(template):
    from track.synth import add_hair

    hair_v, _ = add_hair(template, 45.0)
    from recon.template import Template

    truth = Template(hair_v, template.faces, template.colors, template.weights, template.skeleton)
    cams = ring(4)
    pose = template.skeleton.rest_pose()
    V_true = truth.posed_vertices(pose)[0]
    masks = _masks(cams, V_true, truth.faces)
    before_iou = min(silhouette_ious(template.posed_vertices(pose)[0], template.faces, cams, masks).values())
    before_mm = surface_distance(template.vertices, template.faces, V_true, truth.faces)["surface_mean_mm"]
    fitted, info = silhouette_nonrigid(template, pose, cams, masks)
    V = fitted.posed_vertices(pose)[0]
    after_iou = min(silhouette_ious(V, fitted.faces, cams, masks).values())
    after_mm = surface_distance(V, fitted.faces, V_true, truth.faces)["surface_mean_mm"]
    assert after_iou > before_iou + 0.02 and after_iou > 0.96
    assert after_mm < 0.7 * before_mm
    assert np.allclose(fitted.weights, template.weights, atol=1e-6)     # the skin weights are carried along
    assert info["self_intersecting_faces"] <= info["self_intersecting_faces_before"] + 5
    assert self_intersections(V, fitted.faces) == info["self_intersecting_faces"]


@pytest.fixture(scope="module")
def child_in_a_pose(tmp_path_factory):
    """A 1.2 m child (large head, short legs) captured in an A-pose by 4 cameras."""
    from track.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("child") / "seq"
    synthesize(SynthConfig(frames=1, cameras=4, seed=3, body="child", capture_pose="a"), out, progress=False)
    return out


def test_build_fits_a_child_in_an_a_pose(child_in_a_pose, tmp_path, capsys):
    from recon.build import build
    from recon.capture import load_capture
    from recon.cli import main as recon_main
    from recon.images import read_image
    from recon.template import load
    from track import posefile

    seq = child_in_a_pose
    out = tmp_path / "child.npz"
    report = build(seq, out, quiet=True)
    t, truth = load(out), load(seq / "gt" / "subject.npz")
    V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
    TV = truth.posed_vertices(posefile.read_poses(seq / "gt" / "capture_pose.csv")[1][0])[0]
    assert surface_distance(V, t.faces, TV, truth.faces)["surface_mean_mm"] <= 15.0   # 99 mm before the shape fit
    assert abs(np.ptp(V[:, 2]) - np.ptp(TV[:, 2])) < 40.0                              # 460 mm too short before
    cap = load_capture(seq)
    true_masks = [read_image(seq / "gt" / "tpose_masks" / f"{c.name}.png")[..., 0] > 127 for c in cap.cameras]
    assert min(silhouette_ious(V, t.faces, cap.cameras, true_masks).values()) > 0.88
    assert min(report["template_silhouette_iou"].values()) > 0.92 and report["warnings"] == []
    assert report["proportions"]["arms_start_deg"] > 0                                 # found the arms lowered
    assert report["template_hull_distance"]["template_to_hull_mean_mm"] < 15.0
    # recon check reports the same without ground truth, and warns for a template that does not fit
    m = tmp_path / "m.json"
    assert recon_main(["check", str(out), "--images", str(seq), "-o", str(m)]) == 0
    metrics = json.loads(m.read_text())["metrics"]
    assert metrics["silhouette_iou_min"] > 0.92 and metrics["template_to_hull_mean_mm"] < 15.0
    capsys.readouterr()
    assert recon_main(["check", "default", "--images", str(seq)]) == 0
    assert "warning:" in capsys.readouterr().err


HEAVY_ARMS = {"torso": (1.0, 1.45), "head": (1.0, 1.08), "upperarm": (1.0, 1.38), "forearm": (1.0, 1.22),
              "thigh": (1.0, 1.42), "shin": (1.0, 1.22)}


@pytest.mark.slow
def test_thick_straight_arms_keep_the_elbow_where_it_is(template):
    """Silhouettes of straight arms show the whole arm's length, not where the elbow is along it:
    with the upper arm and forearm length factors free, thick upper arms (the heavy preset's
    girths) pull the elbow 27 % of the upper arm towards the shoulder; tied (the default) the split
    is the true one within 3 % and both lengths within 8 %."""
    q_true = np.log(np.array([HEAVY_ARMS[p] for p in SHAPE_PARTS]).ravel())
    truth = reshape(template, shape_from_vector(q_true))
    cams = ring(4)
    masks = _masks(cams, truth.posed_vertices(truth.skeleton.rest_pose())[0], truth.faces)
    start = template.skeleton.rest_pose()
    start[:2] += (40.0, -30.0)
    arm = [2 * SHAPE_PARTS.index("upperarm"), 2 * SHAPE_PARTS.index("forearm")]
    errs, split = {}, {}
    for tie in (600.0, 0.0):
        _, q = fit_pose_and_shape(template, start, cams, masks, shape=True, limb_tie_mm=tie)
        errs[tie] = np.abs(np.exp(q[arm] - q_true[arm]) - 1)
        split[tie] = abs(np.exp((q[arm[0]] - q[arm[1]]) - (q_true[arm[0]] - q_true[arm[1]])) - 1)
    assert split[600.0] < 0.03 and errs[600.0].max() < 0.08, (split, errs)
    assert split[0.0] > 0.2, (split, errs)          # the free split is what goes wrong


def test_articulated_icp_brings_the_limbs_onto_the_hull(template):
    """Stage one's articulated ICP (``recon.register.articulated_icp``) on a hull that is the
    template itself posed with the arms 35 degrees down, a knee bent and the root moved 30 mm:
    started from the T-pose, the joint centres come from about 90 mm off (mean) to under a tenth
    of that (1.5 mm measured)."""
    import trimesh

    from recon.register import arms_down, articulated_icp
    from recon.skeleton import DOF_INDEX

    truth = arms_down(template, 35.0)
    truth[DOF_INDEX["l_knee"]] = 0.5
    truth[DOF_INDEX["root_tx"]] += 30.0
    mesh = trimesh.Trimesh(template.posed_vertices(truth)[0], template.faces, process=False)
    start = template.skeleton.rest_pose()
    J = template.skeleton.joint_centres
    err = lambda p: float(np.linalg.norm(J(p[None])[0] - J(truth[None])[0], axis=1).mean())
    fitted = articulated_icp(template, start, np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals), prior_pose=start)
    assert err(start) > 40.0
    assert err(fitted) < 0.1 * err(start), (err(start), err(fitted))
