"""``wi2sar bench mission``: a 15-minute simulated mission with the full frame path, against real time.

The baseline is the wall clock: the ratio is simulated seconds per wall second of the mission loop (startup,
JAX compilation -- cached across runs, see ``mission.loop.enable_compile_cache`` -- and the vehicle's 42 s
pre-arm wait, in vehicle time, are reported separately). On a shared machine the wall ratio depends on the
load (reported), so the ratio per CPU second of this process (all threads) and the split of the loop thread's
CPU seconds are reported beside (the mission's process runs XLA's programs in the loop's thread:
:func:`wi2sar.doa.finder.low_latency_dispatch`).
Then the forest trial as shipped (seed 0), timed from the call to its result (startup included), and once more as
a user runs it: ``python -m wi2sar mission --scenario <the shipped forest trial> --json`` in a fresh process,
timed from its start to its exit (Python and JAX imports, pictures and report files included). The scenario is
the paper's large-area search (five phones, bystanders, 2 m/s) with 100 m legs so the
plan outlasts 15 minutes; the report says where the loop's time goes (radio world, parsing + handshake +
aggregation, estimator, fusion, checks + decisions, vehicle + MAVLink), in wall and in CPU seconds; the sections
cover the whole loop. With the radio world in a process of its own (``world_process``, where a second CPU is free:
:mod:`wi2sar.sim.world_process`), "radio source" is the loop's wait for the world's steps (and their transfer),
not the world's own time, which overlaps the vehicle's ticks and the frame path (the vehicle flies ahead through
the ticks that decide nothing), and "nic recording" is near zero (the world's process writes the NIC files).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time


def run(args) -> dict:
    from wi2sar.sim.world_process import prestart

    prestart()  # started as ``wi2sar mission`` starts it: the world's process first (it imports while JAX does),
    from wi2sar.doa.finder import flight_client, low_latency_dispatch

    low_latency_dispatch()  # then JAX's CPU client: its programs run in the calling thread,
    flight_client()  # with one XLA worker
    from wi2sar import resources
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(resources.scenario_path("paper-large-area"))
    duration = 120.0 if getattr(args, "quick", False) else 900.0
    sc = dataclasses.replace(sc, meta=dataclasses.replace(sc.meta, duration_s=duration),
                             search=dataclasses.replace(sc.search, spacing_m=100.0))
    with tempfile.TemporaryDirectory(prefix="wi2sar-bench-mission-") as out:
        r = run_mission(sc, out, seed=0, progress=False, write_pictures=False)
    forest = {}
    fresh = {}
    if not getattr(args, "quick", False):  # the forest trial as shipped, seed 0: wall time from call to result
        fsc = load_scenario(resources.scenario_path("paper-forest-trial"))
        with tempfile.TemporaryDirectory(prefix="wi2sar-bench-forest-") as out:
            t0 = time.perf_counter()
            f = run_mission(fsc, out, seed=0, progress=False, write_pictures=False)
            wall = time.perf_counter() - t0
            forest = {"wall_seconds": round(wall, 3), "sim_seconds": f["sim_seconds"],
                      "startup_wall_seconds": f["time_s"].get("startup"), "end": f.get("end"),
                      "x_real_time_with_startup": round(f["sim_seconds"] / max(wall, 1e-9), 1)}
        fresh = _fresh_forest()
    loop = {k: v for k, v in r["time_s"].items() if k != "startup"}
    loop_s = sum(loop.values())
    cpu = {k: v for k, v in r.get("cpu_s", {}).items() if k != "startup"}
    cpu_s = sum(cpu.values())
    return {
        "bench": "mission",
        "scenario": sc.meta.name,
        "sim_seconds": r["sim_seconds"],
        "loop_wall_seconds": round(loop_s, 3),
        "startup_wall_seconds": r["time_s"].get("startup"),
        "x_real_time": round(r["sim_seconds"] / max(loop_s, 1e-9), 1),
        "loop_cpu_seconds": r["loop_cpu_seconds"],
        "x_real_time_cpu": r["speedup_cpu"],
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpu": r.get("cpu"),
        "world_process": r.get("world_process"),
        "x_real_time_with_startup": round(r["sim_seconds"] / max(r["wall_seconds"], 1e-9), 1),
        "time_share": {k: round(v / max(loop_s, 1e-9), 3) for k, v in loop.items()},
        "time_s": r["time_s"],
        "cpu_share": {k: round(v / max(cpu_s, 1e-9), 3) for k, v in cpu.items()},
        "cpu_s": r.get("cpu_s", {}),
        "frames": r["counters"]["frames"],
        "frames_per_wall_s": round(r["counters"]["frames"] / max(loop_s, 1e-9)),
        "snapshots": r["counters"]["aggregator"]["snapshots"],
        "discovered": r["discovered"],
        "victims": r["victims"],
        "forest_trial": forest,
        "forest_trial_fresh_process": fresh,
        "targets": {"x_real_time_with_startup>=100": r["sim_seconds"] / max(r["wall_seconds"], 1e-9) >= 100,
                    "forest_wall_s<=10": bool(forest) and forest["wall_seconds"] <= 10.0,
                    "forest_fresh_process_wall_s<=10": fresh.get("wall_seconds", 1e9) <= 10.0},
    }


def _fresh_forest() -> dict:
    """The forest trial (seed 0) as ``wi2sar mission`` runs it from a shell: wall seconds from the process's start
    to its exit, and the mission's own startup and total as its JSON reports them."""
    from wi2sar import resources

    with tempfile.TemporaryDirectory(prefix="wi2sar-bench-forest-cli-") as out:
        cmd = [sys.executable, "-m", "wi2sar", "mission", "--scenario",
               str(resources.scenario_path("paper-forest-trial")), "--vehicle", "sim",
               "--seed", "0", "--out", out, "--json"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]}
    j = json.loads(p.stdout)
    return {"wall_seconds": round(wall, 3), "mission_wall_seconds": j.get("wall_seconds"),
            "startup_wall_seconds": j.get("time_s", {}).get("startup"), "end": j.get("end")}
