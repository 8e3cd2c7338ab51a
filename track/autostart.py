"""The first frame's pose found from the frame itself, for takes without ground truth or ``--init``.

``find_start_pose(template, cameras, images, backgrounds)``:

1. each view's silhouette by background subtraction (``recon.silhouette``), and their visual hull
   (``recon.voxels.carve_silhouettes``, 20 mm voxels) as a surface mesh;
2. start candidates: the template with its arms lowered (70 and 45 degrees, and the T-pose), facing
   along each of four headings 90 degrees apart from the hull's principal horizontal axis (a
   walking stride can make the legs' front-back spread the widest), placed on the hull by a rigid
   ICP (``recon.register``);
3. each candidate fitted by the articulated hull ICP and then the pose-only silhouette-cone fit
   that ``recon build`` uses (``recon.silhouette_fit.fit_pose_and_shape``, ``shape=False``);
4. the candidates whose silhouette IoU is within ``iou_margin`` (0.08) of the best are ranked by
   the tracker's own full-image energy (MI sees the texture, which tells front from back where the
   outline cannot); the ``finalists`` (3) lowest, one per arms setting and heading, go on;
5. for each finalist, a limb search: each arm, then each leg, tried in a grid of configurations
   (abduction, flexion, twist and elbow; hip flexion and knee) with the rest of the body held, the
   best by the same score kept (a silhouette fit from hanging straight arms stops at the first
   outline it meets: an arm bent in front of the body, or raised to the wrong side), and the pose
   fitted once more;
6. with the tracker's energy: the limb search again, on the energy among the configurations whose
   silhouette IoU stays within a margin of the current one, then the compass search the tracker
   refines its estimates with (``track.refine.pattern_search``, 20 iterations from 0.5 sigma0):
   the silhouettes cannot tell a forearm's twist or an arm in front of the body, the texture can.
   Each margin in ``iou_keep`` (0.01, 0.03) is a branch and the lowest final energy wins (one
   margin alone lost an arm on one body or another);
7. the finalist of lowest energy gets up to ``rounds - 1`` (2) more rounds of the limb grid and the
   compass search from where the last stopped, while the energy falls: a limb's grid point can lose
   to the body as it was before the search moved the rest (the heavy body's right arm, 300 mm off
   with one seed: docs/tracking.md).

One finalist and one round is the earlier, cheaper search (a third of the time) that depended on
the seed: the silhouette fit of one candidate landed at IoU 0.84 with one seed and 0.76 with
another, and its arm with it.

Returns the pose and a record (each candidate's heading, arms, IoU and energy) for the run's
diagnostics. ``arms=(0,)`` restricts the search to the T-pose (``track run --init tpose``).
"""
from __future__ import annotations

import numpy as np

from recon.register import _rigid_init, articulated_icp, arms_down, limb_search
from recon.quality import silhouette_ious_many
from recon.silhouette import subtract_background
from recon.silhouette_fit import fit_pose_and_shape
from recon.skeleton import DOF_INDEX, NDOF
from recon.template import Template

ARMS_DEG = (70.0, 45.0, 0.0)


def frame_masks(images, backgrounds, *, threshold: float = 14.0) -> list[np.ndarray]:
    """Foreground masks ``(H, W)`` bool of a frame's views by background subtraction."""
    return [subtract_background(np.asarray(i), np.asarray(b), threshold=threshold)
            for i, b in zip(images, backgrounds, strict=True)]


def _hull(cameras, masks, voxel_mm: float):
    from recon.voxels import Hull, carve_silhouettes, to_mesh

    origin, vox, occ = carve_silhouettes(cameras, masks, voxel_mm=voxel_mm)
    hull = Hull(origin, vox, occ, np.zeros(occ.shape + (3,), np.uint8))
    return to_mesh(hull, smooth_iterations=5)


def _ious(template: Template, pose: np.ndarray, cameras, masks) -> list[float]:
    from recon.quality import silhouette_ious

    return list(silhouette_ious(template.posed_vertices(pose)[0], template.faces, cameras, masks).values())


