"""Layout study: the paper's 10-antenna layout against co-optimised layouts at N = 6, 8, 10.

    python design/layout_study.py [--template T.npz] [--trials 3000] [--steps 300] [--out out/layout_study]

Noise is fitted on the real flight residuals (wi2sar.array.montecarlo.fit_flight_noise) against the same
template; the optimiser's bound uses that sigma and the flights' median link margin. Each layout is scored
by Monte Carlo (same truths and noise draws for every layout) with the grid-ML estimator (offset
elimination + censoring) and, for comparison, the project's DirectionFinder. Writes the table
(``layout_study.json`` / ``.md``), the layouts (``opt-N.json``) and figures.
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lens", default=str(ROOT / "lenses" / "wifi-5g-15cm.toml"))
    ap.add_argument("--template", default=None, help="template .npz, 'gaussian:HPBW' or 'flight-profile' (the "
                    "replay engineer's flight-fitted gain profile); default: the measured template if shipped, else "
                    "gaussian:60 (the paper's measured HPBW)")
    ap.add_argument("--noise", choices=("fit", "replay"), default=None,
                    help="fit: Gaussian sigma fitted here on the flight residuals against the template; replay: "
                         "wi2sar.doa.noise's Student-t fit (default: replay for flight-profile, else fit)")
    ap.add_argument("--global-weight", type=float, default=5.0, help="weight of the posterior-RMS error term")
    ap.add_argument("--trials", type=int, default=3000)
    ap.add_argument("--doa-trials", type=int, default=1000, help="trials for the DirectionFinder column (0: skip)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=2, help="optimiser restarts per N (best objective kept)")
    ap.add_argument("--sizes", default="6,8,10")
    ap.add_argument("--out", default=str(ROOT / "out" / "layout_study"))
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wi2sar.array import load_layout
    from wi2sar.array.beam import gaussian_gain_fn, gaussian_template, template_gain_fn
    from wi2sar.array.montecarlo import (
        doa_estimator,
        fit_flight_noise,
        replay_noise,
        replay_profile_template,
        run_mc,
        summarize,
    )
    from wi2sar.array.optimize import Objective, evaluate, layout_dirs_body, optimize_layout, problem_for
    from wi2sar.array.plot import plot_layouts
    from wi2sar.spec import load_lens
    from wi2sar.template.format import load_template

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_lens(args.lens)
    measured = ROOT / "templates" / f"{spec.name}-measured.npz"
    targ = args.template or (str(measured) if measured.is_file() else "gaussian:60")
    if targ.startswith("gaussian:"):
        h = float(targ.split(":", 1)[1])
        tpl, gain, tname = gaussian_template(h), gaussian_gain_fn(h), f"gaussian-in-dB HPBW {h:g} deg (analytic)"
    elif targ == "flight-profile":
        tpl = replay_profile_template()
        gain, tname = template_gain_fn(tpl), "flight-fitted gain profile (wi2sar.doa.noise)"
    else:
        tpl = load_template(targ)
        gain, tname = template_gain_fn(tpl), targ
    kind = args.noise or ("replay" if targ == "flight-profile" else "fit")
    noise = replay_noise(gain) if kind == "replay" else fit_flight_noise(gain)
    margin = float(np.median(noise.margin_db))
    obj = Objective(sigma_db=noise.fisher_sigma_db, margin_db=margin, global_weight=args.global_weight)
    problem = problem_for(spec, gain, objective=obj)
    print(f"template {tname}; flight-fitted noise scale {noise.sigma_db:.2f} dB (nu {noise.nu:g}), median margin "
          f"{margin:.1f} dB ({noise.source})", file=sys.stderr)

    paper = load_layout(ROOT / "lenses" / "layouts" / "paper-2024.json")
    layouts = {"paper-2024 (N=10)": paper}
    reports = {}
    for n in [int(x) for x in args.sizes.split(",")]:
        best = None
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            lay, rep = optimize_layout(spec, gain, n, steps=args.steps, seed=seed, objective=obj,
                                       name=f"{spec.name}-opt{n}")
            rep["wall_s"] = time.perf_counter() - t0
            if best is None or rep["after"]["objective_bound_deg"] < best[1]["after"]["objective_bound_deg"]:
                best = (lay, rep)
        lay, rep = best
        lay.save(out / f"opt-{n}.json")
        layouts[f"optimised (N={n})"] = lay
        reports[n] = rep

    rows = []
    results = {}
    for title, lay in layouts.items():
        d = layout_dirs_body(lay, spec)
        ev = evaluate(problem, d)
        res = run_mc(gain, d, noise, args.trials, seed=1)
        row = {"layout": title, "n": lay.n, **summarize(res), "bound_median_deg": ev["bound"]["median_deg"],
               "bound_rms_deg": ev["objective_bound_deg"], "ambiguity_mean": ev["ambiguity_mean"],
               "posterior_rms_deg": ev["posterior_rms_deg"],
               "constraints_ok": ev["constraints"]["ok"]}
        if args.doa_trials:
            rd = run_mc(gain, d, noise, args.doa_trials, seed=1, estimator=doa_estimator(tpl, lay))
            row.update({f"doa_{k}": v for k, v in summarize(rd).items() if k != "median_heard"})
        rows.append(row)
        results[title] = res
        print(json.dumps(row), file=sys.stderr)

    base = rows[0]
    by_n = {r["n"]: r for r in rows[1:]}
    verdict = {}
    if 10 in by_n:
        cut = 1 - by_n[10]["median_error_deg"] / base["median_error_deg"]
        verdict["opt10_median_cut"] = cut
        verdict["opt10_cuts_median_by_20pct"] = bool(cut >= 0.20)
    if 8 in by_n:
        verdict["opt8_matches_paper10"] = bool(by_n[8]["median_error_deg"] <= base["median_error_deg"]
                                               and by_n[8]["p80_error_deg"] <= base["p80_error_deg"])
    summary = {"template": tname, "lens": spec.name, "noise": {"sigma_db": noise.sigma_db, "median_margin_db": margin,
               "nu": noise.nu, "source": noise.source,
               "per_antenna_db_paper": None if noise.per_antenna_db is None else noise.per_antenna_db.tolist()},
               "objective": reports and next(iter(reports.values()))["objective"], "trials": args.trials,
               "noise_kind": kind, "rows": rows, "verdict": verdict,
               "optimiser": {n: {k: r[k] for k in ("steps", "loss_first", "loss_last", "wall_s")}
                             for n, r in reports.items()}}
    (out / "layout_study.json").write_text(json.dumps(summary, indent=1) + "\n")
    cols = ["layout", "median_error_deg", "p80_error_deg", "ambiguous_fraction", "median_heard", "bound_median_deg",
            "posterior_rms_deg", "ambiguity_mean", "constraints_ok"] + (["doa_median_error_deg", "doa_p80_error_deg",
                                                    "doa_ambiguous_fraction"] if args.doa_trials else [])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        md.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    md.append("")
    md.append(f"template: {tname}; noise: {kind} (scale {noise.sigma_db:.2f} dB, nu {noise.nu:g}); "
              f"median margin {margin:.1f} dB; {args.trials} trials; global weight {args.global_weight:g}")
    md.append(f"verdict: {json.dumps(verdict)}")
    (out / "layout_study.md").write_text("\n".join(md) + "\n")

    plot_layouts(out / "layouts.png", problem, {t: layout_dirs_body(lay, spec) for t, lay in layouts.items()})
    fig, ax = plt.subplots(figsize=(6, 4))
    for title, res in results.items():
        e = np.sort(res.error_deg)
        ax.plot(e, np.arange(1, e.size + 1) / e.size, label=title)
    ax.set_xlim(0, 90)
    ax.set_xlabel("error (deg)")
    ax.set_ylabel("CDF")
    ax.set_title(f"Monte Carlo, flight-fitted noise (sigma {noise.sigma_db:.1f} dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "error_cdf.png", dpi=110)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
