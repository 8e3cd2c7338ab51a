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

import importlib

# name -> the submodule that defines it; imported on first use (PEP 562), so that reading
# SynthConfig's defaults (the CLI's parser) does not load the renderer and the body builder
_WHERE = {
    "config": ("A_POSE_DEG", "BODIES", "CAPTURE_POSES", "OUTFITS", "Body", "SynthConfig", "capture_pose"),
    "folder": ("SYNTH_ENTRIES", "inspect_folder"),
    "room": ("make_props", "make_room"),
    "scene": ("SceneRenderer", "wall_palette"),
    "sequence": ("make_motion", "prepare", "render_sequence", "synthesize"),
    "subject": ("add_hair", "dress", "height_mm", "loosen", "make_subject"),
}
_MODULE = {name: mod for mod, names in _WHERE.items() for name in names}
__all__ = sorted(_MODULE)


def __getattr__(name: str):
    if name in _MODULE:
        return getattr(importlib.import_module(f"{__name__}.{_MODULE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
