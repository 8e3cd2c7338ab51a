"""The handlers of the `recon` subcommands: each takes the parsed arguments and returns the exit status."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from .errors import InputError


def cmd_make_generic(a) -> int:
    """``recon make-generic``: write the generic template and the full-resolution MakeHuman body into ``--out`` and
    print their sizes as JSON; returns 0."""
    from .generic import make_assets

    figures = make_assets(a.makehuman, a.out, target_faces=a.faces)
    print(json.dumps(figures, indent=1))
    return 0


def cmd_info(a) -> int:
    """``recon info``: print a template's summary (vertices, faces, watertight, height and bone lengths in mm, meta)
    as JSON; returns 0."""
    import numpy as np

    from .generic import default_template
    from .template import load

    t = default_template() if a.template == "default" else load(a.template)
    m = t.to_trimesh()
    info = {
        "name": t.name, "vertices": t.n_vertices, "faces": len(t.faces),
        "watertight": bool(m.is_watertight), "height_mm": float(np.ptp(t.vertices[:, 2])),
        "bone_lengths_mm": {k: round(v, 1) for k, v in t.skeleton.bone_lengths().items()},
        "meta": t.meta,
    }
    print(json.dumps(info, indent=1))
    return 0


def cmd_export(a) -> int:
    """``recon export``: write a template as PLY, GLB and/or OBJ; returns 0 (SystemExit when no format is given)."""
    from .generic import default_template
    from .export import export_glb, export_obj, export_ply
    from .template import load

    from .fileio import refuse_colliding, refuse_overwriting

    if not (a.ply or a.glb or a.obj):
        raise SystemExit("recon export: give --ply, --glb and/or --obj")
    obj = Path(a.obj) if a.obj else None
    refuse_colliding([("--ply", a.ply), ("--glb", a.glb), ("--obj", a.obj),
                      ("the OBJ's material file", obj.with_suffix(".mtl") if obj else None),
                      ("the OBJ's texture", obj.with_name(obj.stem + "_texture.png") if obj else None)])
    if a.template != "default":
        refuse_overwriting([a.ply, a.glb, a.obj], [a.template])
    t = default_template() if a.template == "default" else load(a.template)
    if a.ply:
        export_ply(t, a.ply)
        print(f"wrote {a.ply}")
    if a.glb:
        export_glb(t, a.glb)
        print(f"wrote {a.glb}")
    if a.obj:
        for p in export_obj(t, a.obj):
            print(f"wrote {p}")
    return 0


def cmd_calib(a) -> int:
    """``recon calib``: convert a calibration to intri.yml/extri.yml (turned z-up by ``--up``) and print each
    camera; returns 0."""
    from .calibration import read_any, write_easymocap

    from .fileio import refuse_overwriting

    src = Path(a.source)
    refuse_overwriting([Path(a.out) / "intri.yml", Path(a.out) / "extri.yml"],
                       [src / "intri.yml", src / "extri.yml"] if src.is_dir() else [src])
    cams = read_any(a.source, units=a.units)
    if a.up != "z":
        from .calibration import reorient

        cams = reorient(cams, a.up)
    intri, extri = write_easymocap(cams, a.out)
    for c in cams:
        hf, vf = c.fov_deg()
        print(f"{c.name}: {c.width}x{c.height}, fov {hf:.1f}x{vf:.1f} deg, centre {c.centre.round(1).tolist()} mm")
    print(f"wrote {intri} and {extri}")
    return 0


def cmd_build(a) -> int:
    """``recon build``: build a subject template from a capture and print the report's summary as JSON; returns 0."""
    from .build import build
    from .fileio import folder_lock

    import contextlib

    # one build into a path at a time (two would share the staging folder); the lock lies beside the
    # output, so a folder that does not exist yet is not made for it (a refused build leaves nothing)
    lock = folder_lock(a.out) if Path(a.out).resolve().parent.is_dir() else contextlib.nullcontext()
    with lock:
        report = build(a.capture, a.out, voxel_mm=a.voxel_mm, photo=not a.no_photo, photo_threshold=a.photo_threshold,
                       nonrigid=not a.no_nonrigid, texture_size=a.texture_size, quiet=a.quiet, frame=a.frame,
                       bake_offset_mm=a.bake_offset_mm)
    print(json.dumps({"template": report["template"], "seconds": report["seconds"]["total"],
                      "registration": report["registration"][-1],
                      "template_silhouette_iou": report["template_silhouette_iou"]}, indent=1))
    return 0


