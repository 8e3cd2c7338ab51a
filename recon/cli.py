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
    from .template import export_glb, export_ply, load

    t = default_template() if a.template == "default" else load(a.template)
    if not (a.ply or a.glb):
        raise SystemExit("recon export: give --ply and/or --glb")
    if a.ply:
        export_ply(t, a.ply)
        print(f"wrote {a.ply}")
    if a.glb:
        export_glb(t, a.glb)
        print(f"wrote {a.glb}")
    return 0


def _cmd_calib(a) -> int:
    from .calibration import read_any, write_easymocap

    cams = read_any(a.source, units=a.units)
    intri, extri = write_easymocap(cams, a.out)
    for c in cams:
        hf, vf = c.fov_deg()
        print(f"{c.name}: {c.width}x{c.height}, fov {hf:.1f}x{vf:.1f} deg, centre {c.centre.round(1).tolist()} mm")
    print(f"wrote {intri} and {extri}")
    return 0


def _cmd_dofs(a) -> int:
    from .skeleton import limits_table_markdown

    print(limits_table_markdown())
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="recon", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("make-generic", help="make the default generic template from the MakeHuman base mesh")
    s.add_argument("--makehuman", default="../shared/data/makehuman", help="folder with base.obj and the CMU rig")
    s.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "assets"))
    s.add_argument("--faces", type=int, default=8000, help="target face count after decimation")
    s.set_defaults(func=_cmd_make_generic)

    s = sub.add_parser("info", help="summary of a template ('default' for the generic one)")
    s.add_argument("template")
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("export", help="export a template to PLY (vertex colours) and/or GLB (with the skin)")
    s.add_argument("template", help="template .npz, or 'default'")
    s.add_argument("--ply")
    s.add_argument("--glb")
    s.set_defaults(func=_cmd_export)

    s = sub.add_parser("calib", help="convert a calibration (intri/extri folder, .toml, *_par.txt) to intri.yml/extri.yml")
    s.add_argument("source")
    s.add_argument("-o", "--out", required=True, help="output folder")
    s.add_argument("--units", choices=["m", "mm", "cm"], default=None, help="translation units of the source (default m)")
    s.set_defaults(func=_cmd_calib)

    s = sub.add_parser("dofs", help="print the 25-DOF table with joint limits")
    s.set_defaults(func=_cmd_dofs)
    return p


def run(argv, parser, prog: str) -> int:
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; completed outputs are kept, partial ones were not written", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    return run(argv, build_parser(), "recon")


if __name__ == "__main__":
    sys.exit(main())
