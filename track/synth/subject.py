"""The synthetic subject: body presets (reshaped MakeHuman bodies), outfits, loose clothing, hair."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from recon.mesh import vertex_normals
from recon.skeleton import JOINT_INDEX, SEGMENTS, Skeleton
from recon.shape import reshape
from recon.template import Template


from .config import BODIES, LOOSE_MM, OUTFITS
from .room import make_room
from .scene import calibration_cameras, wall_palette


def _regions(template: Template) -> dict:
    """Where each garment is on ``template`` (rest pose): boolean (V,) masks and the shirt's checks."""
    v = template.vertices
    J = template.skeleton.rest_joints
    seg = np.argmax(template.weights, axis=1)
    names = np.array([SEGMENTS[s].name for s in seg])
    z = v[:, 2]
    pelvis_z = J[JOINT_INDEX["pelvis"], 2]
    belt_z = pelvis_z + 70
    legs = np.isin(names, ["l_thigh", "r_thigh", "l_shin", "r_shin"]) | ((names == "torso") & (z < belt_z))
    normals = vertex_normals(v, template.faces)
    outward = normals[:, 0] * np.sign(v[:, 0])          # lateral component, away from the midline
    side = legs & (outward > 0.98) & (z < belt_z - 40)  # a stripe down the outer seam of each leg
    belt = (names == "torso") & (z >= belt_z - 30) & (z < belt_z)
    # shirt: torso above the belt and the upper half of the upper arms (short sleeves)
    shirt = (names == "torso") & (z >= belt_z)
    for sname, sh in (("l_upperarm", "l_shoulder"), ("r_upperarm", "r_shoulder")):
        o = J[JOINT_INDEX[sh]]
        e = J[JOINT_INDEX[sname[0] + "_elbow"]]
        t = ((v - o) @ (e - o)) / np.dot(e - o, e - o)
        shirt |= (names == sname) & (t < 0.55)
    # a checked shirt (bands in height and around the body), so that colour carries structure
    # across the body as well as along it; the sleeves check along and around the arm
    thorax = J[JOINT_INDEX["thorax"]]
    around = np.degrees(np.arctan2(v[:, 1] - thorax[1], v[:, 0] - thorax[0]))
    along = z - belt_z
    for sname, sh in (("l_upperarm", "l_shoulder"), ("r_upperarm", "r_shoulder")):
        arm = names == sname
        o = J[JOINT_INDEX[sh]]
        along[arm] = np.abs(v[arm, 0] - o[0])
        around[arm] = np.degrees(np.arctan2(v[arm, 2] - o[2], v[arm, 1] - o[1]))
    checks = ((np.floor(along / 45.0) + np.floor((around + 180.0) / 30.0)).astype(int) % 2) == 0
    # hair: top and back of the head
    head = names == "head"
    top = J[JOINT_INDEX["head"], 2]
    neck_y = J[JOINT_INDEX["thorax"], 1]
    hair = head & ((z > top - 95) | ((v[:, 1] < neck_y - 20) & (z > top - 190)))
    ankle_z = max(J[JOINT_INDEX["l_ankle"], 2], J[JOINT_INDEX["r_ankle"], 2])
    shoes = np.isin(names, ["l_shin", "r_shin"]) & (z < ankle_z + 25)
    return {"names": names, "legs": legs, "side": side, "belt": belt, "shirt": shirt, "checks": checks,
            "hair": hair, "shoes": shoes, "trousers": legs & ~shoes}


