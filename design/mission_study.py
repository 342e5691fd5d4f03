"""Acceptance study of the mission simulator: the paper's scenarios over many seeds, and channel fidelity.

    python design/mission_study.py run --scenario paper-forest-trial --runs 20 [--seed0 0] [--store DIR]
    python design/mission_study.py fidelity                # simulated vs real estimator PR on the artifact flights
    python design/mission_study.py report [--baseline DIR] [--previous DIR] [--geometry DIR]  # .json/.png/.md

Each run is a full mission through the engine of ``wi2sar simulate`` (``wi2sar.sim.montecarlo.run_many``: frame
bytes through the runtime, estimator, MAVLink vehicle); results are stored one JSON per seed under
design/mission_study/ (or ``--store``) so the runs can be done in several sittings (resumable). ``report
--baseline DIR`` puts a store of an earlier code version beside the current one in the .md table.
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
# The mission clock (first_heard_s/proven_s/located_s) starts when the survey starts at altitude over the takeoff
# point; the paper's 115 s / 224 s count the trial, which the text does not define further (design/mission_study.md).
# The sim's takeoff (armed -> 40 m -> AUTO) takes 18.0 s of vehicle time (45.2 -> 63.2 s, seed 0 telemetry), added
# for the "from takeoff" rows.
TAKEOFF_CLIMB_S = 18.0


def cmd_run(args) -> None:
    import tempfile

    from tqdm import tqdm

    from wi2sar.sim.montecarlo import run_many

    source = str(ROOT / "design" / "scenarios" / f"{args.scenario}.toml")
    store = Path(args.store) if args.store else STORE
    store.mkdir(parents=True, exist_ok=True)
    for seed in tqdm(range(args.seed0, args.seed0 + args.runs), desc=args.scenario, file=sys.stderr):
        path = store / f"{args.scenario}-seed{seed:04d}.json"
        if path.is_file():
            continue
        with tempfile.TemporaryDirectory() as tmp:
            (r,) = run_many(source, 1, seed, args.logs or tmp, jobs=1, progress=False)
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


def _load(store: Path, name: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(store.glob(f"{name}-seed*.json"))]


def _q(x: list[float]) -> tuple[float | None, float | None]:
    """(median, 90th percentile) of the finite values, None when there are none."""
    import numpy as np

    a = np.array([v for v in x if v is not None and np.isfinite(v)], float)
    return (None, None) if a.size == 0 else (round(float(np.median(a)), 1), round(float(np.percentile(a, 90)), 1))


def outcomes(name: str, runs: list[dict]) -> dict:
    """The issue's figures for one scenario: per-run outcomes as (median, p90) pairs and counts."""
    if name == "paper-large-area":
        every = [max(x["proven_s"] if x["proven"] else float("inf") for x in r["targets"] if x["victim"])
                 for r in runs]
        lat = [x["discovery_latency_s"] for r in runs for x in r["targets"] if x["discovery_latency_s"] is not None]
        return {"runs": len(runs), "all_five_within_13_5_min": sum(t <= 13.5 * 60 for t in every),
                "all_five_s": _q(every), "discovery_latency_s": _q(lat),
                "mean_discovery_latency_s": round(sum(lat) / max(len(lat), 1), 1)}
    tg = [r["targets"][0] for r in runs]
    err = [x["error_m"] for x in tg if x["error_m"] is not None]
    return {"runs": len(runs), "first_contact_s": _q([x["proven_s"] for x in tg]),
            "located_count": sum(x["located_s"] is not None for x in tg),
            "located_s": _q([x["located_s"] for x in tg]),
            "located_s_all_runs": _q([x["located_s"] if x["located_s"] is not None else float(r["sim_seconds"])
                                      for x, r in zip(tg, runs, strict=True)]),
            "located_within_10_m_s": _q([x["located_s"] if x["located_s"] is not None and x["error_m"] <= 10.0
                                         else 900.0 for x in tg]),  # the scenario's duration_s
            "error_m": _q(err), "error_over_15_m": sum(e > 15.0 for e in err),
            "first_contact_from_takeoff_s": _q([x["proven_s"] + TAKEOFF_CLIMB_S for x in tg
                                                if x["proven_s"] is not None]),
            "located_from_takeoff_s": _q([x["located_s"] + TAKEOFF_CLIMB_S for x in tg
                                          if x["located_s"] is not None])}