def find_start_pose(template: Template, cameras, images, backgrounds, *, energy=None, arms=ARMS_DEG,
                    headings: int = 4, voxel_mm: float = 20.0, iou_margin: float = 0.08, seed: int = 0,
                    refine_iterations: int = 20, iou_keep=(0.01, 0.03), finalists: int = 3,
                    rounds: int = 3, say=None) -> tuple[np.ndarray, dict]:
    """(pose (25,), record): see the module docstring. ``energy(poses (n, 25)) -> (n,)`` ranks the
    close candidates (the tracker's full-image energy); without it the best IoU wins."""
    say = say or (lambda _: None)
    masks = frame_masks(images, backgrounds)
    mesh = _hull(cameras, masks, voxel_mm)
    pts = np.asarray(mesh.vertices, np.float64)
    nrm = np.asarray(mesh.vertex_normals, np.float64)
    tried = []
    for deg in arms:
        start = arms_down(template, deg)
        seen = []
        for turn in range(headings // 2):
            for p, _ in _rigid_init(template, pts, nrm, start, turn=turn * 2 * np.pi / headings):
                seen.append(p)
        for p in seen:
            prior = np.zeros(NDOF)
            prior[6:] = start[6:]
            p = articulated_icp(template, p, pts, nrm, seed=seed, prior_pose=prior)
            prior[:6] = p[:6]
            p, _ = fit_pose_and_shape(template, p, cameras, masks, shape=False, prior_pose=prior, seed=seed, rounds=4)
            iou = float(np.mean(_ious(template, p, cameras, masks)))
            tried.append({"arms_deg": deg, "heading_deg": round(float(np.degrees(p[DOF_INDEX["root_rz"]])), 1),
                          "iou": round(iou, 4), "pose": p})
            say(f"start candidate arms {deg:.0f} deg, heading {tried[-1]['heading_deg']} deg: IoU {iou:.3f}")
    best = max(c["iou"] for c in tried)
    close = [c for c in tried if c["iou"] >= best - iou_margin]
    if energy is not None and len(close) > 1:
        e = np.asarray(energy(np.stack([c["pose"] for c in close])), float)
        for c, v in zip(close, e, strict=True):
            c["energy"] = round(float(v), 6)
        close.sort(key=lambda c: c["energy"])
    else:
        close.sort(key=lambda c: -c["iou"])
    picks = []          # the best few, one per arms setting and heading (within 20 degrees)
    for c in close:
        if not any(c["arms_deg"] == q["arms_deg"] and abs(_turn(c["heading_deg"] - q["heading_deg"])) < 20 for q in picks):
            picks.append(c)
    n = max(1, finalists) if energy is not None else 1
    finals = [_finish(template, c, cameras, masks, energy, seed, refine_iterations, iou_keep, say) for c in picks[:n]]
    pick, pose, iou, refined, ref, keep = min(finals, key=lambda f: f[3]["energy"] if f[3] else 0.0)
    tried_finals = [{"arms_deg": f[0]["arms_deg"], "heading_deg": f[0]["heading_deg"], "iou": round(f[2], 4),
                     **({"energy": f[3]["energy"]} if f[3] else {})} for f in finals]
    if ref is not None and rounds > 1:      # the winner: the limb grid again from where the compass search stopped
        more, done = _more_rounds(lambda P: np.asarray(energy(P), float), ref,
                                  _scorer(template, cameras, masks, energy, keep), refine_iterations, rounds - 1)
        if done:
            refined = {**refined, "energy": round(more.energy, 6), "evaluations": more.evaluations, "rounds": 1 + done}
            pose, iou = more.pose, float(np.mean(_ious(template, more.pose, cameras, masks)))
            say(f"after {1 + done} rounds of the limb grid and the local search: energy {more.energy:.4f}, IoU {iou:.3f}")
    record = {"method": "silhouettes", "iou": round(iou, 4), "picked": {k: v for k, v in pick.items() if k != "pose"},
              **({"local_search": refined} if refined else {}),
              "finalists": tried_finals,
              "candidates": [{k: v for k, v in c.items() if k != "pose"} for c in tried]}
    return pose, record


def _turn(deg: float) -> float:
    """An angle in degrees wrapped to [-180, 180)."""
    return (deg + 180.0) % 360.0 - 180.0


def _scorer(template: Template, cameras, masks, energy, keep: float):
    """The limb search's score of poses ``(n, 25)`` (lower is better; ``poses[0]`` the limb as it is)."""
    def score(poses: np.ndarray) -> np.ndarray:
        iou = silhouette_ious_many(template.posed_vertices(poses), template.faces, cameras, masks).mean(1)
        if energy is None:
            return -iou
        # the energy decides among the configurations that keep the outline within ``keep``
        # IoU (an arm moved out of the silhouette can find a lower energy on the background)
        return np.asarray(energy(poses), float) + 10.0 * np.maximum(iou[0] - iou - keep, 0.0)
    return score


def _step():
    from .temporal import DEFAULT_SIGMA0, sigma_vector

    return 0.5 * sigma_vector(DEFAULT_SIGMA0)


def _finish(template: Template, pick: dict, cameras, masks, energy, seed: int, refine_iterations: int, iou_keep, say):
    """Steps 5 and 6 from one start candidate: (the candidate, pose, mean IoU, the local search's
    record, its ``RefineResult`` and IoU margin; the last three None without an energy)."""
    pose = limb_search(pick["pose"], _scorer(template, cameras, masks, energy, iou_keep[0]))
    pose, _ = fit_pose_and_shape(template, pose, cameras, masks, shape=False, prior_pose=pose.copy(), seed=seed,
                                 rounds=4)
    iou = float(np.mean(_ious(template, pose, cameras, masks)))
    say(f"arms {pick['arms_deg']:.0f} deg, heading {pick['heading_deg']} deg: after the limb search and fit IoU {iou:.3f}")
    if energy is None:
        return pick, pose, iou, None, None, None
    from .refine import pattern_search      # once more on the energy, from the fitted body, then the compass
                                            # search; each IoU margin a branch, the lowest energy wins
    branches = []
    for keep in iou_keep:
        ref = pattern_search(lambda P: np.asarray(energy(P), float),
                             limb_search(pose, _scorer(template, cameras, masks, energy, keep)), _step(), refine_iterations)
        branches.append((ref.energy, keep, ref))
        say(f"branch IoU margin {keep}: energy {ref.start_energy:.4f} -> {ref.energy:.4f}")
    _, keep, ref = min(branches, key=lambda b: b[0])
    refined = {"energy_start": round(ref.start_energy, 6), "energy": round(ref.energy, 6),
               "evaluations": ref.evaluations, "iou_margin": keep,
               "branches": [{"iou_margin": k, "energy": round(e, 6)} for e, k, _ in branches]}
    iou = float(np.mean(_ious(template, ref.pose, cameras, masks)))
    say(f"after the local search on the energy: IoU {iou:.3f}")
    return pick, ref.pose, iou, refined, ref, keep


def _more_rounds(E, ref, score, iterations: int, rounds: int):
    """Up to ``rounds`` more of the limb grid (``score``) then the compass search from ``ref``'s pose
    (a limb whose grid point lost to the body as it was before the search may win now), while the
    energy falls: (the best ``RefineResult``, the rounds that lowered it). Its ``evaluations`` add
    the compass searches' of the rounds kept (not the grid's)."""
    from .refine import pattern_search

    done = 0
    for _ in range(rounds):
        again = limb_search(ref.pose, score)
        if np.array_equal(again, ref.pose):
            break
        more = pattern_search(E, again, _step(), iterations)
        if more.energy >= ref.energy:
            break
        ref = more._replace(start_energy=ref.start_energy, evaluations=ref.evaluations + more.evaluations,
                            accepted=ref.accepted + more.accepted)
        done += 1
    return ref, done
