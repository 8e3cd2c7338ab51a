"""Stage one's settings and their defaults, typed once: the functions' keyword defaults and the
`recon` command line both read ``BUILD`` (a frozen ``BuildSettings``)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BuildSettings:
    """What `recon build` / `recon hull` can be told; the defaults are the documented ones."""
    voxel_mm: float = 10.0          # finest voxel of the octree, mm
    photo: bool = True              # photo-consistency carving after the silhouettes
    photo_threshold: float = 8.0    # RMS chromaticity deviation across views (0-255) that carves a voxel
    nonrigid: bool = True           # the non-rigid refinement after the articulated fit
    texture_size: int = 1024        # texture image size in texels (0: vertex colours only)
    bake_min_cos: float = 0.5       # a view colours a surface point only if it sees it within 60 degrees of its normal
    bake_offset_mm: float = 12.0    # texels take their colour where the views agree best within this along the normal (0: at the surface)
    bake_offset_smooth_mm: float = 100.0  # the offsets' agreement averaged over this much of the surface
    generic_faces: int = 8000       # face count of the generic template made from the MakeHuman mesh


BUILD = BuildSettings()
