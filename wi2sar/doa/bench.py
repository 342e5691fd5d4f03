"""``wi2sar bench estimator``: the flight estimator's latency and throughput against baselines in the same run.

Measured, each reported with its ratio to a baseline run here:
- one packet, the flight loop's call (:meth:`DirectionFinder.estimate_one`, numpy in and out), each in a fresh child
  process, back to back and paced at 1 ms (the loop waits for packets), in three process settings:
  "flight", JAX's default (async) dispatch with the client started with one XLA worker
  (:func:`wi2sar.doa.finder.flight_client`); "onboard", as every ``wi2sar mission`` loop makes it (live, simulated
  or recorded radios: inline dispatch, :func:`wi2sar.doa.finder.low_latency_dispatch`, and one XLA worker); and
  JAX's defaults throughout (async, two workers here);
  each child also times the NumPy reference's one-packet call, so each ratio compares like with like;
- a batch of packets (:func:`wi2sar.doa.estimator.estimate_batch`), snapshots per second;
- the same search in NumPy (:mod:`wi2sar.doa.numpy_ref`), one packet and a batch;
- one fusion step of one target (:meth:`wi2sar.doa.finder.Track.add_packets`, one packet), p50/p99, in the same
  child processes. The targets: the single call's in the "flight" child (the default dispatch, as the issue asks);
  the fusion step's in the "onboard" child, the process that flies (the "flight" child's, async, is reported
  beside it as a second check); the batch throughput in JAX's defaults, as design and replay run it;
- one decision of the mission loop with five targets (two packets each, then each radius90): one target at a time
  against every step dispatched before any is read (:func:`wi2sar.doa.finder.fuse_tracks`), in the same children;
- the authors' FFT path (their released algorithm), per packet.
Robustness on a shared machine: warm-up calls first, thousands of timed calls per configuration, percentiles,
load average recorded. Each child sets Python's garbage collector as the flight loop does once its startup is done
(:func:`wi2sar.doa.finder.flight_gc`: startup's objects frozen, generation 0 every 20,000 allocations).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from wi2sar import resources

AUTHORS_ISSUE_MS = 13.6  # the issue's / notes' figure for the authors' FFT path on their 2-core x86 VM (not here)


def _pct(ts) -> dict:
    a = np.asarray(ts) * 1e3
    return {"p50_ms": round(float(np.percentile(a, 50)), 4), "p99_ms": round(float(np.percentile(a, 99)), 4),
            "p999_ms": round(float(np.percentile(a, 99.9)), 4), "calls": int(a.size),
            "over_0.5ms": int(np.sum(a > 0.5))}


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _workload(m: int, seed: int = 1):
    """(finder, u_true (m, 3), rss (m, N) dBm with 3 dB noise, rotations (m, 3, 3)) on the measured template."""
    import jax.numpy as jnp

    from wi2sar.array import load_layout
    from wi2sar.doa.estimator import beam_gains
    from wi2sar.doa.finder import DirectionFinder
    from wi2sar.frames import dir_from_azel, rotation_from_euler
    from wi2sar.template.format import load_template

    df = DirectionFinder(load_template(resources.template_path("wifi-5g-15cm-measured")),
                         load_layout(resources.layout_path("paper-2024")))
    rng = np.random.default_rng(seed)
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, m), np.arcsin(rng.uniform(0.05, 0.99, m)))
    clean = np.asarray(beam_gains(df.table.beam, jnp.asarray(u, jnp.float32)), float) - 60.0
    rss = clean + rng.normal(0.0, 3.0, clean.shape)
    rot = rotation_from_euler(np.radians(rng.normal(0, 5, m)), np.radians(rng.normal(0, 5, m)),
                              rng.uniform(0, 2 * np.pi, m))
    return df, u, rss, rot


def _time_calls(f, args, n: int, warm: int, pace_s: float = 0.0) -> dict:
    for k in range(warm):
        f(*args[k % len(args)])
    ts = np.empty(n)
    for k in range(n):
        a = args[k % len(args)]
        if pace_s:
            time.sleep(pace_s)
        t = time.perf_counter()
        f(*a)
        ts[k] = time.perf_counter() - t
    return _pct(ts)


def _fusion_steps(df, rss, rot, n: int) -> dict:
    """One target's fusion step (:meth:`wi2sar.doa.finder.Track.add_packets`), one packet per step as the flight
    loop adds them, along a 300 m x 100 m track at 40 m: p50/p99 of ``n`` steps."""
    from wi2sar.doa.estimator import Packet

    track = df.track(0.0)
    m = len(rss)
    pos = np.c_[np.linspace(0, 300, m), np.linspace(0, 100, m), np.full(m, -40.0)]
    _, pk = df.estimate_batch(rss, rot)
    ll, nh = (np.asarray(x) for x in pk)
    steps = [(Packet(ll[k:k + 1], nh[k:k + 1]), rot[k][None], pos[k][None], 0.2 * k) for k in range(m)]
    return _time_calls(lambda p, r, x, t: track.add_packets(p, r, x, t), steps, n, 50)


def _decisions(df, rss, rot, n: int, targets: int = 5) -> dict:
    """One decision of the mission loop with ``targets`` tracks, two packets each (what the explore phase fuses per
    second): each target's step and radius90 one at a time (:meth:`Track.add_packets`, :meth:`Track.radius_m`)
    against all steps dispatched before any is read (:func:`wi2sar.doa.finder.fuse_tracks`,
    :func:`~wi2sar.doa.finder.radii_m`), alternated, ``n`` decisions each: p50/p99 ms per decision."""
    from wi2sar.doa.estimator import Packet
    from wi2sar.doa.finder import fuse_tracks, radii_m

    m = len(rss)
    pos = np.c_[np.linspace(0, 300, m), np.linspace(0, 100, m), np.full(m, -40.0)]
    _, pk = df.estimate_batch(rss, rot)
    ll, nh = (np.asarray(x) for x in pk)
    tracks = {"one_at_a_time": [df.track(0.0) for _ in range(targets)],
              "dispatched_together": [df.track(0.0) for _ in range(targets)]}

    def updates(k):
        out = []
        for i in range(targets):
            j = (2 * k + 397 * i) % (m - 1)
            out.append((Packet(ll[j:j + 2], nh[j:j + 2]), rot[j:j + 2], pos[j:j + 2], 1.0 * k))
        return out

    def alone(k):
        for tr, u in zip(tracks["one_at_a_time"], updates(k), strict=True):
            tr.add_packets(*u)
            tr.radius_m(0.9)

    def together(k):
        trs = tracks["dispatched_together"]
        fuse_tracks([(tr, *u) for tr, u in zip(trs, updates(k), strict=True)])
        radii_m(trs, 0.9)

    ts = {"one_at_a_time": [], "dispatched_together": []}
    for k in range(n + 20):
        for name, f in (("one_at_a_time", alone), ("dispatched_together", together)):
            t = time.perf_counter()
            f(k)
            if k >= 20:
                ts[name].append(time.perf_counter() - t)
    res = {name: _pct(np.array(v)) for name, v in ts.items()}
    res["targets"] = targets
    res["p50_one_at_a_time_vs_together"] = round(res["one_at_a_time"]["p50_ms"] / res["dispatched_together"]["p50_ms"],
                                                 2)
    return res


def child(mode: str, quick: bool) -> dict:
    """One-packet latency and batch throughput in this fresh process; mode "flight" (JAX's async CPU dispatch, one
    XLA worker: :func:`wi2sar.doa.finder.flight_client`), "onboard" (inline dispatch,
    :func:`wi2sar.doa.finder.low_latency_dispatch`, and one XLA worker, in the order ``wi2sar mission`` sets them)
    or "default" (JAX's defaults), each set before any JAX computation."""
    from wi2sar.doa.finder import flight_client, flight_gc, low_latency_dispatch

    inline = low_latency_dispatch() if mode == "onboard" else False
    one_worker = flight_client() if mode in ("flight", "onboard") else False
    import jax
    import jax.numpy as jnp

    from wi2sar.doa.estimator import estimate_batch

    n_single, warm = (2000, 200) if quick else (20000, 1000)
    batch, best_of = (1024, 3) if quick else (8192, 7)
    df, _, rss, rot = _workload(max(batch, 4096))
    args = [(rss[k], rot[k]) for k in range(512)]
    flight_gc()  # the collector as the flight loop sets it once its startup is done (every variant here, NumPy's too)
    res: dict = {"mode": mode, "inline_dispatch": inline, "one_xla_worker": one_worker, "load_start": _load(),
                 "gc": "the flight loop's (wi2sar.doa.finder.flight_gc)"}
    trivial = jax.jit(lambda a, f: a + f)
    res["dispatch_floor"] = _time_calls(lambda a, r: np.asarray(trivial(a, np.float32(0))), args, n_single // 4, warm)
    t = time.perf_counter()
    df.estimate_one(rss[0], rot[0])
    res["compile_s"] = round(time.perf_counter() - t, 2)
    res["single"] = _time_calls(df.estimate_one, args, n_single, warm)
    res["single_paced_1ms"] = _time_calls(df.estimate_one, args, n_single // 4, warm // 4, pace_s=1e-3)
    dt = df.dtype
    y, f, r = (jnp.asarray(rss[:batch], dt), jnp.full(batch, -jnp.inf, dt), jnp.asarray(rot[:batch], dt))
    jax.block_until_ready(estimate_batch(df.table, y, f, r, df.params, df.fusion_params.look_weight))
    runs = []
    for _ in range(best_of):
        t = time.perf_counter()
        jax.block_until_ready(estimate_batch(df.table, y, f, r, df.params, df.fusion_params.look_weight))
        runs.append(time.perf_counter() - t)
    res["batch_snapshots_per_s"] = round(batch / min(runs))
    res["batch_snapshots_per_s_median_run"] = round(batch / float(np.median(runs)))
    res["fusion_step"] = _fusion_steps(df, rss, rot, 500 if quick else 4000)
    res["decision_five_targets"] = _decisions(df, rss, rot, 100 if quick else 600)
    from wi2sar.doa.numpy_ref import NumpyEstimator

    ref = NumpyEstimator(df.table, df.params)
    res["numpy_single"] = _time_calls(lambda a, r: ref.estimate(a, -np.inf, r), args[:256], 300 if quick else 3000,
                                      50)
    res["load_end"] = _load()
    return res


def _run_child(mode: str, quick: bool) -> dict:
    code = ("import json, sys; from wi2sar.doa.bench import child; "
            "print(json.dumps(child(sys.argv[1], sys.argv[2] == '1')))")
    out = subprocess.run([sys.executable, "-c", code, mode, "1" if quick else "0"], capture_output=True, text=True,
                         check=True, timeout=900)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(args) -> dict:
    quick = bool(getattr(args, "quick", False))
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    loads = {"start": _load()}
    log("one-packet latency: child process, JAX's default dispatch, one XLA worker")
    flight = _run_child("flight", quick)
    log("one-packet latency: child process, JAX's defaults")
    default = _run_child("default", quick)
    log("one-packet latency: child process, as the mission's loop runs it (inline dispatch, one XLA worker)")
    onboard = _run_child("onboard", quick)
    loads["after_children"] = _load()

    from wi2sar.doa.authors import authors_model, estimate_authors
    from wi2sar.doa.numpy_ref import NumpyEstimator
    from wi2sar.frames import great_circle_rad

    df, u, rss, rot = _workload(4096)
    log("accuracy (3 dB noise, level attitude prior off)")
    e, _ = df.estimate_batch(rss[:2048], rot[:2048])
    err = np.degrees(great_circle_rad(np.asarray(e.u_body, float), u[:2048]))
    ref = NumpyEstimator(df.table, df.params)
    ub, _ = ref.estimate_batch(rss[:256], None, rot[:256])
    diff = np.degrees(great_circle_rad(ub, np.asarray(e.u_body, float)[:256]))

    log("numpy reference (same search)")
    loads["numpy_start"] = _load()
    np_single = _time_calls(lambda a, r: ref.estimate(a, -np.inf, r), [(rss[k], rot[k]) for k in range(256)],
                            300 if quick else 3000, 50)
    nb = 256 if quick else 1024
    runs = []
    for _ in range(2):
        t = time.perf_counter()
        ref.estimate_batch(rss[:nb], None, rot[:nb])
        runs.append(time.perf_counter() - t)
    np_tput = nb / min(runs)

    log("authors' FFT path")
    loads["authors_start"] = _load()
    model = authors_model(resources.chamber_sheet())
    lay = df.layout
    n_auth = 50 if quick else 300
    auth = _time_calls(lambda a, r: estimate_authors(model, lay.az_deg, lay.el_deg, a, two_step=True),
                       [(rss[k], rot[k]) for k in range(64)], n_auth, 10)
    loads["end"] = _load()

    def ratio(a, b):
        return round(a / b, 1)

    import jax

    ours = flight["single"]
    np_here = flight["numpy_single"]
    return {
        "bench": "estimator",
        "device": str(jax.devices()[0]),
        "template": "templates/wifi-5g-15cm-measured.npz",
        "load_average_1min": loads,
        "config": {"grid_points": int(df.table.dirs.shape[0]), "antennas": df.layout.n, "dtype": "float32",
                   "params": df.params._asdict(), "fusion_cells": df.fusion_params.size ** 2},
        "accuracy": {"median_error_3db_noise_deg": round(float(np.median(err)), 2),
                     "p80_error_3db_noise_deg": round(float(np.percentile(err, 80)), 2),
                     "numpy_reference_max_difference_deg": round(float(np.max(diff)), 4)},
        "ours_flight_loop": flight,
        "ours_default_dispatch": default,
        "ours_onboard": onboard,
        "numpy_same_search": {"single": np_single, "single_in_flight_child": np_here,
                              "batch_snapshots_per_s": round(np_tput)},
        "fusion_step": onboard["fusion_step"],
        "fusion_step_async_dispatch": flight["fusion_step"],
        "fusion_step_jax_defaults": default["fusion_step"],
        "decision_five_targets": flight["decision_five_targets"],
        "decision_five_targets_onboard": onboard["decision_five_targets"],
        "authors_fft": auth,
        "targets": {"single_p99_ms<=0.5": ours["p99_ms"] <= 0.5,
                    "batch>=50k/s": default["batch_snapshots_per_s"] >= 50_000,
                    "single_beats_numpy_p50_and_p99": ours["p50_ms"] < np_here["p50_ms"]
                    and ours["p99_ms"] < np_here["p99_ms"],
                    "batch_beats_numpy": default["batch_snapshots_per_s"] > np_tput,
                    "fusion_p99_ms<=0.5": onboard["fusion_step"]["p99_ms"] <= 0.5,
                    "fusion_p99_ms<=0.5_async_dispatch": flight["fusion_step"]["p99_ms"] <= 0.5},
        "ratios": {
            "single_p50_vs_numpy": ratio(np_here["p50_ms"], ours["p50_ms"]),
            "single_p99_vs_numpy": ratio(np_here["p99_ms"], ours["p99_ms"]),
            "jax_defaults_single_p50_vs_numpy": ratio(default["numpy_single"]["p50_ms"], default["single"]["p50_ms"]),
            "jax_defaults_single_p99_vs_numpy": ratio(default["numpy_single"]["p99_ms"], default["single"]["p99_ms"]),
            "batch_vs_numpy": ratio(default["batch_snapshots_per_s"], np_tput),
            "single_p50_vs_authors_measured_here": ratio(auth["p50_ms"], ours["p50_ms"]),
            "single_p50_vs_authors_issue_13.6ms_other_machine": ratio(AUTHORS_ISSUE_MS, ours["p50_ms"]),
            "single_p99_one_worker_vs_jax_defaults": ratio(default["single"]["p99_ms"], ours["p99_ms"]),
            "single_p99_flight_vs_onboard": ratio(ours["p99_ms"], onboard["single"]["p99_ms"]),
            "fusion_p99_async_vs_onboard": ratio(flight["fusion_step"]["p99_ms"],
                                                          onboard["fusion_step"]["p99_ms"]),
        },
    }
