"""``wi2sar simulate S.toml --runs N [--seed0 S] [--jobs J] [--out DIR] --json``: Monte Carlo missions.

Reports discovery rate, time to first contact, time to locate, localization error and discovery latency
(median, 90th percentile, mean) over N seeds; every run is a full mission (see ``wi2sar mission``).
"""

from __future__ import annotations

import argparse
import json
import tempfile


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="Monte Carlo missions of a scenario over many seeds", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario TOML (design/scenarios/*.toml)")
    p.add_argument("--runs", type=int, default=20, help="number of missions (seeds seed0 .. seed0+N-1)")
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="processes")
    p.add_argument("--out", help="folder for the runs' logs (default: a temporary folder)")
    p.add_argument("--pictures", action="store_true", help="also draw each run's map and timeline")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from wi2sar.errors import UserError
    from wi2sar.sim.montecarlo import run_many, summarize
    from wi2sar.sim.scenario import load_scenario

    if not 1 <= args.runs <= 10_000:
        raise UserError(f"--runs: expected 1..10000, got {args.runs}")
    if not 1 <= args.jobs <= 64:
        raise UserError(f"--jobs: expected 1..64, got {args.jobs}")
    sc = load_scenario(args.scenario)  # validate before starting anything
    out = args.out or tempfile.mkdtemp(prefix=f"wi2sar-simulate-{sc.meta.name}-")
    results = run_many(args.scenario, args.runs, args.seed0, out, args.jobs, args.pictures, not args.quiet)
    summary = {"scenario": sc.meta.name, "out": out, **summarize(results),
               "per_run": [{"seed": r["seed"], "sim_seconds": r["sim_seconds"], "discovered": r["discovered"],
                            "located": r["located"], "end": r["end"],
                            "targets": [{k: t[k] for k in ("id", "proven_s", "located_s", "error_m",
                                                           "discovery_latency_s")} for t in r["targets"]]}
                           for r in results]}
    if args.json:
        print(json.dumps(summary))
    else:
        s = summary
        print(f"{s['scenario']}: {s['runs']} runs, discovery rate {s['discovery_rate']:.0%}, first contact median "
              f"{s['time_to_first_contact_s']['median']} s, located median {s['time_to_locate_s']['median']} s, "
              f"error median {s['error_m']['median']} m (p90 {s['error_m']['p90']} m); logs in {out}")
    return 0
