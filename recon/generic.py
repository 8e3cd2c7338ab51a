"""Make the default generic template (``assets/``) from the MakeHuman CC0 base mesh.

    recon make-generic --makehuman ../shared/data/makehuman --out recon/assets

Steps: take the ``body`` vertex group of ``base.obj`` (no helper geometry, eyes or
teeth); convert to the world frame (z up, subject facing +y, mm); put the 15 joint
centres at the centroids of the MakeHuman ``joint-*`` cubes; sum the CMU-named rig's
31 bone weights onto our 10 segments; turn the A-pose arms horizontal with SSD to
get the T-pose rest; decimate with pymeshlab (quadric edge collapse) to about
8000 faces and carry the weights across by closest-point barycentric interpolation.

Two assets are written: ``generic_template.npz`` (decimated, what ``recon build``
starts from) and ``makehuman_body.npz`` (full resolution, what ``track synth``
reshapes into a synthetic subject that is *not* the template).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .decimate import decimate
from .errors import InputError
from .settings import BUILD
from .skeleton import JOINTS, JOINT_INDEX, SEGMENT_INDEX, SEGMENTS, Skeleton
from .template import Template, save

# obj (x = subject's left, y up, z forward, decimetres) -> ours (x right, y forward, z up, mm)
OBJ_TO_WORLD = np.array([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]]) * 100.0

JOINT_CUBES = {
    "pelvis": "joint-pelvis", "thorax": "joint-neck", "head": "joint-head-2",
    "l_shoulder": "joint-l-shoulder", "l_elbow": "joint-l-elbow", "l_wrist": "joint-l-hand",
    "r_shoulder": "joint-r-shoulder", "r_elbow": "joint-r-elbow", "r_wrist": "joint-r-hand",
    "l_hip": "joint-l-upper-leg", "l_knee": "joint-l-knee", "l_ankle": "joint-l-ankle",
    "r_hip": "joint-r-upper-leg", "r_knee": "joint-r-knee", "r_ankle": "joint-r-ankle",
}

# CMU-named rig bone -> our segment (clavicles ride on the torso, hands on the forearms,
# feet on the shins, the two neck bones on the head).
BONE_TO_SEGMENT = {
    "Hips": "torso", "LowerBack": "torso", "Spine": "torso", "Spine1": "torso",
    "LHipJoint": "torso", "RHipJoint": "torso", "LeftShoulder": "torso", "RightShoulder": "torso",
    "Neck": "head", "Neck1": "head", "Head": "head",
    "LeftArm": "l_upperarm", "RightArm": "r_upperarm",
    "LeftForeArm": "l_forearm", "LeftHand": "l_forearm", "LeftFingerBase": "l_forearm",
    "LeftHandFinger1": "l_forearm", "LThumb": "l_forearm",
    "RightForeArm": "r_forearm", "RightHand": "r_forearm", "RightFingerBase": "r_forearm",
    "RightHandFinger1": "r_forearm", "RThumb": "r_forearm",
    "LeftUpLeg": "l_thigh", "RightUpLeg": "r_thigh",
    "LeftLeg": "l_shin", "LeftFoot": "l_shin", "LeftToeBase": "l_shin",
    "RightLeg": "r_shin", "RightFoot": "r_shin", "RightToeBase": "r_shin",
}

SKIN_TONE = (222, 186, 160)


def read_obj_group(path: Path, group: str) -> tuple[np.ndarray, np.ndarray]:
    """All vertices (Vall, 3) and the faces of ``group`` (triangulated fans), 0-based."""
    verts, faces, current = [], [], None
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("g "):
                current = line.split(maxsplit=1)[1].strip()
            elif line.startswith("f ") and current == group:
                idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
                for k in range(1, len(idx) - 1):
                    faces.append([idx[0], idx[k], idx[k + 1]])
    if not faces:
        raise InputError(path, f"no faces in group {group!r}")
    return np.array(verts), np.array(faces, dtype=np.int64)


def _ranges(spec) -> np.ndarray:
    return np.concatenate([np.arange(a, b + 1) for a, b in spec])


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction a to direction b."""
    from scipy.spatial.transform import Rotation

    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    return Rotation.from_rotvec(axis / s * np.arctan2(s, a @ b)).as_matrix()


