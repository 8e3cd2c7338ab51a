"""The subject template: skin mesh, vertex colours, rest skeleton and skin weights.

File format (``.npz``, NumPy's zip of arrays, documented in ``docs/template-format.md``):

=================  ===========  =======================================================
key                shape/dtype  meaning
=================  ===========  =======================================================
``format``         str          ``"gsmocap-template"``
``version``        int          1
``vertices``       (V, 3) f4    rest (T-pose) vertex positions, mm, world frame z-up
``faces``          (F, 3) i4    triangles, counter-clockwise seen from outside
``colors``         (V, 3) u1    RGB vertex colours
``weights``        (V, 10) f4   SSD skin weights over ``segment_names``, rows sum to 1
``rest_joints``    (15, 3) f8   the 15 joint centres at rest, mm, in ``joint_names`` order
``bone_lengths``   (10,) f8     origin-to-end length of each segment, mm (derived, checked)
``joint_names``    (15,) str    must equal ``recon.skeleton.JOINTS``
``segment_names``  (10,) str    must equal ``recon.skeleton.SEGMENT_NAMES``
``name``           str          free text (subject or asset name)
``uvs``            (U, 2) f4    optional: texture coordinates in [0, 1], origin at the image's top-left
``uv_faces``       (F, 3) i4    optional: per face, its corners' indices into ``uvs``
``texture``        (H, W, 3) u1 optional: RGB texture image (row 0 at v = 0)
=================  ===========  =======================================================

The three texture keys come together or not at all; a file without them (version 1 as before)
loads with ``texture=None``.
"""
from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path, write_bytes
from .skeleton import JOINTS, SEGMENT_NAMES, SEGMENTS, Skeleton
from .skinning import check_weights, skin

FORMAT = "gsmocap-template"
VERSION = 1


@dataclass
class Texture:
    """A texture on a template's faces: UVs per face corner and an RGB image.

    ``uvs`` (U, 2) in [0, 1], u across and v down the image (glTF's convention: texel row
    ``v * H``, column ``u * W``); ``uv_faces`` (F, 3) indexes ``uvs``, face for face with the
    template's ``faces`` (a vertex on a seam has one UV per chart)."""
    uvs: np.ndarray
    uv_faces: np.ndarray
    image: np.ndarray

    def __post_init__(self):
        self.uvs = np.asarray(self.uvs, dtype=np.float32)
        self.uv_faces = np.asarray(self.uv_faces, dtype=np.int64)
        self.image = np.asarray(self.image)
        if self.uvs.ndim != 2 or self.uvs.shape[1] != 2 or not np.all(np.isfinite(self.uvs)):
            raise ValueError(f"uvs must be finite (U, 2), got {self.uvs.shape}")
        if self.uvs.size and (self.uvs.min() < -1e-6 or self.uvs.max() > 1 + 1e-6):
            raise ValueError("uvs must lie in [0, 1]")
        if (self.uv_faces.ndim != 2 or self.uv_faces.shape[1] != 3 or self.uv_faces.min(initial=0) < 0
                or self.uv_faces.max(initial=0) >= len(self.uvs)):
            raise ValueError(f"uv_faces must be (F, 3) indices into {len(self.uvs)} uvs")
        if self.image.dtype != np.uint8 or self.image.ndim != 3 or self.image.shape[2] != 3 or min(self.image.shape[:2]) < 1:
            raise ValueError(f"texture image must be (H, W, 3) uint8, got {self.image.shape} {self.image.dtype}")


@dataclass
class Template:
    vertices: np.ndarray   # (V, 3) mm, rest pose
    faces: np.ndarray      # (F, 3) int
    colors: np.ndarray     # (V, 3) uint8
    weights: np.ndarray    # (V, 10)
    skeleton: Skeleton
    name: str = "template"
    meta: dict = field(default_factory=dict)
    texture: Texture | None = None   # optional UV atlas and image (recon build makes one)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.colors = np.asarray(self.colors, dtype=np.uint8)
        v = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.min() < 0 or self.faces.max() >= v:
            raise ValueError(f"faces must be (F, 3) indices into {v} vertices")
        if self.colors.shape != (v, 3):
            raise ValueError(f"colors must be ({v}, 3) uint8, got {self.colors.shape}")
        self.weights = check_weights(self.weights, v)
        if self.texture is not None and self.texture.uv_faces.shape != self.faces.shape:
            raise ValueError(f"texture uv_faces {self.texture.uv_faces.shape} must match faces {self.faces.shape}")

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def posed_vertices(self, poses) -> np.ndarray:
        """(N, V, 3) mm: the skin deformed to each pose (N, 25)."""
        return skin(self.skeleton, self.vertices, self.weights, poses)

    def to_trimesh(self, vertices=None):
        import trimesh

        return trimesh.Trimesh(
            vertices=self.vertices if vertices is None else vertices,
            faces=self.faces,
            vertex_colors=np.c_[self.colors, np.full(len(self.colors), 255, np.uint8)],
            process=False,
        )


