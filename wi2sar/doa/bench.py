"""``wi2sar bench estimator``: latency, throughput and compile time of the jitted estimator, against the
plain-NumPy implementation of the same search (:mod:`wi2sar.doa.numpy_ref`) and the authors' FFT path
(:mod:`wi2sar.doa.authors`), all in the same run; results as ratios, plus the arithmetic bound.

Workload: the paper's 10-antenna layout, the measured chamber template, synthetic snapshots (template
gains at random lower-hemisphere directions + 2 dB noise). Configuration: 3-deg equal-area grid plus 3
refinement levels (0.75-deg final patch, then a quadratic-interpolation step): the "1-deg effective
resolution" (the error on noiseless snapshots is reported to back that). Robustness on a shared machine:
warm-up calls first; single latency p50/p99 over thousands of calls; batch throughput best of N runs (the
median run too).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

SHEET = Path(__file__).resolve().parents[2].parent / "shared/data/wi2sar-ae/algorithm/data/case5-3d/sheet.tsv"
ROOT = Path(__file__).resolve().parents[2]


def _pct(ts):
    a = np.asarray(ts) * 1e3
    return {"p50_ms": round(float(np.percentile(a, 50)), 4), "p99_ms": round(float(np.percentile(a, 99)), 4)}


def _template():
    from wi2sar.template.format import load_template

    shipped = ROOT / "templates" / "wifi-5g-15cm-measured.npz"
    if shipped.is_file():
        return load_template(shipped), str(shipped.relative_to(ROOT))
    from wi2sar.template.chamber import template_from_chamber

    return template_from_chamber(SHEET, harmonics=0), "chamber fit (harmonics 0)"


def _peak_gflops(dtype=np.float32, n=1024, reps=5):
    a = np.random.default_rng(0).normal(size=(n, n)).astype(dtype)
    a @ a
    t = time.perf_counter()
    for _ in range(reps):
        a @ a
    return 2 * n ** 3 * reps / (time.perf_counter() - t) / 1e9


def run(args) -> dict:
    import jax
    import jax.numpy as jnp

    from wi2sar.array import load_layout
    from wi2sar.doa import DirectionFinder
    from wi2sar.doa.authors import authors_model, estimate_authors
    from wi2sar.doa.estimator import build_table, estimate
    from wi2sar.doa.grid import fibonacci_hemisphere
    from wi2sar.doa.numpy_ref import NumpyEstimator
    from wi2sar.frames import dir_from_azel, great_circle_rad
    from wi2sar.template.lookup import gains_db, template_arrays

    quick = bool(getattr(args, "quick", False))
    n_single = 300 if quick else 3000
    n_warm = 50
    best_of = 3 if quick else 7
    batch = 1024 if quick else 8192
    spacing, levels = 3.0, 3
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731

    tpl, tpl_name = _template()
    layout = load_layout(ROOT / "lenses" / "layouts" / "paper-2024.json")
    ta = template_arrays(tpl)
    grid = fibonacci_hemisphere(spacing)
    table = build_table(ta, layout.look_dirs(), grid, spacing, dtype=jnp.float32)
    rng = np.random.default_rng(1)
    m = max(batch, n_single)
    u_true = dir_from_azel(rng.uniform(0, 2 * np.pi, m), np.arcsin(rng.uniform(0.02, 0.99, m)))
    clean = np.asarray(gains_db(ta, jnp.asarray(layout.look_dirs()), jnp.asarray(u_true))) - 60.0
    y = (clean + rng.normal(0, 2.0, clean.shape)).astype(np.float32)
    mask = np.ones_like(y, bool)

    # --- jitted estimator: compile time, single latency (as the flight loop calls it), batch throughput
    log("estimator: compiling")
    t = time.perf_counter()
    jax.block_until_ready(estimate(table, jnp.asarray(y[0]), jnp.asarray(mask[0]), levels=levels))
    compile_single = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(estimate(table, jnp.asarray(y[:batch]), jnp.asarray(mask[:batch]), levels=levels))
    compile_batch = time.perf_counter() - t
    finder = DirectionFinder(tpl, layout, spacing_deg=spacing, levels=levels, cone_deg=None)
    for k in range(n_warm):  # warm-up: compile, caches, allocator
        finder.estimate(y[k])
    ts = []
    for k in range(n_single):  # numpy in, numpy out: the flight loop's call
        t = time.perf_counter()
        finder.estimate(y[k % m])
        ts.append(time.perf_counter() - t)
    ours_single = _pct(ts)
    yb, mb = jnp.asarray(y[:batch]), jnp.asarray(mask[:batch])
    jax.block_until_ready(estimate(table, yb, mb, levels=levels))
    runs = []
    for _ in range(best_of):  # best of N: the machine is shared, the best run is the least disturbed
        t = time.perf_counter()
        jax.block_until_ready(estimate(table, yb, mb, levels=levels))
        runs.append(time.perf_counter() - t)
    ours_tput = batch / min(runs)
    ours_tput_median = batch / float(np.median(runs))
    finder.estimate(y[:batch])
    t = time.perf_counter()
    finder.estimate(y[:batch])  # numpy in/out through the DirectionFinder, transfers included
    finder_tput = batch / (time.perf_counter() - t)
    e_clean = estimate(table, jnp.asarray(clean[:batch].astype(np.float32)), mb, levels=levels)
    err_clean = np.degrees(np.asarray(great_circle_rad(np.asarray(e_clean.u, float), u_true[:batch])))
    e_noisy = estimate(table, yb, mb, levels=levels)
    err_noisy = np.degrees(np.asarray(great_circle_rad(np.asarray(e_noisy.u, float), u_true[:batch])))

    # --- NumPy implementation of the same search
    log("numpy reference")
    ref = NumpyEstimator(table, levels)
    for k in range(n_warm):
        ref.estimate(y[k], mask[k])
    ts = []
    for k in range(n_single // 3):
        t = time.perf_counter()
        ref.estimate(y[k], mask[k])
        ts.append(time.perf_counter() - t)
    np_single = _pct(ts)
    nb = 256 if quick else 1024
    runs = []
    for _ in range(2):
        t = time.perf_counter()
        ref.estimate_batch(y[:nb], mask[:nb])
        runs.append(time.perf_counter() - t)
    np_tput = nb / min(runs)

    # --- the authors' FFT path (their two FFT passes), and with the precomputed autocorrelation
    log("authors' FFT path")
    model = authors_model(SHEET)
    n_auth = 30 if quick else 100
    paths = {}
    for name, two in (("two_step", True), ("autocorr", False)):
        ts = []
        for k in range(n_auth):
            t = time.perf_counter()
            estimate_authors(model, layout.az_deg, layout.el_deg, y[k], two_step=two)
            ts.append(time.perf_counter() - t)
        paths[name] = _pct(ts)

    # --- arithmetic bound
    g, n = grid.shape[0], layout.n
    flops_grid = 2 * 3 * g * n  # the three useful products over the (G, N) table (num, s1, s2)
    flops_refine = levels * 9 * n * (6 + 8 + 6)  # projection, Horner cubic, three products per candidate
    flops = flops_grid + flops_refine + 16 * g  # + score, max, first-index, far-lobe (3-d dot, mask, max)
    peak = _peak_gflops()
    bound_us = flops / (peak * 1e9) * 1e6
    table_bytes = int(np.asarray(table.gains).nbytes * 2 + np.asarray(table.dirs).nbytes)
    return {
        "bench": "estimator",
        "device": str(jax.devices()[0]),
        "template": tpl_name,
        "config": {"grid": "fibonacci", "spacing_deg": spacing, "grid_points": g, "refine_levels": levels,
                   "final_step_deg": spacing / 2 ** levels, "antennas": n, "dtype": "float32", "batch": batch},
        "accuracy": {"median_error_noiseless_deg": round(float(np.median(err_clean)), 3),
                     "p99_error_noiseless_deg": round(float(np.percentile(err_clean, 99)), 3),
                     "median_error_2db_noise_deg": round(float(np.median(err_noisy)), 2)},
        "compile_s": {"single": round(compile_single, 2), "batch": round(compile_batch, 2)},
        "ours": {"single": ours_single, "batch_snapshots_per_s": round(ours_tput),
                 "batch_snapshots_per_s_median_run": round(ours_tput_median),
                 "finder_batch_snapshots_per_s": round(finder_tput), "single_calls": n_single,
                 "batch_runs": best_of},
        "numpy_same_search": {"single": np_single, "batch_snapshots_per_s": round(np_tput)},
        "authors_fft": paths,
        "ratios": {
            "single_p50_vs_numpy": round(np_single["p50_ms"] / ours_single["p50_ms"], 1),
            "single_p99_vs_numpy": round(np_single["p99_ms"] / ours_single["p99_ms"], 1),
            "batch_vs_numpy": round(ours_tput / np_tput, 1),
            "single_p50_vs_authors_two_step": round(paths["two_step"]["p50_ms"] / ours_single["p50_ms"], 1),
            "single_p99_vs_authors_two_step": round(paths["two_step"]["p99_ms"] / ours_single["p99_ms"], 1),
        },
        "bound": {"flops_per_snapshot": int(flops), "grid_flops": int(flops_grid), "refine_flops": int(flops_refine),
                  "matmul_peak_gflops_this_run": round(peak, 1), "compute_bound_us": round(bound_us, 2),
                  "table_bytes": table_bytes,
                  "batch_fraction_of_bound": round(ours_tput * bound_us * 1e-6, 3),
                  "note": "single-snapshot latency is dominated by dispatch overhead (~tens of us), not flops"},
    }
