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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import write_bytes
from .skeleton import JOINTS, SEGMENT_NAMES, Skeleton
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


@dataclass(frozen=True)
class Template:
    """A subject template: rest-pose (T-pose) ``vertices`` (V, 3) float64 mm, ``faces`` (F, 3) int64,
    ``colors`` (V, 3) uint8, skin ``weights`` (V, 10) over the segments, the rest ``skeleton`` and an optional
    ``texture``; checked on creation, immutable (a changed one is a new one, ``dataclasses.replace``)."""
    vertices: np.ndarray   # (V, 3) mm, rest pose
    faces: np.ndarray      # (F, 3) int
    colors: np.ndarray     # (V, 3) uint8
    weights: np.ndarray    # (V, 10)
    skeleton: Skeleton
    name: str = "template"
    meta: dict = field(default_factory=dict)
    texture: Texture | None = None   # optional UV atlas and image (recon build makes one)

    def __post_init__(self):
        # frozen: a changed template is a new one (dataclasses.replace), validated again
        object.__setattr__(self, "vertices", np.asarray(self.vertices, dtype=np.float64))
        object.__setattr__(self, "faces", np.asarray(self.faces, dtype=np.int64))
        c = np.asarray(self.colors)
        if c.dtype != np.uint8 and c.size and not (np.all(np.isfinite(c)) and c.min() >= 0 and c.max() <= 255):
            raise ValueError(f"colors must be 0..255, got values from {np.nanmin(c):g} to {np.nanmax(c):g}")
        object.__setattr__(self, "colors", c.astype(np.uint8))
        object.__setattr__(self, "meta", dict(self.meta))
        v = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {self.vertices.shape}")
        if not np.all(np.isfinite(self.vertices)):
            raise ValueError("vertices must be finite (a vertex holds nan or inf)")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.min() < 0 or self.faces.max() >= v:
            raise ValueError(f"faces must be (F, 3) indices into {v} vertices")
        if self.colors.shape != (v, 3):
            raise ValueError(f"colors must be ({v}, 3) uint8, got {self.colors.shape}")
        object.__setattr__(self, "weights", check_weights(self.weights, v))
        if self.texture is not None and self.texture.uv_faces.shape != self.faces.shape:
            raise ValueError(f"texture uv_faces {self.texture.uv_faces.shape} must match faces {self.faces.shape}")

    @property
    def n_vertices(self) -> int:
        """The number of vertices V."""
        return len(self.vertices)

    def posed_vertices(self, poses) -> np.ndarray:
        """(N, V, 3) mm: the skin deformed to each pose (N, 25)."""
        return skin(self.skeleton, self.vertices, self.weights, poses)

    def to_trimesh(self, vertices=None):
        """An unprocessed trimesh.Trimesh of the faces and vertex colours, at the rest vertices or at ``vertices``
        (V, 3) mm when given."""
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