# ---------------------------------------------------------------------------------
def save(template: Template, path: str | Path) -> None:
    """Write the template to ``path`` (.npz) atomically."""
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        format=np.array(FORMAT),
        version=np.array(VERSION),
        vertices=template.vertices.astype(np.float32),
        faces=template.faces.astype(np.int32),
        colors=template.colors.astype(np.uint8),
        weights=template.weights.astype(np.float32),
        rest_joints=template.skeleton.rest_joints,
        bone_lengths=np.array([template.skeleton.bone_lengths()[s] for s in SEGMENT_NAMES]),
        joint_names=np.array(JOINTS),
        segment_names=np.array(SEGMENT_NAMES),
        name=np.array(template.name),
        meta=np.array(json.dumps(template.meta)),
        **({} if template.texture is None else {"uvs": template.texture.uvs.astype(np.float32),
                                                "uv_faces": template.texture.uv_faces.astype(np.int32),
                                                "texture": template.texture.image}),
    )
    write_bytes(path, buf.getvalue())


def load(path: str | Path) -> Template:
    """Read a template written by :func:`save`; InputError naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "template file is missing")
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # zipfile/format errors
        raise InputError(path, f"not a template file ({e.__class__.__name__}: {e})") from None
    with z:
        keys = set(z.files)
        need = {"format", "version", "vertices", "faces", "colors", "weights", "rest_joints", "joint_names", "segment_names"}
        if not need <= keys:
            raise InputError(path, f"template is missing {sorted(need - keys)}")
        if str(z["format"]) != FORMAT:
            raise InputError(path, f"format is {str(z['format'])!r}, expected {FORMAT!r}")
        if int(z["version"]) > VERSION:
            raise InputError(path, f"template version {int(z['version'])} is newer than this toolkit ({VERSION})")
        if tuple(z["joint_names"].tolist()) != JOINTS or tuple(z["segment_names"].tolist()) != SEGMENT_NAMES:
            raise InputError(path, "the template's skeleton does not match this toolkit's 10-segment, 15-joint skeleton")
        tex_keys = {"uvs", "uv_faces", "texture"} & keys
        if tex_keys and tex_keys != {"uvs", "uv_faces", "texture"}:
            raise InputError(path, f"texture is incomplete: has {sorted(tex_keys)}, needs uvs, uv_faces and texture")
        try:
            skel = Skeleton(z["rest_joints"])
            t = Template(
                vertices=z["vertices"], faces=z["faces"], colors=z["colors"], weights=z["weights"],
                skeleton=skel, name=str(z["name"]) if "name" in keys else path.stem,
                meta=json.loads(str(z["meta"])) if "meta" in keys else {},
                texture=Texture(z["uvs"], z["uv_faces"], z["texture"]) if tex_keys else None,
            )
        except ValueError as e:
            raise InputError(path, str(e)) from None
        if "bone_lengths" in keys:
            stored = np.asarray(z["bone_lengths"], dtype=np.float64)
            derived = np.array([skel.bone_lengths()[s] for s in SEGMENT_NAMES])
            if stored.shape != derived.shape or not np.allclose(stored, derived, atol=1e-3):
                raise InputError(path, "bone_lengths disagree with rest_joints (file edited by hand?)")
    return t


# ---------------------------------------------------------------------------------
def export_ply(template: Template, path: str | Path, *, vertices=None) -> None:
    """PLY with per-vertex colours (opens in MeshLab)."""
    mesh = template.to_trimesh(vertices)
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type="ply")


# glTF is metres, +Y up, +Z forward, -X right: ours (x right, y forward, z up, mm) maps by
_TO_GLTF = np.array([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]]) * 1e-3


def split_corners(template: Template) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertex index (K,), uv index (K,), faces (F, 3) into K): one vertex per distinct
    (vertex, UV) corner pair, as glTF and most viewers need (a vertex on a seam is copied)."""
    tex = template.texture
    pairs = np.stack([template.faces.ravel(), tex.uv_faces.ravel()], axis=1)
    uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
    return uniq[:, 0], uniq[:, 1], inv.reshape(-1, 3)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def export_glb(template: Template, path: str | Path, *, poses: np.ndarray | None = None, fps: float = 30.0) -> None:
    """Binary glTF 2.0 with the skin: 10 joints, weights, inverse bind matrices (opens in Blender);
    with the texture as its base colour when the template has one, else vertex colours. With
    ``poses (F, 25)``: an animation ("motion", ``fps`` frames a second) that moves the skeleton's
    nodes through them (each segment's rotation, the root's translation), so the subject plays the
    tracked motion."""
    tex = template.texture
    if tex is not None:
        vi, ui, tri = split_corners(template)
    else:
        vi, ui, tri = np.arange(template.n_vertices), None, template.faces
    V = (template.vertices[vi] @ _TO_GLTF.T).astype(np.float32)
    # glTF allows at most 4 influences per vertex in JOINTS_0/WEIGHTS_0: keep the 4 largest.
    W = template.weights[vi]
    order = np.argsort(-W, axis=1)[:, :4]
    wts = np.take_along_axis(W, order, axis=1).astype(np.float32)
    wts /= wts.sum(1, keepdims=True)
    joints = order.astype(np.uint8)
    faces = np.asarray(tri).astype(np.uint32).ravel()

    origins = template.skeleton.rest_origins @ _TO_GLTF.T
    ibm = np.zeros((len(SEGMENTS), 4, 4), np.float32)
    for s in range(len(SEGMENTS)):
        m = np.eye(4)
        m[:3, 3] = -origins[s]
        ibm[s] = m.T  # glTF matrices are column-major

    blobs: list[bytes] = []
    views, accessors = [], []

    def add(arr: np.ndarray, ctype: int, atype: str, target: int | None, minmax: bool = False):
        data = np.ascontiguousarray(arr).tobytes()
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * ((-len(data)) % 4))
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": atype}
        if minmax:
            acc["min"] = arr.min(0).astype(float).tolist()
            acc["max"] = arr.max(0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    FLOAT, UBYTE, UINT = 5126, 5121, 5125
    a_pos = add(V, FLOAT, "VEC3", 34962, minmax=True)
    attributes = {"POSITION": a_pos}
    if tex is None:
        attributes["COLOR_0"] = add(template.colors[vi].astype(np.float32) / 255.0, FLOAT, "VEC3", 34962)
    else:   # glTF multiplies COLOR_0 into the texture: the texture alone
        attributes["TEXCOORD_0"] = add(tex.uvs[ui].astype(np.float32), FLOAT, "VEC2", 34962)
    a_jnt = add(joints, UBYTE, "VEC4", 34962)
    a_wts = add(wts, FLOAT, "VEC4", 34962)
    a_idx = add(faces, UINT, "SCALAR", 34963)
    a_ibm = add(ibm.reshape(len(SEGMENTS), 16), FLOAT, "MAT4", None)
    attributes.update({"JOINTS_0": a_jnt, "WEIGHTS_0": a_wts})
    material = {"name": "vertex_colour", "pbrMetallicRoughness": {
        "baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0, "roughnessFactor": 1.0}}
    extra = {}
    if tex is not None:
        png = _png(tex.image)
        offset = sum(len(b) for b in blobs)
        blobs.append(png + b"\0" * ((-len(png)) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(png)})
        extra = {"images": [{"bufferView": len(views) - 1, "mimeType": "image/png"}],
                 "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
                 "textures": [{"sampler": 0, "source": 0}]}
        material = {"name": "texture", "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}}

    animations = []
    if poses is not None:
        animations = [_animation(template, np.asarray(poses, np.float64), fps, add, FLOAT)]
    nodes = []
    for s, seg in enumerate(SEGMENTS):
        t = origins[s] - (origins[seg.parent] if seg.parent >= 0 else 0.0)
        nodes.append({"name": seg.name, "translation": t.tolist(),
                      "children": [c for c, cs in enumerate(SEGMENTS) if cs.parent == s]})
    for n in nodes:
        if not n["children"]:
            del n["children"]
    body = len(nodes)
    nodes.append({"name": template.name, "mesh": 0, "skin": 0})
    doc = {
        "asset": {"version": "2.0", "generator": "gsmocap recon.template"},
        "scene": 0,
        "scenes": [{"nodes": [0, body]}],
        "nodes": nodes,
        "meshes": [{"name": template.name, "primitives": [{
            "attributes": attributes, "indices": a_idx, "material": 0}]}],
        "materials": [material],
        **extra,
        "skins": [{"name": "skeleton", "joints": list(range(len(SEGMENTS))), "skeleton": 0,
                   "inverseBindMatrices": a_ibm}],
        **({"animations": animations} if animations else {}),
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": sum(len(b) for b in blobs)}],
    }
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    out = struct.pack("<III", 0x46546C67, 2, total)
    out += struct.pack("<II", len(js), 0x4E4F534A) + js
    out += struct.pack("<II", len(binary), 0x004E4942) + binary
    write_bytes(path, out)


def _animation(template: Template, poses: np.ndarray, fps: float, add, FLOAT: int) -> dict:
    """The glTF animation of ``poses``: per segment node a rotation (its local rotation, in glTF's
    axes), and the root's translation; linear interpolation between frames."""
    from scipy.spatial.transform import Rotation

    from .skeleton import ROOT_TRANSLATION, segment_rotations

    if poses.ndim != 2 or poses.shape[1] != 25 or len(poses) == 0 or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses must be (F, 25) finite with F >= 1, got {poses.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    C = _TO_GLTF * 1e3                                   # the axes change (a rotation), without the mm -> m
    rot = C[None, None] @ segment_rotations(poses) @ C.T[None, None]     # (F, 10, 3, 3) in glTF axes
    times = (np.arange(len(poses)) / fps).astype(np.float32)
    a_t = add(times[:, None], FLOAT, "SCALAR", None, minmax=True)
    samplers, channels = [], []
    for s in range(len(SEGMENTS)):
        q = Rotation.from_matrix(rot[:, s]).as_quat().astype(np.float32)     # x, y, z, w as glTF wants
        samplers.append({"input": a_t, "output": add(q, FLOAT, "VEC4", None), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": s, "path": "rotation"}})
    root = (poses[:, ROOT_TRANSLATION] @ _TO_GLTF.T).astype(np.float32)
    samplers.append({"input": a_t, "output": add(root, FLOAT, "VEC3", None), "interpolation": "LINEAR"})
    channels.append({"sampler": len(samplers) - 1, "target": {"node": 0, "path": "translation"}})
    return {"name": "motion", "samplers": samplers, "channels": channels}


def export_obj(template: Template, path: str | Path, *, vertices=None) -> list[Path]:
    """Wavefront OBJ of the rest mesh (or ``vertices``): with the texture, an MTL beside it
    (``<stem>.mtl``) and the image (``<stem>_texture.png``); without, vertex colours as the
    common ``v x y z r g b`` extension. Returns the files written."""
    from .fileio import write_text

    path = Path(path)
    V = template.vertices if vertices is None else np.asarray(vertices)
    lines = [f"# {template.name}: gsmocap template, mm, z up"]
    written = [path]
    if template.texture is not None:
        mtl, png = path.with_suffix(".mtl"), path.with_name(path.stem + "_texture.png")
        lines += [f"mtllib {mtl.name}", "usemtl skin"]
        lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in V]
        # OBJ's v runs up the image, ours down
        lines += [f"vt {u:.6f} {1.0 - v:.6f}" for u, v in template.texture.uvs]
        lines += [f"f {a + 1}/{p + 1} {b + 1}/{q + 1} {c + 1}/{r + 1}"
                  for (a, b, c), (p, q, r) in zip(template.faces, template.texture.uv_faces)]
        write_bytes(png, _png(template.texture.image))
        write_text(mtl, f"newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n")
        written += [mtl, png]
    else:
        c = template.colors / 255.0
        lines += [f"v {x:.4f} {y:.4f} {z:.4f} {r:.4f} {g:.4f} {b:.4f}" for (x, y, z), (r, g, b) in zip(V, c)]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in template.faces]
    write_text(path, "\n".join(lines) + "\n")
    return written
