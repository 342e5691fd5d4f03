"""Pinning a simulated mission to one CPU: every thread pinned, the affinity restored, off on request."""

import os
import threading

import pytest

from wi2sar import cpu

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                                reason="needs Linux and two CPUs")


def _affinities() -> list[set[int]]:
    return [os.sched_getaffinity(int(t)) for t in os.listdir("/proc/self/task")]


def test_pin_moves_every_thread_to_one_cpu_and_unpin_restores():
    before = os.sched_getaffinity(0)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)  # a thread started before pinning (like XLA's pool)
    t.start()
    try:
        target = max(before)
        token = cpu.pin(target)
        assert token == (target, before)
        assert all(a == {target} for a in _affinities())
        seen = []
        late = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))  # started after: inherits
        late.start()
        late.join()
        assert seen == [{target}]
        cpu.unpin(token)
        assert all(a == before for a in _affinities())
    finally:
        stop.set()
        t.join()


def test_pin_is_off_with_wi2sar_pin_0_and_follows_wi2sar_cpu(monkeypatch):
    before = os.sched_getaffinity(0)
    monkeypatch.setenv("WI2SAR_PIN", "0")
    assert cpu.pin() is None and os.sched_getaffinity(0) == before
    monkeypatch.setenv("WI2SAR_PIN", "1")
    monkeypatch.setenv("WI2SAR_CPU", str(min(before)))
    token = cpu.pin()
    try:
        assert token is not None and token[0] == min(before) and os.sched_getaffinity(0) == {min(before)}
    finally:
        cpu.unpin(token)
    assert os.sched_getaffinity(0) == before
    assert cpu.current_cpu() in before
    assert [cpu.worker_cpu(k) for k in range(2 * len(before))] == sorted(before) * 2


def test_flight_client_starts_jax_with_one_xla_worker_and_gives_the_cpus_back():
    """XLA sizes its worker pool from the affinity when the client starts: started by flight_client, the pool has one
    worker; without it, one per CPU; afterwards every thread may run on every CPU again."""
    import subprocess
    import sys

    code = """if True:
        import collections, json, os, sys
        from wi2sar.doa.finder import flight_client
        first = flight_client() if sys.argv[1] == "flight" else None
        import jax, jax.numpy as jnp, numpy as np
        jax.jit(lambda a: jnp.sin(a).sum())(np.ones((512, 512), np.float32)).block_until_ready()
        tasks = os.listdir("/proc/self/task")
        names = collections.Counter(open(f"/proc/self/task/{t}/comm").read().strip() for t in tasks)
        aff = sorted({tuple(sorted(os.sched_getaffinity(int(t)))) for t in tasks})
        print(json.dumps({"first": first, "again": flight_client(), "workers": names["tf_XLAEigen"], "aff": aff}))
    """
    def run(mode):
        out = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, check=True,
                             env={**os.environ, "WI2SAR_PIN": "1"})
        import json

        return json.loads(out.stdout.strip().splitlines()[-1])

    cpus = [sorted(os.sched_getaffinity(0))]
    flight, default = run("flight"), run("default")
    assert flight == {"first": True, "again": False, "workers": 1, "aff": cpus}
    assert default["workers"] == len(cpus[0]) and default["again"] is False and default["aff"] == cpus
