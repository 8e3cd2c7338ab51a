"""`recon build`: from a calibrated T-pose capture to a baked subject template, automatically.

    voxel colouring -> hull mesh -> proportions, rigid ICP, articulated ICP, pose and proportions
    to the silhouettes, non-rigid -> colour baking (vertex colours, UV atlas and texture)
    -> template (.npz), PLY, GLB, OBJ (+ MTL and texture PNG), hull PLYs, contact sheet, build report

Every output is written atomically and the template last, so a build that fails part-way
leaves no template behind.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from .bake import bake_colours
from .capture import Capture, load_capture
from .errors import InputError
from .export import export_glb, export_obj, export_ply
from .fileio import atomic_path, staging_folder, write_image, write_text
from .quality import hull_distance, low_iou_warnings, silhouette_ious
from .raster import rasterize
from .progress import teller
from .register import register
from .settings import BUILD
from .silhouette import supported_masks
from .template import Template, save
from .texture import bake_texture, make_atlas
from .voxels import Hull, export_voxels_ply, to_mesh, voxel_colouring

PERSON_HEIGHT_MM = (1000.0, 2400.0)


def hull_inside(hull: Hull):
    """A function ``inside(points (N, 3) mm) -> (N,) bool``: whether each point falls in an occupied voxel of
    ``hull`` (the nearest voxel centre; outside the grid is outside)."""
    def inside(p: np.ndarray) -> np.ndarray:
        idx = np.rint((np.asarray(p) - hull.origin) / hull.voxel_mm).astype(int)
        ok = np.all((idx >= 0) & (idx < np.array(hull.occupied.shape)), axis=1)
        out = np.zeros(len(idx), bool)
        out[ok] = hull.occupied[tuple(idx[ok].T)]
        return out
    return inside


def check_voxel_size(where: str | Path, voxel_mm: float, photo_threshold: float = BUILD.photo_threshold) -> None:
    """InputError naming ``where`` unless the finest voxel is 1 to 100 mm and the photo-consistency
    threshold a positive number (`build` and `hull`)."""
    if not (np.isfinite(voxel_mm) and 1.0 <= voxel_mm <= 100.0):
        raise InputError(where, f"voxel size must be 1 to 100 mm, got {voxel_mm}")
    if not (np.isfinite(photo_threshold) and photo_threshold > 0):
        raise InputError(where, f"--photo-threshold must be a positive number, got {photo_threshold}")


def reconstruct_hull(cap: Capture, *, voxel_mm: float = BUILD.voxel_mm, photo: bool = BUILD.photo,
                     photo_threshold: float = BUILD.photo_threshold,
                     min_views: int | None = None, quiet: bool = False):
    """Voxel colouring of a capture: (hull, its surface mesh); the hull's stats gain the time and
    the silhouette IoU of the mesh's projection in every view."""
    t0 = time.perf_counter()

    hull = voxel_colouring(cap.cameras, cap.images, cap.masks, voxel_mm=voxel_mm, photo=photo,
                           photo_threshold=photo_threshold, names=[str(p) for p in cap.paths],
                           min_views=min_views, say=teller(quiet=quiet))
    mesh = to_mesh(hull)
    hull.stats["seconds"] = round(time.perf_counter() - t0, 2)
    hull.stats["silhouette_iou"] = {k: round(v, 4) for k, v in
                                    silhouette_ious(mesh.vertices, mesh.faces, cap.cameras, cap.masks).items()}
    return hull, mesh


def contact_sheet(cap: Capture, vertices: np.ndarray, template: Template, *, scale: float = 0.5) -> np.ndarray:
    """Each view beside the baked template drawn over it, one row per view."""
    rows = []
    for cam, img in zip(cap.cameras, cap.images, strict=True):
        r = rasterize(cam, vertices, template.faces, template.colors.astype(np.float32))
        over = img.copy()
        m = r.mask[0]
        over[m] = np.clip(r.image[0][m], 0, 255).astype(np.uint8)
        edge = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
        over[edge] = (255, 255, 0)
        pair = np.concatenate([img, over], axis=1)
        pair = cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        cv2.putText(pair, f"{cam.name}: input | template", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
        rows.append(pair)
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0))) for r in rows]
    return np.concatenate(rows, axis=0)


def _supported(cap: Capture, mesh, hull: Hull) -> Capture:
    """The capture with each view's mask cut to what the hull supports (recon.silhouette.supported_masks);
    the pixels dropped per view go into the hull's stats."""
    hull_masks = [rasterize(c, mesh.vertices, mesh.faces).mask[0] for c in cap.cameras]
    masks = supported_masks(cap.masks, hull_masks)
    hull.stats["unsupported_mask_pixels"] = {c.name: int(m.sum() - s.sum())
                                             for c, m, s in zip(cap.cameras, cap.masks, masks, strict=True)}
    return dataclasses.replace(cap, masks=masks)


