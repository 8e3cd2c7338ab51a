"""Automatic registration of the generic template to a visual hull and the silhouettes of a capture.

Steps, each reporting the template-to-hull distance (``distances``):

1. **Proportions** from the hull, measured the same way on the hull and on the template (so the
   definitions cancel): height (floor to crown), crotch height (the top of the gap between the
   legs in the frontal projection), and arm span (extent along the lateral axis). They give
   length factors for the legs, the torso and head, and the arms (``recon.shape.reshape``).
2. **Starting pose and rigid alignment**: the hull's lateral axis (principal horizontal axis)
   fixes the heading up to front/back; with silhouettes, six candidates (arms lowered 0, 45 or
   70 degrees, facing either way) are aligned by Open3D's point-to-plane ICP and the one whose
   projection overlaps the silhouettes best kept; without, the better T-pose ICP fit.
3. **Articulated ICP**: the 25 DOF are fitted by least squares to two-sided closest-point
   residuals (template vertices to the hull surface, point-to-plane; hull points to the template),
   segment group by segment group: root, then shoulders, hips and neck, then elbows and knees.
4. With silhouettes (``recon.silhouette_fit``): **pose and proportions** fitted to the silhouette
   cones (which a few-view hull's excess volume does not bias), then the **non-rigid step** that
   moves the outline onto every silhouette, inside the hull, guarded against self-intersection.
   Without: a **hull-driven non-rigid refinement**, per-vertex displacements towards the hull
   surface with a Laplacian smoothness term, pulled back into the rest pose through each vertex's
   blended SSD transform; vertices outside the hull pulled in fully, inside out by
   ``outward_weight``; only when the hull is close to the body (eight views, not four).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .lsq import fit_subset
from .mesh import vertex_normals
from .nonrigid import blended_transforms, laplacian, silhouette_nonrigid, smooth_step
from .proportions import lateral_axis, surface_stats, proportions
from .shape import reshape
from .silhouette_fit import POSE_COLS, PRIOR_SCALE, PROXIMAL_COLS, ROOT_COLS, apply_shape, fit_pose_and_shape
from .skeleton import DOF_INDEX, LOWER, NDOF, UPPER
from .skinning import skin
from .template import Template


@dataclass
class Registration:
    """What ``register`` returns: the reshaped, refined ``template`` (rest = T-pose), the capture's ``pose`` (25,),
    per step the template-to-hull ``distances`` (``surface_stats``, mm) and the ``proportions`` with the fitting
    figures."""
    template: Template          # reshaped and refined, rest pose = T-pose
    pose: np.ndarray            # (25,) the capture's pose
    distances: list = field(default_factory=list)   # per step: mean/RMS template-to-hull distance, mm
    proportions: dict = field(default_factory=dict)

    def posed_vertices(self) -> np.ndarray:
        """(V, 3) mm: the template's vertices in the capture's pose."""
        return self.template.posed_vertices(self.pose)[0]


# --- 2 and 3. rigid and articulated fitting -------------------------------------------------
def _rigid_init(template: Template, hull_pts: np.ndarray, hull_normals: np.ndarray,
                start: np.ndarray | None = None, *, turn: float = 0.0) -> list[tuple[np.ndarray, float]]:
    """The template (pose ``start``, default its rest pose) aligned to the hull by a rigid ICP,
    facing either way along the hull's principal horizontal axis turned by ``turn`` radians:
    [(pose, inlier RMS mm)], best first."""
    import open3d as o3d

    lateral = lateral_axis(hull_pts)
    base = np.arctan2(lateral[1], lateral[0]) + turn  # template's lateral axis is +x
    rest = template.skeleton.rest_pose() if start is None else np.asarray(start, np.float64)
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(hull_pts, dtype=np.float64)))
    target.normals = o3d.utility.Vector3dVector(np.array(hull_normals, dtype=np.float64))
    fits = []
    for heading in (base, base + np.pi):
        p = rest.copy()
        p[DOF_INDEX["root_rz"]] = heading
        V = template.posed_vertices(p)[0]
        p[:2] += hull_pts[:, :2].mean(0) - V[:, :2].mean(0)
        p[2] += hull_pts[:, 2].min() - V[:, 2].min()
        V = template.posed_vertices(p)[0]
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(V))
        reg = o3d.pipelines.registration.registration_icp(
            src, target, 80.0, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=40))
        T = reg.transformation
        # fold the rigid correction into the root DOFs: new root = T o old root
        from scipy.spatial.transform import Rotation

        R0 = Rotation.from_euler("ZXY", p[3:6]).as_matrix()
        R = T[:3, :3] @ R0
        pelvis = T[:3, :3] @ p[:3] + T[:3, 3]
        q = p.copy()
        q[:3] = pelvis
        q[3:6] = Rotation.from_matrix(R).as_euler("ZXY")
        score = reg.inlier_rmse if reg.fitness > 0.5 else np.inf
        # Open3D's ICP sums in parallel, so its result varies in the last bits from run to run;
        # rounded to a micrometre / microradian, the build is the same bit for bit
        fits.append((np.round(np.clip(q, LOWER, UPPER), 6), score))
    return sorted(fits, key=lambda f: f[1])


_GROUPS = (
    ("root", ROOT_COLS),
    ("shoulders, hips, neck", PROXIMAL_COLS),
    ("elbows, knees", POSE_COLS),
)


def articulated_icp(template: Template, pose: np.ndarray, hull_pts: np.ndarray, hull_normals: np.ndarray, *,
                    n_samples: int = 1500, iterations: int = 4, seed: int = 0,
                    prior_mm_per_rad: float = 150.0, prior_pose: np.ndarray | None = None) -> np.ndarray:
    """Fit the 25 DOF to the hull by two-sided closest-point least squares, group by group.

    The joint angles are pulled weakly towards ``prior_pose`` (default the T-pose) by
    ``prior_mm_per_rad``; this keeps the legs from spreading into the fat a few-view hull
    leaves between them."""
    rng = np.random.default_rng(seed)
    tree = cKDTree(hull_pts)
    sv = rng.choice(template.n_vertices, min(n_samples, template.n_vertices), replace=False)
    sh = rng.choice(len(hull_pts), min(n_samples, len(hull_pts)), replace=False)
    rest_v, w = template.vertices[sv], template.weights[sv]
    pose = pose.copy()
    prior = np.zeros(NDOF) if prior_pose is None else np.asarray(prior_pose, np.float64)
    free = np.arange(NDOF) >= 6
    for _, cols in _GROUPS:
        for _ in range(iterations):
            V0 = skin(template.skeleton, rest_v, w, pose[None])[0]
            _, ci = tree.query(V0)
            tgt, nrm = hull_pts[ci], hull_normals[ci]
            _, hv = cKDTree(V0).query(hull_pts[sh])   # hull points -> nearest template sample

            def residuals(P):
                V = skin(template.skeleton, rest_v, w, P)
                r1 = np.einsum("nij,ij->ni", V - tgt, nrm)
                r2 = (V[:, hv] - hull_pts[sh]).reshape(len(P), -1) * 0.3
                r3 = prior_mm_per_rad * ((P - prior) * PRIOR_SCALE)[:, free] * np.sqrt(len(sv) / 100)
                return np.concatenate([r1, r2, r3], axis=1)

            pose = fit_subset(residuals, pose, cols, LOWER, UPPER, loss="soft_l1", f_scale=30.0, max_nfev=30)
    return pose


# --- 4. non-rigid ------------------------------------------------------------------------
def nonrigid_refine(template: Template, pose: np.ndarray, hull_pts: np.ndarray, hull_normals: np.ndarray,
                    inside_fn, *, smooth: float = 30.0, outward_weight: float = 0.3, max_step_mm: float = 8.0,
                    iterations: int = 3) -> Template:
    """Move vertices towards the hull surface (Laplacian-smoothed), keeping the skin weights."""
    tree = cKDTree(hull_pts)
    L = laplacian(template.n_vertices, template.faces)
    LtL = (L.T @ L).tocsc()
    rest = template.vertices.copy()
    Bv, Rinv = blended_transforms(template, pose)
    for _ in range(iterations):
        V = np.einsum("vab,vb->va", Bv[:, :, :3], rest) + Bv[:, :, 3]
        n = vertex_normals(V, template.faces)
        dist, ci = tree.query(V)
        target = hull_pts[ci]
        # signed offset along the vertex normal to the hull surface
        off = np.einsum("ij,ij->i", target - V, n)
        off = np.clip(off, -max_step_mm, max_step_mm)
        outside = ~inside_fn(V)
        w = np.where(outside, 1.0, outward_weight) * (dist < max_step_mm * 2)
        d = smooth_step(w, off[:, None] * n, smooth, LtL)
        rest = rest + np.einsum("vab,vb->va", Rinv, d)
    return Template(rest, template.faces, template.colors, template.weights, template.skeleton,
                    name=template.name, meta=dict(template.meta))


def _volume_ratio(hull_mesh, template: Template, pose: np.ndarray) -> float:
    """The hull's volume over the posed template's."""
    import trimesh

    posed = trimesh.Trimesh(template.posed_vertices(pose)[0], template.faces, process=False)
    return float(abs(hull_mesh.volume) / abs(posed.volume))


# Arm abductions (degrees below the horizontal) tried as the capture's starting pose: a T-pose,
# an A-pose, arms hanging
ARM_CANDIDATES_DEG = (0.0, 45.0, 70.0)


def arms_down(template: Template, deg: float) -> np.ndarray:
    """The template's rest pose with both arms lowered by ``deg`` degrees from the T-pose."""
    p = template.skeleton.rest_pose()
    p[DOF_INDEX["l_shoulder_ry"]] = -np.radians(deg)
    p[DOF_INDEX["r_shoulder_ry"]] = np.radians(deg)
    return p


