"""``wi2sar mesh LENS.toml --out PATH.stl|PATH.3mf``: printable graded sheet-Gyroid mesh + print report."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mesh", help="export a printable graded sheet-Gyroid lens mesh (STL/3MF) with a print report",
                       description=__doc__)
    p.add_argument("lens", help="lens spec (TOML)")
    p.add_argument("--out", required=True, help="output mesh, .3mf (primary: compact) or .stl")
    p.add_argument("--resolution-mm", type=float, default=None,
                   help="marching-cubes grid step in mm (default: min(1, cell/10))")
    skin = p.add_mutually_exclusive_group()
    skin.add_argument("--skin-mm", type=float, default=None, help="solid outer skin in mm (default: the spec's)")
    skin.add_argument("--no-skin", action="store_true", help="no outer skin")
    p.add_argument("--no-pockets", action="store_true", help="no antenna pockets at the layout's positions")
    p.add_argument("--pocket-depth-mm", type=float, default=None, help="pocket depth (default: 0.4 x skin)")
    p.add_argument("--mount-face-mm", type=float, default=0.0,
                   help="diameter of a flat mounting face on top (lens frame -z); 0: none (default)")
    p.add_argument("--slice", action="store_true",
                   help="slice the written mesh with PrusaSlicer (the 15 cm default lens: 24-48 min on 2 busy "
                        "cores) and report print time, filament and slicer settings; G-code next to the mesh")
    p.add_argument("--no-picture", action="store_true", help="skip the cut-away PNG")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object on stdout")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from wi2sar.errors import UserError
    from wi2sar.fabrication import BuildOptions, build_lens_mesh
    from wi2sar.spec import load_lens

    spec = load_lens(args.lens)
    if args.resolution_mm is not None and not args.resolution_mm > 0:
        raise UserError(f"--resolution-mm {args.resolution_mm:g}: expected a positive grid step in mm")
    opts = BuildOptions(resolution_mm=args.resolution_mm, skin_mm=0.0 if args.no_skin else args.skin_mm,
                        pockets=not args.no_pockets, pocket_depth_mm=args.pocket_depth_mm,
                        mount_face_mm=args.mount_face_mm, slice=args.slice, picture=not args.no_picture,
                        progress=True)
    rep = build_lens_mesh(spec, args.out, opts)
    d = rep.to_dict()
    d["volume_cm3"] = round(d["volume_cm3"], 3)
    if args.json:
        print(json.dumps(d))
    else:
        print(rep.to_markdown())
    ok = rep.checks.manifold_status in ("NoError", "not measured")
    if not ok:
        print(f"wi2sar: warning: exported mesh check: {rep.checks}", file=sys.stderr)
    return 0
