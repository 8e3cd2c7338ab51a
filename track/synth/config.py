"""The settings of a synthetic sequence (SynthConfig) and the subject's capture pose."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from recon.errors import InputError

if TYPE_CHECKING:                 # the CLI's parser reads SynthConfig's defaults: keep this import light
    from recon.skeleton import Skeleton


@dataclass
class SynthConfig:
    """The settings of a synthetic sequence: length, camera ring (``radius`` and ``camera_height`` in mm), image
    size in px, fov in degrees, fps, motion ("walk" or a BVH path), seed, the capture's imperfections
    (illumination change, camera gain, noise in grey levels, JPEG quality, 0 for PNG) and the subject and scene
    (body, outfit, shadow, background change, capture pose)."""
    frames: int = 60
    cameras: int = 4
    width: int = 656
    height: int = 490
    fov_deg: float = 50.0
    radius: float = 4000.0          # mm, camera ring
    camera_height: float = 2000.0   # mm
    fps: float = 60.0
    motion: str = "walk"            # "walk" or a BVH path
    motion_start: float | str = "auto"  # s skipped at the start of a BVH clip, or "auto": its walk
    seed: int = 0
    illumination_change: bool = True
    camera_gain: bool = True
    noise_sigma: float = 2.0        # grey levels; 0 switches noise off
    jpeg_quality: int = 90          # 0 writes PNG frames instead
    # added later; at their defaults they leave the digest and every written byte as before
    body: str = "default"           # a name in BODIES
    outfit: str = "default"         # a name in OUTFITS
    shadow: bool = False            # the subject casts shadows (not in background/*.png)
    background_change: bool = False  # props absent from / moved in background/*.png, gain drift
    capture_pose: str = "t"         # the pose of the capture for recon build (tpose/): "t" or "a" (arms hanging)

    def check(self) -> None:
        """ValueError for a setting out of range; InputError when the motion is neither "walk" nor an existing file."""
        if self.frames < 1 or self.cameras < 1:
            raise ValueError("frames and cameras must be at least 1")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError(f"image size must be 16x16 to 8192x8192, got {self.width}x{self.height}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError("jpeg_quality must be 0 (PNG) to 100")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be a positive number, got {self.fps}")
        if not (np.isfinite(self.fov_deg) and 5.0 <= self.fov_deg <= 150.0):
            raise ValueError(f"fov must be between 5 and 150 degrees (a pinhole camera), got {self.fov_deg}")
        if not (np.isfinite(self.radius) and self.radius >= 1000.0):
            raise ValueError(f"camera ring radius must be at least 1000 mm (the subject must fit), got {self.radius}")
        if not (np.isfinite(self.camera_height) and 0.0 < self.camera_height <= 10000.0):
            raise ValueError(f"camera height must be in (0, 10000] mm, got {self.camera_height}")
        if not (np.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise must be >= 0 grey levels, got {self.noise_sigma}")
        if self.body not in BODIES:
            raise ValueError(f"unknown body {self.body!r}; choose one of {', '.join(BODIES)}")
        if self.capture_pose not in CAPTURE_POSES:
            raise ValueError(f"unknown capture pose {self.capture_pose!r}; choose one of {', '.join(CAPTURE_POSES)}")
        if self.outfit not in OUTFITS:
            raise ValueError(f"unknown outfit {self.outfit!r}; choose one of {', '.join(OUTFITS)}")
        if self.motion != "walk" and not Path(self.motion).is_file():
            raise InputError(self.motion, "motion must be 'walk' or an existing BVH file")

    def as_dict(self) -> dict:
        """The settings, less the later fields that are at their defaults (so a default
        config gives the same digest, .synth-config.json and meta.json as before they existed)."""
        d = asdict(self)
        for k, v in LATER_DEFAULTS.items():
            if d[k] == v:
                del d[k]
        return d

    def digest(self) -> str:
        """16 hex digits of the SHA-1 of the settings (``as_dict``, a BVH motion by the SHA-1 of its bytes): what
        identifies a rendered sequence."""
        d = self.as_dict()
        if d["motion"] != "walk":
            p = Path(d["motion"])
            d["motion"] = hashlib.sha1(p.read_bytes()).hexdigest()
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


LATER_DEFAULTS = {"body": "default", "outfit": "default", "shadow": False, "background_change": False,
                  "capture_pose": "t"}

# The capture's pose: "t" the rest T-pose; "a" arms hanging 50 degrees below the horizontal,
# elbows a little bent, feet a little apart (as many people stand for a scan)
CAPTURE_POSES = ("t", "a")
A_POSE_DEG = {"l_shoulder_ry": -50.0, "r_shoulder_ry": 50.0, "l_elbow": 12.0, "r_elbow": 12.0,
              "l_hip_ry": 4.0, "r_hip_ry": -4.0}


def capture_pose(skeleton: Skeleton, kind: str = "t") -> np.ndarray:
    """(25,) the pose of the subject in the capture for recon build (see CAPTURE_POSES)."""
    from recon.skeleton import DOF_INDEX

    p = skeleton.rest_pose()
    if kind == "a":
        for name, deg in A_POSE_DEG.items():
            p[DOF_INDEX[name]] = np.radians(deg)
    elif kind != "t":
        raise ValueError(f"unknown capture pose {kind!r}")
    return p


# --- the subject ---------------------------------------------------------------------
# per segment: (length factor along the bone, girth factor across it)
SUBJECT_SHAPE = {
    "torso": (1.05, 1.12), "head": (1.02, 1.04),
    "l_upperarm": (1.07, 1.12), "r_upperarm": (1.07, 1.12),
    "l_forearm": (1.05, 1.08), "r_forearm": (1.05, 1.08),
    "l_thigh": (1.07, 1.12), "r_thigh": (1.07, 1.12),
    "l_shin": (1.05, 1.06), "r_shin": (1.05, 1.06),
}


def _both(shape: dict) -> dict:
    """Per-limb factors given once ("upperarm") for both sides ("l_upperarm", "r_upperarm")."""
    out = {}
    for k, v in shape.items():
        if k in ("torso", "head"):
            out[k] = v
        else:
            out["l_" + k] = out["r_" + k] = v
    return out


@dataclass(frozen=True)
class Body:
    """A body preset: reshape factors (relative to the MakeHuman body), then optionally a
    uniform scale to a standing height, and optionally loose clothing (see ``loosen``)."""
    shape: dict
    height_mm: float | None = None  # None: the height the reshape gives
    loose: bool = False
    about: str = ""
    hair_mm: float = 0.0            # long hair / a hat: volume on the top and back of the head (see add_hair)


BODIES = {
    "default": Body(SUBJECT_SHAPE, None, False, "legs and arms 5-7 % longer, torso and limbs 6-12 % thicker"),
    "short-slim": Body(_both({"torso": (1.0, 0.90), "head": (1.0, 0.97), "upperarm": (1.0, 0.86),
                              "forearm": (1.0, 0.88), "thigh": (1.02, 0.86), "shin": (1.02, 0.90)}),
                       1570.0, False, "short, narrow torso, thin limbs"),
    "tall": Body(_both({"torso": (1.04, 1.0), "head": (1.0, 1.0), "upperarm": (1.06, 0.96),
                        "forearm": (1.05, 0.96), "thigh": (1.08, 0.96), "shin": (1.08, 0.96)}),
                 1950.0, False, "tall, long-legged, lean"),
    "heavy": Body(_both({"torso": (1.0, 1.45), "head": (1.0, 1.08), "upperarm": (1.0, 1.38),
                         "forearm": (1.0, 1.22), "thigh": (1.0, 1.42), "shin": (1.0, 1.22)}),
                  1680.0, False, "broad torso, thick limbs"),
    "loose": Body(SUBJECT_SHAPE, None, True, "the default body in loose clothing: wide shirt, flared trousers"),
    # a child's proportions: a large head, short legs, a narrow build, 1.2 m
    "child": Body(_both({"torso": (0.92, 0.96), "head": (1.28, 1.26), "upperarm": (0.92, 0.92),
                         "forearm": (0.92, 0.92), "thigh": (0.86, 0.96), "shin": (0.86, 0.96)}),
                  1200.0, False, "a child of 1.2 m: large head, short legs, narrow build"),
    "hair": Body(SUBJECT_SHAPE, None, False, "the default body with long hair gathered at the back and on top",
                 hair_mm=45.0),
}

# Scenes: settings of the room and the capture that the benchmarks name. "hard": the subject's
# shadow on the floor, props absent from / moved in the background images and camera gain drift,
# clothing close to the wall colours.
SCENES = {"plain": {}, "hard": {"shadow": True, "background_change": True, "outfit": "wall"}}

# Outfits: every one dresses both legs alike (the default's seam stripe runs down the outer
# side of each leg). "wall" takes its colours from the room (see wall_palette).
OUTFITS = ("default", "plain", "wall")

# Loose clothing: mm added outward from the bone axis (before any blending by skin weights)
LOOSE_MM = {"shirt": 26.0, "sleeve": 18.0, "hips": 22.0, "thigh": 24.0, "shin_knee": 24.0, "shin_hem": 45.0}