def limb_grids() -> dict:
    """{DOF columns of a limb: (n, k) values to try}: arms by abduction (hanging to half raised),
    flexion (forward, none, backward), twist and elbow; legs by hip flexion and knee."""
    d = np.radians
    out = {}
    for side, sgn in (("l", -1.0), ("r", 1.0)):
        cols = np.array([DOF_INDEX[f"{side}_shoulder_ry"], DOF_INDEX[f"{side}_shoulder_rz"],
                         DOF_INDEX[f"{side}_shoulder_rx"], DOF_INDEX[f"{side}_elbow"]])
        g = [(sgn * d(ab), -sgn * d(fl), d(tw), d(el)) for ab in (85, 65, 40) for fl in (-45, -20, 0, 20, 45)
             for tw in (-50, 0, 50) for el in (0, 30, 60, 90, 125)]
        out[tuple(cols)] = np.array(g)
    for side in ("l", "r"):
        cols = np.array([DOF_INDEX[f"{side}_hip_rx"], DOF_INDEX[f"{side}_knee"]])
        out[tuple(cols)] = np.array([(d(h), d(k)) for h in (-30, 0, 30, 60, 90) for k in (0, 35, 70, 105)])
    return out


def limb_search(pose: np.ndarray, score) -> np.ndarray:
    """Each limb in turn (``limb_grids``) tried at its grid's configurations with the rest of the
    body held; the lowest ``score(poses (n, 25)) -> (n,)`` kept (the pose as it is among them)."""
    pose = np.asarray(pose, np.float64).copy()
    for limb, grid in limb_grids().items():
        trial = np.repeat(pose[None], len(grid) + 1, axis=0)
        trial[1:, list(limb)] = grid
        pose = trial[int(np.argmin(score(trial)))]
    return pose