def _cell(v) -> str:
    if isinstance(v, (tuple, list)):
        return " / ".join("-" if x is None else f"{x:g}" for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


ROWS = {"paper-large-area": [("all five found within 13.5 min (runs)", "all_five_within_13_5_min", "yes (1 flight)"),
                             ("time to all five, s (median / p90)", "all_five_s", "<= 810"),
                             ("mean discovery latency, s", "mean_discovery_latency_s", "39.8"),
                             ("discovery latency, s (median / p90)", "discovery_latency_s", "-")],
        "paper-forest-trial": [("first contact, s (median / p90)", "first_contact_s", "115"),
                               (f"first contact from takeoff, s (+{TAKEOFF_CLIMB_S:g} s climb)",
                                "first_contact_from_takeoff_s", "115"),
                               ("located within 900 s (runs)", "located_count", "yes (1 trial)"),
                               ("located at, s (median / p90 of located runs)", "located_s", "224"),
                               (f"located from takeoff, s (+{TAKEOFF_CLIMB_S:g} s climb)", "located_from_takeoff_s",
                                "224"),
                               ("located at, s (median / p90, unlocated = 900)", "located_s_all_runs", "-"),
                               ("located within 10 m at, s (median / p90; otherwise 900)",
                                "located_within_10_m_s", "224"),
                               ("error, m (median / p90)", "error_m", "5"),
                               ("located more than 15 m off (runs)", "error_over_15_m", "-")]}


NOTES = """Columns (forest): "before" (design/mission_study/before) is the code before the robust fusion; "previous"
(design/mission_study/sw-corner) is the code and scenario before the trial-geometry correction of 2026-12-13 (robust
fusion, RSS-gated stop, resume/loss/entry fixes; the phone 196 m from takeoff: OLD GEOMETRY, as "before");
"paper geometry" (design/mission_study/paper-geometry-no-weak) is the same code with the phone at the trial's 116 m
from takeoff; "after" is that plus the 1-2-chain weak bearings (section "Trial geometry, clock and weak bearings").
Large area: no "previous" store ("-"); its "after" runs are the earlier ones (an unguided flight: its figures are
first-contact times, which neither change of 2026-12-13 touches).

"before" for the forest is the code before the robust fusion on the same radio world and loop (an A/B of the
guidance/fusion files only). "before" for the large area is an earlier run (06:57 UTC, older radio world): that
flight is unguided (`guided = false`), so nothing below touches it (seeds 0 and 1 re-run with the before code on
today's radio world give the very same discovery times as after); its before/after differences come from the
radio-world changes made in between.

## Trial geometry, clock and weak bearings (2026-12-13)

- **The paper's trial** (wi2sar-mobicom26.tex, Sec. "End-to-End Trial", Fig. 12c): single-blind, Scene-F forest,
  40,000 m^2; "acquires the initial signal ... at 115 s, then switches to guided navigation. At 224 s, the system
  signals successful localization; the pilot reports the target's position by ascending"; 5 m error. Survey: zigzag
  at spacing twice the working range (Sec. 4), piloted manually after the guidance (Sec. 6 setup).
- **Its log** (artifact data/fig12_trajectory/fig12c_full_wi2sar_trial.csv, 1,112 packets of IP15; phone at
  22.402448, 114.276218 in fig12_metadata.csv): the phone lay 75.4 m south and 88.6 m west of the takeoff point,
  **116.3 m** away (the scenario had 196 m); the drone flew at 38.0-39.4 m above takeoff until the final ascent
  (40 m here), at <= 2.8 m/s; its first packet came from 73.7 m horizontal (83.5 m slant), 44 m from takeoff.
  The ascent (the pilot's report) starts 271.6 s after the first packet, 5.0 m from the phone -- the paper's 5 m.
  109 s after the first packet (224 - 115) the drone hovered 10.1 m from the phone (108-157 s): consistent with
  "the system signals" at 224 s if the first packet is the 115 s. The log holds only the packets heard
  (gps_ts_ms 902,739 at the first one, no track before it), so the pre-contact zigzag and the clock's origin
  are not in the data; the text counts the trial ("first performs an exploratory search and acquires ... at
  115 s"), read here as from takeoff.
- **Scenario change** (design/scenarios/paper-forest-trial.toml): the phone moved from (E 60, N 50) to (E 21.9,
  N -24.6): the trial's offset from takeoff turned by 180 deg (every planned survey starts at the south-west
  corner, the takeoff point, so the trial's south-west offset is mirrored to north-east), 116.3 m from takeoff;
  nothing else (radio, canopy, altitude, speeds, spacing) changed. The survey's first leg now passes 88.6 m from
  the phone, so first contact comes much earlier than in the trial, whose pre-contact path is unknown.
- **Clock**: `first_heard_s`/`proven_s`/`located_s` count from the start of the survey at 40 m over the takeoff
  point (the mission loop's t0, AUTO). The "from takeoff" rows add the sim's 18.0 s takeoff (armed -> 40 m ->
  AUTO, vehicle time 45.2 -> 63.2 s; the "63 s" before includes the sim's 45 s of pre-arm/EKF start-up on the
  ground, which a takeoff clock would not count). "first contact" is `proven_s` (the handshake).
- **Weak bearings** (`wi2sar.mission.estimation.WEAK_QUALITY` = 0.2): a snapshot heard on 1-2 chains has no score
  (the estimator needs >= 3), only the heard antennas' power-weighted look direction; it was dropped, now it
  enters the fusion as an estimate of quality 0.2 (kappa 0.48 against 12 for quality 1). 20 seeds, paper
  geometry: located median / p90 219.9 / 321.1 -> 186.9 / 280.9 s, error 4.9 / 10.2 -> 4.2 / 9.5 m, false
  targets 0 -> 0, errors > 15 m 0 -> 0, > 10 m 3 -> 2; 15 seeds faster, 3 equal, 2 slower (seed 8 233.9 -> 560.2 s,
  seed 17 222.8 -> 270.8 s). In the earlier geometry (phone 196 m out), seeds 11 / 12 -- proven at 157 / 155 s with
  68 + 9 / 122 + 9 of their 80 / 132 snapshots on 1-2 chains (below) -- are located at 214.5 / 205.0 s instead of
  344.1 / 353.7 s (error 7.96 / 8.89 m instead of 5.49 / 3.96 m; no false target).

## Why (diagnosis, forest, 20 seeds of the code before; phone 196 m from takeoff)

- **First contact** is the survey geometry, not the radio: the plan starts at the south-west corner, 196 m from
  the phone; the drone is first within 100 m of it at 120 s and within 80 m at 132 s, and first contact comes at
  a median 68 m horizontal (p10 58 m, p90 104 m) -- the trial's first packet came from 74 m too -- after the idle
  phone's next scan (36 s median interval). In the trial the takeoff point was 116 m from the phone (artifact
  fig12c, `distance_from_takeoff` over the phone), 80 m (40 s at 2 m/s) closer than this scenario's start; the
  scenario keeps the plan's corner start (the phone's position is unknown to a planner), so first contact stays
  ~30 s behind the paper's 115 s; guidance cannot change it (identical before and after). The mission clock
  starts after takeoff (63 s of climb to 40 m are not counted).
- **False stops**: at 45-150 m the single snapshot estimates scatter (bearing error median 44 deg at 60-80 m), and
  the old fusion (a vMF product read through its posterior mean) averaged scattered bearings toward straight
  down: fused depression median 64-65 deg at 45-150 m (truth 21-29 deg), >= 80 deg on 8-12 % of the ticks -- as
  often as 5-10 m from the phone (9 %) -- with a "quality" of 0.97-0.98 everywhere. Three such ticks in a row
  stopped seed 0 58 m and seed 16 47 m from the phone.
- **Not located in 900 s**: hovering ("no estimate") where the link was lost until `lost` (60 s), then the survey
  resumes from its first waypoint (the mission link never streams MISSION_CURRENT, so the resume item is always
  the first one) -- about 250 s per loss; and circling the phone 5-10 m out (the fused bearing lagged the true one
  by ~50 deg with the filter's 60-m motion term) without three readings >= 80 deg (the estimator reads a median
  75 deg overhead).
- **Proximity is in the RSS**: the best-chain RSS level (median over 8 s) is -71 dBm within 5 m (p10 -76) and
  -83..-87 dBm at 45-150 m (p90 -78..-80): the link tells near from far where the direction cannot.

## What changed

- `wi2sar.doa.fusion`: `robust_loglik` (vMF mixed with a flat outlier floor) and `mode_direction` (mean of the
  30-deg cap around the posterior mode, and its mass as quality). Re-fusing the old runs' snapshots offline: at
  45-150 m the fused depression median drops to 49-55 deg (>= 80 deg on 3-5 % of ticks), the bearing error
  median from 23/36/53 deg to 17/25/16 deg (45-60/60-80/80-150 m), and quality 0.50-0.76 instead of 0.98.
- `wi2sar.mission.estimation.Fusion`: the robust fusion, motion term at 25 m range (not 60 m), and per target the
  window's median best-chain RSS, consistency and steepness carried on each fused estimate.
- `wi2sar.flight.guidance.guidance_step` (all new behaviour off by default): a high depression counts only with a
  near link (>= sensitivity + 15 dB and within 12 dB of the approach's peak); stop on 3 of the last 5 readings and
  report the mean of their ground points; descend only with the link >= sensitivity + 12 dB; when the link falls
  10 dB off its peak > 15 m from where the peak was heard, fly back there; silent spells are flown (back to the
  peak point, or on along the bearing for 10 s) instead of hovered; a dwell stop at the centroid of 20 near,
  >= 70-deg readings within 60 s (circling the phone). `wi2sar.mission.guide` sets these from the scenario.

## Resume, loss and entry (forest, 20 seeds, after vs previous)

- **Survey restart after a loss**: `MISSION_RATES_HZ` never requested MISSION_CURRENT, so the reported item stayed 0
  and every resume after a lost approach was `max(0, first_wp_seq)`, the first survey waypoint (the sim, like
  ArduPilot, flies to whatever MISSION_SET_CURRENT names): 230-250 s re-flown per loss. The mission now streams
  MISSION_CURRENT at 2 Hz and resumes at the item the interrupted leg was flying to (`guide.resume_item`; what
  ArduPilot does itself on re-entering AUTO). Alone (scratch, 20 seeds): located median / p90 315.2 / 597.6 ->
  287.1 / 482.8 s; seed 2 634 -> 490 s.
- **Entering guidance on an unusable estimate**: a target was queued whenever it had *any* fused estimate; the
  guidance ignores estimates below `MIN_QUALITY` (0.35) and counts a stale one as its last, so the survey was
  interrupted to hover: 21 of 26 guide entries started on such an estimate (scratch runs with the stream fix), 504 s
  of zero-velocity hover in 20 runs, and seed 2 re-entered with an 18-s-old estimate and hovered 42 s into `lost`.
  Now a target is queued only with a fused estimate <= 8 s old (`HOLD_AFTER_S`) and quality >= 0.35
  (`guide.may_approach`); the survey leg flies on meanwhile (it often passes closer to the phone: seed 3's second
  entry was 70 m out on the leg that passes 5 m from it). 85 s of hover in 20 runs and 1 loss (scratch runs with
  the stream fix only: 504 s and 6 losses).
- **A far phone gone quiet**: when the approach never heard a link good enough to descend on (peak < sensitivity +
  12 dB) and the phone is silent, the drone coasts 10 s along the last bearing and gives up after 25 s
  (`lost_far_after_s`, was 60 s of hover); the survey resumes at the interrupted leg and the target may be
  re-approached 20 s later (was 60 s) with a fresh estimate. A phone heard near keeps the 60 s (coasting back to the
  strongest-link point). Flying back to the first/strongest point first was not added: after a far loss the
  resumed leg starts near it (scratch runs: seed 2 lost 19 m from its entry point, seed 3 36 m).
- **Proven at ~155 s, first estimate at 308-320 s (seeds 11, 12)**: realistic, not a bug. Between proof and
  300 s the aggregator emits 80 (seed 11) / 132 (seed 12) snapshots of the phone at 61-92 m / 61-103 m
  horizontal (median 73 / 76 m) under canopy, and 68 + 9 / 122 + 9 of them carry only 1-2 chains; the estimator
  needs >= 3 chains for a score (fewer: the power-centroid direction with NaN quality, which `Estimator.world`
  drops), leaving 3 / 1 usable snapshots. The survey flies on, the phone loses the beacons (200 / 211 s) and
  re-associates when the next leg comes back (297 / 308 s). The 1-2-chain centroid directions now enter as weak
  estimates (section "Trial geometry, clock and weak bearings").
- **Error**: the stop rule is unchanged; the entry and loss changes move the approach paths, and two seeds now stop
  11.5-11.8 m from the phone (13: at 26 m while descending past it; 18: 10-13 m past it at 2.5 m/s, readings at
  82 deg where the true depression is 62-68 deg) -- the estimator's depression noise near the phone, which the
  RSS cannot resolve (25.5 vs 27.8 m slant: 0.7 dB). Capping the speed at 1.5 m/s with a near link was tried
  (20 seeds: error p90 8.7 m, located p90 406.5 s: worse) and dropped.
"""


def write_markdown(after: dict, before: dict, previous: dict | None = None, geometry: dict | None = None) -> str:
    lines = ["# Mission study: the paper's two trials over many seeds", "",
             "Generated by `python design/mission_study.py report --baseline DIR --previous DIR --geometry DIR` from",
             "the per-seed results in `design/mission_study/` (after) and the stores named below; every run is a",
             "full simulated mission through `wi2sar.sim.montecarlo.run_many` (the engine of `wi2sar simulate`),",
             "seeds 0..N-1.", ""]
    for name, rows in ROWS.items():
        if name not in after:
            continue
        a, b = after[name], before.get(name)
        p = None if previous is None else previous.get(name)
        g = None if geometry is None else geometry.get(name)
        far = " (old geometry: 196 m)" if name == "paper-forest-trial" else ""  # phone from takeoff
        mid = f" previous{far} |" if previous is not None else ""
        mid += " paper geometry (116 m) |" if g else ""
        aft = " after (116 m)" if far else " after"
        lines += [f"## {name} ({a['runs']} seeds)", "",
                  f"| figure | paper | before{far} |{mid}{aft} |", "|---|---|" + "---|" * (1 + mid.count("|")) + "---|"]
        for label, key, paper in rows:
            pc = (f" {_cell(p[key]) if p and key in p else '-'} |") if previous is not None else ""
            pc += f" {_cell(g[key]) if key in g else '-'} |" if g else ""
            lines.append(f"| {label} | {paper} | {_cell(b[key]) if b and key in b else '-'} |{pc} {_cell(a[key])} |")
        lines.append("")
    return "\n".join(lines) + "\n" + NOTES


def cmd_report(args) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from wi2sar.sim.montecarlo import summarize

    base = Path(args.baseline) if args.baseline else None
    prev = Path(args.previous) if args.previous else None
    geo = Path(args.geometry) if args.geometry else None
    report = {}
    after, before, previous = {}, {}, ({} if prev is not None else None)
    geometry = {} if geo is not None else None
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for name in PAPER:
        runs = _load(STORE, name)
        if not runs:
            continue
        s = summarize(runs)
        s["paper"] = PAPER[name]
        after[name] = s["outcomes"] = outcomes(name, runs)
        if base is not None and _load(base, name):
            before[name] = s["baseline_outcomes"] = outcomes(name, _load(base, name))
        if prev is not None and _load(prev, name):
            previous[name] = s["previous_outcomes"] = outcomes(name, _load(prev, name))
        if geo is not None and _load(geo, name):
            geometry[name] = s["geometry_outcomes"] = outcomes(name, _load(geo, name))
        report[name] = s
    if (STORE / "fidelity.json").is_file():
        f = json.loads((STORE / "fidelity.json").read_text())
        report["fidelity"] = {"real_median_pr": f["real"]["median_pr"], "simulated_median_pr":
                              f["simulated"]["median_pr"], "difference": f["difference"]}
    la = _load(STORE, "paper-large-area")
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
    for store, ls, tag in ((STORE, "-", "after, 116 m"), (prev, "--", "previous, 196 m"),  # phone from takeoff
                           (base, ":", "before, 196 m")):  # the "paper geometry" store: .md only
        fo = _load(store, "paper-forest-trial") if store is not None else []
        if not fo:
            continue
        tg = [r["targets"][0] for r in fo]
        loc = [x["located_s"] if x["located_s"] is not None else np.inf for x in tg]
        axes[2].ecdf([x["proven_s"] for x in tg if x["proven_s"] is not None], ls=ls, color="C0",
                     label=f"first contact ({tag})")
        axes[2].ecdf(loc, ls=ls, color="C1", label=f"located ({tag}: {sum(np.isfinite(loc))}/{len(tg)})")
        errs = [x["error_m"] for x in tg if x["error_m"] is not None]
        axes[3].ecdf(errs, ls=ls, color="C2", label=f"{tag}: median {np.median(errs):.1f} m, p90 "
                     f"{np.percentile(errs, 90):.1f} m")
    for v, c in ((115, "C0"), (224, "C1")):
        axes[2].axvline(v, color=c, ls="--", lw=0.8)
    axes[2].set(xlabel="mission time (s)", title="forest: paper 115 s / 224 s (dashed)", xlim=(0, 900))
    axes[2].legend(fontsize=8)
    axes[3].axvline(5.0, color="r", ls="--", lw=0.8, label="paper: 5 m")
    axes[3].set(xlabel="localization error (m)", title="forest: error of the located runs", xlim=(0, 40))
    axes[3].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "design" / "mission_study.png", dpi=110)
    (ROOT / "design" / "mission_study.json").write_text(json.dumps(report, indent=1) + "\n")
    (ROOT / "design" / "mission_study.md").write_text(write_markdown(after, before, previous, geometry))
    print(write_markdown(after, before, previous, geometry))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--scenario", required=True, choices=sorted(PAPER))
    r.add_argument("--runs", type=int, default=20)
    r.add_argument("--seed0", type=int, default=0)
    r.add_argument("--store", help="folder for the per-seed JSON (default design/mission_study/)")
    r.add_argument("--logs", help="keep each mission's logs under this folder (default: discarded)")
    f = sub.add_parser("fidelity")
    f.add_argument("--seeds", type=int, default=5)
    rp = sub.add_parser("report")
    rp.add_argument("--baseline", help="store of an earlier code version, shown as 'before' in the .md table")
    rp.add_argument("--previous", help="store of an intermediate code version, shown as 'previous' between them")
    rp.add_argument("--geometry", help="store of a further intermediate version, shown as 'paper geometry' (forest)")
    args = ap.parse_args()
    {"run": cmd_run, "fidelity": cmd_fidelity, "report": cmd_report}[args.cmd](args)


if __name__ == "__main__":
    main()
