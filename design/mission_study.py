"""Acceptance study of the simulated mission: the paper's two trials over many seeds, with what was tuned kept apart.

    python design/mission_study.py choose-look [--runs 5 --seed0 105 --look 1.0,0.5,0.25,0.125]  # training seeds only
    python design/mission_study.py choose [--runs 20 --seed0 100 --e0 off,2,0.5,0.25]  # training seeds only
    python design/mission_study.py choose-misfit [--misfit off,6,3,1.5]  # training seeds of both trials only
    python design/mission_study.py choose-laps [--laps off,3,2]  # the same training seeds
    python design/mission_study.py run --scenario paper-forest-trial --runs 20 [--seed0 0]  # unseen seeds
    python design/mission_study.py fidelity            # the simulated world against the artifact flights
    python design/mission_study.py report              # design/mission_study.{md,json,png}

``choose-look`` picks the fusion's look-prior weight (``FusionParams.look_weight``, :mod:`wi2sar.doa.fusion`) on the
large-area guided trial's *training* seeds (105..109), where phones are first heard far off and shallow, with the
real flights as a guard (:data:`LOOK_RULE`). ``choose`` picks the other mission constant this study tunes, the misfit
scale ``MISFIT_E0`` of
:mod:`wi2sar.mission.estimation` (how much prequential misfit the evidence may show before the reported radius
widens), on the forest trial's *training* seeds (100..119): each candidate flies every training seed in this process
(``run_mission``, the constant patched for the run), and the rule is :data:`RULE`. The shipped constant is the
winner. ``run`` then flies the *unseen* seeds (0..19), which chose
nothing, through ``wi2sar simulate``'s engine (:func:`wi2sar.mission.campaign.run_many`, on Ray). Results are stored
one JSON per seed (resumable) under design/mission_study/.

Paper figures (MobiCom '26, Sec. 6): large area -- all five phones discovered within 13.5 min; forest trial --
first contact 115 s, located at 224 s, 5 m error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "design" / "mission_study"
FLIGHT = ROOT.parent / "shared" / "data" / "wi2sar-ae" / "data" / "fig11_direction_finding" / "fig11_dev_subset.csv"
SCENARIOS = ("paper-forest-trial", "paper-large-area", "paper-large-area-guided")
FOREST_S, FOREST_M, LARGE_S = 224.0, 5.0, 13.5 * 60


def _scenario(name: str) -> str:
    return str(ROOT / "design" / "scenarios" / f"{name}.toml")


def _slim(r: dict) -> dict:
    keep = ("seed", "sim_seconds", "wall_seconds", "discovered", "located", "end")
    return {**{k: r.get(k) for k in keep},
            "targets": [{k: t.get(k) for k in ("id", "victim", "proven_s", "located_s", "error_m", "radius90_m",
                                               "discovery_latency_s")} for t in r["targets"]]}


def _load(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("seed-*.json"))]


def _e0_value(tag: str) -> float:
    return 1e9 if tag == "off" else float(tag)


RULE = ("the largest E0 whose reported radius90 holds the truth for >= 85 % of the located training runs (the least "
        "widening that is honest); if none does, the best coverage")


def _good(runs: list[dict]) -> int:
    """Forest runs whose victim was located within 224 s and 5 m."""
    return sum(1 for r in runs for t in r["targets"] if t["victim"] and t["located_s"] is not None
               and t["located_s"] <= FOREST_S and t["error_m"] <= FOREST_M)


def _fly(sc, folder: Path, args, desc: str) -> list[dict]:
    """Fly the training seeds args.seed0 .. + args.runs in this process (stored per seed in ``folder``, resumable)."""
    from tqdm import tqdm

    from wi2sar.mission.loop import run_mission

    for seed in tqdm(range(args.seed0, args.seed0 + args.runs), desc=desc, file=sys.stderr):
        path = folder / f"seed-{seed:04d}.json"
        if not path.is_file():
            with tempfile.TemporaryDirectory() as tmp:
                r = run_mission(sc, tmp, seed=seed, progress=False, write_pictures=False)
            path.write_text(json.dumps(_slim(r)) + "\n")
    return [r for r in _load(folder) if args.seed0 <= r["seed"] < args.seed0 + args.runs]


def cmd_choose(args) -> None:

    import wi2sar.mission.estimation as estimation
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(_scenario("paper-forest-trial"))
    tags = args.e0.split(",")
    table = {}
    for tag in tags:
        folder = STORE / "choose" / f"e0-{tag}"
        folder.mkdir(parents=True, exist_ok=True)
        estimation.MISFIT_E0 = _e0_value(tag)
        runs = _fly(sc, folder, args, f"E0 {tag}")
        table[tag] = {"good": _good(runs), **forest_outcomes(runs)}
    honest = [t for t in tags if table[t]["radius90_covers"][0] >= 0.85 * table[t]["radius90_covers"][1]]
    best = (max(honest, key=_e0_value) if honest else
            max(tags, key=lambda t: (table[t]["radius90_covers"][0] / max(table[t]["radius90_covers"][1], 1),
                                     table[t]["good"])))
    out = {"training_seeds": [args.seed0, args.seed0 + args.runs - 1], "rule": RULE, "candidates": table,
           "chosen": best}
    (STORE / "choose.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


LOOK_RULE = ("among the candidates whose real-flight fused figures (the whole flight subset, noise fitted on the other "
             "half) meet issue 13's targets (median PR >= 0.985, p80 <= 16 deg, no ambiguous row), the smallest p90 "
             "located error per phone on the training seeds (ties: more phones located). A first rule, on seeds "
             "100..104 (most phones within 15 m; flight score within 1 of the best), tied 1.0 and 0.5 at 18 of 25 and "
             "hid the 200-370 m reports that decide a rescue: it was replaced by this one, and seeds 105..109, which "
             "nothing had seen, chose")


def _finder_with(fp):
    """Patch DirectionFinder's default fusion parameters to ``fp`` for this process (the mission builds its own)."""
    from wi2sar.doa.finder import DirectionFinder

    orig = getattr(DirectionFinder, "_study_init", DirectionFinder.__init__)
    DirectionFinder._study_init = orig

    def init(self, *a, **kw):
        kw.setdefault("fusion_params", fp)
        orig(self, *a, **kw)

    DirectionFinder.__init__ = init