def load_makehuman(folder: str | Path) -> Template:
    """The full-resolution MakeHuman body in our frame, rest = T-pose, 10-segment weights."""
    folder = Path(folder)
    for name in ("base.obj", "basemesh_vertex_groups.json", "weights.cmu_mb.json"):
        if not (folder / name).is_file():
            raise InputError(folder / name, "MakeHuman file is missing")
    groups = json.loads((folder / "basemesh_vertex_groups.json").read_text())
    all_v, faces = read_obj_group(folder / "base.obj", "body")
    body = _ranges(groups["body"])
    if faces.max() > body.max():
        raise InputError(folder / "base.obj", "body faces use vertices outside the body group")
    world = all_v @ OBJ_TO_WORLD.T
    joints = np.array([world[_ranges(groups[JOINT_CUBES[j]])].mean(0) for j in JOINTS])

    used = np.unique(faces)
    remap = -np.ones(len(all_v), np.int64)
    remap[used] = np.arange(len(used))
    verts = world[used]
    faces = remap[faces]

    bone_w = json.loads((folder / "weights.cmu_mb.json").read_text())["weights"]
    W = np.zeros((len(all_v), len(SEGMENTS)))
    for bone, pairs in bone_w.items():
        if bone not in BONE_TO_SEGMENT:
            raise InputError(folder / "weights.cmu_mb.json", f"bone {bone!r} has no segment")
        p = np.asarray(pairs, dtype=np.float64)
        np.add.at(W[:, SEGMENT_INDEX[BONE_TO_SEGMENT[bone]]], p[:, 0].astype(int), p[:, 1])
    W = W[used]
    empty = W.sum(1) <= 0
    if np.any(empty):  # vertices the rig leaves unweighted follow their nearest weighted neighbour
        from scipy.spatial import cKDTree

        _, nn = cKDTree(verts[~empty]).query(verts[empty])
        W[empty] = W[~empty][nn]
    W /= W.sum(1, keepdims=True)

    verts, joints = _a_to_t_pose(verts, W, joints)
    floor = np.array([0.0, 0.0, verts[:, 2].min()])  # stand the subject on z = 0
    verts, joints = verts - floor, joints - floor
    colors = np.tile(np.array(SKIN_TONE, np.uint8), (len(verts), 1))
    return Template(verts, faces, colors, W, Skeleton(joints), name="makehuman-body",
                    meta={"source": "MakeHuman hm08 base mesh (CC0 1.0)", "units": "mm"})


def _a_to_t_pose(verts, W, joints):
    """Raise both arms to horizontal (upper arm and forearm straight along +-x) by SSD."""
    J = JOINT_INDEX
    new_joints = joints.copy()
    # per-segment affine maps p -> R (p - o) + o'
    R = np.tile(np.eye(3), (len(SEGMENTS), 1, 1))
    o = np.array([joints[J[s.origin]] for s in SEGMENTS])
    o_new = o.copy()
    for side, sign in (("l", -1.0), ("r", 1.0)):
        target = np.array([sign, 0.0, 0.0])
        sh, el, wr = joints[J[f"{side}_shoulder"]], joints[J[f"{side}_elbow"]], joints[J[f"{side}_wrist"]]
        ua, fa = SEGMENT_INDEX[f"{side}_upperarm"], SEGMENT_INDEX[f"{side}_forearm"]
        R[ua] = _align(el - sh, target)
        el_new = sh + R[ua] @ (el - sh)
        R[fa] = _align(wr - el, target)
        o_new[fa] = el_new
        new_joints[J[f"{side}_elbow"]] = el_new
        new_joints[J[f"{side}_wrist"]] = el_new + R[fa] @ (wr - el)
    per_seg = np.einsum("sab,svb->sva", R, verts[None] - o[:, None]) + o_new[:, None]   # (S, V, 3)
    return np.einsum("vs,sva->va", W, per_seg), new_joints


def make_assets(makehuman: str | Path, out: str | Path, *, target_faces: int = BUILD.generic_faces) -> dict:
    """Write ``makehuman_body.npz`` (full resolution) and ``generic_template.npz`` (decimated to about
    ``target_faces`` faces) into ``out`` from the MakeHuman folder; returns their vertex and face counts."""
    out = Path(out)
    body = load_makehuman(makehuman)
    save(body, out / "makehuman_body.npz")
    generic = decimate(body, target_faces, name="generic")
    save(generic, out / "generic_template.npz")
    return {"body_vertices": body.n_vertices, "body_faces": len(body.faces),
            "generic_vertices": generic.n_vertices, "generic_faces": len(generic.faces)}


ASSETS = Path(__file__).resolve().parent / "assets"


def asset_path(name: str) -> Path:
    """The path of asset ``name`` in ``recon/assets``; InputError when it is missing."""
    p = ASSETS / name
    if not p.is_file():
        raise InputError(p, "asset is missing; run `recon make-generic` to make it again")
    return p


def default_template() -> Template:
    """The generic template (``assets/generic_template.npz``) that ``recon build`` starts from."""
    from .template import load

    return load(asset_path("generic_template.npz"))


def default_body() -> Template:
    """The full-resolution MakeHuman body (``assets/makehuman_body.npz``) that ``track synth`` reshapes into a
    subject."""
    from .template import load

    return load(asset_path("makehuman_body.npz"))
