"""``wi2sar mission --replay DIR``: re-run a mission's decisions from its logs, without radio or vehicle.

Reads the last run of ``mission.jsonl`` (start: plan, guidance parameters, layout/template), every logged
snapshot (RSS, reported attitude and position, the tick its estimate was fused in) and every logged decision;
recomputes estimator -> fusion -> decision at each logged decision time with the same code, and compares
the command (kind, velocity, located point) with what was logged.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from wi2sar.errors import UserError


def _lines(path: Path) -> list[dict]:
    if not path.is_file():
        raise UserError(f"--replay: {path} not found (expected a mission output folder)")
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def _last_run(rows: list[dict]) -> list[dict]:
    starts = [k for k, r in enumerate(rows) if r.get("event") == "start"]
    return rows[starts[-1]:] if starts else rows


def replay(out_dir: str | Path) -> dict:
    from wi2sar.array import load_layout
    from wi2sar.flight.guidance import GuidanceParams, GuidanceState, guidance_step
    from wi2sar.mission.estimation import Estimator, Fusion, analytic_template
    from wi2sar.mission.guide import estimate as to_estimate
    from wi2sar.mission.guide import vehicle_state
    from wi2sar.runtime.frame import mac_bytes
    from wi2sar.template.format import load_template

    d = Path(out_dir)
    events = _last_run(_lines(d / "mission.jsonl"))
    start = events[0]
    if start.get("event") != "start" or "plan_ned" not in start:
        raise UserError(f"{d / 'mission.jsonl'}: no 'start' event with the plan (not a wi2sar mission log)")
    n_runs = sum(1 for r in _lines(d / "mission.jsonl") if r.get("event") == "start")
    snaps = _lines(d / "snapshots.jsonl")
    decs = _lines(d / "decisions.jsonl")
    if n_runs > 1:  # logs are append-only: keep the last run (times restart at 0)
        snaps = _tail_after_reset(snaps)
        decs = _tail_after_reset(decs)
    layout = load_layout(start["layout"])
    tpl_path = start.get("template") or ""
    template = load_template(tpl_path) if tpl_path and Path(tpl_path).is_file() else analytic_template()
    est = Estimator(template, layout)
    fusion = Fusion()
    gp = GuidanceParams(**start["guide"])
    ground = float(start.get("ground_down_m", 0.0))
    # re-estimate in the loop's own batches (same rows, same order, same padded size: bit-identical results)
    batches = defaultdict(list)
    for s in snaps:
        batches[s["est_t_s"]].append(s)
    for group in batches.values():
        group.sort(key=lambda s: s["est_k"])
        n = max(max(s["est_k"] for s in group) + 1, group[0].get("est_n", 0))
        rss = np.full((n, layout.n), np.nan)
        rots = np.repeat(np.eye(3)[None], n, axis=0)
        tt = np.zeros(n)
        for s in group:
            rss[s["est_k"]] = [np.nan if v is None else v for v in s["rss_dbm"]]
            rots[s["est_k"]] = np.array(s["rotation"], float).reshape(3, 3)
            tt[s["est_k"]] = s.get("t_exact", s["t_s"])
        by_k = {e.k: e for e in est.world(tt, rss, rots)}
        for s in group:
            s["_est"] = by_k.get(s["est_k"])
    by_tick = defaultdict(list)
    for s in snaps:
        by_tick[s["fused_t_s"]].append(s)
    ticks = sorted(by_tick)
    ti = 0
    gstate, target, last_fed, prev_phase = GuidanceState.initial(), None, -math.inf, "explore"
    matched, mismatches, located = 0, [], []
    for dec in decs:
        t = dec["t_s"]
        while ti < len(ticks) and ticks[ti] <= t + 1e-9:
            group = by_tick[ticks[ti]]
            ti += 1
            per = defaultdict(list)
            for s in group:
                if s["_est"] is not None:
                    per[s["ta"]].append(s["_est"])
            for ta, lst in per.items():
                fusion.update(mac_bytes(ta), sorted(lst, key=lambda x: x.t_s), group[0]["speed_ms"])
        pos = np.array(dec["pos_ned"], float)
        if dec["phase"] == "guide":  # the flight stage's guidance on the re-fused estimates
            tgt = mac_bytes(dec["target"])
            if tgt != target or prev_phase != "guide":
                target, gstate, last_fed = tgt, GuidanceState.initial(), -math.inf
            est = fusion.latest.get(tgt)
            fresh = est is not None and est.t_s > last_fed
            if fresh:
                last_fed = est.t_s
            vs = vehicle_state(t, pos, np.array(dec.get("vel_rep", [0.0, 0.0, 0.0]), float), ground)
            gstate, cmd = guidance_step(gstate, to_estimate(est) if fresh else None, vs, gp)
            kind, vel = cmd.kind, np.array(cmd.vel_ned_ms)
            point = None if cmd.target_ned_m is None else (*cmd.target_ned_m, ground)
            if kind == "lost":
                fusion.reset(tgt)
            if kind in ("located", "lost"):
                target, prev_phase = None, "explore"
            else:
                prev_phase = "guide"
        else:  # the survey is the autopilot's (AUTO): nothing to decide but "keep flying it"
            kind, vel, point, prev_phase = "auto", np.zeros(3), None, "explore"
        ok = kind == dec["kind"] and np.allclose(vel, dec["vel_ned_ms"], atol=2e-2)
        if point is not None or dec.get("target_ned_m") is not None:
            ok = ok and point is not None and dec.get("target_ned_m") is not None and \
                math.dist(point[:2], dec["target_ned_m"][:2]) < 0.5
        if kind == "located" and point is not None:
            located.append({"t_s": t, "target": dec["target"], "ned_m": [round(x, 2) for x in point]})
        if ok:
            matched += 1
        elif len(mismatches) < 5:
            mismatches.append({"t_s": t, "logged": dec["kind"], "replayed": kind,
                               "logged_vel": dec["vel_ned_ms"], "replayed_vel": np.round(vel, 3).tolist()})
    return {"replay": str(d), "scenario": start.get("scenario"), "decisions": len(decs), "matched": matched,
            "mismatched": len(decs) - matched, "first_mismatches": mismatches, "located": located,
            "snapshots": len(snaps)}


def _tail_after_reset(rows: list[dict]) -> list[dict]:
    """Rows of the last run in an appended log: after the last point where time went backwards."""
    cut = 0
    for k in range(1, len(rows)):
        if rows[k]["t_s"] < rows[k - 1]["t_s"] - 1.0:
            cut = k
    return rows[cut:]


__all__ = ["replay"]
