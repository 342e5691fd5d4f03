"""Acceptance study of the mission simulator: the paper's scenarios over many seeds, and channel fidelity.

    python design/mission_study.py run --scenario paper-forest-trial --runs 20 [--seed0 0]   # resumable
    python design/mission_study.py fidelity                # simulated vs real estimator PR on the artifact flights
    python design/mission_study.py report                  # design/mission_study.json + design/mission_study.png

Each run is a full ``wi2sar mission`` (frame bytes through the runtime, estimator, MAVLink vehicle); results
are stored one JSON per seed under design/mission_study/ so the runs can be done in several sittings.
Paper figures (MobiCom '26, Sec. 6): large area -- all five phones discovered within 13.5 min, mean
discovery latency 39.8 s; forest trial -- first contact 115 s, located at 224 s, 5 m error.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "design" / "mission_study"
FLIGHT = ROOT.parent / "shared" / "data" / "wi2sar-ae" / "data" / "fig11_direction_finding" / "fig11_dev_subset.csv"
PAPER = {"paper-large-area": {"all_discovered_s": 13.5 * 60, "mean_discovery_latency_s": 39.8},
         "paper-forest-trial": {"first_contact_s": 115.0, "located_s": 224.0, "error_m": 5.0}}


def cmd_run(args) -> None:
    import tempfile

    from tqdm import tqdm

    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(ROOT / "design" / "scenarios" / f"{args.scenario}.toml")
    STORE.mkdir(parents=True, exist_ok=True)
    for seed in tqdm(range(args.seed0, args.seed0 + args.runs), desc=args.scenario, file=sys.stderr):
        path = STORE / f"{args.scenario}-seed{seed:04d}.json"
        if path.is_file():
            continue
        with tempfile.TemporaryDirectory() as out:
            r = run_mission(sc, out, seed=seed, progress=False, write_pictures=False)
        r.pop("out", None)
        path.write_text(json.dumps(r) + "\n")


def cmd_fidelity(args) -> None:
    from wi2sar.sim.fidelity import chamber_template, simulated_pr

    real = json.loads(subprocess.run([sys.executable, "-m", "wi2sar", "replay", str(FLIGHT), "--mode", "correlation",
                                      "--json"], capture_output=True, text=True, check=True).stdout)
    measured = ROOT / "templates" / "wifi-5g-15cm-measured.npz"  # what `wi2sar replay` uses when it exists
    if measured.is_file():
        from wi2sar.template.format import load_template

        tpl = load_template(measured)
    else:
        tpl = chamber_template()
    sims = [simulated_pr(FLIGHT, tpl, seed=s) for s in range(args.seeds)]
    import numpy as np

    med = float(np.median([s["median_pr"] for s in sims]))
    out = {"real": {k: real[k] for k in ("rows", "median_pr", "median_error_deg", "p80_error_deg",
                                         "ambiguous_fraction")},
           "simulated": {"seeds": args.seeds, "median_pr": med, "per_seed": sims},
           "difference": round(med - real["median_pr"], 4), "within_0_02": abs(med - real["median_pr"]) <= 0.02}
    STORE.mkdir(parents=True, exist_ok=True)
    (STORE / "fidelity.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "simulated"} | {"simulated_median_pr": med}, indent=1))


def cmd_report(args) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from wi2sar.sim.montecarlo import summarize

    report = {}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for name in PAPER:
        runs = [json.loads(p.read_text()) for p in sorted(STORE.glob(f"{name}-seed*.json"))]
        if not runs:
            continue
        s = summarize(runs)
        s["paper"] = PAPER[name]
        report[name] = s
    if (STORE / "fidelity.json").is_file():
        f = json.loads((STORE / "fidelity.json").read_text())
        report["fidelity"] = {"real_median_pr": f["real"]["median_pr"], "simulated_median_pr":
                              f["simulated"]["median_pr"], "difference": f["difference"]}
    la = [json.loads(p.read_text()) for p in sorted(STORE.glob("paper-large-area-seed*.json"))]
    if la:
        t = [max(x["proven_s"] or np.inf for x in r["targets"] if x["victim"]) for r in la]
        lat = [x["discovery_latency_s"] for r in la for x in r["targets"] if x["discovery_latency_s"] is not None]
        axes[0].ecdf(np.array(t) / 60, label="all five discovered (sim)")
        axes[0].axvline(13.5, color="r", ls="--", label="paper: 13.5 min")
        axes[0].set(xlabel="minutes", ylabel="fraction of runs", title=f"large area ({len(la)} runs)")
        axes[0].legend(fontsize=8)
        axes[1].ecdf(lat, label=f"sim (mean {np.mean(lat):.1f} s)")
        axes[1].axvline(39.8, color="r", ls="--", label="paper mean: 39.8 s")
        axes[1].set(xlabel="discovery latency (s)", title="large area: in range -> proven")
        axes[1].legend(fontsize=8)
    fo = [json.loads(p.read_text()) for p in sorted(STORE.glob("paper-forest-trial-seed*.json"))]
    if fo:
        tg = [r["targets"][0] for r in fo]
        axes[2].ecdf([x["proven_s"] for x in tg if x["proven_s"] is not None], label="first contact")
        axes[2].ecdf([x["located_s"] for x in tg if x["located_s"] is not None], label="located")
        for v, c in ((115, "C0"), (224, "C1")):
            axes[2].axvline(v, color=c, ls="--")
        errs = [x["error_m"] for x in tg if x["error_m"] is not None]
        axes[2].set(xlabel="mission time (s)", title=f"forest ({len(fo)} runs): error median "
                    f"{np.median(errs):.1f} m (paper 5 m)")
        axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "design" / "mission_study.png", dpi=110)
    (ROOT / "design" / "mission_study.json").write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--scenario", required=True, choices=sorted(PAPER))
    r.add_argument("--runs", type=int, default=20)
    r.add_argument("--seed0", type=int, default=0)
    f = sub.add_parser("fidelity")
    f.add_argument("--seeds", type=int, default=5)
    sub.add_parser("report")
    args = ap.parse_args()
    {"run": cmd_run, "fidelity": cmd_fidelity, "report": cmd_report}[args.cmd](args)


if __name__ == "__main__":
    main()