def register(generic: Template, hull_mesh, inside_fn, *, nonrigid: bool = True,
             outward_weight: float | None = None, cameras=None, masks=None, say=None,
             seed: int = 0, shape: bool = True, any_pose: bool = False) -> Registration:
    """All steps to the hull's surface mesh (trimesh); ``inside_fn(points) -> bool`` tells
    whether points lie inside the hull.

    With ``cameras`` and ``masks`` (what ``recon build`` gives): the starting pose is the candidate
    (arms by ``ARM_CANDIDATES_DEG``, facing either way along the hull's frontal axis) whose rigid
    fit overlaps the silhouettes best; after the
    hull ICP, pose and proportions are fitted to the silhouette cones (``shape``), and the
    non-rigid step (``nonrigid``) moves the outline onto every silhouette, inside the hull
    (``recon.silhouette_fit``). Without them, only the hull is used: proportions from three
    measures, and a hull-driven non-rigid step when the hull is within 1.3 times the template's
    volume (eight views, not four); ``outward_weight=None`` means 0.3. ``any_pose`` (a frame of a
    take rather than a T- or A-pose capture, with silhouettes): before the silhouette fit, each limb
    is searched in a grid of configurations (``limb_search``) by silhouette IoU."""
    from .quality import silhouette_ious

    hull_pts = np.array(hull_mesh.vertices, dtype=np.float64)
    hull_normals = np.array(hull_mesh.vertex_normals, dtype=np.float64)
    tree = cKDTree(hull_pts)
    tell = say or (lambda _: None)

    def say(d: dict) -> None:
        tell(f"  {d['step']}: template-to-hull {d['template_to_hull_mean_mm']:.1f} mm, "
             f"hull-to-template {d['hull_to_template_mean_mm']:.1f} mm")
    props = proportions(generic, hull_pts, np.asarray(hull_mesh.faces))
    t = dataclasses.replace(reshape(generic, props["shape"]), name="subject")
    dists = []
    silhouettes = cameras is not None and masks is not None
    tried = []
    for deg in ARM_CANDIDATES_DEG if silhouettes else (0.0,):
        start = arms_down(t, deg)
        for p, _ in _rigid_init(t, hull_pts, hull_normals, start)[: 2 if silhouettes else 1]:
            score = (float(np.mean(list(silhouette_ious(t.posed_vertices(p)[0], t.faces, cameras, masks).values())))
                     if silhouettes else 0.0)
            tried.append((score, deg, p, start))
    score, deg, pose, start = max(tried, key=lambda c: c[0])
    props["arms_start_deg"] = deg
    props["start_candidates"] = [{"arms_deg": d, "heading_deg": round(float(np.degrees(p[DOF_INDEX["root_rz"]])), 1),
                                  "iou": round(s, 4)} for s, d, p, _ in tried]
    dists.append({"step": "scale + rigid ICP", **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
    say(dists[-1])
    prior = np.zeros(NDOF)
    prior[6:] = start[6:]
    pose = articulated_icp(t, pose, hull_pts, hull_normals, seed=seed, prior_pose=prior)
    dists.append({"step": "articulated ICP", **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
    say(dists[-1])
    if silhouettes:
        prior[:6] = pose[:6]
        if any_pose:
            from .quality import silhouette_ious_many

            pose = limb_search(pose, lambda P: -silhouette_ious_many(t.posed_vertices(P), t.faces, cameras,
                                                                     masks).mean(1))
            prior[6:] = pose[6:]
            dists.append({"step": "limb search", **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
            say(dists[-1])
        pose, q = fit_pose_and_shape(t, pose, cameras, masks, shape=shape, prior_pose=prior, seed=seed)
        if shape:
            t = apply_shape(t, q)
            props["shape_fit"] = t.meta["shape_fit"]
        dists.append({"step": "pose and proportions to the silhouettes" if shape else "pose to the silhouettes",
                      **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
        say(dists[-1])
        props["nonrigid"] = bool(nonrigid)
        if nonrigid:
            t, info = silhouette_nonrigid(t, pose, cameras, masks, inside_fn, hull_pts)
            props["nonrigid_figures"] = info
            dists.append({"step": "non-rigid to the silhouettes", **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
            say(dists[-1])
        props["hull_to_template_volume"] = _volume_ratio(hull_mesh, t, pose)
        return Registration(t, pose, dists, props)
    ratio = _volume_ratio(hull_mesh, t, pose)
    props["hull_to_template_volume"] = ratio
    if outward_weight is None:
        outward_weight = 0.3
    props["outward_weight"] = outward_weight
    props["nonrigid"] = bool(nonrigid and ratio <= 1.3)
    if props["nonrigid"]:
        t = nonrigid_refine(t, pose, hull_pts, hull_normals, inside_fn, outward_weight=outward_weight)
        dists.append({"step": "non-rigid", **surface_stats(t.posed_vertices(pose)[0], tree, hull_pts)})
        say(dists[-1])
    return Registration(t, pose, dists, props)