def build(capture: str | Path, out: str | Path, *, voxel_mm: float = BUILD.voxel_mm, photo: bool = BUILD.photo,
          photo_threshold: float = BUILD.photo_threshold, generic: Template | None = None,
          nonrigid: bool = BUILD.nonrigid, texture_size: int = BUILD.texture_size, quiet: bool = False,
          frame: int | None = None, bake_offset_mm: float = BUILD.bake_offset_mm) -> dict:
    """Run the whole of stage one; returns the build report (also written as <stem>_build.json).
    ``texture_size`` > 0 also makes a UV atlas and bakes a texture of that size (``recon.texture``).
    ``frame``: build from that frame of a sequence instead of its T-pose capture.
    ``bake_offset_mm``: how far along its normal a texel may take its colour, where the views
    agree best (``recon.bake_offsets``; 0: at the surface).

    Every setting and the capture are checked before anything is written; the outputs are
    written into a hidden staging folder beside ``out`` and moved into place at the end, the
    template last, so a build that fails or is killed leaves the previous outputs as they were."""
    t_start = time.perf_counter()
    out = Path(out)
    if out.suffix != ".npz":
        raise InputError(out, "the template must be written to a .npz file")
    if texture_size and not 256 <= texture_size <= 4096:
        raise InputError(out, f"texture size must be 0 (none) or 256 to 4096 texels, got {texture_size}")
    if not (np.isfinite(bake_offset_mm) and 0 <= bake_offset_mm <= 50):
        raise InputError(out, f"the bake offset must be 0 to 50 mm, got {bake_offset_mm}")
    check_voxel_size(out, voxel_mm, photo_threshold)
    teller(quiet=quiet)(f"[1/5] reading the capture {capture}")
    cap = load_capture(capture, frame=frame)
    stage = _staging(out)   # the outputs are written here and moved into place at the very end
    try:
        report = _build(cap, capture, out, stage, voxel_mm=voxel_mm, photo=photo, photo_threshold=photo_threshold,
                        generic=generic, nonrigid=nonrigid, texture_size=texture_size, quiet=quiet, t_start=t_start,
                        frame=frame, bake_offset_mm=bake_offset_mm)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return report


STAGING_MARK = ".recon-build-staging"
SIDECARS = ("_voxels.ply", "_hull.ply", ".ply", ".glb", ".obj", ".mtl", "_texture.png", "_contact.png", "_build.json")


def _staging(out: Path) -> Path:
    """A new, empty hidden folder beside ``out`` for the build's outputs (one left by a killed
    build is ours, and is removed first); InputError when the place cannot be written."""
    if out.is_dir():
        raise InputError(out, "is a folder; give the template's file name (.npz)")
    return staging_folder(out.parent / f".{out.stem}.build-tmp", STAGING_MARK, "recon build")


def _publish(stage: Path, out: Path) -> None:
    """Move the staged outputs beside ``out``, the template last, and remove the staging folder."""
    stem = out.stem
    for suffix in SIDECARS:
        src = stage / f"{stem}{suffix}"
        dst = out.parent / f"{stem}{suffix}"
        if src.is_file():
            os.replace(src, dst)
        elif dst.is_file() and suffix in (".mtl", "_texture.png"):
            dst.unlink()   # an earlier, textured build's: it would not belong to this template
    os.replace(stage / out.name, out)
    shutil.rmtree(stage, ignore_errors=True)


