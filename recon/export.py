"""Templates out to the formats other tools open: PLY (vertex colours), glTF binary (textured, optionally
animated by a track run's motion: Blender, three.js) and OBJ/MTL with a PNG texture."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .fileio import atomic_path, write_bytes
from .skeleton import SEGMENTS
from .template import Template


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
    # glTF allows at most 4 influences per vertex in JOINTS_0/WEIGHTS_0: keep the 4 largest.
    W = template.weights[vi]
    order = np.argsort(-W, axis=1)[:, :4]
    wts = np.take_along_axis(W, order, axis=1).astype(np.float32)
    wts /= wts.sum(1, keepdims=True)
    origins = template.skeleton.rest_origins @ _TO_GLTF.T
    ibm = np.zeros((len(SEGMENTS), 4, 4), np.float32)
    for s in range(len(SEGMENTS)):
        m = np.eye(4)
        m[:3, 3] = -origins[s]
        ibm[s] = m.T  # glTF matrices are column-major

    buf = _GlbBuffer()
    attributes = {"POSITION": buf.add((template.vertices[vi] @ _TO_GLTF.T).astype(np.float32), FLOAT, "VEC3", 34962,
                                      minmax=True)}
    if tex is None:
        attributes["COLOR_0"] = buf.add(template.colors[vi].astype(np.float32) / 255.0, FLOAT, "VEC3", 34962)
    else:   # glTF multiplies COLOR_0 into the texture: the texture alone
        attributes["TEXCOORD_0"] = buf.add(tex.uvs[ui].astype(np.float32), FLOAT, "VEC2", 34962)
    a_jnt = buf.add(order.astype(np.uint8), UBYTE, "VEC4", 34962)
    a_wts = buf.add(wts, FLOAT, "VEC4", 34962)
    a_idx = buf.add(np.asarray(tri).astype(np.uint32).ravel(), UINT, "SCALAR", 34963)
    a_ibm = buf.add(ibm.reshape(len(SEGMENTS), 16), FLOAT, "MAT4", None)
    attributes.update({"JOINTS_0": a_jnt, "WEIGHTS_0": a_wts})
    material = {"name": "vertex_colour", "pbrMetallicRoughness": {
        "baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0, "roughnessFactor": 1.0}}
    extra = {}
    if tex is not None:
        extra = {"images": [{"bufferView": buf.add_bytes(_png(tex.image)), "mimeType": "image/png"}],
                 "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
                 "textures": [{"sampler": 0, "source": 0}]}
        material = {"name": "texture", "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}}
    animations = [] if poses is None else [_animation(template, np.asarray(poses, np.float64), fps, buf.add, FLOAT)]
    nodes = _skeleton_nodes(origins)
    nodes.append({"name": template.name, "mesh": 0, "skin": 0})
    doc = {
        "asset": {"version": "2.0", "generator": "gsmocap recon.template"},
        "scene": 0,
        "scenes": [{"nodes": [0, len(nodes) - 1]}],
        "nodes": nodes,
        "meshes": [{"name": template.name, "primitives": [{
            "attributes": attributes, "indices": a_idx, "material": 0}]}],
        "materials": [material],
        **extra,
        "skins": [{"name": "skeleton", "joints": list(range(len(SEGMENTS))), "skeleton": 0,
                   "inverseBindMatrices": a_ibm}],
        **({"animations": animations} if animations else {}),
        "accessors": buf.accessors,
        "bufferViews": buf.views,
        "buffers": [{"byteLength": buf.size}],
    }
    write_bytes(path, buf.glb(doc))


FLOAT, UBYTE, UINT = 5126, 5121, 5125      # glTF component types


class _GlbBuffer:
    """A glTF binary buffer being filled: its chunks (each padded to 4 bytes), buffer views and
    accessors."""

    def __init__(self):
        self.blobs: list[bytes] = []
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    @property
    def size(self) -> int:
        """Bytes in the buffer so far."""
        return sum(len(b) for b in self.blobs)

    def add_bytes(self, data: bytes, target: int | None = None) -> int:
        """Append ``data`` as a buffer view; returns the view's index."""
        offset = self.size
        self.blobs.append(data + b"\0" * ((-len(data)) % 4))
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        return len(self.views) - 1

    def add(self, arr: np.ndarray, ctype: int, atype: str, target: int | None, minmax: bool = False) -> int:
        """Append ``arr`` (count, ...) as an accessor of component type ``ctype`` and type ``atype``
        (with its min and max when ``minmax``); returns the accessor's index."""
        acc = {"bufferView": self.add_bytes(np.ascontiguousarray(arr).tobytes(), target), "componentType": ctype,
               "count": int(arr.shape[0]), "type": atype}
        if minmax:
            acc["min"] = arr.min(0).astype(float).tolist()
            acc["max"] = arr.max(0).astype(float).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def glb(self, doc: dict) -> bytes:
        """The .glb file: header, the JSON chunk ``doc`` and the binary chunk."""
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * ((-len(js)) % 4)
        binary = b"".join(self.blobs)
        out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(binary))
        out += struct.pack("<II", len(js), 0x4E4F534A) + js
        return out + struct.pack("<II", len(binary), 0x004E4942) + binary


def _skeleton_nodes(origins: np.ndarray) -> list[dict]:
    """The skeleton's glTF nodes: one per segment, translated from its parent by the rest
    ``origins`` (10, 3) (glTF axes), with its children."""
    nodes = []
    for s, seg in enumerate(SEGMENTS):
        t = origins[s] - (origins[seg.parent] if seg.parent >= 0 else 0.0)
        children = [c for c, cs in enumerate(SEGMENTS) if cs.parent == s]
        nodes.append({"name": seg.name, "translation": t.tolist(), **({"children": children} if children else {})})
    return nodes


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
                  for (a, b, c), (p, q, r) in zip(template.faces, template.texture.uv_faces, strict=True)]
        write_bytes(png, _png(template.texture.image))
        write_text(mtl, f"newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n")
        written += [mtl, png]
    else:
        c = template.colors / 255.0
        lines += [f"v {x:.4f} {y:.4f} {z:.4f} {r:.4f} {g:.4f} {b:.4f}" for (x, y, z), (r, g, b) in zip(V, c, strict=True)]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in template.faces]
    write_text(path, "\n".join(lines) + "\n")
    return written
