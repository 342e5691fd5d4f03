"""``wi2sar design LENS.toml --out DIR``: the main job -- a design bundle for one lens.

    wi2sar design lenses/wifi-5g-15cm.toml --out build/wifi-5g-15cm [--chamber SHEET.tsv] [--json]

Writes DIR/template.npz (model beam template), DIR/pattern_polar.png (E/H cuts), DIR/pattern_gain.png
(gain against angle: element and point probe, ideal/truncated/spec profiles), DIR/report.md and
DIR/report.json (lens summary, focal gain, HPBW, fit figures). ``--chamber``: also fit the model to a
measured chamber sweep (slower); otherwise the fit figures recorded in the shipped measured template
(templates/<lens>-measured.npz) are reported, if there is one for this lens.

The bundle is built by a list of steps (``STEPS``): each takes and returns the shared context dict;
later stages (mesh, layout) append their own steps.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="design bundle for a lens: template, pattern plots, report",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lens", nargs="?", default=str(_default_lens()), help="lens spec (default: the paper's lens)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--chamber", help="chamber sweep sheet.tsv to fit the model to (optional, slower)")
    p.add_argument("--json", action="store_true", help="print report.json on stdout")
    p.set_defaults(func=_run)


def _default_lens() -> Path:
    return Path(__file__).resolve().parents[2] / "lenses" / "wifi-5g-15cm.toml"


# ---- steps: ctx -> ctx ------------------------------------------------------------------------------------
def step_pattern(ctx: dict) -> dict:
    from wi2sar.cli.lens import lens_pattern

    spec = ctx["spec"]
    ctx["pattern"] = lens_pattern(spec, "spec", "element")
    ctx["pattern_point"] = {prof: lens_pattern(spec, prof, "point") for prof in ("ideal", "truncated", "spec")}
    return ctx


def step_template(ctx: dict) -> dict:
    from wi2sar.cli.template import model_template
    from wi2sar.template.format import save_template

    tpl, _ = model_template(ctx["spec"], "spec", "element", command=ctx["command"])
    ctx["files"]["template"] = str(save_template(ctx["out"] / "template.npz", tpl))
    return ctx


def step_plots(ctx: dict) -> dict:
    from wi2sar.optics.plots import gain_plot, polar_plot

    s = ctx["pattern"]
    ctx["files"]["pattern_polar"] = str(polar_plot(s, ctx["out"] / "pattern_polar.png",
                                                   title=f"{ctx['spec'].name}: element probe, spec profile"))
    curves = {"element, E plane": (s["theta_deg"], s["gain_e_db"]),
              "element, H plane": (s["theta_deg"], s["gain_h_db"])}
    for prof, sp in ctx["pattern_point"].items():
        curves[f"point probe, {prof} (axisym.)"] = (sp["theta_deg"], sp["gain_db"], "--")
    ctx["files"]["pattern_gain"] = str(gain_plot(curves, ctx["out"] / "pattern_gain.png",
                                                 title=f"{ctx['spec'].name}: gain vs angle from focus"))
    return ctx


def step_fit(ctx: dict) -> dict:
    spec = ctx["spec"]
    if ctx["chamber"]:
        from wi2sar.cli.template import fit_summary
        from wi2sar.optics.fit import fit_to_chamber

        ctx["fit"] = {"source": str(ctx["chamber"]), **fit_summary(fit_to_chamber(spec, ctx["chamber"]))}
        return ctx
    shipped = Path(__file__).resolve().parents[2] / "templates" / f"{spec.name}-measured.npz"
    ctx["fit"] = None
    if shipped.is_file():
        from wi2sar.template.format import load_template

        meta = load_template(shipped).meta
        if "model_fit" in meta.get("provenance", {}):
            ctx["fit"] = {"source": str(shipped), "measured_hpbw_deg": meta.get("hpbw_deg"),
                          **meta["provenance"]["model_fit"]}
    return ctx


def step_report(ctx: dict) -> dict:
    spec, s = ctx["spec"], ctx["pattern"]
    report = {
        "lens": {"name": spec.name, "source": spec.source, "hash": spec.hash(), "freq_hz": spec.freq_hz,
                 "radius_m": spec.radius_m, "diameter_wavelengths": round(spec.diameter_wavelengths, 3),
                 "profile": {"floor": spec.profile.floor, "contrast_scale": spec.profile.contrast_scale},
                 "material": {"eps_r": spec.material.eps_r, "loss_tangent": spec.material.loss_tangent},
                 "fabrication": {"cell_m": spec.fabrication.cell_m, "skin_m": spec.fabrication.skin_m,
                                 "mixing_rule": spec.fabrication.mixing_rule},
                 "element": {"width_m": spec.element.width_m, "length_m": spec.element.length_m,
                             "exponent": spec.element.exponent, "back_level_db": spec.element.back_level_db}},
        "pattern": {k: round(s[k], 3) for k in ("focal_gain_db", "hpbw_e_deg", "hpbw_h_deg", "hpbw_deg")},
        "point_probe": {prof: {k: round(v[k], 3) for k in ("focal_gain_db", "hpbw_e_deg", "hpbw_h_deg")}
                        for prof, v in ctx["pattern_point"].items()},
        "fit": ctx["fit"],
        "files": {k: Path(v).name for k, v in ctx["files"].items()},
        "steps_s": ctx["timings"],
    }
    (ctx["out"] / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [f"# Design report: {spec.name}", "",
             f"- band {spec.freq_hz / 1e9:.3f} GHz, radius {spec.radius_m * 1e3:.1f} mm "
             f"({spec.diameter_wavelengths:.2f} wavelengths across); profile floor {spec.profile.floor}, "
             f"contrast x{spec.profile.contrast_scale}; skin {spec.fabrication.skin_m * 1e3:.1f} mm; "
             f"PLA eps {spec.material.eps_r}, tan d {spec.material.loss_tangent}",
             f"- spec hash `{spec.hash()}`, from `{spec.source}`", "",
             "## Receive pattern (wave-exact graded-sphere model)", "",
             f"Element probe ({spec.element.width_m * 100:.0f} x {spec.element.length_m * 100:.0f} cm, "
             f"cos^{spec.element.exponent:g}, back {spec.element.back_level_db:g} dB), spec profile: focal gain "
             f"**{s['focal_gain_db']:.2f} dB** re. the bare element, HPBW E/H **{s['hpbw_e_deg']:.1f} / "
             f"{s['hpbw_h_deg']:.1f} deg** (axisymmetric {s['hpbw_deg']:.1f} deg).", "",
             "| point probe at 1.02 R | focal gain (dB) | HPBW E (deg) | HPBW H (deg) |", "|---|---|---|---|"]
    for prof, v in report["point_probe"].items():
        lines.append(f"| {prof} | {v['focal_gain_db']:.2f} | {v['hpbw_e_deg']:.1f} | {v['hpbw_h_deg']:.1f} |")
    lines += ["", "![polar](pattern_polar.png)", "", "![gain](pattern_gain.png)", "", "## Fit to the chamber sweep", ""]
    f = ctx["fit"]
    if f:
        lines.append(f"Free parameters {f['free_params']}: residual {f['residual_rms_main_lobe_db']:.2f} dB RMS in the "
                     f"main lobe (theta < 60 deg; {f['residual_rms_db']:.2f} dB over all {f['samples']} readings; "
                     f"{f['initial_residual_rms_main_lobe_db']:.2f} dB before fitting); fitted HPBW "
                     f"{f['fitted_hpbw_deg']:.1f} deg (paper: ~60 deg). Source: `{f['source']}`.")
    else:
        lines.append("No chamber sweep for this lens (pass --chamber SHEET.tsv to fit one).")
    lines += ["", f"Template: `{report['files']['template']}` (wi2sar-template/1)."]
    (ctx["out"] / "report.md").write_text("\n".join(lines) + "\n")
    ctx["files"]["report"] = str(ctx["out"] / "report.md")
    ctx["report"] = report
    return ctx


# the lead appends ("mesh", step_mesh), ("layout", step_layout) here
STEPS: list[tuple[str, Callable[[dict], dict]]] = [
    ("pattern", step_pattern), ("template", step_template), ("plots", step_plots), ("fit", step_fit),
    ("report", step_report),
]


def run_design(lens_path: str | Path, out_dir: str | Path, chamber: str | None = None, command: str = "") -> dict:
    """Run every step of STEPS; returns the context (with ``report``). Progress goes to stderr."""
    from tqdm import tqdm

    from wi2sar.errors import UserError
    from wi2sar.spec import load_lens

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create folder ({exc.strerror})") from None
    if chamber and not Path(chamber).is_file():
        raise UserError(f"--chamber {chamber}: file not found")
    ctx = {"spec": load_lens(lens_path), "out": out, "chamber": chamber, "files": {}, "timings": {},
           "command": command}
    with tqdm(total=len(STEPS), desc="design", file=sys.stderr, unit="step") as bar:
        for name, fn in STEPS:
            bar.set_postfix_str(name)
            t0 = time.perf_counter()
            ctx = fn(ctx)
            ctx["timings"][name] = round(time.perf_counter() - t0, 2)
            bar.update()
    return ctx


def _run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("JAX_ENABLE_X64", "1")
    ctx = run_design(args.lens, args.out, args.chamber, "wi2sar " + " ".join(sys.argv[1:]))
    if args.json:
        print(json.dumps(ctx["report"]))
    else:
        s = ctx["report"]["pattern"]
        print(f"wrote {ctx['out']}/: focal gain {s['focal_gain_db']:.2f} dB, HPBW E/H {s['hpbw_e_deg']:.1f}/"
              f"{s['hpbw_h_deg']:.1f} deg")
    return 0
