"""``wi2sar template``: write a beam template (wi2sar-template/1 .npz) from the optics model or the chamber.

    wi2sar template --lens LENS.toml --out FILE.npz [--profile spec] [--probe element] [--json]
    wi2sar template --from-chamber SHEET.tsv --out FILE.npz [--lens LENS.toml --fit] [--json]

Model templates are axisymmetric (power mean of the E and H cuts), in dB re. the same element in free
space, 0..180 deg in 1 deg steps; meta records source, band, lens hash, peak, HPBW and provenance. Chamber
templates come from :func:`wi2sar.template.chamber.template_from_chamber` (relative dB, peak 0); with
``--fit`` the model is also fitted to the sheet and the fit figures go into the provenance.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("template", help="write a beam template from the model (--lens) or a chamber sweep",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=False)
    p.add_argument("--lens", help="lens spec (TOML): model template (or the lens to fit with --fit)")
    src.add_argument("--from-chamber", metavar="SHEET", help="chamber sweep sheet.tsv: measured template")
    p.add_argument("--out", required=True, help="output .npz")
    p.add_argument("--profile", default="spec", choices=["ideal", "truncated", "spec"])
    p.add_argument("--probe", default="element", choices=["point", "element"])
    p.add_argument("--fit", action="store_true", help="with --from-chamber and --lens: fit the model to the sheet")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=_run)


def model_template(spec, profile: str = "spec", probe: str = "element", command: str = ""):
    """(Template, summary) of the model pattern of ``spec``."""
    import numpy as np

    from wi2sar import __version__ as version
    from wi2sar.cli.lens import lens_pattern
    from wi2sar.template.format import Template

    s = lens_pattern(spec, profile, probe)
    g = np.asarray(s["gain_db"])[None, :]
    meta = {
        "source": "model", "freq_hz": s["freq_hz"], "lens_name": spec.name, "lens_hash": spec.hash(),
        "peak_db": float(g.max()), "hpbw_deg": s["hpbw_deg"], "hpbw_e_deg": s["hpbw_e_deg"],
        "hpbw_h_deg": s["hpbw_h_deg"], "units": "dB re. the same element in free space",
        "conventions": "theta from look direction; axisymmetric (power mean of E and H cuts); docs/conventions.md",
        "provenance": {"model": "wi2sar.optics graded-sphere Mie solution", "profile": profile, "probe": probe,
                       "lens_spec": spec.source, "wi2sar_version": version, "command": command},
    }
    return Template(np.asarray(s["theta_deg"]), np.array([0.0]), g, meta), s


def _run(args: argparse.Namespace) -> int:
    import os
    import sys

    os.environ.setdefault("JAX_ENABLE_X64", "1")
    from wi2sar.errors import UserError
    from wi2sar.spec import load_lens
    from wi2sar.template.format import save_template

    command = "wi2sar " + " ".join(sys.argv[1:])
    if args.from_chamber:
        from wi2sar.template.chamber import template_from_chamber

        tpl = template_from_chamber(args.from_chamber)
        if args.lens:
            spec = load_lens(args.lens)
            tpl.meta["lens_hash"] = spec.hash()
            tpl.meta["lens_name"] = spec.name
        if args.fit:
            if not args.lens:
                raise UserError("--fit: needs --lens LENS.toml (the lens whose model is fitted)")
            from wi2sar.optics.fit import fit_to_chamber

            print("fitting the model to the sheet ...", file=sys.stderr)
            fit = fit_to_chamber(spec, args.from_chamber)
            tpl.meta["provenance"]["model_fit"] = fit_summary(fit)
        tpl.meta["provenance"]["command"] = command
    elif args.lens:
        tpl, _ = model_template(load_lens(args.lens), args.profile, args.probe, command)
    else:
        raise UserError("template: give --lens LENS.toml (model) or --from-chamber SHEET.tsv (measured)")
    path = save_template(args.out, tpl)
    out = {"out": str(path), "source": tpl.meta["source"], "peak_db": tpl.meta.get("peak_db"),
           "hpbw_deg": tpl.meta.get("hpbw_deg"), "theta_samples": int(tpl.theta_deg.size),
           "phi_samples": int(tpl.phi_deg.size)}
    if "model_fit" in tpl.meta.get("provenance", {}):
        out["model_fit"] = tpl.meta["provenance"]["model_fit"]
    print(json.dumps(out) if args.json else f"wrote {path} ({out['source']}, HPBW {out['hpbw_deg']} deg)")
    return 0


def fit_summary(fit) -> dict:
    """JSON-ready figures of a :class:`wi2sar.optics.fit.FitResult`."""
    return {"free_params": {k: round(v, 4) for k, v in fit.free.items()},
            "residual_rms_db": round(fit.rms_db, 3), "residual_rms_main_lobe_db": round(fit.rms_main_lobe_db, 3),
            "initial_residual_rms_main_lobe_db": round(fit.initial_rms_main_lobe_db, 3),
            "fitted_hpbw_deg": round(fit.hpbw_deg, 2), "paper_hpbw_deg": 60.0, "samples": fit.n_samples,
            "main_lobe_deg": 60.0}
