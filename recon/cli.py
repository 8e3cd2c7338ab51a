"""`recon`: stage one of the toolkit — the body model, cameras and templates."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import commands
from .errors import InputError
from .settings import BUILD


def _add_make_generic(sub) -> None:
    s = sub.add_parser("make-generic", help="make the default generic template from the MakeHuman base mesh")
    s.add_argument("--makehuman", default="../shared/data/makehuman", help="folder with base.obj and the CMU rig")
    s.add_argument("--out", default=str(Path(__file__).resolve().parent / "assets"))
    s.add_argument("--faces", type=int, default=BUILD.generic_faces, help="target face count after decimation")
    s.set_defaults(func=commands.cmd_make_generic)


def _add_info(sub) -> None:
    s = sub.add_parser("info", help="summary of a template ('default' for the generic one)")
    s.add_argument("template")
    s.set_defaults(func=commands.cmd_info)


def _add_export(sub) -> None:
    s = sub.add_parser("export", help="export a template to PLY (vertex colours), GLB (with the skin and the "
                                      "texture) and/or OBJ (+ MTL and texture PNG)")
    s.add_argument("template", help="template .npz, or 'default'")
    s.add_argument("--ply")
    s.add_argument("--glb")
    s.add_argument("--obj")
    s.set_defaults(func=commands.cmd_export)


def _add_calib(sub) -> None:
    from .calibration import UP_AXES

    s = sub.add_parser("calib", help="convert a calibration (intri/extri folder, .toml, *_par.txt) to intri.yml/extri.yml")
    s.add_argument("source")
    s.add_argument("-o", "--out", required=True, help="output folder")
    s.add_argument("--units", choices=["m", "mm", "cm"], default=None, help="translation units of the source (default m)")
    s.add_argument("--up", default="z", choices=UP_AXES,
                   help="the calibration world's up axis, turned to +z as the toolkit assumes (default z; write --up=-y)")
    s.set_defaults(func=commands.cmd_calib)


def _add_build(sub) -> None:
    s = sub.add_parser("build", help="make a subject template from a calibrated T-pose capture")
    s.add_argument("capture", help="sequence folder with tpose/ and background/, or intri/extri.yml + images")
    s.add_argument("-o", "--out", required=True, help="template to write (.npz); sidecars go beside it")
    s.add_argument("--voxel-mm", type=float, default=BUILD.voxel_mm, help=f"finest voxel size (default {BUILD.voxel_mm:g} mm)")
    s.add_argument("--photo-threshold", type=float, default=BUILD.photo_threshold,
                   help="RMS deviation of a voxel's chromaticity across views (0-255 scale) that carves it")
    s.add_argument("--no-photo", action="store_true", help="silhouettes only (no photo-consistency)")
    s.add_argument("--no-nonrigid", action="store_true", help="skip the non-rigid refinement")
    s.add_argument("--frame", type=int, help="build from this frame of the sequence (a take without a T-pose capture)")
    s.add_argument("--texture-size", type=int, default=BUILD.texture_size,
                   help=f"texture image size in texels, 256 to 4096 (a square; 0: vertex colours only). Default {BUILD.texture_size}")
    s.add_argument("--bake-offset-mm", type=float, default=BUILD.bake_offset_mm,
                   help="a texel takes its colour where the views agree best within this distance along its normal "
                        f"(0: at the template's surface). Default {BUILD.bake_offset_mm:g}")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=commands.cmd_build)


def _add_hull(sub) -> None:
    s = sub.add_parser("hull", help="voxel colouring only: the coloured visual hull of a capture")
    s.add_argument("capture", help="capture folder (also a Middlebury folder with *_par.txt)")
    s.add_argument("-o", "--out", required=True, help="output folder (voxels.ply, hull.ply, hull.json)")
    s.add_argument("--voxel-mm", type=float, default=BUILD.voxel_mm)
    s.add_argument("--photo-threshold", type=float, default=BUILD.photo_threshold)
    s.add_argument("--no-photo", action="store_true")
    s.add_argument("--threshold", type=float, default=None,
                   help="foreground by brightness threshold (0..1, dark backgrounds) instead of backgrounds")
    s.add_argument("--min-views", type=int, default=None, help="views that must see a voxel (default all)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=commands.cmd_hull)


def _add_check(sub) -> None:
    s = sub.add_parser("check", help="mesh-quality metrics of a template as JSON; --baseline fails on regression")
    s.add_argument("template", help="template .npz, or 'default'")
    s.add_argument("--reference", help="true mesh (PLY with vertex colours) for surface distance and colour error")
    s.add_argument("--images", help="capture folder: silhouette IoU of the template in each view")
    s.add_argument("--hull", help="visual hull mesh (default: <template>_hull.ply beside the template, if there): "
                                  "template-to-hull and hull-to-template distances")
    s.add_argument("--baseline", help="metrics JSON to compare against (exit 1 on a regression)")
    s.add_argument("-o", "--out", help="also write the metrics to this JSON file")
    s.set_defaults(func=commands.cmd_check)


def _add_dofs(sub) -> None:
    s = sub.add_parser("dofs", help="print the 25-DOF table with joint limits")
    s.set_defaults(func=commands.cmd_dofs)


def build_parser() -> argparse.ArgumentParser:
    """The ``recon`` argument parser with its subcommands (make-generic, info, export, calib, build, hull, check,
    dofs)."""
    from recon import __version__

    p = argparse.ArgumentParser(prog="recon", description=__doc__)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_make_generic, _add_info, _add_export, _add_calib, _add_build, _add_hull, _add_check, _add_dofs):
        add(sub)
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
    """Whether this is the main thread (the only one that may install a SIGTERM handler)."""
    import threading

    return threading.current_thread() is threading.main_thread()


def main(argv=None) -> int:
    """The ``recon`` command: parse ``argv`` (default ``sys.argv[1:]``), run the subcommand and return its exit
    status."""
    return run(argv, build_parser(), "recon")


if __name__ == "__main__":
    sys.exit(main())
