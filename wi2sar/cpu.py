"""The process's CPUs: one CPU for a simulated mission (the lock-step loop, its MAVLink vehicle and XLA's threads on
the same core), and one CPU while JAX starts its client (:func:`wi2sar.doa.finder.flight_client`).

The simulated mission is one serial loop of many small XLA programs (estimator, fusion), each waited for (since
2026-12-25 run in the loop's own thread: :func:`wi2sar.doa.finder.low_latency_dispatch`). On this 2-vCPU VM a
handoff to a thread on the other, idle vCPU costs more than the program itself: ``wi2sar bench mission`` ran
119-124x real time pinned to one CPU against 110-114x unpinned, in alternating runs (estimator 0.70 against
1.02 s, fusion 1.46 against 1.89 s of the loop, when XLA's worker thread ran them), with the same decisions.
Only the simulated path pins (a live flight's process tree, hostapd included, is left alone), and the previous
affinity is restored afterwards. ``WI2SAR_PIN=0`` turns it off; ``WI2SAR_CPU`` names the CPU
(``wi2sar simulate`` gives each worker its own). The mission's radio world, when it runs in a process of its own
(:mod:`wi2sar.sim.world_process`), is pinned to another CPU.
"""

from __future__ import annotations

import os
from pathlib import Path


def current_cpu() -> int | None:
    """The CPU this process last ran on (``/proc/self/stat`` field 39), None where unknown."""
    try:
        stat = Path("/proc/self/stat").read_text()
        return int(stat[stat.rindex(")") + 2:].split()[36])
    except (OSError, ValueError, IndexError):
        return None


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def pin(cpu: int | None = None) -> tuple[int, set[int]] | None:
    """Pin every thread of this process (and the threads it starts later) to one CPU: ``cpu``, else
    ``WI2SAR_CPU``, else the current one. Returns (cpu, previous affinity) for :func:`unpin`, or None when
    pinning is off (``WI2SAR_PIN=0``), unsupported, or refused."""
    if os.environ.get("WI2SAR_PIN", "1") == "0" or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        allowed = os.sched_getaffinity(0)
        if cpu is None and os.environ.get("WI2SAR_CPU", "").strip():
            cpu = int(os.environ["WI2SAR_CPU"])
        if cpu is None:
            cpu = current_cpu()
        if cpu is None or cpu not in allowed or len(allowed) < 2:
            return None
        for tid in _threads():
            try:
                os.sched_setaffinity(tid, {cpu})
            except OSError:  # a thread that just ended
                continue
        return cpu, set(allowed)
    except (OSError, ValueError):
        return None


def unpin(token: tuple[int, set[int]] | None) -> None:
    """Give every thread back the affinity :func:`pin` found."""
    if token is None:
        return
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, token[1])
        except OSError:
            continue


def worker_cpu(k: int) -> int | None:
    """The CPU for the k-th worker process of a batch: the allowed CPUs in turn."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return allowed[k % len(allowed)] if allowed else None


__all__ = ["current_cpu", "pin", "unpin", "worker_cpu"]