def dress(template: Template, rng: np.random.Generator, outfit: str = "default",
          palette: dict | None = None) -> np.ndarray:
    """Clothing-like vertex colours (V, 3) uint8.

    ``default``: a checked shirt, trousers with side stripes and a belt, so colour carries
    structure. ``plain``: one flat, muted shirt over flat trousers of a close shade (low
    contrast). ``wall``: flat shirt and trousers that render like the room's walls and floor
    (``palette``, from wall_palette), so the subject blends into the room."""
    g = _regions(template)
    skin = np.array([214, 170, 140])
    shoes, hair = np.array([35, 28, 26]), np.array([55, 38, 22])
    out = np.tile(skin, (len(template.vertices), 1)).astype(np.float64)
    if outfit == "default":
        shirt_a, shirt_b = np.array([170, 35, 45]), np.array([235, 225, 195])
        trousers, seam, belt = np.array([38, 52, 98]), np.array([200, 200, 210]), np.array([90, 55, 30])
        out[g["legs"]] = trousers
        out[g["side"]] = seam
        out[g["belt"]] = belt
        out[g["shirt"] & g["checks"]] = shirt_a
        out[g["shirt"] & ~g["checks"]] = shirt_b
    else:
        if outfit == "plain":
            shirt, trousers = np.array([112, 120, 108]), np.array([88, 94, 102])
        elif outfit == "wall":
            if palette is None:
                raise ValueError("the 'wall' outfit needs the room's palette")
            shirt, trousers = palette["wall"], palette["floor"]
        else:
            raise ValueError(f"unknown outfit {outfit!r}; choose one of {', '.join(OUTFITS)}")
        out[g["legs"]] = trousers
        out[g["shirt"]] = shirt
    out[g["hair"]] = hair
    out[g["shoes"]] = shoes
    out += rng.normal(0, 1.5, out.shape)  # a little fabric grain; more would be finer than the cameras resolve
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def loosen(template: Template, regions: dict | None = None, mm: dict | None = None) -> np.ndarray:
    """Rest vertices (V, 3) of ``template`` in loose clothing: shirt and trousers pushed out from
    each segment's bone axis (``LOOSE_MM``), the trousers flaring towards the hem; less on the
    inner side of the legs, so the legs do not swallow each other. Skin, hair, shoes stay."""
    g = _regions(template) if regions is None else regions
    mm = LOOSE_MM if mm is None else mm
    v = template.vertices
    J = template.skeleton.rest_joints
    names = g["names"]
    extra = np.zeros(len(v))
    shirt, trousers = g["shirt"], g["trousers"]
    extra[shirt & (names == "torso")] = mm["shirt"]
    extra[shirt & (names != "torso")] = mm["sleeve"]
    extra[trousers & (names == "torso")] = mm["hips"]
    extra[trousers & np.isin(names, ["l_thigh", "r_thigh"])] = mm["thigh"]
    for side in "lr":
        shin = trousers & (names == f"{side}_shin")
        k, a = J[JOINT_INDEX[f"{side}_knee"]], J[JOINT_INDEX[f"{side}_ankle"]]
        t = np.clip(((v[shin] - k) @ (a - k)) / np.dot(a - k, a - k), 0.0, 1.0)
        extra[shin] = mm["shin_knee"] + (mm["shin_hem"] - mm["shin_knee"]) * t
    disp = np.zeros_like(v)
    for s, seg in enumerate(SEGMENTS):
        w = template.weights[:, s]
        use = (w > 0) & (extra > 0)
        if not use.any():
            continue
        o, e = J[JOINT_INDEX[seg.origin]], J[JOINT_INDEX[seg.end]]
        d = (e - o) / np.linalg.norm(e - o)
        r = v[use] - o
        perp = r - (r @ d)[:, None] * d
        unit = perp / np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), 1e-9)
        amount = extra[use]
        if seg.name[2:] in ("thigh", "shin"):  # the inner side of a leg gets a third as much
            lateral = unit[:, 0] * np.sign(o[0])
            amount = amount * (2.0 + np.clip(lateral, -1.0, 1.0)) / 3.0
        disp[use] += w[use, None] * amount[:, None] * unit
    return v + disp


