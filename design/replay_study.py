"""Real-flight replay study: every mode on the shared subset, two folds held out by whole collection_id.

    python design/replay_study.py [--flight CSV] [--out DIR]

For each fold j the noise model (gain profile, per-antenna noise, elevation prior) is fitted on the other fold's
collections, the single-packet parameters (temper, look-prior spread and kappa) and the fusion parameters (beta,
look kappa, turn-rate noise) are chosen on those training collections only (in-sample replay with that model),
and the fold's rows are then estimated. Modes: authors (per packet, no smoothing),
single (likelihood), correlation (template correlation, estimator engineer), fused (likelihood filter), fused +
authors (hybrid). Writes study.json, study.md and the report plots into DIR.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT.parent / "shared/data/wi2sar-ae/data/fig11_direction_finding/fig11_dev_subset.csv"
CANDIDATES = {"beta": (0.3, 0.5, 1.0), "look_kappa": (0.0, 5.0, 15.0), "q_rad2_s": (0.002, 0.01)}
SINGLE_CANDIDATES = {"temper": (0.2, 0.3, 0.5, 1.0), "spread_db": (1.0, 2.0, 4.0),
                     "kappa": (5.0, 10.0, 15.0, 20.0, 30.0)}
NOTES_AUTHORS_PER_PACKET = {"median_pr": 0.927, "p80_error_deg": 70.0, "ambiguous_fraction": 0.106}


def _score(s: dict) -> float:
    """Selection criterion on training rows (lower is better): p80 error + 100 x ambiguous - 100 x median PR."""
    return s["p80_error_deg"] + 100 * s["ambiguous_fraction"] - 100 * s["median_pr"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flight", default=str(FLIGHT))
    ap.add_argument("--out", default=str(ROOT / "design" / "out" / "replay_study"))
    args = ap.parse_args(argv)

    from wi2sar.doa import fusion, metrics
    from wi2sar.doa import replay as rp
    from wi2sar.doa.flightlog import read_flightlog
    from wi2sar.doa.noise import fit_noise
    from wi2sar.doa.report import write_report
    from wi2sar.frames import bearing_from_world_dir, world_dir_from_bearing

    log = read_flightlog(args.flight)
    ev = log.evaluated()
    folds = rp.split_collections(log)
    fold = np.array([folds[c] for c in log.collection_id])
    prs: dict[str, np.ndarray] = {}

    def world_pr(v, rows):
        b, e = bearing_from_world_dir(v)
        return metrics.pr(np.degrees(b), np.degrees(e), log.truth_az_deg[rows], log.truth_el_deg[rows])

    print("authors per packet ...", file=sys.stderr)
    a_az, a_el = rp._external(log, "authors", None, np.arange(log.rows))
    xb, xe = metrics.world_from_body(a_az, a_el, quat=log.quat)
    prs["authors"] = metrics.pr(xb, xe, log.truth_az_deg, log.truth_el_deg)
    a_dirs = world_dir_from_bearing(np.radians(xb), np.radians(xe))
    try:
        print("correlation per packet ...", file=sys.stderr)
        prs["correlation"] = rp.replay(log, "correlation").pr
    except Exception as exc:  # the estimator engineer's code may be missing or changing; the study goes on
        print(f"correlation mode skipped: {exc}", file=sys.stderr)

    for name, spread in (("strongest antenna", 1e-3), ("look prior only (1 dB)", 1.0)):  # pointing baselines
        prs[name] = world_pr(rp.power_look_dirs(log, np.arange(log.rows), spread), np.arange(log.rows))
    for name in ("single", "fused", "fused+authors"):
        prs[name] = np.full(log.rows, np.nan)
    chosen = {}
    for j in (0, 1):
        train, test = fold != j, fold == j
        model = fit_noise(log, train)
        rows_test, rows_train = np.where(test)[0], np.where(train)[0]
        # single: likelihood scores once for all rows with this fold's model; SingleParams picked on train rows
        dirs = rp.likelihood.fibonacci_hemisphere(3000, -10.0)
        sc = rp.single_scores(log, model, np.arange(log.rows), dirs)
        ev_train = np.where(train & ev)[0]
        results = []
        for t, sp, k in itertools.product(*SINGLE_CANDIDATES.values()):
            sp_ = rp.SingleParams(t, sp, k)
            p = world_pr(rp.pick_single(sc[ev_train], log, ev_train, dirs, sp_), ev_train)
            results.append((_score(metrics.summary(p)), sp_))
        single_params = min(results, key=lambda x: x[0])[1]
        print(f"fold {j} single: {single_params}", file=sys.stderr)
        prs["single"][rows_test] = world_pr(rp.pick_single(sc[rows_test], log, rows_test, dirs, single_params),
                                            rows_test)
        for name, sp_ in (("single (defaults)", rp.DEFAULT_SINGLE), ("single map, no look prior",
                                                                    rp.SingleParams(1.0, 1.0, 0.0, "map"))):
            prs.setdefault(name, np.full(log.rows, np.nan))[rows_test] = world_pr(
                rp.pick_single(sc[rows_test], log, rows_test, dirs, sp_), rows_test)
        kappa = rp.fit_kappa(prs["authors"][train & ev])
        results = []
        ll_train = rp.world_logliks(log, model, np.asarray(fusion.make_grid(1000).dirs), rows_train)
        for beta, look, q in itertools.product(*CANDIDATES.values()):
            params = rp.DEFAULT_PARAMS._replace(beta=beta, look_kappa=look, q_rad2_s=q)
            p = world_pr(rp.estimate_fused(log, model, rows_train, params, ll=ll_train), rows_train)
            results.append((_score(metrics.summary(p[ev[rows_train]])), beta, look, q))
            print(f"fold {j} beta {beta} look {look} q {q}: train score {results[-1][0]:.2f}", file=sys.stderr)
        _, beta, look, q = min(results)
        best = {False: rp.DEFAULT_PARAMS._replace(beta=beta, look_kappa=look, q_rad2_s=q)}
        best[True] = best[False]  # hybrid: the same filter, plus the authors' per-packet estimates
        ll_test = rp.world_logliks(log, model, np.asarray(fusion.make_grid(1000).dirs), rows_test)
        for hybrid in (False, True):
            extra = (a_dirs[rows_test], kappa) if hybrid else None
            key = "fused+authors" if hybrid else "fused"
            prs[key][rows_test] = world_pr(rp.estimate_fused(log, model, rows_test, best[hybrid], extra=extra,
                                                             ll=ll_test), rows_test)
        chosen[f"fold{j}"] = {"test_collections": sorted(set(log.collection_id[test].tolist())),
                              "single": single_params._asdict(),
                              "kappa_authors": kappa,
                              "fused": best[False]._asdict(), "fused+authors": best[True]._asdict(),
                              "noise": {"sigma_db": model.sigma_db, "profiles": {k: np.round(p.gain_db, 2).tolist()
                                                                                 for k, p in model.profiles.items()}}}

    table = {}
    for name, p in {**prs, "online (log)": log.log_score}.items():
        table[name] = {"all": metrics.summary(p[ev])}
        for j in (0, 1):
            table[name][f"fold{j}"] = metrics.summary(p[ev & (fold == j)])
    accept = {
        "single_beats_authors_per_packet_replayed": metrics.beats(table["single"]["all"], table["authors"]["all"]),
        "single_beats_notes_authors_per_packet": metrics.beats(table["single"]["all"], NOTES_AUTHORS_PER_PACKET),
        "fused_beats_online": metrics.beats(table["fused"]["all"], table["online (log)"]["all"]),
        "fused+authors_beats_online": metrics.beats(table["fused+authors"]["all"], table["online (log)"]["all"]),
        "fused+authors_beats_authors_per_packet": metrics.beats(table["fused+authors"]["all"],
                                                                table["authors"]["all"]),
    }
    for j in (0, 1):
        accept[f"fold{j}_fused_beats_online"] = metrics.beats(table["fused"][f"fold{j}"],
                                                              table["online (log)"][f"fold{j}"])
        accept[f"fold{j}_fused+authors_beats_online"] = metrics.beats(table["fused+authors"][f"fold{j}"],
                                                                      table["online (log)"][f"fold{j}"])
    result = {"flight": args.flight, "rows": log.rows, "scored_rows": int(ev.sum()), "layout_rows": log.layout_rows(),
              "floors_dbm": log.floors, "table": table, "chosen": chosen, "acceptance": accept,
              "notes_authors_per_packet": NOTES_AUTHORS_PER_PACKET}
    out = Path(args.out)
    write_report(out, log, prs, {k: v["all"] for k, v in table.items()})
    (out / "study.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    lines = ["| mode | split | rows | median PR | median err | p80 err | ambiguous |", "|---|---|---|---|---|---|---|"]
    for name, t in table.items():
        for split, s in t.items():
            if s["median_pr"] is not None:
                lines.append(f"| {name} | {split} | {s['rows']} | {s['median_pr']:.3f} | {s['median_error_deg']:.1f} | "
                             f"{s['p80_error_deg']:.1f} | {100 * s['ambiguous_fraction']:.1f} % |")
    (out / "study.md").write_text("\n".join(lines) + "\n\n" + json.dumps(accept, indent=1) + "\n")
    print(json.dumps({"table": {k: v["all"] for k, v in table.items()}, "acceptance": accept}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
