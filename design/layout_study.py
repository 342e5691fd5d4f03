"""Layout study: the paper's 10-antenna layout against co-optimised layouts at N = 6, 8, 10.

    python design/layout_study.py [--templates T.npz,gaussian:60,...] [--objectives rms,median] [--trials 3000]

Per template, noise is fitted on the real flight residuals (wi2sar.array.montecarlo.fit_flight_noise) against
that template; the optimiser uses that sigma and the flights' median link margin. For each N, every objective
variant (``OBJECTIVES``) is run from several starts (lattices, and the paper's layout at N = 10); the layout
kept is the one with the lowest Monte-Carlo median on a separate optimisation seed. Every layout is then scored
on evaluation seeds never used for selection (same truths and noise draws for every layout) with the grid-ML
estimator (offset elimination + censoring). Writes ``layout_study.json`` / ``.md`` and ``<template>-optN.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


OBJECTIVES = {
    # the colleague's objective: RMS bound + ambiguity + posterior-RMS (global error), uniform truths
    "rms": dict(global_weight=5.0),
    # aimed at the Monte-Carlo median: mean (not RMS) posterior error, censored at the floor, truths weighted
    # towards the flights' 20-70 deg depression band
    "median": dict(global_weight=5.0, global_power=1.0, censor=True, focus_el_deg=(20.0, 70.0),
                   out_of_focus_weight=0.5),
}
OPT_SEED = 100  # Monte-Carlo seed of the start selection (never used for the reported figures)
EVAL_SEED = 1  # reported figures: uniform hemisphere
FOCUS_SEED = 2  # reported figures: truths uniform in the 20-70 deg depression band


def band_truths(n: int, seed: int, el_lo_deg: float = 20.0, el_hi_deg: float = 70.0) -> np.ndarray:
    """(n, 3) directions uniform in solid angle with depression in [el_lo, el_hi] deg."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(np.sin(np.radians(el_lo_deg)), np.sin(np.radians(el_hi_deg)), n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _template(targ: str):
    from wi2sar.array.beam import gaussian_gain_fn, gaussian_template, template_gain_fn
    from wi2sar.array.montecarlo import replay_profile_template
    from wi2sar.template.format import load_template

    if targ.startswith("gaussian:"):
        h = float(targ.split(":", 1)[1])
        return gaussian_template(h), gaussian_gain_fn(h), f"gaussian-{h:g}"
    if targ == "flight-profile":
        tpl = replay_profile_template()
        return tpl, template_gain_fn(tpl), "flight-profile"
    tpl = load_template(targ)
    return tpl, template_gain_fn(tpl), Path(targ).stem


