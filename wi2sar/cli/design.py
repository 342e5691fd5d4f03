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
    p.add_argument("--antennas", type=int, default=10,
                   help="antennas in the co-optimized layout (2 per NIC; default 10; 0: skip the layout step)")
    p.add_argument("--layout-steps", type=int, default=300, help="optimizer steps for the layout (default 300)")
    p.add_argument("--mesh-resolution-mm", type=float, default=None,
                   help="grid step of the printable mesh (default: the fabrication default, 1 mm for 1 cm cells; "
                        "0: skip the mesh step)")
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
                 "profile": {"floor": spec.profile.floor, "contrast_scale": spec.profile.contrast_scale,
                             "exponent": spec.profile.exponent},
                 "material": {"eps_r": spec.material.eps_r, "loss_tangent": spec.material.loss_tangent},
                 "fabrication": {"cell_m": spec.fabrication.cell_m, "skin_m": spec.fabrication.skin_m,
                                 "mixing_rule": spec.fabrication.mixing_rule},
                 "element": {"width_m": spec.element.width_m, "length_m": spec.element.length_m,
                             "exponent": spec.element.exponent, "back_level_db": spec.element.back_level_db}},
        "pattern": {k: round(s[k], 3) for k in ("focal_gain_db", "hpbw_e_deg", "hpbw_h_deg", "hpbw_deg")},
        "point_probe": {prof: {k: round(v[k], 3) for k in ("focal_gain_db", "hpbw_e_deg", "hpbw_h_deg")}
                        for prof, v in ctx["pattern_point"].items()},
        "fit": ctx["fit"],
        "layout": ctx.get("layout"),
        "mesh": ctx.get("mesh"),
        "files": {k: Path(v).name for k, v in ctx["files"].items()},
        "steps_s": ctx["timings"],
    }
    (ctx["out"] / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [f"# Design report: {spec.name}", "",
             f"- band {spec.freq_hz / 1e9:.3f} GHz, radius {spec.radius_m * 1e3:.1f} mm "
             f"({spec.diameter_wavelengths:.2f} wavelengths across); profile floor {spec.profile.floor}, "
             f"contrast x{spec.profile.contrast_scale}, exponent {spec.profile.exponent:g}; "
             f"skin {spec.fabrication.skin_m * 1e3:.1f} mm; "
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
    lay = ctx.get("layout")
    if lay:
        lines += ["", "## Antenna layout (co-optimized on the model template)", "",
                  f"{lay['n_antennas']} antennas, started from {lay['start']}: RMS-bound median "
                  f"{lay['bound_median_deg'][0]:.2f} -> **{lay['bound_median_deg'][1]:.2f} deg**, p90 "
                  f"{lay['bound_p90_deg'][0]:.2f} -> {lay['bound_p90_deg'][1]:.2f} deg, mean ambiguity "
                  f"{lay['ambiguity_mean'][0]:.3f} -> {lay['ambiguity_mean'][1]:.3f}; constraints ok: "
                  f"{lay['constraints_ok']}. File: `layout.json`.", "", "![layout](layout.png)"]
    m = ctx.get("mesh")
    if m:
        lines += ["", "## Printable mesh", "",
                  f"`lens.3mf`: {m['triangles']:,} triangles, {m['volume_cm3']:.1f} cm^3, {m['mass_g']:.0f} g PLA, "
                  f"thinnest wall {m['min_wall_mm']:.2f} mm"
                  + (f", worst 5 mm shell off target by {m['max_shell_error']:.4f}" if m["max_shell_error"] else "")
                  + "; pockets at the layout's antennas. Print report: `lens.3mf.report.md`.", "",
                  "![cut-away](lens.3mf.cutaway.png)"]
    (ctx["out"] / "report.md").write_text("\n".join(lines) + "\n")
    ctx["files"]["report"] = str(ctx["out"] / "report.md")
    ctx["report"] = report
    return ctx


def step_layout(ctx: dict) -> dict:
    """Co-optimize an antenna layout on the bundle's model template, starting from the spec's layout."""
    if ctx["layout_antennas"] <= 0:
        ctx["layout"] = None
        return ctx
    import numpy as np

    from wi2sar.array.layout import load_layout
    from wi2sar.array.optimize import constraints_for, layout_dirs_body, optimize_layout, problem_for
    from wi2sar.array.plot import plot_layouts
    from wi2sar.template.format import load_template

    spec, n = ctx["spec"], ctx["layout_antennas"]
    template = load_template(ctx["files"]["template"])
    lp = spec.layout_path()
    init = load_layout(lp) if lp is not None else None
    init = init if init is not None and init.n == n else None
    layout, rep = optimize_layout(spec, template, n, steps=ctx["layout_steps"], init=init,
                                  name=f"{spec.name}-opt{n}", progress=True)
    path = ctx["out"] / "layout.json"
    layout.save(path)
    ctx["files"]["layout"] = str(path)
    cons = constraints_for(spec)
    problem = problem_for(spec, template, cons, None, None)
    panels = {f"start: {init.name}": np.asarray(layout_dirs_body(init, spec))} if init is not None else {}
    panels["optimized"] = np.asarray(layout_dirs_body(layout, spec))
    ctx["files"]["layout_plot"] = str(plot_layouts(ctx["out"] / "layout.png", problem, panels))
    rep.pop("history", None)
    ctx["layout"] = {"n_antennas": n, "start": init.name if init is not None else "lattice",
                     "bound_median_deg": [rep["before"]["bound"]["median_deg"], rep["after"]["bound"]["median_deg"]],
                     "bound_p90_deg": [rep["before"]["bound"]["p90_deg"], rep["after"]["bound"]["p90_deg"]],
                     "ambiguity_mean": [rep["before"]["ambiguity_mean"], rep["after"]["ambiguity_mean"]],
                     "constraints_ok": rep["after"]["constraints"]["ok"],
                     "loss": [rep["loss_first"], rep["loss_last"]],
                     "antennas": [{"tag": t, "azimuth_deg": float(a), "elevation_deg": float(e)}
                                  for t, a, e in zip(layout.tags, layout.az_deg, layout.el_deg, strict=True)]}
    return ctx


def step_mesh(ctx: dict) -> dict:
    """Mesh the lens as a printable 3MF (pockets at the bundle's layout), with its print report."""
    if ctx["mesh_resolution_mm"] is not None and ctx["mesh_resolution_mm"] <= 0:
        ctx["mesh"] = None
        return ctx
    from wi2sar.fabrication import build_lens_mesh

    spec = ctx["spec"]
    if "layout" in ctx["files"]:
        spec = spec.with_overrides(layout=str(Path(ctx["files"]["layout"]).resolve()))
    rep = build_lens_mesh(spec, ctx["out"] / "lens.3mf", resolution_mm=ctx["mesh_resolution_mm"])
    d = rep.to_dict()
    ctx["files"]["mesh"] = str(ctx["out"] / "lens.3mf")
    for key, suffix in (("mesh_report", ".report.md"), ("mesh_cutaway", ".cutaway.png")):
        if (ctx["out"] / f"lens.3mf{suffix}").is_file():
            ctx["files"][key] = str(ctx["out"] / f"lens.3mf{suffix}")
    ctx["mesh"] = {k: d.get(k) for k in ("triangles", "volume_cm3", "mass_g", "min_wall_mm", "seconds",
                                          "filament_m", "cost_usd", "resolution_mm", "max_shell_error")}
    return ctx


STEPS: list[tuple[str, Callable[[dict], dict]]] = [
    ("pattern", step_pattern), ("template", step_template), ("plots", step_plots), ("fit", step_fit),
    ("layout", step_layout), ("mesh", step_mesh), ("report", step_report),
]


def run_design(lens_path: str | Path, out_dir: str | Path, chamber: str | None = None, command: str = "",
               antennas: int = 10, layout_steps: int = 300, mesh_resolution_mm: float | None = None) -> dict:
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
           "command": command, "layout_antennas": antennas, "layout_steps": layout_steps,
           "mesh_resolution_mm": mesh_resolution_mm}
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
    ctx = run_design(args.lens, args.out, args.chamber, "wi2sar " + " ".join(sys.argv[1:]), args.antennas,
                     args.layout_steps, args.mesh_resolution_mm)
    if args.json:
        print(json.dumps(ctx["report"]))
    else:
        s = ctx["report"]["pattern"]
        print(f"wrote {ctx['out']}/: focal gain {s['focal_gain_db']:.2f} dB, HPBW E/H {s['hpbw_e_deg']:.1f}/"
              f"{s['hpbw_h_deg']:.1f} deg")
    return 0
