"""`track synth`: a synthetic multi-view benchmark with exact ground truth.

The subject is the full-resolution MakeHuman body reshaped to other proportions (longer
legs and arms, broader torso and limbs) and dressed by vertex colour (striped shirt,
trousers with side stripes and a belt, skin, hair, shoes), so it is *not* the generic
template. It moves by a retargeted BVH clip or the procedural walk, and is rendered
with pyrender (lit, shaded; OpenGL offscreen, OSMesa or EGL) inside a textured room,
with per-camera gain and colour cast, a slow change of illumination, sensor noise and
JPEG compression, each switchable. For a harder, more varied benchmark: other bodies
(``BODIES``: short and slim, tall, heavy, loose clothing), outfits (``OUTFITS``: plain, in the
room's colours), the subject's shadows, and a live room that differs from the background
images (boxes added or moved, gain drift). The output is the layout read by
``track.sequence.open_sequence``, plus ``gt/masks`` (the subject's true silhouettes),
``gt/subject_tpose.ply`` and ``gt/subject.npz`` (the true mesh and rest skeleton).

Everything random is drawn from ``numpy.random.default_rng`` seeded by ``seed``;
sensor noise of frame ``k``, camera ``c`` uses the seed ``(seed, k, c)``, so a resumed
run writes the same bytes as an uninterrupted one.
"""
from __future__ import annotations

from .config import A_POSE_DEG, BODIES, CAPTURE_POSES, OUTFITS, Body, SynthConfig, capture_pose
from .folder import SYNTH_ENTRIES, inspect_folder
from .room import make_props, make_room
from .scene import SceneRenderer, wall_palette
from .sequence import make_motion, prepare, render_sequence, synthesize
from .subject import add_hair, dress, height_mm, loosen, make_subject

__all__ = ["A_POSE_DEG", "BODIES", "CAPTURE_POSES", "OUTFITS", "SYNTH_ENTRIES", "Body", "SceneRenderer", "SynthConfig",
           "add_hair", "capture_pose", "dress", "height_mm", "inspect_folder", "loosen", "make_motion", "make_props",
           "make_room", "make_subject", "prepare", "render_sequence", "synthesize", "wall_palette"]