def study(spec, targ: str, args, out: Path) -> dict:
    """One template: optimise every N from several starts under every objective variant, select each N's
    layout by the Monte-Carlo median on the optimisation seed, report it on the evaluation seeds."""
    from wi2sar.array import load_layout
    from wi2sar.array.montecarlo import fit_flight_noise, replay_noise, run_mc, summarize
    from wi2sar.array.optimize import Objective, evaluate, layout_dirs_body, optimize_layout, problem_for

    tpl, gain, tname = _template(targ)
    kind = args.noise or ("replay" if targ == "flight-profile" else "fit")
    noise = replay_noise(gain) if kind == "replay" else fit_flight_noise(gain)
    margin = float(np.median(noise.margin_db))
    print(f"[{tname}] noise {kind}: scale {noise.sigma_db:.2f} dB (nu {noise.nu:g}), median margin {margin:.1f} dB",
          file=sys.stderr)
    paper = load_layout(ROOT / "lenses" / "layouts" / "paper-2024.json")

    def mc(lay, trials, seed, truths=None):
        return run_mc(gain, layout_dirs_body(lay, spec), noise, trials, seed=seed, truths=truths)

    candidates = {}  # n -> list of (selection median, title, layout, report)
    for n in [int(x) for x in args.sizes.split(",")]:
        for oname in args.objectives.split(","):
            obj = Objective(sigma_db=noise.fisher_sigma_db, margin_db=margin, **OBJECTIVES[oname])
            starts = [(f"lattice{s}", None, s) for s in range(args.seeds)] + ([("paper", paper, 0)] if n == paper.n
                                                                               else [])
            for sname, init, seed in starts:
                t0 = time.perf_counter()
                lay, rep = optimize_layout(spec, gain, n, steps=args.steps, seed=seed, objective=obj, init=init,
                                           name=f"{spec.name}-opt{n}", progress=False)
                sel = summarize(mc(lay, args.select_trials, OPT_SEED))
                rep["wall_s"] = time.perf_counter() - t0
                print(f"[{tname}] N={n} {oname}/{sname}: selection median {sel['median_error_deg']:.2f} p80 "
                      f"{sel['p80_error_deg']:.2f} ({rep['wall_s']:.0f} s)", file=sys.stderr)
                candidates.setdefault(n, []).append((sel["median_error_deg"], f"{oname}/{sname}", lay, rep))

    layouts = {"paper-2024": (paper, "-")}
    for n, cands in candidates.items():
        for oname in args.objectives.split(","):  # best start per objective variant, for the table
            mine = [c for c in cands if c[1].startswith(oname + "/")]
            if mine:
                best = min(mine, key=lambda c: c[0])
                layouts[f"opt N={n} [{best[1]}]"] = (best[2], oname)
    chosen = {n: min(c, key=lambda c: c[0]) for n, c in candidates.items()}
    rows = []
    problem = problem_for(spec, gain, objective=Objective(sigma_db=noise.fisher_sigma_db, margin_db=margin))
    for title, (lay, oname) in layouts.items():
        ev = evaluate(problem, layout_dirs_body(lay, spec))
        r_u = summarize(mc(lay, args.trials, EVAL_SEED))
        r_f = summarize(mc(lay, args.trials, FOCUS_SEED, band_truths(args.trials, FOCUS_SEED)))
        rows.append({"template": tname, "noise": f"{kind} {noise.sigma_db:.2f} dB" + (
            f" t{noise.nu:.3g}" if np.isfinite(noise.nu) else ""), "layout": title, "n": lay.n, "objective": oname,
            "selected": any(lay is c[2] for c in chosen.values()),
            "median_deg": r_u["median_error_deg"], "p80_deg": r_u["p80_error_deg"],
            "ambiguous": r_u["ambiguous_fraction"], "heard": r_u["median_heard"],
            "band_median_deg": r_f["median_error_deg"], "band_p80_deg": r_f["p80_error_deg"],
            "band_ambiguous": r_f["ambiguous_fraction"], "bound_median_deg": ev["bound"]["median_deg"],
            "ambiguity_mean": ev["ambiguity_mean"], "constraints_ok": ev["constraints"]["ok"]})
        print(json.dumps(rows[-1]), file=sys.stderr)
    base = rows[0]
    sel_rows = {r["n"]: r for r in rows[1:] if r["selected"]}
    verdict = {}
    if 10 in sel_rows:
        verdict["opt10_median_cut"] = 1 - sel_rows[10]["median_deg"] / base["median_deg"]
        verdict["opt10_band_median_cut"] = 1 - sel_rows[10]["band_median_deg"] / base["band_median_deg"]
        verdict["opt10_cuts_median_by_20pct"] = bool(verdict["opt10_median_cut"] >= 0.20)
    if 8 in sel_rows:
        verdict["opt8_matches_paper10"] = bool(sel_rows[8]["median_deg"] <= base["median_deg"]
                                               and sel_rows[8]["p80_deg"] <= base["p80_deg"])
    for n, c in chosen.items():
        c[2].save(out / f"{tname}-opt{n}.json")
    return {"template": tname, "noise": {"kind": kind, "sigma_db": noise.sigma_db, "nu": noise.nu,
            "median_margin_db": margin, "source": noise.source}, "rows": rows, "verdict": verdict,
            "chosen": {n: c[1] for n, c in chosen.items()},
            "optimiser_wall_s": {f"{n}:{c[1]}": c[3]["wall_s"] for n, cs in candidates.items() for c in cs}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lens", default=str(ROOT / "lenses" / "wifi-5g-15cm.toml"))
    ap.add_argument("--templates", default=None, help="comma list of template .npz, 'gaussian:HPBW' or "
                    "'flight-profile'; default: measured (if shipped), gaussian:60, model")
    ap.add_argument("--noise", choices=("fit", "replay"), default=None,
                    help="fit: Gaussian sigma fitted here on the flight residuals against the template; replay: "
                         "wi2sar.doa.noise's Student-t fit (default: replay for flight-profile, else fit)")
    ap.add_argument("--objectives", default="rms,median", help=f"comma list of {sorted(OBJECTIVES)}")
    ap.add_argument("--trials", type=int, default=3000, help="evaluation trials (seeds 1 and 2)")
    ap.add_argument("--select-trials", type=int, default=1000, help="start-selection trials (seed 100)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=2, help="lattice starts per N and objective (+ the paper's at N=10)")
    ap.add_argument("--sizes", default="6,8,10")
    ap.add_argument("--out", default=str(ROOT / "out" / "layout_study"))
    args = ap.parse_args(argv)

    from wi2sar.spec import load_lens

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_lens(args.lens)
    if args.templates:
        targs = args.templates.split(",")
    else:
        measured = ROOT / "templates" / f"{spec.name}-measured.npz"
        targs = ([str(measured)] if measured.is_file() else []) + ["gaussian:60",
                                                                   str(ROOT / "templates" / f"{spec.name}-model.npz")]
    for t in targs:  # one file per template, so that templates can run as separate processes into one --out
        res = study(spec, t, args, out)
        res["settings"] = {k: getattr(args, k) for k in ("objectives", "trials", "select_trials", "steps", "seeds",
                                                         "sizes")}
        (out / f"study-{res['template']}.json").write_text(json.dumps(res, indent=1) + "\n")
    results = [json.loads(p.read_text()) for p in sorted(out.glob("study-*.json"))]
    cols = ["template", "noise", "layout", "median_deg", "p80_deg", "ambiguous", "band_median_deg", "band_p80_deg",
            "band_ambiguous", "heard", "constraints_ok"]
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for res in results:
        for r in res["rows"]:
            cells = [f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols]
            if r["selected"]:
                cells[2] = f"**{cells[2]}**"
            md.append("| " + " | ".join(cells) + " |")
    md.append("")
    md.append("Settings of this run (each template's own are in its study-*.json). ")
    md[-1] += (f"Evaluation: {args.trials} trials, uniform hemisphere (seed {EVAL_SEED}) and uniform in 20-70 "
               f"deg depression ('band', seed {FOCUS_SEED}); start selection on {args.select_trials} trials of seed "
               f"{OPT_SEED}; {args.steps} Adam steps, {args.seeds} lattice starts (+ paper at N=10); bold = selected.")
    for res in results:
        md.append(f"- {res['template']}: verdict {json.dumps(res['verdict'])}")
    (out / "layout_study.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
