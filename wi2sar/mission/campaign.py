"""Campaigns: one scenario over many seeds, a full simulated mission each, run on Ray, and summarized.

Each run is a complete ``run_mission`` (frame bytes, runtime parser, estimator, MAVLink vehicle), so the
statistics are of the system, not of a shortcut. A run is a pure function of (scenario, seed): the scenario is
parsed once and handed to every run as the same object, results are collected by seed and returned in seed order,
so a campaign gives the same runs whatever the number of workers or the order in which they finish.
Ray (not a process pool) spreads the runs: over this machine's CPUs by default, or over a cluster (``address``; its
nodes need this wi2sar installed, and each run's logs stay on the node that flew it). A worker is a Ray actor of
one CPU that flies one mission at a time, pinned (:mod:`wi2sar.cpu`) to a CPU of its node that no other
worker of the campaign there has. The work is Python-level frame handling and MAVLink in lock step with many
small XLA programs: one process per mission is what scales it (JAX device sharding would not).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

# Environment a worker needs to fly the same mission as this process (a local Ray's workers inherit it anyway; a
# cluster's do not): JAX/XLA settings (float64 included), wi2sar's cache and pinning switches, MAVLink 2.
_ENV_PREFIXES = ("JAX_", "XLA_", "WI2SAR_", "MAVLINK")


class Campaign(NamedTuple):
    """What :func:`run_many` returns: the runs' results in seed order, and how they were run."""

    runs: list[dict]
    workers: int  # Ray actors (missions in flight at once)
    ray_startup_s: float  # starting or joining Ray (0 when this process had already done it)
    wall_s: float  # the whole campaign, Ray startup included


def local_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@contextlib.contextmanager
def ray_session(workers: int | None = None, address: str | None = None) -> Iterator[float]:
    """Ray for a campaign; yields the seconds it took to start (0 when Ray was already up in this process, which is
    then used as it is and left running). ``address``: join that cluster (``auto``: the one on this machine), else
    start a local Ray of ``workers`` CPUs (default :func:`local_cpus`), shut down on exit. Ray's usage statistics
    are off unless ``RAY_USAGE_STATS_ENABLED`` says otherwise. A Ray that cannot start: one UserError line."""
    import logging

    import ray

    from wi2sar.errors import UserError

    if ray.is_initialized():
        yield 0.0
        return
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    t0 = time.perf_counter()
    kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers or local_cpus(), **kw)
    except Exception as exc:  # ConnectionError, RuntimeError, ValueError, ...: Ray says what
        what = f"--address {address}: cannot join the Ray cluster" if address else "cannot start a local Ray"
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(f"{what} ({first})") from None
    try:
        yield time.perf_counter() - t0
    finally:
        ray.shutdown()


class _Worker:
    """A Ray actor (one CPU): flies one mission at a time, pinned to the CPU :meth:`claim` gave it."""

    def where(self) -> str:
        import ray

        return ray.get_runtime_context().get_node_id()

    def claim(self, rank: int) -> int | None:
        """Take the ``rank``-th CPU of this node (in the order this process may use them) for every mission."""
        from wi2sar.cpu import worker_cpu

        c = worker_cpu(rank)
        if c is not None:
            os.environ["WI2SAR_CPU"] = str(c)
        return c

    def fly(self, sc, seed: int, out: str, pictures: bool) -> dict:
        from wi2sar.doa.finder import flight_client, low_latency_dispatch
        from wi2sar.mission.loop import run_mission

        low_latency_dispatch()  # the first mission starts this worker's JAX client as ``wi2sar mission`` does
        flight_client()

        # each worker flies on a CPU of its own: its radio world in this process too (wi2sar.sim.world_process)
        return run_mission(sc, Path(out) / f"seed-{seed:04d}", seed=seed, progress=False, write_pictures=pictures,
                           world_process=False)


def _worker_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIXES) and k != "WI2SAR_CPU"}


def _failure(exc: Exception, seed: int) -> Exception:
    """A run's exception as raised in the worker (a UserError stays one line), naming the seed."""
    from wi2sar.errors import UserError

    cause = getattr(exc, "cause", None)
    if isinstance(cause, UserError):
        return UserError(f"seed {seed}: {cause}")
    return RuntimeError(f"simulated mission, seed {seed}: {cause!r}" if cause is not None else
                        f"simulated mission, seed {seed}: {exc}")


def _fly_all(sc, seeds: list[int], out: str, workers: int, pictures: bool) -> Iterator[dict]:
    """Each seed on the next free actor; results as they complete (callers order them by seed)."""
    import ray

    actor = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
    actors = [actor.options(runtime_env={"env_vars": _worker_env()}).remote() for _ in range(workers)]
    try:
        nodes = ray.get([a.where.remote() for a in actors])
        ranks = [nodes[:k].count(n) for k, n in enumerate(nodes)]  # k-th actor on its node: that node's k-th CPU
        ray.get([a.claim.remote(r) for a, r in zip(actors, ranks, strict=True)])
        sc_ref = ray.put(sc)
        queue, idle, pending = deque(seeds), list(actors), {}
        while queue or pending:
            while idle and queue:
                a, s = idle.pop(), queue.popleft()
                pending[a.fly.remote(sc_ref, s, out, pictures)] = (s, a)
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            s, a = pending.pop(ref)
            idle.append(a)
            try:
                r = ray.get(ref)
            except ray.exceptions.RayError as exc:
                raise _failure(exc, s) from None
            yield r
    finally:
        for a in actors:
            ray.kill(a)


def run_many(scenario, runs: int, seed0: int, out: str | Path, workers: int | None = None,
             address: str | None = None, pictures: bool = False, progress: bool = True,
             on_result: Callable[[dict], None] | None = None) -> Campaign:
    """Fly ``scenario`` (a :class:`~wi2sar.sim.scenario.Scenario` or its TOML path) for seeds seed0 ..
    seed0 + runs - 1 on Ray (:func:`ray_session`; inside one already started, that one), ``workers`` missions at
    a time (default: every CPU of the local machine, or of the cluster at ``address``; never more than ``runs``).
    Each run's logs go to ``out/seed-NNNN``. ``on_result(result)``: called here as each run completes (in
    completion order); the returned runs are in seed order. ``progress``: tqdm over completed runs, on stderr."""
    from wi2sar.sim.scenario import Scenario, load_scenario

    t0 = time.perf_counter()
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    seeds = list(range(seed0, seed0 + runs))
    done: dict[int, dict] = {}
    with ray_session(workers, address) as startup_s:
        import ray

        total = int(ray.cluster_resources().get("CPU", 1))
        k = max(1, min(workers or total, total, runs))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=runs, unit="mission", file=sys.stderr, desc=f"simulate ({k} workers)")
        with contextlib.closing(_fly_all(sc, seeds, str(out), k, pictures)) as flown:
            try:
                for r in flown:
                    done[r["seed"]] = r
                    if on_result is not None:
                        on_result(r)
                    if bar is not None:
                        bar.update(1)
            finally:
                if bar is not None:
                    bar.close()
    return Campaign([done[s] for s in seeds], k, round(startup_s, 3), round(time.perf_counter() - t0, 3))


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


__all__ = ["Campaign", "local_cpus", "ray_session", "run_many", "summarize"]