def cmd_hull(a) -> int:
    """``recon hull``: write a capture's coloured visual hull (voxels.ply, hull.ply, hull.json) into ``--out`` and
    print its figures; returns 0."""
    import numpy as np

    from .build import check_voxel_size, reconstruct_hull
    from .capture import load_capture
    from .fileio import atomic_path, check_writable_path, write_text
    from .voxels import export_voxels_ply

    out = Path(a.out)
    check_voxel_size(out, a.voxel_mm, a.photo_threshold)
    if a.min_views is not None and a.min_views < 1:
        raise InputError(out, f"--min-views must be at least 1, got {a.min_views}")
    if a.threshold is not None and not (np.isfinite(a.threshold) and 0 < a.threshold < 1):
        raise InputError(out, f"--threshold is a brightness between 0 and 1, got {a.threshold}")
    for name in ("voxels.ply", "hull.ply", "hull.json"):
        check_writable_path(out / name)
    cap = load_capture(a.capture, threshold=a.threshold)
    if a.min_views is not None and a.min_views > len(cap.cameras):
        raise InputError(Path(a.capture), f"--min-views {a.min_views} is more than the capture's {len(cap.cameras)} views")
    hull, mesh = reconstruct_hull(cap, voxel_mm=a.voxel_mm, photo=not a.no_photo, photo_threshold=a.photo_threshold,
                                  min_views=a.min_views, quiet=a.quiet)
    export_voxels_ply(hull, out / "voxels.ply")
    with atomic_path(out / "hull.ply") as tmp:
        mesh.export(tmp, file_type="ply")
    stats = {k: v for k, v in hull.stats.items() if k != "photo_iterations"}
    stats["volume_mm3"] = hull.volume_mm3
    write_text(out / "hull.json", json.dumps(stats, indent=1, default=float))
    print(json.dumps({"voxels": stats["voxels"], "silhouette_iou": stats["silhouette_iou"],
                      "min_iou": min(stats["silhouette_iou"].values()), "seconds": stats["seconds"]}, indent=1))
    return 0


def _load_mesh(path: Path, what: str):
    import trimesh

    if not path.is_file():
        raise InputError(path, f"{what} mesh is missing")
    try:
        mesh = trimesh.load(path, process=False)
    except Exception as e:  # trimesh raises many kinds on a damaged file
        raise InputError(path, f"{what} is not a readable mesh ({e.__class__.__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, f"{what} is not a triangle mesh")
    import numpy as np

    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(path, f"{what} has faces that index vertices it does not have")
    if not np.all(np.isfinite(V)) or np.abs(V).max() > 1e9:
        raise InputError(path, f"{what} has vertices that are nan, inf or absurdly far (over 1000 km in mm)")
    if not mesh.area > 0:
        raise InputError(path, f"{what} has no area (every face is degenerate)")
    return mesh


def cmd_check(a) -> int:
    """``recon check``: print a template's mesh-quality metrics as JSON (with ``--reference``, ``--images``,
    ``--hull`` more of them); returns 1 on a regression against ``--baseline``, else 0."""
    import numpy as np

    from . import quality
    from .generic import default_template
    from .template import load

    from .fileio import check_writable_path, refuse_overwriting

    baseline = quality.load_baseline(a.baseline) if a.baseline else None     # checked before any work or output
    if a.out:
        check_writable_path(a.out)
        refuse_overwriting([a.out], [p for p in (a.template, a.reference, a.baseline, a.hull, a.images)
                                     if p and p != "default"])
    t = default_template() if a.template == "default" else load(a.template)
    pose = np.array(t.meta["capture_pose"]) if "capture_pose" in t.meta else t.skeleton.rest_pose()
    V = t.posed_vertices(pose)[0]
    metrics = quality.topology(V, t.faces)
    if a.reference:
        ref = _load_mesh(Path(a.reference), "reference")
        metrics.update(quality.surface_distance(V, t.faces, ref.vertices, ref.faces))
        if ref.visual.kind == "vertex":
            seen = np.zeros(t.n_vertices, bool)
            seen[t.meta.get("seen", list(range(t.n_vertices)))] = True
            metrics.update(quality.colour_errors(V, t.colors, ref, seen))   # every vertex: the nearest-seen fill is judged too
            if t.texture is not None:
                from .texture import surface_samples

                pts, col = surface_samples(V, t.faces, t.texture)
                tex = quality.colour_error(pts, col, ref)
                metrics.update({"texture_colour_delta_e": tex["colour_delta_e"],
                                "texture_colour_delta_e_raw": tex["colour_delta_e_raw"]})
    if a.images:
        from .capture import load_capture

        cap = load_capture(a.images)
        ious = quality.silhouette_ious(V, t.faces, cap.cameras, cap.masks)
        metrics["silhouette_iou"] = ious
        metrics["silhouette_iou_min"] = min(ious.values())
        for w in quality.low_iou_warnings(ious):
            print(f"warning: {a.template}: {w}", file=sys.stderr)
    hull_path = Path(a.hull) if a.hull else Path(str(Path(a.template).with_suffix("")) + "_hull.ply")
    if a.hull or (a.template != "default" and hull_path.is_file()):
        hull = _load_mesh(hull_path, "hull")
        metrics.update(quality.hull_distance(V, t.faces, hull.vertices, hull.faces))
    print(json.dumps(metrics, indent=1))
    if a.out:
        from .fileio import write_text

        write_text(a.out, json.dumps({"metrics": metrics}, indent=1))
    if a.baseline:
        problems = quality.compare(metrics, baseline)
        if problems:
            print("regression against " + str(a.baseline) + ":\n  " + "\n  ".join(problems), file=sys.stderr)
            return 1
        print(f"no regression against {a.baseline}", file=sys.stderr)
    return 0


def cmd_dofs(a) -> int:
    """``recon dofs``: print the 25-DOF table with joint limits (Markdown); returns 0."""
    from .skeleton import limits_table_markdown

    print(limits_table_markdown())
    return 0
