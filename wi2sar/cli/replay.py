"""``wi2sar replay FLIGHT.csv``: estimate every packet of a real flight log and score it against GPS truth.

Prints one JSON object (``--json``) with rows, median_pr, median_error_deg, p80_error_deg, ambiguous_fraction
and baseline_* (the log's own online estimate); ``--out`` writes one CSV row per input row, in input order.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a real flight log through the estimator and score it",
                       description=__doc__)
    p.add_argument("flight", help="flight log CSV (artifact format, 57 or 54 columns)")
    p.add_argument("--layout", help="layout file for every row (default: per row from rssi_header_raw tags, "
                   "lenses/layouts/paper-2024.json or paper-2025-07-09.json)")
    p.add_argument("--template", help="beam template .npz of single and fused modes (default: the shipped "
                   "templates/wifi-5g-15cm-measured.npz)")
    p.add_argument("--mode", default="fused", choices=("single", "fused", "authors"),
                   help="single: the flight estimator per packet; fused: each target's packets through the causal "
                   "ground-plane fusion (default); authors: the authors' algorithm per packet, no smoothing")
    p.add_argument("--noise", default=None, help="noise model JSON, 'default' (the shipped fit on the authors' "
                   "flight subset), or 'cv' (fitted on the other half of the collections); unset: 'cv' where the "
                   "flight file holds collections for both halves, else 'default' (one flight)")
    p.add_argument("--out", help="per-row CSV to write")
    p.add_argument("--report", help="directory for tables and PR CDF plots")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:

    from wi2sar import resources
    from wi2sar.array.layout import load_layout
    from wi2sar.doa import noise as noise_mod
    from wi2sar.doa.flightlog import read_flightlog
    from wi2sar.doa.replay import cross_validates, replay, summarize, write_rows
    from wi2sar.template.format import load_template

    layouts = [load_layout(args.layout)] if args.layout else None
    log = read_flightlog(args.flight, layouts)
    print(f"replay: {log.rows} rows, layouts {log.layout_rows()}, floors {sorted(set(log.floors.values()))}",
          file=sys.stderr)
    tpl_path = args.template or str(resources.template_path("wifi-5g-15cm-measured"))
    template = load_template(tpl_path) if args.mode != "authors" else None
    if args.noise is None and args.mode != "authors":
        args.noise = "cv" if cross_validates(log) else "default"
        print(f"replay: --noise {args.noise}", file=sys.stderr)
    if args.noise in (None, "cv"):
        noise = "cv"
    elif args.noise == "default":
        noise = noise_mod.load_noise()
    else:
        noise = noise_mod.load_noise(args.noise)
    res = replay(log, args.mode, noise, template)
    out = {"mode": args.mode, "template": tpl_path if template is not None else None, "noise": args.noise,
           **summarize(log, res)}
    if args.out:
        write_rows(args.out, log, res)
    if args.report:
        from wi2sar.doa.report import write_report

        write_report(args.report, log, {args.mode: res.pr}, out)
    text = json.dumps(out, indent=None if args.json else 1)
    print(text)
    return 0
