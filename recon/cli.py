"""`recon`: stage one of the toolkit — the body model, cameras and templates."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError


def _cmd_make_generic(a) -> int:
    from .generic import make_assets

    figures = make_assets(a.makehuman, a.out, target_faces=a.faces)
    print(json.dumps(figures, indent=1))
    return 0


def _cmd_info(a) -> int:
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


def _cmd_export(a) -> int:
    from .generic import default_template
    from .export import export_glb, export_obj, export_ply
    from .template import load

    t = default_template() if a.template == "default" else load(a.template)
    if not (a.ply or a.glb or a.obj):
        raise SystemExit("recon export: give --ply, --glb and/or --obj")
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


def _cmd_calib(a) -> int:
    from .calibration import read_any, write_easymocap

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


def _cmd_build(a) -> int:
    from .build import build

    report = build(a.capture, a.out, voxel_mm=a.voxel_mm, photo=not a.no_photo, photo_threshold=a.photo_threshold,
                   nonrigid=not a.no_nonrigid, texture_size=a.texture_size, quiet=a.quiet, frame=a.frame)
    print(json.dumps({"template": report["template"], "seconds": report["seconds"]["total"],
                      "registration": report["registration"][-1],
                      "template_silhouette_iou": report["template_silhouette_iou"]}, indent=1))
    return 0


def _cmd_hull(a) -> int:
    from .build import check_voxel_size, reconstruct_hull
    from .capture import load_capture
    from .fileio import atomic_path, check_writable_path, write_text
    from .voxels import export_voxels_ply

    out = Path(a.out)
    check_voxel_size(out, a.voxel_mm)
    if a.min_views < 1:
        raise InputError(out, f"--min-views must be at least 1, got {a.min_views}")
    for name in ("voxels.ply", "hull.ply", "hull.json"):
        check_writable_path(out / name)
    cap = load_capture(a.capture, threshold=a.threshold)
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
    return mesh


def _cmd_check(a) -> int:
    import numpy as np

    from . import quality
    from .generic import default_template
    from .template import load

    baseline = quality.load_baseline(a.baseline) if a.baseline else None     # checked before any work or output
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
            metrics.update(quality.colour_error(V, t.colors, ref, seen))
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


def _cmd_dofs(a) -> int:
    from .skeleton import limits_table_markdown

    print(limits_table_markdown())
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .calibration import UP_AXES

    p = argparse.ArgumentParser(prog="recon", description=__doc__)
    from recon import __version__

    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("make-generic", help="make the default generic template from the MakeHuman base mesh")
    s.add_argument("--makehuman", default="../shared/data/makehuman", help="folder with base.obj and the CMU rig")
    s.add_argument("--out", default=str(Path(__file__).resolve().parent / "assets"))
    s.add_argument("--faces", type=int, default=8000, help="target face count after decimation")
    s.set_defaults(func=_cmd_make_generic)

    s = sub.add_parser("info", help="summary of a template ('default' for the generic one)")
    s.add_argument("template")
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("export", help="export a template to PLY (vertex colours), GLB (with the skin and the "
                                      "texture) and/or OBJ (+ MTL and texture PNG)")
    s.add_argument("template", help="template .npz, or 'default'")
    s.add_argument("--ply")
    s.add_argument("--glb")
    s.add_argument("--obj")
    s.set_defaults(func=_cmd_export)

    s = sub.add_parser("calib", help="convert a calibration (intri/extri folder, .toml, *_par.txt) to intri.yml/extri.yml")
    s.add_argument("source")
    s.add_argument("-o", "--out", required=True, help="output folder")
    s.add_argument("--units", choices=["m", "mm", "cm"], default=None, help="translation units of the source (default m)")
    s.add_argument("--up", default="z", choices=UP_AXES,
                   help="the calibration world's up axis, turned to +z as the toolkit assumes (default z; write --up=-y)")
    s.set_defaults(func=_cmd_calib)

    s = sub.add_parser("build", help="make a subject template from a calibrated T-pose capture")
    s.add_argument("capture", help="sequence folder with tpose/ and background/, or intri/extri.yml + images")
    s.add_argument("-o", "--out", required=True, help="template to write (.npz); sidecars go beside it")
    s.add_argument("--voxel-mm", type=float, default=10.0, help="finest voxel size (default 10 mm)")
    s.add_argument("--photo-threshold", type=float, default=8.0,
                   help="RMS deviation of a voxel's chromaticity across views (0-255 scale) that carves it")
    s.add_argument("--no-photo", action="store_true", help="silhouettes only (no photo-consistency)")
    s.add_argument("--no-nonrigid", action="store_true", help="skip the non-rigid refinement")
    s.add_argument("--frame", type=int, help="build from this frame of the sequence (a take without a T-pose capture)")
    s.add_argument("--texture-size", type=int, default=1024,
                   help="texture image size in texels, 256 to 4096 (a square; 0: vertex colours only). Default 1024")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_build)

    s = sub.add_parser("hull", help="voxel colouring only: the coloured visual hull of a capture")
    s.add_argument("capture", help="capture folder (also a Middlebury folder with *_par.txt)")
    s.add_argument("-o", "--out", required=True, help="output folder (voxels.ply, hull.ply, hull.json)")
    s.add_argument("--voxel-mm", type=float, default=10.0)
    s.add_argument("--photo-threshold", type=float, default=8.0)
    s.add_argument("--no-photo", action="store_true")
    s.add_argument("--threshold", type=float, default=None,
                   help="foreground by brightness threshold (0..1, dark backgrounds) instead of backgrounds")
    s.add_argument("--min-views", type=int, default=None, help="views that must see a voxel (default all)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_hull)

    s = sub.add_parser("check", help="mesh-quality metrics of a template as JSON; --baseline fails on regression")
    s.add_argument("template", help="template .npz, or 'default'")
    s.add_argument("--reference", help="true mesh (PLY with vertex colours) for surface distance and colour error")
    s.add_argument("--images", help="capture folder: silhouette IoU of the template in each view")
    s.add_argument("--hull", help="visual hull mesh (default: <template>_hull.ply beside the template, if there): "
                                  "template-to-hull and hull-to-template distances")
    s.add_argument("--baseline", help="metrics JSON to compare against (exit 1 on a regression)")
    s.add_argument("-o", "--out", help="also write the metrics to this JSON file")
    s.set_defaults(func=_cmd_check)

    s = sub.add_parser("dofs", help="print the 25-DOF table with joint limits")
    s.set_defaults(func=_cmd_dofs)
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt


def run(argv, parser, prog: str) -> int:
    """Run a command line: ``error: <file>: <what>`` and exit 2 for bad input, 130 when stopped by
    Ctrl-C or SIGTERM (handled alike: what is complete is kept, nothing half-written)."""
    import signal

    args = parser.parse_args(argv)
    old = signal.signal(signal.SIGTERM, _terminate) if threading_main() else None
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:     # a path that is a file or a folder where the other is needed, no permission, a full disk
        where = e.filename2 if e.filename2 is not None else e.filename
        if where is None:   # a full disk or a broken pipe names no file
            print(f"{prog}: error: {e.strerror or e}", file=sys.stderr)
        else:
            print(f"{prog}: error: {where}: cannot write or read here ({e.strerror or e})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; completed outputs are kept, partial ones were not written", file=sys.stderr)
        return 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def main(argv=None) -> int:
    return run(argv, build_parser(), "recon")


if __name__ == "__main__":
    sys.exit(main())