def _build(cap, capture, out: Path, stage: Path, *, voxel_mm, photo, photo_threshold, generic, nonrigid, texture_size,
           quiet, t_start, frame=None, bake_offset_mm=BUILD.bake_offset_mm) -> dict:
    from .generic import default_template

    stem = stage / out.stem
    say = teller(quiet=quiet)
    say(f"[2/5] voxel colouring: {len(cap.cameras)} views, {voxel_mm:g} mm voxels")
    hull, mesh = reconstruct_hull(cap, voxel_mm=voxel_mm, photo=photo, photo_threshold=photo_threshold, quiet=quiet)
    lo, hi = hull.bounds()
    height = float(hi[2] - lo[2]) + voxel_mm
    if not PERSON_HEIGHT_MM[0] <= height <= PERSON_HEIGHT_MM[1] or np.max(hi[:2] - lo[:2]) > 3000:
        raise InputError(Path(capture), f"the visual hull is {height:.0f} mm tall and "
                                        f"{np.max(hi[:2] - lo[:2]):.0f} mm wide: too "
                                        f"{'small' if height < PERSON_HEIGHT_MM[0] else 'large'} for a person "
                                        "(check the calibration units, the backgrounds and the T-pose images)")
    cap = _supported(cap, mesh, hull)
    say(f"  hull: {hull.stats['voxels']} voxels ({hull.volume_mm3 / 1e6:.1f} L), "
        f"{hull.stats.get('photo_carved_voxels', 0)} carved by photo-consistency, {hull.stats['seconds']} s"
        + (f"; {hull.stats['stray_parts']} part(s) away from the subject dropped ({hull.stats['stray_voxels']} voxels)"
           if hull.stats.get("stray_parts") else ""))
    say("[3/5] registering the generic template (scale, rigid ICP, articulated ICP, non-rigid)")
    t0 = time.perf_counter()
    reg = register(generic or default_template(), mesh, hull_inside(hull), nonrigid=nonrigid,
                   cameras=cap.cameras, masks=cap.masks, any_pose=frame is not None,
                   say=say)
    t_reg = time.perf_counter() - t0
    say("[4/5] baking vertex colours" + (f" and a {texture_size}x{texture_size} texture" if texture_size else ""))
    t0 = time.perf_counter()
    posed = reg.posed_vertices()
    gains = np.array(hull.stats["camera_gains"]) if "camera_gains" in hull.stats else None
    colours, seen = bake_colours(posed, reg.template.faces, cap.cameras, cap.images, cap.masks, gains=gains,
                                 min_cos=BUILD.bake_min_cos)
    t = reg.template
    texture, tex_figures = None, None
    if texture_size:
        uvs, uv_faces = make_atlas(t.vertices, t.faces, size=texture_size)
        texture, tex_figures = bake_texture(posed, t.faces, uvs, uv_faces, cap.cameras, cap.images, cap.masks,
                                            size=texture_size, gains=gains, min_cos=BUILD.bake_min_cos,
                                            offset_mm=bake_offset_mm, offset_smooth_mm=BUILD.bake_offset_smooth_mm)
        tex_figures.update(size=texture_size, uvs=int(len(uvs)))
    t_bake = time.perf_counter() - t0
    t = dataclasses.replace(t, colors=colours, texture=texture,
                            meta={**t.meta, "built_from": str(Path(capture).resolve()), "capture_pose": reg.pose.tolist(),
                                  "seen": np.flatnonzero(seen).tolist(), "voxel_mm": voxel_mm,
                                  "photo_consistency": photo})
    say("[5/5] writing")
    sil = {k: round(v, 4) for k, v in silhouette_ious(posed, t.faces, cap.cameras, cap.masks).items()}
    report = {
        "capture": str(capture), "views": cap.names, "template": str(out),
        "hull": {k: v for k, v in hull.stats.items() if k != "photo_iterations"},
        "hull_volume_l": round(hull.volume_mm3 / 1e6, 2),
        "registration": reg.distances, "proportions": reg.proportions,
        "template_silhouette_iou": sil,
        "template_hull_distance": {k: round(v, 2) for k, v in hull_distance(posed, t.faces, mesh.vertices, mesh.faces).items()},
        "warnings": low_iou_warnings(sil), "seen_vertices": int(seen.sum()), "vertices": t.n_vertices,
        "seconds": {"hull": hull.stats["seconds"], "registration": round(t_reg, 2), "baking": round(t_bake, 2)},
    }
    if tex_figures is not None:
        report["texture"] = tex_figures
    for w in report["warnings"]:
        print(f"warning: {out}: {w}", file=sys.stderr, flush=True)
    export_voxels_ply(hull, f"{stem}_voxels.ply")
    with atomic_path(f"{stem}_hull.ply") as tmp:
        mesh.export(tmp, file_type="ply")
    export_ply(t, f"{stem}.ply", vertices=None)
    export_glb(t, f"{stem}.glb")
    export_obj(t, f"{stem}.obj")
    write_image(f"{stem}_contact.png", contact_sheet(cap, posed, t))
    report["seconds"]["total"] = round(time.perf_counter() - t_start, 2)
    write_text(f"{stem}_build.json", json.dumps(report, indent=1, default=float))
    save(t, stage / out.name)
    _publish(stage, out)  # the template last: its presence means the build finished
    say(f"wrote {out} (+ .ply, .glb, .obj{' + .mtl, _texture.png' if texture_size else ''}, _voxels.ply, "
        f"_hull.ply, _contact.png, _build.json) in {report['seconds']['total']:.1f} s")
    return report
