"""Monte Carlo missions: one scenario over many seeds, full mission path each time, summarized.

Each run is a complete ``run_mission`` (frame bytes, runtime parser, estimator, MAVLink vehicle), so the
statistics are of the system, not of a shortcut. Runs are independent: ``jobs > 1`` spreads them over
processes (the work is Python-level frame handling and MAVLink, which JAX device sharding would not speed up;
on one CPU device there is nothing to shard).
"""

from __future__ import annotations

import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np


def _one(args: tuple) -> dict:
    source, seed, out, pictures = args
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(source)
    return run_mission(sc, Path(out) / f"seed-{seed:04d}", seed=seed, progress=False, write_pictures=pictures)


def _init_worker(counter) -> None:
    """Each worker process its own CPU for its missions (``wi2sar.mission.cpu``: a mission pins to one)."""
    import os

    from wi2sar.mission.cpu import worker_cpu

    with counter.get_lock():
        k = counter.value
        counter.value += 1
    c = worker_cpu(k)
    if c is not None:
        os.environ["WI2SAR_CPU"] = str(c)


def run_many(source: str, runs: int, seed0: int, out: str | Path, jobs: int = 1, pictures: bool = False,
             progress: bool = True) -> list[dict]:
    tasks = [(source, seed0 + k, str(out), pictures) for k in range(runs)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=runs, unit="mission", file=sys.stderr, desc="simulate")
    res = []
    if jobs <= 1:
        for t in tasks:
            res.append(_one(t))
            if bar:
                bar.update(1)
    else:
        import multiprocessing

        with ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker,
                                 initargs=(multiprocessing.Value("i", 0),)) as ex:
            for r in ex.map(_one, tasks):
                res.append(r)
                if bar:
                    bar.update(1)
    if bar:
        bar.close()
    return res


def _stats(x: list[float]) -> dict:
    a = np.array([v for v in x if v is not None and math.isfinite(v)], float)
    if a.size == 0:
        return {"n": 0, "median": None, "p90": None, "mean": None, "min": None, "max": None}
    return {"n": int(a.size), "median": round(float(np.median(a)), 2), "p90": round(float(np.percentile(a, 90)), 2),
            "mean": round(float(np.mean(a)), 2), "min": round(float(a.min()), 2), "max": round(float(a.max()), 2)}


def summarize(results: list[dict]) -> dict:
    """Discovery rate, time to first contact / to locate, errors, discovery latency, all-found time."""
    victims = [t for r in results for t in r["targets"] if t["victim"]]
    found = [t for t in victims if t["proven"]]
    all_found_s = [max(t["proven_s"] for t in r["targets"] if t["victim"]) if all(
        t["proven"] for t in r["targets"] if t["victim"]) else None for r in results]
    return {
        "runs": len(results),
        "victims": len(victims),
        "discovery_rate": round(len(found) / max(len(victims), 1), 4),
        "runs_all_discovered": sum(1 for x in all_found_s if x is not None),
        "runs_all_located": sum(1 for r in results if r["located"] == r["victims"]),
        "false_targets": sum(r["false_targets"] for r in results),
        "time_to_first_contact_s": _stats([t["proven_s"] for t in found]),
        "first_contact_per_run_s": _stats([min((t["proven_s"] for t in r["targets"] if t["proven"] and t["victim"]),
                                               default=None) for r in results]),
        "all_discovered_s": _stats(all_found_s),
        "discovery_latency_s": _stats([t["discovery_latency_s"] for t in found]),
        "time_to_locate_s": _stats([t["located_s"] for t in victims]),
        "error_m": _stats([t["error_m"] for t in victims]),
        "sim_seconds": _stats([r["sim_seconds"] for r in results]),
        "speedup": _stats([r["speedup"] for r in results]),
    }


__all__ = ["run_many", "summarize"]