def make_subject(seed: int = 0, *, subdivide: bool = True, body: str = "default", outfit: str = "default",
                 room: list | None = None, cams: list | None = None) -> Template:
    """The synthetic subject: MakeHuman body reshaped (``BODIES[body]``), optionally subdivided
    once, dressed (``outfit``; "wall" matches the colours of ``room``, by default the seed's, as
    ``cams`` see it, by default the default ring: see wall_palette) and, for a loose preset, in
    loose clothing."""
    from recon.generic import default_body

    preset = BODIES[body]
    body_t = replace(reshape(default_body(), preset.shape),
                     name="synthetic-subject" if body == "default" else f"synthetic-subject-{body}")
    if preset.height_mm is not None:
        s = preset.height_mm / height_mm(body_t)
        body_t = Template(body_t.vertices * s, body_t.faces, body_t.colors, body_t.weights,
                          Skeleton(body_t.skeleton.rest_joints * s), name=body_t.name,
                          meta=dict(body_t.meta, scale=float(s)))
    if body != "default":
        body_t = replace(body_t, meta=dict(body_t.meta, body=body))
    if subdivide:
        import trimesh

        v, f, attr = trimesh.remesh.subdivide(body_t.vertices, body_t.faces, vertex_attributes={"w": body_t.weights})
        w = attr["w"] / attr["w"].sum(1, keepdims=True)
        body_t = Template(v, f, np.zeros((len(v), 3), np.uint8), w, body_t.skeleton, name=body_t.name,
                          meta=body_t.meta)
    palette = None
    if outfit == "wall":
        palette = wall_palette(room if room is not None else make_room(np.random.default_rng([seed, 3])),
                               cams if cams is not None else calibration_cameras(), body_t)
    body_t = replace(body_t, colors=dress(body_t, np.random.default_rng([seed, 1]), outfit, palette))
    if outfit != "default":
        body_t = replace(body_t, meta=dict(body_t.meta, outfit=outfit))
    if preset.loose:
        body_t = replace(body_t, vertices=loosen(body_t), meta=dict(body_t.meta, loose_mm=LOOSE_MM))
    if preset.hair_mm > 0:
        v, c = add_hair(body_t, preset.hair_mm)
        body_t = replace(body_t, vertices=v, colors=c, meta=dict(body_t.meta, hair_mm=preset.hair_mm))
    return body_t


def add_hair(template: Template, mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(rest vertices, colours) with a volume of hair: the back and the top of the head pushed out
    along their normals by up to ``mm`` (none on the face), and the hair falling down the back of the
    neck to the shoulder blades; the hair's vertices take the hair colour."""
    v = template.vertices
    J = template.skeleton.rest_joints
    n = vertex_normals(v, template.faces)
    seg = np.argmax(template.weights, axis=1)
    head = seg == [s.name for s in SEGMENTS].index("head")
    neck_z = J[JOINT_INDEX["thorax"], 2]  # the head segment's origin
    amount = np.zeros(len(v))
    # on the head: the back (normal towards -y) and the top, fading towards the face
    amount[head] = mm * np.clip(0.45 - 0.8 * n[head, 1] + 0.35 * n[head, 2], 0.0, 1.0)
    # down the back of the neck and the upper back: fading out 180 mm below the neck joint
    back = (~head) & (v[:, 2] > neck_z - 180.0) & (n[:, 1] < -0.3) & (np.abs(v[:, 0] - J[JOINT_INDEX["thorax"], 0]) < 90)
    fall = np.clip((v[back, 2] - (neck_z - 180.0)) / 180.0, 0.0, 1.0)
    amount[back] = 0.7 * mm * fall * np.clip(-n[back, 1], 0.0, 1.0)
    colours = template.colors.copy()
    colours[amount > 0.25 * mm] = (55, 38, 22)
    return v + amount[:, None] * n, colours


def height_mm(template: Template) -> float:
    """Standing height of a template at rest (the z extent of its mesh), mm."""
    return float(np.ptp(template.vertices[:, 2]))
