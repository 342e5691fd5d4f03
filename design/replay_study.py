"""Real-flight replay study of the flight estimator, with nested cross-validation by whole collection.

    python design/replay_study.py [--flight CSV] [--out DIR]

Which data chose what:
- Outer folds: the shared subset's collections split in two halves, stratified by layout
  (``wi2sar.doa.replay.split_collections``). Each half is scored with everything chosen on the other half only.
- Inside a training half: its collections are split in two again; every candidate constant (single-packet temper
  and look kappa; fusion beta and the outlier floors of packets heard on at most and on more than four antennas) is
  scored on each inner half with the noise model fitted on the other inner half, the two scores summed, and the
  best kept. Then the noise model is refitted on the whole training half and the held-out half is estimated with
  the chosen constants.
- The shipped defaults (``wi2sar.doa.estimator.Params``, ``wi2sar.doa.fusion.FusionParams``) are chosen the same
  way on the whole subset (every row of it is training data for the flight rows nobody here has), and the shipped
  noise model is fitted on the whole subset (``wi2sar/doa/noise_default.json``).
- The template is the shipped measured one throughout (chosen by nobody's score: it is the chamber's).
Baselines, computed here on the same rows: the authors' algorithm per packet (their release, no smoothing) and
their logged online estimate. Writes study.json, study.md and the PR plots into DIR.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT.parent / "shared/data/wi2sar-ae/data/fig11_direction_finding/fig11_dev_subset.csv"
SINGLE = {"temper": (0.2, 0.3, 0.5), "kappa": (5.0, 15.0, 30.0)}
# the evidence's weight in the fusion and the outlier floors of packets heard on at most / more than four antennas
# (their product); the look prior's weight in the fusion: design/mission_study.py choose-look
FUSED = {"beta": (0.15, 0.3, 0.5), "outlier": (0.1, 0.2, 0.4), "outlier_many": (0.0, 0.002, 0.01)}


def score(s: dict) -> float:
    """Selection criterion on training rows (lower is better): p80 error + 100 x ambiguous - 100 x median PR."""
    return s["p80_error_deg"] + 100 * s["ambiguous_fraction"] - 100 * s["median_pr"]


def _halves(log, collections: list[str]) -> dict:
    """Two halves of these collections, stratified by layout, by decreasing size (as split_collections)."""
    out = {}
    for k in range(len(log.layouts)):
        cs = [c for c in collections if np.any((log.collection_id == c) & (log.layout_id == k))]
        sizes = {c: int(np.sum(log.collection_id == c)) for c in cs}
        for j, c in enumerate(sorted(cs, key=lambda c: (-sizes[c], c))):
            out.setdefault(c, (j + k) % 2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flight", default=str(FLIGHT))
    ap.add_argument("--out", default=str(ROOT / "design" / "out" / "replay_study"))
    args = ap.parse_args(argv)

    from wi2sar.doa import estimator as est
    from wi2sar.doa import fusion, metrics
    from wi2sar.doa import replay as rp
    from wi2sar.doa.flightlog import read_flightlog
    from wi2sar.doa.noise import fit_noise
    from wi2sar.doa.report import write_report
    from wi2sar.frames import bearing_from_world_dir

    t_start = time.time()
    log = read_flightlog(args.flight)
    ev = log.evaluated()
    template = rp.default_template()
    gains = rp.truth_gains(log, template)
    outer = rp.split_collections(log)
    fold = np.array([outer[c] for c in log.collection_id])

    def pr_of(world, rows):
        b, e = bearing_from_world_dir(world)
        return metrics.pr(np.degrees(b), np.degrees(e), log.truth_az_deg[rows], log.truth_el_deg[rows])

    def run(train: np.ndarray, test: np.ndarray, mode: str, params, fparams) -> np.ndarray:
        """PR (len(test rows),) of ``mode`` on the test rows, noise fitted on the train rows."""
        model = fit_noise(log, train, gains)
        rows = np.where(test)[0]
        dfs = rp.finders(log, template, model, params, fparams)
        if mode == "single":
            return pr_of(rp.estimate_single(log, dfs, rows)[0], rows)
        return pr_of(rp.estimate_fused(log, dfs, rows, progress=False)[0], rows)

    def select(train_cids: list[str]) -> tuple[est.Params, fusion.FusionParams, dict]:
        """Constants chosen on these collections only (inner two-fold CV)."""
        inner = _halves(log, train_cids)
        member = np.array([c in inner for c in log.collection_id])
        ifold = np.array([inner.get(c, -1) for c in log.collection_id])
        trace = {"single": [], "fused": []}

        def inner_score(mode, params, fparams):
            s = 0.0
            for j in (0, 1):
                test = member & (ifold == j)
                p = run(member & (ifold != j), test, mode, params, fparams)
                s += score(metrics.summary(p[ev[test]]))
            return s

        best_s = None
        for temper, kappa in itertools.product(SINGLE["temper"], SINGLE["kappa"]):
            prm = est.Params(temper=temper, kappa=kappa)
            s = inner_score("single", prm, fusion.FusionParams())
            trace["single"].append({"temper": temper, "kappa": kappa, "score": round(s, 3)})
            if best_s is None or s < best_s[0]:
                best_s = (s, prm)
        best_f = None
        for beta, few, many in itertools.product(FUSED["beta"], FUSED["outlier"], FUSED["outlier_many"]):
            fp = fusion.FusionParams(beta=beta, outlier=few, outlier_many=many)
            s = inner_score("fused", best_s[1], fp)
            trace["fused"].append({"beta": beta, "outlier": few, "outlier_many": many, "score": round(s, 3)})
            if best_f is None or s < best_f[0]:
                best_f = (s, fp)
        return best_s[1], best_f[1], trace

    print("authors' algorithm per packet ...", file=sys.stderr)
    authors = rp.replay(log, "authors").pr
    prs = {"single": np.full(log.rows, np.nan), "fused": np.full(log.rows, np.nan)}
    chosen = {}
    for j in (0, 1):
        train_cids = sorted(set(log.collection_id[fold != j].tolist()))
        print(f"outer fold {j}: selecting on {len(train_cids)} collections ...", file=sys.stderr)
        prm, fp, trace = select(train_cids)
        chosen[f"fold{j}"] = {"single": prm._asdict(), "fusion": {"beta": fp.beta, "outlier": fp.outlier,
                                                                 "outlier_many": fp.outlier_many,
                                                                 "look_weight": fp.look_weight},
                              "trained_on": train_cids, "trace": trace}
        test = fold == j
        for mode in ("single", "fused"):
            prs[mode][test] = run(fold != j, test, mode, prm, fp)
    print("shipped defaults: selecting on every collection ...", file=sys.stderr)
    prm, fp, trace = select(sorted(set(log.collection_id.tolist())))
    chosen["shipped"] = {"single": prm._asdict(), "fusion": {"beta": fp.beta, "outlier": fp.outlier,
                                                             "outlier_many": fp.outlier_many,
                                                             "look_weight": fp.look_weight},
                         "trace": trace}

    rows = []
    table = {"authors per packet": authors, "online (log)": log.log_score, **prs}
    for name, p in table.items():
        for split, m in (("all", ev), ("fold0", ev & (fold == 0)), ("fold1", ev & (fold == 1))):
            rows.append({"mode": name, "split": split, **metrics.summary(p[m])})
    held = {r["mode"]: r for r in rows if r["split"] == "all"}
    verdict = {"single_beats_authors_per_packet": metrics.beats(held["single"], held["authors per packet"]),
               "fused_beats_online": metrics.beats(held["fused"], held["online (log)"])}
    for j in (0, 1):
        f = {r["mode"]: r for r in rows if r["split"] == f"fold{j}"}
        verdict[f"fold{j}_single_beats_authors_per_packet"] = metrics.beats(f["single"], f["authors per packet"])
        verdict[f"fold{j}_fused_beats_online"] = metrics.beats(f["fused"], f["online (log)"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    study = {"flight": Path(args.flight).name, "template": "templates/wifi-5g-15cm-measured.npz",
             "candidates": {"single": SINGLE, "fused": FUSED}, "chosen": chosen, "held_out": rows,
             "verdict": verdict, "seconds": round(time.time() - t_start, 1)}
    (out / "study.json").write_text(json.dumps(study, indent=1) + "\n")
    md = ["| mode | split | rows | median PR | median err | p80 err | ambiguous |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['mode']} | {r['split']} | {r['rows']} | {r['median_pr']:.3f} | {r['median_error_deg']:.1f} | "
                  f"{r['p80_error_deg']:.1f} | {100 * r['ambiguous_fraction']:.1f} % |")
    (out / "study.md").write_text("\n".join(md) + "\n\n" + json.dumps(verdict, indent=1) + "\n")
    write_report(out, log, table, held["fused"])
    print("\n".join(md))
    print(json.dumps({k: v for k, v in chosen.items() if k != "trace"}, default=str)[:2000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