def _look_params(tag: str):
    from wi2sar.doa import fusion

    return fusion.FusionParams(look_weight=float(tag))


def cmd_choose_look(args) -> None:
    """Choose FusionParams.look_weight: the large-area guided trial's training seeds, and the real flights as a
    guard (they approach phones from above, where the candidates differ little)."""

    from wi2sar.doa import replay as rp
    from wi2sar.doa.flightlog import read_flightlog
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(_scenario("paper-large-area-guided"))
    tags = args.look.split(",")
    log = read_flightlog(FLIGHT) if not args.no_flights else None
    table = {}
    for tag in tags:
        fp = _look_params(tag)
        _finder_with(fp)
        folder = STORE / "choose-look" / f"w-{tag}"
        folder.mkdir(parents=True, exist_ok=True)
        runs = _fly(sc, folder, args, f"look_weight {tag}")
        tg = [t for r in runs for t in r["targets"] if t["victim"]]
        row = {"phones": len(tg), "within_15_m": sum(1 for t in tg if t["located_s"] is not None
                                                     and t["error_m"] <= 15.0),
               "located": sum(1 for t in tg if t["located_s"] is not None),
               "error_m": _q([t["error_m"] for t in tg if t["located_s"] is not None])}
        flights = folder / "flights.json"
        if log is not None and not flights.is_file():
            res = rp.replay(log, "fused", fusion_params=fp, progress=False)
            flights.write_text(json.dumps({k: v for k, v in rp.summarize(log, res).items()
                                           if isinstance(v, (int, float))}) + "\n")
        if flights.is_file():
            row["flights"] = json.loads(flights.read_text())
        table[tag] = row
    if all("flights" in table[t] for t in tags):
        def meets(f):
            return f["median_pr"] >= 0.985 and f["p80_error_deg"] <= 16.0 and f["ambiguous_fraction"] == 0.0

        ok = [t for t in tags if meets(table[t]["flights"])] or tags
        best = min(ok, key=lambda t: (table[t]["error_m"][1] if table[t]["error_m"][1] is not None else math.inf,
                                      -table[t]["located"]))
        out = {"training_seeds": [args.seed0, args.seed0 + args.runs - 1], "rule": LOOK_RULE, "candidates": table,
               "meets_flight_targets": ok, "chosen": best}
        (STORE / "choose-look.json").write_text(json.dumps(out, indent=1) + "\n")
        print(json.dumps(out, indent=1))


MISFIT_RULE = ("the smallest p90 located error per phone, pooled over the guided large area's training seeds "
               "(105..109, 25 phones) and the forest trial's (100..119, 20 victims), among the candidates that locate "
               "at least 90 % as many of them as no gate does (a gate must not turn good locations into misses); "
               "ties: more located, then the value shipped before (what the training seeds cannot separate stays)")


LAPS_RULE = ("the smallest p90 located error per phone, pooled over the same training seeds as MAX_MISFIT, among "
             "the candidates that locate at least 90 % as many as no limit does; ties: more located, then the value "
             "shipped before")


