"""``wi2sar mission --replay DIR``: re-run a mission's decisions from its logs, without radio or vehicle.

Reads the last run of ``mission.jsonl`` (start: plan, guidance parameters, layout/template, mount), every logged
snapshot (readings, the attitude and position reported at its capture time, the tick it was fused in) and every
logged decision; recomputes estimator -> fusion -> decision at each logged decision time with the mission's own
parts (:class:`wi2sar.mission.estimation.Estimation`, ``flight.guidance.guidance_step``), and compares the command
(kind, velocity, located point) with what was logged.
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


class _Snap:
    """A logged snapshot as the estimation part takes it (capture time, transmitter, readings)."""

    __slots__ = ("t_s", "ta", "rss_dbm", "rotation", "pos_ned", "censored")

    def __init__(self, row: dict):
        from wi2sar.runtime.frame import mac_bytes

        self.t_s = float(row.get("t_exact", row["t_s"]))
        self.ta = mac_bytes(row["ta"])
        self.rss_dbm = np.array([np.nan if v is None else v for v in row["rss_dbm"]], float)
        self.rotation = np.array(row["rotation"], float).reshape(3, 3)
        self.pos_ned = np.array(row["pos_ned"], float)
        self.censored = np.zeros(len(self.rss_dbm), bool)
        self.censored[row.get("censored", [])] = True


def replay(out_dir: str | Path) -> dict:
    """Re-run every logged decision from the logged snapshots; returns the counts and the first mismatches."""
    from wi2sar.array import load_layout
    from wi2sar.doa import DirectionFinder
    from wi2sar.flight.guidance import GuidanceParams, GuidanceState, guidance_step
    from wi2sar.frames import rotation_from_euler
    from wi2sar.mission.estimation import Estimation, load_beam
    from wi2sar.mission.guide import restart_if_contradicted, vehicle_state
    from wi2sar.mission.loop import enable_compile_cache
    from wi2sar.runtime.frame import mac_bytes

    enable_compile_cache()
    d = Path(out_dir)
    all_events = _lines(d / "mission.jsonl")
    events = _last_run(all_events)
    start = events[0]
    if start.get("event") != "start" or "plan_ned" not in start or "guide" not in start:
        raise UserError(f"{d / 'mission.jsonl'}: no 'start' event with the plan (not a wi2sar mission log)")
    snaps = _lines(d / "snapshots.jsonl")
    decs = _lines(d / "decisions.jsonl")
    if sum(1 for r in all_events if r.get("event") == "start") > 1:  # append-only logs: the last run
        snaps = _tail_after_reset(snaps)
        decs = _tail_after_reset(decs)
    if snaps and "rss_dbm" not in snaps[0]:
        raise UserError(f"{d / 'snapshots.jsonl'}: snapshots without readings (written by an older wi2sar)")
    layout = load_layout(start["layout"])
    template, _ = load_beam(start.get("template") or "analytic")
    mount = np.asarray(rotation_from_euler(*np.radians(start.get("mount_rotation_deg", [0.0, 0.0, 0.0]))))
    ground = float(start.get("ground_down_m", 0.0))
    estimation = Estimation(DirectionFinder(template, layout, mount_rotation=mount), ground, start.get("floor_dbm"))
    gp = GuidanceParams(**{k: math.inf if v is None and k in ("max_misfit", "max_orbit_laps") else v  # JSON has no inf
                           for k, v in start["guide"].items()})
    by_tick = defaultdict(list)  # the loop's own estimation batches (one per decision): same rows, same order
    for s in snaps:
        by_tick[s["fused_t_s"]].append(_Snap(s))
    ticks = sorted(by_tick)
    ti = 0
    gstate, target, last_fed, prev_phase = GuidanceState.initial(), None, -math.inf, "explore"
    matched, mismatches, located = 0, [], []
    for dec in decs:
        t = dec["t_s"]
        while ti < len(ticks) and ticks[ti] <= t + 1e-3:
            group = by_tick[ticks[ti]]
            ti += 1
            estimation.update_posed([(s, s.rotation, s.pos_ned, s.censored) for s in group])
        pos = np.array(dec["pos_ned"], float)
        if dec["phase"] == "guide":  # the flight stage's guidance on the re-fused beliefs
            tgt = mac_bytes(dec["target"])
            if tgt != target or prev_phase != "guide":
                target, gstate, last_fed = tgt, GuidanceState.initial(), -math.inf
            b = estimation.belief(tgt)
            fresh = b is not None and b.t_s > last_fed
            if fresh:
                last_fed = b.t_s
            vs = vehicle_state(t, pos, np.array(dec.get("vel_rep", [0.0, 0.0, 0.0]), float), ground)
            gstate, cmd = guidance_step(gstate, b if fresh else None, vs, gp)
            kind, vel = cmd.kind, np.array(cmd.vel_ned_ms)
            point = None if cmd.target_ned_m is None else (*cmd.target_ned_m, ground)
            if kind == "lost":
                restart_if_contradicted(estimation, tgt, gp)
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