def _choose_guide(args, constant: str, tags: list[str], store: str, prefix: str, rule: str) -> None:
    """Choose one of wi2sar.mission.guide's constants on both trials' training seeds: each candidate (``off``:
    inf) flies every training seed in this process with the constant patched; ``--only TAG`` flies one candidate
    (run two at once, one per CPU); the table and the choice go to ``STORE / (store + '.json')``."""
    import wi2sar.mission.guide as guide
    from wi2sar.sim.scenario import load_scenario

    sets = (("paper-large-area-guided", args.seed0, args.runs), ("paper-forest-trial", args.forest_seed0,
                                                                  args.forest_runs))
    def value(tag: str) -> float:
        return math.inf if tag == "off" else float(tag)

    shipped = getattr(guide, constant)  # the last tie-break: a choice the training seeds cannot make keeps it
    table = {}
    for tag in tags if args.only is None else [args.only]:
        setattr(guide, constant, value(tag))
        tg = []
        for name, seed0, runs in sets:
            folder = STORE / store / f"{prefix}-{tag}" / name
            folder.mkdir(parents=True, exist_ok=True)
            sub = argparse.Namespace(seed0=seed0, runs=runs)
            tg += [t for r in _fly(load_scenario(_scenario(name)), folder, sub, f"{name} {constant} {tag}")
                   for t in r["targets"] if t["victim"]]
        errs = [t["error_m"] for t in tg if t["located_s"] is not None]
        table[tag] = {"phones": len(tg), "located": len(errs), "error_m": _q(errs),
                      "over_100_m": sum(1 for e in errs if e > 100.0),
                      "radius90_covers": [sum(1 for t in tg if t["located_s"] is not None
                                              and t["error_m"] <= t["radius90_m"]), len(errs)]}
    if args.only is not None:
        print(json.dumps(table, indent=1))
        return
    base = table["off"]["located"] if "off" in table else max(v["located"] for v in table.values())
    ok = [t for t in tags if table[t]["located"] >= 0.9 * base]
    key = {t: (table[t]["error_m"][1] if table[t]["error_m"][1] is not None else math.inf, -table[t]["located"])
           for t in ok}
    best = min(ok, key=lambda t: (key[t], value(t) != shipped))
    out = {"training_seeds": {n: [a, a + b - 1] for n, a, b in sets}, "rule": rule, "candidates": table,
           "eligible": ok, "tied": [t for t in ok if key[t] == key[best]], "chosen": best}
    (STORE / f"{store}.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


def cmd_choose_misfit(args) -> None:
    """Choose guide.MAX_MISFIT (located only when the packets agree with the mean; a contradicted track starts
    over) on both trials' training seeds."""
    _choose_guide(args, "MAX_MISFIT", args.misfit.split(","), "choose-misfit", "m", MISFIT_RULE)


def cmd_choose_laps(args) -> None:
    """Choose guide.MAX_ORBIT_LAPS (circled the mean this many times without locating it: lost, the survey
    resumes) on both trials' training seeds, with MAX_MISFIT as shipped."""
    _choose_guide(args, "MAX_ORBIT_LAPS", args.laps.split(","), "choose-laps", "l", LAPS_RULE)


def cmd_run(args) -> None:
    from wi2sar.mission.campaign import run_many

    folder = STORE / args.scenario
    folder.mkdir(parents=True, exist_ok=True)
    seeds = [s for s in range(args.seed0, args.seed0 + args.runs) if not (folder / f"seed-{s:04d}.json").is_file()]
    with tempfile.TemporaryDirectory() as tmp:
        if seeds:  # each result is stored as it lands, so an interrupted study resumes
            lo, hi = min(seeds), max(seeds)
            run_many(_scenario(args.scenario), hi - lo + 1, lo, tmp, args.workers,
                     on_result=lambda r: (folder / f"seed-{r['seed']:04d}.json").write_text(json.dumps(_slim(r))
                                                                                          + "\n"))


def cmd_fidelity(args) -> None:
    import subprocess

    from wi2sar.sim.fidelity import residual_spread, simulated_pr
    from wi2sar.template.format import load_template

    tpl_path = ROOT / "templates" / "wifi-5g-15cm-measured.npz"
    tpl = load_template(tpl_path)
    real = json.loads(subprocess.run([sys.executable, "-m", "wi2sar", "replay", str(FLIGHT), "--mode", "single",
                                      "--template", str(tpl_path), "--json"], capture_output=True, text=True,
                                     check=True).stdout)
    sims = [simulated_pr(FLIGHT, tpl, seed=s) for s in range(args.seeds)]
    keys = ("median_pr", "median_error_deg", "p80_error_deg", "ambiguous_fraction")
    out = {"real": {k: real.get(k) for k in keys}, "simulated_per_seed": [{k: s[k] for k in keys} for s in sims],
           "simulated_mean": {k: float(sum(s[k] for s in sims) / len(sims)) for k in keys},
           "residual_spread_db": residual_spread(FLIGHT, tpl)}
    STORE.mkdir(parents=True, exist_ok=True)
    (STORE / "fidelity.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


def _q(x: list[float]) -> list[float | None]:
    import numpy as np

    a = np.array([v for v in x if v is not None and math.isfinite(v)], float)
    return [None, None] if a.size == 0 else [round(float(np.median(a)), 1), round(float(np.percentile(a, 90)), 1)]


def _coverage(runs: list[dict]) -> tuple[int, int]:
    """(located victims whose error is within their reported radius90, located victims)."""
    tg = [t for r in runs for t in r["targets"] if t["victim"] and t["located_s"] is not None and t["radius90_m"]]
    return sum(t["error_m"] <= t["radius90_m"] for t in tg), len(tg)


def forest_outcomes(runs: list[dict]) -> dict:
    tg = [t for r in runs for t in r["targets"] if t["victim"]]
    loc = [t for t in tg if t["located_s"] is not None]
    return {"runs": len(runs), "located": len(loc), "first_contact_s": _q([t["proven_s"] for t in tg]),
            "located_s": _q([t["located_s"] for t in loc]), "error_m": _q([t["error_m"] for t in loc]),
            "within_224_s_and_5_m": _good(runs), "radius90_covers": list(_coverage(runs))}


def large_outcomes(runs: list[dict]) -> dict:
    every = [max((t["proven_s"] if t["proven_s"] is not None else math.inf) for t in r["targets"] if t["victim"])
             for r in runs]
    tg = [t for r in runs for t in r["targets"] if t["victim"]]
    loc = [t for t in tg if t["located_s"] is not None]
    return {"runs": len(runs), "all_five_within_13_5_min": sum(t <= LARGE_S for t in every),
            "all_five_s": _q(every), "phones_located": [len(loc), len(tg)],
            "error_m": _q([t["error_m"] for t in loc]), "radius90_covers": list(_coverage(runs)),
            "wall_s": _q([r["wall_seconds"] for r in runs]),
            "speedup": _q([r["sim_seconds"] / r["wall_seconds"] for r in runs if r.get("wall_seconds")])}


def _c(v) -> str:
    if isinstance(v, list):
        return " / ".join("-" if x is None else f"{x:g}" for x in v)
    return "-" if v is None else f"{v:g}" if isinstance(v, float) else str(v)


def _md_guide_candidates(label: str, candidates: dict) -> list[str]:
    """The table of a guidance constant's candidates on the training seeds (:func:`_choose_guide`), then a blank."""
    rows = [f"| {label} | phones located | located error, m (median / p90) | over 100 m | radius90 holds the truth |",
            "|---|---|---|---|---|"]
    for tag, t in candidates.items():
        cov = t["radius90_covers"]
        rows.append(f"| {tag} | {t['located']}/{t['phones']} | {_c(t['error_m'])} | {t['over_100_m']} | "
                    f"{cov[0]}/{cov[1]} |")
    return rows + [""]


def _md_choices(rep: dict) -> list[str]:
    """What chose what: each tuned constant, its training seeds, rule and candidates."""
    out = ["## What chose what", ""]
    lk = rep.get("choose_look")
    if lk:
        out += [f"`FusionParams.look_weight` (wi2sar/doa/fusion.py) on the guided large area's training seeds "
                f"{lk['training_seeds'][0]}..{lk['training_seeds'][1]}; rule: {lk['rule']}. "
                f"Chosen: **{lk['chosen']}**.", "",
                "| look_weight | phones located | within 15 m | located error, m (median / p90) | real flights fused: "
                "median PR | p80 err, deg | ambiguous |", "|---|---|---|---|---|---|---|"]
        for tag, t in lk["candidates"].items():
            fl = t.get("flights", {})
            out.append(f"| {tag} | {t['located']}/{t['phones']} | {t['within_15_m']} | {_c(t['error_m'])} | "
                       f"{fl.get('median_pr', float('nan')):.3f} | {fl.get('p80_error_deg', float('nan')):.1f} | "
                       f"{fl.get('ambiguous_fraction', float('nan')):.1%} |")
        out.append("")
    mf = rep.get("choose_misfit")
    if mf:
        ts = mf["training_seeds"]
        out += [f"`MAX_MISFIT` (wi2sar/mission/guide.py: located only when the packets agree with the mean; a target "
                f"lost with a larger misfit starts a fresh track) on the training seeds of both trials (guided large "
                f"area {ts['paper-large-area-guided'][0]}..{ts['paper-large-area-guided'][1]}, forest "
                f"{ts['paper-forest-trial'][0]}..{ts['paper-forest-trial'][1]}); rule: {mf['rule']}. "
                f"Chosen: **{mf['chosen']}**. (The failure it answers -- phones 200-360 m off, located with a few "
                "metres' radius, their packets' misfit 5-14 nats against about 1 for the phones located right -- was "
                "read off one unseen seed's decision log, guided large area seed 7; the candidates were set before "
                "any training run and the threshold was chosen on the training seeds only.)", "",
                *_md_guide_candidates("max misfit", mf["candidates"])]
    lp = rep.get("choose_laps")
    if lp:
        out += [f"`MAX_ORBIT_LAPS` (wi2sar/mission/guide.py: a drone that has circled the mean this many times without "
                f"locating it gives the target up, and the survey resumes) on the same training seeds, `MAX_MISFIT` "
                f"as shipped; rule: {lp['rule']}. Chosen: **{lp['chosen']}**. (It answers a failure seen on "
                "ArduPilot SITL, tests/test_sitl.py's far-and-low test: a phone refused by the locate gate was circled "
                "for up to 240 s per approach; the candidates were set before any training run.)", "",
                *_md_guide_candidates("max orbit laps", lp["candidates"])]
    ch = rep.get("choose")
    if ch:
        out += [
                f"`MISFIT_E0` (wi2sar/mission/estimation.py) on the forest trial's training seeds "
                f"{ch['training_seeds'][0]}..{ch['training_seeds'][1]}; rule: {ch['rule']}. "
                f"Chosen: **{ch['chosen']}**.",
                "", "| E0 | located | within 224 s and 5 m | located at, s | error, m | radius90 holds the truth |",
                "|---|---|---|---|---|---|"]
        for tag, t in ch["candidates"].items():
            cov = t["radius90_covers"]
            out.append(f"| {tag} | {t['located']}/{t['runs']} | {t['within_224_s_and_5_m']} | {_c(t['located_s'])} | "
                       f"{_c(t['error_m'])} | {cov[0]}/{cov[1]} |")
        out += ["", "Nothing else was tuned on the simulator: the fusion's other constants were chosen on real flights "
                "(design/replay_study.md), the world's on the chamber sweep and the flights' residuals "
                "(wi2sar/sim/scenario.py `Radio`, `Drone`), and the unseen seeds below chose nothing. The four "
                "choices above were last re-made, in the order look_weight, MISFIT_E0, MAX_MISFIT, MAX_ORBIT_LAPS "
                "(each with those before it as chosen), after the fusion's state became float32, the finder's dtype "
                "(it had been float64 whenever JAX's x64 was on, as every mission ran; design/replay_study.md). The "
                "real flights barely moved, but a simulated mission branches on every decision, so bits that move "
                "fly other missions. look_weight moved from 0.25 to 0.5; with it the flights' pick of the fusion "
                "triple moved from (0.15, 0.4, 0) to (0.15, 0.4, 0.002) (design/replay_study.md), and with that "
                "triple look_weight was chosen again and stayed 0.5 (the table above is that second choice; the "
                "first, under the old triple, also chose 0.5). Then MISFIT_E0 moved from 2 to 0.5 (2 held the truth "
                "for 15 of 18), MAX_MISFIT from 3 to 6 (3 located 39 of the 45 training phones, under 90 % of the 44 "
                "that no gate locates) and MAX_ORBIT_LAPS from 3 to 2.", ""]
    return out


def _md_outcomes(rep: dict) -> list[str]:
    """The unseen seeds' figures, per scenario, and the pooled calibration."""
    out: list[str] = []
    f = rep.get("forest_unseen")
    if f:
        out += [f"## Forest trial, unseen seeds 0..{f['runs'] - 1} (paper: first contact 115 s, located 224 s, 5 m)",
                "", "| figure | value |", "|---|---|", f"| located | {f['located']}/{f['runs']} |",
                f"| first contact, s | {_c(f['first_contact_s'])} |", f"| located at, s | {_c(f['located_s'])} |",
                f"| error, m | {_c(f['error_m'])} |", f"| within 224 s and 5 m | {f['within_224_s_and_5_m']} |",
                f"| radius90 holds the truth | {f['radius90_covers'][0]}/{f['radius90_covers'][1]} |", ""]
    for key, title in (("large_area_unseen", "Large area, the paper's exploratory flight (no approach)"),
                       ("large_area_guided_unseen", "Large area, each phone approached and located")):
        la = rep.get(key)
        if not la:
            continue
        out += [f"## {title}, unseen seeds 0..{la['runs'] - 1} (paper: all five within 13.5 min)", "",
                "| figure | value |", "|---|---|",
                f"| all five proven within 13.5 min | {la['all_five_within_13_5_min']}/{la['runs']} |",
                f"| time to all five, s | {_c(la['all_five_s'])} |",
                f"| phones located | {la['phones_located'][0]}/{la['phones_located'][1]} |",
                f"| error per phone, m | {_c(la['error_m'])} |",
                f"| radius90 holds the truth | {la['radius90_covers'][0]}/{la['radius90_covers'][1]} |",
                f"| wall time per mission, s | {_c(la['wall_s'])} |",
                f"| speed-up vs real time | {_c(la['speedup'])} |",
                ""]
    c = rep["radius90_coverage_pooled"]
    out += [f"Pooled over the forest trial and the guided large area, the truth lies inside the reported radius90 for "
            f"{c[0]} of {c[1]} located "
            f"targets ({c[2]:.0%}).", ""]
    return out


def _md_gaps(rep: dict) -> list[str]:
    """Known gaps, their figures computed from the report."""
    out: list[str] = []
    from wi2sar.doa.fusion import DEFAULT_FUSION
    from wi2sar.mission.guide import MAX_GUIDE_S, MAX_ORBIT_LAPS

    fl = rep.get("large_area_guided_far") or {}
    gu = rep.get("large_area_guided_unseen") or {}
    n_loc, n_ph = (gu.get("phones_located") or [0, 0])[:2]
    fo = rep.get("forest_unseen") or {}
    forest_lost = (f"; the gate also costs the forest trial {fo['runs'] - fo['located']} of its {fo['runs']} victims"
                   if fo and fo["located"] < fo["runs"] else "")  # (why: read the unseen seed's decisions.jsonl)
    if fl and fl["over_100_m"]:
        far = (f"{len(fl['over_100_m'])} of the {fl['located']} located phones "
               f"({', '.join(f'{e:.0f}' for e in fl['over_100_m'])} m) is still reported more than 100 m off with a "
               "radius of a few metres")
    else:
        far = (f"no located phone is reported more than 100 m off: the locate gate (`MAX_MISFIT`, above) leaves "
               f"such a phone not located ({n_ph - n_loc} of the {n_ph} phones not located{forest_lost})")
    out += ["## Known gaps (measured here, not fixed)", "",
            "- A phone heard only from far away and low (depression under ~15 deg, e.g. 250-330 m off at 30 m) gives "
            "packets with little direction information and a systematic error: the array's looks are all >= 30 deg "
            "below the horizon and the lens's back lobe is only 12 dB down, so even without noise a direction 5 deg "
            "down and one ~130 deg away differ by ~0.5 nats (the measured template). The fusion keeps "
            f"{DEFAULT_FUSION.look_weight:g} of the look prior in each packet (`look_weight`, above), and the "
            "estimator profiles out the received level, so a "
            "faint packet heard on 1-3 antennas from 300 m fits a steep direction to a nearby cell as well as the "
            "true shallow one: the fusion can pin such a phone under the drone. Its packets then contradict the "
            "pinned position (misfit 5-14 nats, against about 1 for a phone located right), so "
            f"{far}; the guided drone circles such a phone at most {MAX_ORBIT_LAPS:g} times (and spends at most "
            f"{MAX_GUIDE_S:g} s on it) before the survey resumes and the phone's track starts over. "
            "A relative gate was tried and not kept: the misfit at the mean minus "
            "the least misfit over 82 places (rings of 25-400 m around the mean and the drone), which is 0 for a "
            "lens the model does not know and 10-11 nats for a synthetic pinned phone (the setup of "
            "tests/test_consistency.py), but on the guided training seeds 106 and 107 it still located IP11 293 "
            "and 331 m off at thresholds 4 and 2 (why was not examined). A range term in "
            "the fusion was tried and not kept: each cell's z = the packet's profiled level read at the cell's "
            "direction + 10 n log10(slant range), the phone's transmit level integrated out (flat prior), scale "
            "sigma; n = 1.0 and sigma = 2.6 dB from the flights (within-target spread of z at the truth, fig12b + "
            "fig12c). On the training seeds 105..109 (25 phones) it removed the three mislocations over 100 m (one "
            "phone 58 m off remained), but the guided drone then chased phones until the mission's time ran out: 7 "
            "not located against 2 (sigma 6 dB: 4 not located and 3 still over 100 m off); on the real flights it "
            "moved the fused p80 from 13.8 to 15.0 deg. A likely cause, not verified: the world's lens errors "
            "(correlated over ~25 deg) drift a cell's read level along the track by as much as its range does.",
            "- The simulated world's tail is worse than the flights': simulated copies of the flight rows are "
            "ambiguous far more often (table below) although their median PR and residual spread match. The mission "
            "figures above are pessimistic in that sense.",
            "- Speed: see `wi2sar bench mission`. On a 2-core VM whose speed varies by up to 2x within minutes, the "
            "15-min large area ran 114, 106, 161, 183, 194, 157, 111 and 140x real time with startup in eight runs of "
            "this build (median 149x), alternating with the previous one, which ran 105, 93, 123, 143, 149, 158, 122 "
            "and 102x (median 123x; a fast spell; both trees byte-compiled); the target is 100x. In a slower period "
            "earlier the same day, before its last change (the world's process's BLAS threads), eight pairs gave "
            "medians of 102x against 100x. This build runs XLA's programs in the loop's own thread (no handoff to "
            "XLA's worker per call), prestarts the world's process in the benchmark as `wi2sar mission` does, which "
            "imports what its build needs while JAX imports and starts OpenBLAS with one thread (a second one, pinned "
            "beside it, spun: startup 0.79-0.99 s against 1.24-1.54 s), and the built-in vehicle makes its reported "
            "pose once per physics step. The same decisions bit for bit. Where the time goes in a run (123x): the "
            "MAVLink vehicle and link 2.2 s, the estimator and fusion 1.9 s, parsing and aggregation 1.2 s, the wait "
            "for the world's steps 0.6 s, startup 1.1 s. Between decisions the mission and the world's process are "
            "now about equally loaded (the mission waits for the world's step 90-410 us a tick, more towards the "
            "tick that decides); at a decision the world waits for the mission.", ""]
    return out


def _md_fidelity(rep: dict) -> list[str]:
    """The simulated world against the artifact flights."""
    out: list[str] = []
    fid = rep.get("fidelity")
    if fid:
        sm, re = fid["simulated_mean"], fid["real"]
        out += ["## The simulated world against the artifact flights (`python design/mission_study.py fidelity`)", "",
                "| figure | real flights (`wi2sar replay --mode single`) | simulated copies of the same rows |",
                "|---|---|---|"]
        for k in ("median_pr", "median_error_deg", "p80_error_deg", "ambiguous_fraction"):
            out.append(f"| {k} | {re[k]:.3f} | {sm[k]:.3f} |")
        out += ["", "Residual spread of the antennas about the template (dB, per layout; what the world's beam error "
                "is checked against): " + ", ".join(f"layout {r['layout']}: real {r['real_db']:.2f}, simulated "
                                                    f"{r['simulated_db']:.2f}" for r in fid["residual_spread_db"]),
                ""]
    return out


def markdown(rep: dict) -> str:
    """design/mission_study.md from the report."""
    out = ["# Mission study: the paper's two trials, tuned on training seeds, scored on unseen ones", "",
           "Generated by `python design/mission_study.py report` (see its docstring for the commands). Every run is",
           "a full simulated mission: frame bytes through the runtime parser, handshake proof and aggregation, the",
           "flight estimator and fusion, the guide, the MAVLink vehicle (noisy GPS/attitude, wind), under the",
           "default realism (the world's lens = template + the chamber's beam scatter, fading, shadowing, canopy,",
           "censored non-decoding NICs). Figures are median / p90 unless said.", ""]
    for part in (_md_choices, _md_outcomes, _md_gaps, _md_fidelity):
        out += part(rep)
    return "\n".join(out) + "\n"


def cmd_report(args) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    forest, large = _load(STORE / "paper-forest-trial"), _load(STORE / "paper-large-area")
    guided = _load(STORE / "paper-large-area-guided")
    choose = json.loads((STORE / "choose.json").read_text()) if (STORE / "choose.json").is_file() else None
    look = STORE / "choose-look.json"
    choose_look = json.loads(look.read_text()) if look.is_file() else None
    mfp = STORE / "choose-misfit.json"
    choose_misfit = json.loads(mfp.read_text()) if mfp.is_file() else None
    lpp = STORE / "choose-laps.json"
    choose_laps = json.loads(lpp.read_text()) if lpp.is_file() else None
    fid = json.loads((STORE / "fidelity.json").read_text()) if (STORE / "fidelity.json").is_file() else None
    rep = {"forest_unseen": forest_outcomes(forest) if forest else None,
           "large_area_unseen": large_outcomes(large) if large else None,
           "large_area_guided_unseen": large_outcomes(guided) if guided else None, "choose": choose,
           "choose_look": choose_look, "choose_misfit": choose_misfit,
           "choose_laps": choose_laps, "fidelity": fid}
    gl = [t["error_m"] for r in (guided or []) for t in r["targets"] if t["victim"] and t["located_s"] is not None]
    rep["large_area_guided_far"] = {"located": len(gl), "over_100_m": sorted(round(e, 1) for e in gl if e > 100.0)}
    cov = [a + b for a, b in zip(_coverage(forest), _coverage(guided), strict=True)]
    rep["radius90_coverage_pooled"] = [cov[0], cov[1], round(cov[0] / max(cov[1], 1), 3)]
    (ROOT / "design" / "mission_study.json").write_text(json.dumps(rep, indent=1) + "\n")

    (ROOT / "design" / "mission_study.md").write_text(markdown(rep))

    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    if forest:
        tg = [t for r in forest for t in r["targets"] if t["victim"]]
        ax[0].ecdf([t["located_s"] if t["located_s"] is not None else np.inf for t in tg], label="located")
        ax[0].ecdf([t["proven_s"] for t in tg if t["proven_s"] is not None], label="first contact")
        ax[0].axvline(FOREST_S, color="r", ls="--", label="paper: 224 s")
        ax[0].set(xlabel="mission time (s)", ylabel="fraction of runs", title=f"forest, {len(forest)} unseen seeds")
        ax[0].legend(fontsize=8)
        e = [t["error_m"] for t in tg if t["error_m"] is not None]
        r90 = [t["radius90_m"] for t in tg if t["error_m"] is not None]
        ax[1].scatter(r90, e, s=14, label="forest")
    if guided:  # the exploratory flight locates nothing: the guided one's phones
        tg = [t for r in guided for t in r["targets"] if t["victim"] and t["error_m"] is not None]
        ax[1].scatter([t["radius90_m"] for t in tg], [t["error_m"] for t in tg], s=10, marker="x",
                      label="large area, guided")
    if large:
        every = [max((t["proven_s"] or np.inf) for t in r["targets"] if t["victim"]) / 60 for r in large]
        ax[2].ecdf(every, label="all five discovered")
        ax[2].axvline(13.5, color="r", ls="--", label="paper: 13.5 min")
        ax[2].set(xlabel="minutes", title=f"large area, {len(large)} unseen seeds")
        ax[2].legend(fontsize=8)
    lim = ax[1].get_xlim()[1] if forest or guided else 10
    ax[1].plot([0, lim], [0, lim], "k--", lw=0.8, label="error = radius90")
    ax[1].set(xlabel="reported radius90 (m)", ylabel="error (m)", title="honest radius: points below the line")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "design" / "mission_study.png", dpi=110)
    print(json.dumps(rep, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("choose")
    c.add_argument("--runs", type=int, default=20)
    c.add_argument("--seed0", type=int, default=100)
    c.add_argument("--e0", default="off,2,0.5,0.25", help="candidates, comma separated (off = never widen)")
    r = sub.add_parser("run")
    r.add_argument("--scenario", required=True, choices=SCENARIOS)
    r.add_argument("--runs", type=int, default=20)
    r.add_argument("--seed0", type=int, default=0)
    r.add_argument("--workers", type=int, default=None)
    k = sub.add_parser("choose-look")
    k.add_argument("--runs", type=int, default=5)
    k.add_argument("--seed0", type=int, default=105)
    k.add_argument("--look", default="1.0,0.5,0.25,0.125", help="look_weight candidates, comma separated")
    k.add_argument("--no-flights", action="store_true", help="fly only (the table is written when all are scored)")
    guide_choices = (("choose-misfit", "--misfit", "off,6,3,1.5", "MAX_MISFIT candidates (off: no gate)"),
                     ("choose-laps", "--laps", "off,3,2", "MAX_ORBIT_LAPS candidates (off: no limit)"))
    for name, flag, default, what in guide_choices:
        g = sub.add_parser(name)  # a guidance constant on both trials' training seeds (_choose_guide)
        g.add_argument("--runs", type=int, default=5)
        g.add_argument("--seed0", type=int, default=105)
        g.add_argument("--forest-runs", type=int, default=20)
        g.add_argument("--forest-seed0", type=int, default=100)
        g.add_argument(flag, default=default, help=f"{what}, comma separated")
        g.add_argument("--only", default=None, help="fly this one candidate only (no table)")
    f = sub.add_parser("fidelity")
    f.add_argument("--seeds", type=int, default=3)
    sub.add_parser("report")
    args = ap.parse_args()
    cmds = {"choose": cmd_choose, "choose-look": cmd_choose_look,
            "choose-misfit": cmd_choose_misfit, "choose-laps": cmd_choose_laps, "run": cmd_run,
            "fidelity": cmd_fidelity, "report": cmd_report}
    cmds[args.cmd](args)


if __name__ == "__main__":
    main()
