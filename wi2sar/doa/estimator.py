"""The RSS-only direction estimator: masked, de-meaned template correlation over the lower hemisphere.

For one snapshot y (N,) dBm with valid-antenna mask m (N,), and template gains s_i(u) (dB) of every
antenna for a candidate direction u, the paper's score is the de-meaned normalised correlation

    rho(u) = sum_i m_i (y_i - ybar)(s_i(u) - sbar(u)) / (||y - ybar||_m ||s(u) - sbar(u)||_m),

means and norms over the valid antennas only (missing/censored ones are left out, never replaced).
Since y - ybar sums to zero over the mask, the numerator needs no de-meaned s, and
||s - sbar||^2_m = (s^2 . m) - (s . m)^2 / n: three mat-vecs against a precomputed (G, N) table.

Search: argmax over a grid table (:mod:`wi2sar.doa.grid`), then coarse-to-fine refinement on the
continuous template lookup (a pattern search: 3 x 3 tangent-plane patches around the best point, step
halving each level, a quadratic-interpolation step at the last), so the answer is sub-grid. Scores are
pluggable: any ``score(gains (G, N), y (N,), mask (N,)) -> (G,)``, higher is better (e.g. the likelihood
of :mod:`wi2sar.doa.likelihood`), used for the grid and the refinement alike.
Batched over any leading shape (targets, snapshots, ...) in one jitted call. One snapshot (N,), the flight
loop's call, with the correlation on an axisymmetric template, runs the same search written for few fused XLA
kernels (:func:`_single_fast`); onboard, also run JAX's CPU dispatch inline
(:func:`wi2sar.doa.finder.low_latency_dispatch`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.template.lookup import TemplateArrays, antenna_frames, gains_db, interp

MISSING_DBM = -127.0  # the logs' "no reading" (-127, -128); anything <= this is missing
Score = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
KZ = 4096  # z = cos(theta) samples of the fast axisymmetric lookup (max |error| ~1e-3 dB on smooth beams)


class GridTable(NamedTuple):
    """Everything the search needs, as a pytree (pass it to jitted functions, no recompile per table).

    dirs: (G, 3) candidate directions, body frame, z >= 0; gains: (G, N) s_i(u_g) dB; gains_sq: gains^2;
    gains_t: (N, 2G) [gains^T, gains_sq^T], the batched grid stage's one matmul operand;
    frames: (N, 3, 3) antenna frames (rows e1, e2, d) rotated into the body frame; tpl: the lookup;
    spacing_rad: () mean grid spacing (the first refinement step is half of it);
    zgain: (KZ + 4,) an axisymmetric template resampled uniformly in z = cos(theta) (B is a smooth
    function of z, even at the poles), padded for the cubic: the refinement's fast path, no arctan/sqrt;
    () placeholder for general templates; dz: its step; zcoef: (KZ, 4) the same Catmull-Rom cubic as
    per-interval polynomial coefficients (c0..c3 in the fraction f), so a lookup is one row gather and
    a Horner step (5x faster on CPU than four weighted taps); () for general templates.
    """

    dirs: jax.Array
    gains: jax.Array
    gains_sq: jax.Array
    gains_t: jax.Array
    frames: jax.Array
    tpl: TemplateArrays
    spacing_rad: jax.Array
    zgain: jax.Array
    dz: jax.Array
    zcoef: jax.Array


class Estimate(NamedTuple):
    """Per snapshot (leading shape ...): u (..., 3) body-frame unit vector; az_rad, el_rad (body, el =
    depression); peak: best score; margin: peak minus the best grid score farther than ``lobe_deg`` from
    the peak (small = ambiguous); n_valid: antennas used. With 1-2 antennas the direction is their
    power-weighted look direction and peak/margin are NaN; with none everything is NaN."""

    u: jax.Array
    az_rad: jax.Array
    el_rad: jax.Array
    peak: jax.Array
    margin: jax.Array
    n_valid: jax.Array


def build_table(tpl: TemplateArrays, look_dirs: np.ndarray, grid_dirs: np.ndarray, spacing_deg: float,
                lens_to_body: np.ndarray | None = None, dtype=jnp.float32) -> GridTable:
    """Precompute the grid table. look_dirs: (N, 3) lens frame; grid_dirs: (G, 3) body frame;
    lens_to_body: (3, 3) mount rotation (default identity); dtype: float32 for speed (default)."""
    rot = np.eye(3) if lens_to_body is None else np.asarray(lens_to_body, float)
    frames_lens = np.asarray(antenna_frames(jnp.asarray(np.asarray(look_dirs, float))))
    frames = np.einsum("nij,kj->nik", frames_lens, rot)  # rotate each frame row into the body frame
    tpl = TemplateArrays(jnp.asarray(tpl.gain_db, dtype), jnp.asarray(tpl.dtheta_rad, dtype))
    dirs = jnp.asarray(grid_dirs, dtype)
    fr = jnp.asarray(frames, dtype)
    gains = jax.jit(gains_db)(tpl, fr[:, 2], dirs, fr)
    if tpl.axisymmetric:
        z = np.linspace(-1.0, 1.0, KZ + 1)
        v = np.asarray(interp(tpl, jnp.asarray(np.arccos(z), dtype), jnp.zeros(z.size, dtype)), float)
        zg = np.concatenate([[2 * v[0] - v[1]], v, [2 * v[-1] - v[-2], 3 * v[-1] - 2 * v[-2]]])
        p0, p1, p2, p3 = zg[:-3], zg[1:-2], zg[2:-1], zg[3:]
        zc = np.stack([p1, 0.5 * (p2 - p0), 0.5 * (2 * p0 - 5 * p1 + 4 * p2 - p3), 0.5 * (3 * (p1 - p2) + p3 - p0)],
                      axis=1)
    else:
        zg = zc = np.zeros(())
    gains_t = jnp.concatenate([gains.T, (gains * gains).T], axis=1)
    return GridTable(dirs, gains, gains * gains, gains_t, fr, tpl, jnp.asarray(np.radians(spacing_deg), dtype),
                     jnp.asarray(zg, dtype), jnp.asarray(2.0 / KZ, dtype), jnp.asarray(zc, dtype))


def table_gains(table: GridTable, u: jax.Array) -> jax.Array:
    """Template gains (..., N) of the table's antennas for body-frame directions u (..., 3)."""
    if table.zgain.ndim == 0:
        return gains_db(table.tpl, table.frames[:, 2], u, table.frames)
    t = (u @ table.frames[:, 2].T + 1.0) / table.dz
    i = jnp.clip(jnp.floor(t), 0, KZ - 1)
    f = t - i
    c = table.zcoef[i.astype(jnp.int32)]
    return c[..., 0] + f * (c[..., 1] + f * (c[..., 2] + f * c[..., 3]))


def valid_mask(rss_dbm: jax.Array, floor_dbm: float | None = None) -> jax.Array:
    """True where a reading is usable: finite, above -127 (missing), and above the receiver floor if given
    (a reading at the floor is censored: 'nothing heard'). (..., N) -> bool (..., N)."""
    m = jnp.isfinite(rss_dbm) & (rss_dbm > MISSING_DBM)
    if floor_dbm is not None:
        m = m & (rss_dbm > floor_dbm + 1e-6)
    return m


def _centered(y: jax.Array, mask: jax.Array):
    """Masked de-meaned, unit-norm y; mask as float; count."""
    m = mask.astype(y.dtype)
    n = jnp.sum(m)
    y0 = jnp.where(mask, y, 0.0)
    yc = m * (y0 - jnp.sum(y0) / jnp.maximum(n, 1.0))
    yn = yc / jnp.maximum(jnp.linalg.norm(yc), 1e-6)
    return yn, m, n


# Floor on a candidate's de-meaned template power, per antenna (dB^2, i.e. 0.1 dB rms): a pattern flatter than that
# (the back lobe) carries no direction information; without the floor the variance, a difference of large sums,
# cancels to ~0 there and rho exceeds 1 (spurious peaks). rho is also clipped to [-1, 1].
GAIN_VAR_FLOOR_DB2 = 0.01


def _rho(num: jax.Array, var: jax.Array, n: jax.Array) -> jax.Array:
    return jnp.clip(num * jax.lax.rsqrt(jnp.maximum(var, GAIN_VAR_FLOOR_DB2 * jnp.maximum(n, 1.0))), -1.0, 1.0)


def correlation_score(gains: jax.Array, y: jax.Array, mask: jax.Array, gains_sq: jax.Array | None = None) -> jax.Array:
    """The paper's masked de-meaned correlation rho for each row of ``gains`` (G, N) -> (G,), in [-1, 1]."""
    yn, m, n = _centered(y, mask)
    num = gains @ yn
    s1 = gains @ m
    s2 = (gains * gains if gains_sq is None else gains_sq) @ m
    var = s2 - s1 * s1 / jnp.maximum(n, 1.0)
    return _rho(num, var, n)


def _gains_cols(table: GridTable, cand: jax.Array) -> jax.Array:
    """Template gains (N, K) of the table's antennas for K candidate directions (K, 3): antennas on rows, the
    layout in which the refinement's products stay small matmuls (vmapped, ~8x faster on CPU than (K, N)
    with reductions over the antennas)."""
    if table.zcoef.ndim == 0:
        return table_gains(table, cand).T
    t = (table.frames[:, 2] @ cand.T + 1.0) / table.dz
    i = jnp.clip(jnp.floor(t), 0, KZ - 1)
    f = t - i
    c = table.zcoef[i.astype(jnp.int32)]
    return c[..., 0] + f * (c[..., 1] + f * (c[..., 2] + f * c[..., 3]))


def _correlation_cols(gt: jax.Array, y: jax.Array, mask: jax.Array) -> jax.Array:
    """:func:`correlation_score` for candidate columns gt (N, K) -> (K,)."""
    yn, m, n = _centered(y, mask)
    s1 = m @ gt
    var = m @ (gt * gt) - s1 * s1 / jnp.maximum(n, 1.0)
    return _rho(yn @ gt, var, n)


def _patch(u0: jax.Array, step: jax.Array, half: int = 1) -> jax.Array:
    """(2 half + 1)^2 directions on a tangent-plane square around u0, spacing ``step`` rad; z clipped >= 0."""
    ref = jnp.where(jnp.abs(u0[2]) > 0.9, jnp.array([1.0, 0.0, 0.0], u0.dtype), jnp.array([0.0, 0.0, 1.0], u0.dtype))
    t1 = jnp.cross(ref, u0)
    t1 = t1 / jnp.linalg.norm(t1)
    t2 = jnp.cross(u0, t1)
    k = jnp.arange(-half, half + 1, dtype=u0.dtype) * step
    a, b = jnp.meshgrid(k, k)
    p = u0 + jnp.tan(a.ravel())[:, None] * t1 + jnp.tan(b.ravel())[:, None] * t2
    p = p.at[:, 2].set(jnp.maximum(p[:, 2], 0.0))
    return p / jnp.linalg.norm(p, axis=1, keepdims=True)


def _quadratic_peak(u0, cand, sc, step, peak, norm=jnp.linalg.norm, argmax=None):
    """Newton step on the quadratic through 3 x 3 patch scores (rows b = -1, 0, 1; columns a = -1, 0, 1,
    as :func:`_patch` orders them); falls back to the best sample if not a clear interior maximum.
    ``norm`` / ``argmax`` (default :func:`first_argmax`) let the one-snapshot path pass its unrolled kernels."""
    s = sc.reshape(3, 3)
    ga = (s[1, 2] - s[1, 0]) / 2
    gb = (s[2, 1] - s[0, 1]) / 2
    haa = s[1, 2] - 2 * s[1, 1] + s[1, 0]
    hbb = s[2, 1] - 2 * s[1, 1] + s[0, 1]
    hab = (s[2, 2] - s[2, 0] - s[0, 2] + s[0, 0]) / 4
    det = haa * hbb - hab * hab
    ok = (haa < 0) & (det > 0)
    sdet = jnp.where(ok, det, 1.0)
    da = -(hbb * ga - hab * gb) / sdet
    db = -(haa * gb - hab * ga) / sdet
    ok = ok & (jnp.abs(da) <= 1.0) & (jnp.abs(db) <= 1.0)
    pred = s[1, 1] + 0.5 * (ga * da + gb * db)
    # the patch's tangent basis: a along cand[5] - u0, b along cand[7] - u0 (offsets +1 in a / b)
    ta = (cand[5] - u0) / jnp.tan(step)
    tb = (cand[7] - u0) / jnp.tan(step)
    uq = u0 + jnp.tan(step * da) * ta + jnp.tan(step * db) * tb
    uq = uq.at[2].set(jnp.maximum(uq[2], 0.0))
    uq = uq / norm(uq)
    k, top = (argmax or first_argmax)(sc)
    best_u = jnp.where(top > peak, cand[k], u0)
    best = jnp.maximum(top, peak)
    use_q = ok & (pred >= best)
    return jnp.where(use_q, uq, best_u), jnp.where(use_q, pred, best)


def _is_correlation(score) -> bool:
    return score is correlation_score


def power_centroid(table: GridTable, y: jax.Array, mask: jax.Array) -> jax.Array:
    """Power-weighted mean of the valid antennas' look directions (body frame, z clipped >= 0), (3,)."""
    top = jnp.max(jnp.where(mask, y, -1e3))
    w = jnp.where(mask, jnp.exp((jnp.where(mask, y, top) - top) * (np.log(10.0) / 10.0)), 0.0)
    uf = w @ table.frames[:, 2]
    uf = uf.at[2].set(jnp.maximum(uf[2], 0.0))
    return uf / jnp.maximum(jnp.linalg.norm(uf), 1e-9)


def first_argmax(s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(..., G) -> (index int32 (...), max (...)): the first index of the maximum, as jnp.argmax, but as two
    plain reductions (max, then min over an iota); XLA's CPU argmax (a variadic reduce) is ~4x slower."""
    mx = jnp.max(s, axis=-1, keepdims=True)
    g = s.shape[-1]
    idx = jnp.min(jnp.where(s >= mx, jnp.arange(g, dtype=jnp.int32), g), axis=-1)
    return jnp.minimum(idx, g - 1), mx[..., 0]


def _correlation_rows(table: GridTable, y: jax.Array, mask: jax.Array) -> jax.Array:
    """:func:`correlation_score` for a block of snapshots y, mask (C, N) against the grid -> (C, G): the
    numerator and the masked sums come out of one (2C, N) x (N, 2G) matmul ([yn; m] against [S^T, S2^T])."""
    m = mask.astype(y.dtype)
    n = jnp.sum(m, axis=-1, keepdims=True)
    y0 = jnp.where(mask, y, 0.0)
    yc = m * (y0 - jnp.sum(y0, axis=-1, keepdims=True) / jnp.maximum(n, 1.0))
    yn = yc / jnp.maximum(jnp.linalg.norm(yc, axis=-1, keepdims=True), 1e-6)
    c, g = y.shape[0], table.dirs.shape[0]
    p = jnp.concatenate([yn, m]) @ table.gains_t  # (2C, 2G)
    num, s1, s2 = p[:c, :g], p[c:, :g], p[c:, g:]
    return _rho(num, s2 - s1 * s1 / jnp.maximum(n, 1.0), n)


def _grid_stage(table: GridTable, y: jax.Array, mask: jax.Array, score: Score, lobe_deg: float,
                cone_deg: float | None = None):
    """Grid argmax for a block of snapshots y, mask (C, N): (u (C, 3), peak (C,), second-lobe score (C,)).
    cone_deg: search only within that angle of the power centroid of the valid antennas (None: the whole
    hemisphere)."""
    if _is_correlation(score):
        grid_score = _correlation_rows(table, y, mask)
    else:
        grid_score = jax.vmap(lambda a, m: score(table.gains, a, m))(y, mask)
    if cone_deg is not None:
        cen = jax.vmap(lambda a, m: power_centroid(table, a, m))(y, mask)
        inside = cen @ table.dirs.T >= np.cos(np.radians(cone_deg))
        grid_score = jnp.where(inside, grid_score, -jnp.inf)
    g, peak = first_argmax(grid_score)
    u = table.dirs[g]
    far = u @ table.dirs.T < np.cos(np.radians(lobe_deg))
    return u, peak, jnp.max(jnp.where(far, grid_score, -jnp.inf), axis=-1)


def _refine_stage(table: GridTable, y: jax.Array, mask: jax.Array, u: jax.Array, peak: jax.Array, second,
                  score: Score, levels: int) -> Estimate:
    """Pattern search from the grid point (unrolled levels, step halving), then the few-antenna fallback."""
    step = table.spacing_rad * 0.5
    for level in range(levels):
        cand = _patch(u, step, 1)
        if _is_correlation(score):
            sc = _correlation_cols(_gains_cols(table, cand), y, mask)
        else:
            sc = score(table_gains(table, cand), y, mask)
        if level == levels - 1:  # last level: jump to the peak of the quadratic through the 3 x 3 scores
            u, peak = _quadratic_peak(u, cand, sc, step, peak)
        else:
            k, best = first_argmax(sc)
            u = jnp.where(best > peak, cand[k], u)
            peak = jnp.maximum(best, peak)
        step = step * 0.5
    n = jnp.sum(mask)
    # fewer than 3 antennas: the correlation is undefined/degenerate; fall back to the power-weighted
    # mean of the valid antennas' look directions (1-2 antennas heard: the source is near them)
    u = jnp.where(n < 3, power_centroid(table, y, mask), u)
    nan = jnp.array(jnp.nan, u.dtype)
    u = jnp.where(n >= 1, u, nan)
    ok = n >= 3
    az = jnp.mod(jnp.arctan2(-u[1], u[0]), 2 * jnp.pi)
    el = jnp.arcsin(jnp.clip(u[2], -1.0, 1.0))
    return Estimate(u, az, el, jnp.where(ok, peak, nan), jnp.where(ok, peak - second, nan), n)


def _single_core(table, y, mask, score, levels, lobe_deg, cone_deg=None, margin=True):
    """One snapshot (N,): the fused path where it applies (:func:`_fast_ok`), else the general one."""
    if _fast_ok(table, score):
        return _single_fast(table, y, mask, levels, lobe_deg, cone_deg, margin)
    return _single_general(table, y, mask, score, levels, lobe_deg, cone_deg)


def _single_general(table, y, mask, score, levels, lobe_deg, cone_deg=None):
    """One snapshot through the batched stages (a block of one): any score, any template."""
    y = y.astype(table.gains.dtype)
    u, peak, second = _grid_stage(table, y[None], mask[None], score, lobe_deg, cone_deg)
    return _refine_stage(table, y, mask, u[0], peak[0], second[0], score, levels)


_single = jax.jit(_single_core, static_argnames=("score", "levels", "lobe_deg", "cone_deg"))


# --- one snapshot, the flight loop's call: the same search written for few, fused XLA kernels ------------------
# XLA:CPU runs one kernel ("thunk") per fusion at ~0.3-0.5 us fixed cost each; a tiny dot or a reduction over 3-10
# elements is a kernel of its own, and a float max over the grid is a slow NaN-aware tree (2292 points: 3 kernels,
# ~3 us). For one snapshot the batched formulation is a chain of ~100 such kernels (measured ~48 us per call with
# device arrays, of which the arithmetic is ~5 us). Here every sum over the 10 antennas, the 3 coordinates and the
# 9 patch candidates is unrolled into elementwise adds / selects (they fuse; ~60 kernels, ~32 us), and the grid
# argmax is an integer max over order-preserving keys of the scores (exact: the key order is the float order for
# non-NaN scores, and the key maps back to the very score). Same formulas as the batched path, summed in another
# order (float rounding): tests/test_doa_estimator_fastpaths.py holds it to the general path (float64, 1e-9) and to
# the NumPy implementation on real flight rows. (Separate x, y, z arrays for the directions measured slower: XLA
# then splits every coordinate into its own kernels.)


def _usum(x: jax.Array) -> jax.Array:
    """Sum over the (small, static) leading axis as an unrolled chain of adds: (K, ...) -> (...)."""
    acc = x[0]
    for i in range(1, x.shape[0]):
        acc = acc + x[i]
    return acc


def _uargmax(s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """:func:`first_argmax` of a short (K,) vector as an unrolled select chain (first index of the maximum)."""
    k, best = jnp.zeros((), jnp.int32), s[0]
    for j in range(1, s.shape[0]):
        better = s[j] > best
        k = jnp.where(better, j, k)
        best = jnp.where(better, s[j], best)
    return k, best


def _int_of(dtype):
    return jnp.int64 if jnp.dtype(dtype).itemsize == 8 else jnp.int32


def order_key(s: jax.Array) -> jax.Array:
    """Float scores -> signed integers of the same width in the same order (for non-NaN values; -0 < +0)."""
    it = _int_of(s.dtype)
    b = jax.lax.bitcast_convert_type(s, it)
    return jnp.where(b < 0, b ^ jnp.array(jnp.iinfo(it).max, it), b)


def from_key(k: jax.Array, dtype) -> jax.Array:
    """Inverse of :func:`order_key`."""
    it = _int_of(dtype)
    return jax.lax.bitcast_convert_type(jnp.where(k < 0, k ^ jnp.array(jnp.iinfo(it).max, it), k), dtype)


def key_argmax(s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """:func:`first_argmax` of (G,) scores through integer keys (two fast integer reductions): (index, max)."""
    key = order_key(s)
    top = jnp.max(key)
    g = s.shape[-1]
    idx = jnp.min(jnp.where(key >= top, jnp.arange(g, dtype=jnp.int32), g))
    return jnp.minimum(idx, g - 1), from_key(top, s.dtype)


def _centered1(y: jax.Array, mask: jax.Array):
    """:func:`_centered` for one snapshot (N,), unrolled: (yn (N,), m (N,), n ())."""
    m = mask.astype(y.dtype)
    n = _usum(m)
    y0 = jnp.where(mask, y, 0.0)
    yc = m * (y0 - _usum(y0) / jnp.maximum(n, 1.0))
    yn = yc / jnp.maximum(jnp.sqrt(_usum(yc * yc)), 1e-6)
    return yn, m, n


def _norm3(v: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis of size 3, elementwise: (..., 3) -> (...)."""
    return jnp.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def _centroid1(table: GridTable, y: jax.Array, mask: jax.Array) -> jax.Array:
    """:func:`power_centroid` for one snapshot, unrolled over the antennas: (3,)."""
    top = jnp.max(jnp.where(mask, y, -1e3))
    w = jnp.where(mask, jnp.exp((jnp.where(mask, y, top) - top) * (np.log(10.0) / 10.0)), 0.0)
    uf = _usum(w[:, None] * table.frames[:, 2])
    uf = uf.at[2].set(jnp.maximum(uf[2], 0.0))
    return uf / jnp.maximum(_norm3(uf), 1e-9)


def _patch1(u0: jax.Array, step: jax.Array) -> jax.Array:
    """:func:`_patch` (half = 1: 9 directions (9, 3), same order) with elementwise norms."""
    ref = jnp.where(jnp.abs(u0[2]) > 0.9, jnp.array([1.0, 0.0, 0.0], u0.dtype), jnp.array([0.0, 0.0, 1.0], u0.dtype))
    t1 = jnp.cross(ref, u0)
    t1 = t1 / _norm3(t1)
    t2 = jnp.cross(u0, t1)
    k = jnp.arange(-1, 2, dtype=u0.dtype) * step
    a, b = jnp.meshgrid(k, k)
    p = u0 + jnp.tan(a.ravel())[:, None] * t1 + jnp.tan(b.ravel())[:, None] * t2
    p = p.at[:, 2].set(jnp.maximum(p[:, 2], 0.0))
    return p / _norm3(p)[:, None]


def _cols1(table: GridTable, cand: jax.Array) -> jax.Array:
    """:func:`_gains_cols` (axisymmetric z-lookup) with the 3-term projection unrolled: (K, 3) -> (N, K)."""
    d = table.frames[:, 2]
    t = (d[:, 0:1] * cand[:, 0] + d[:, 1:2] * cand[:, 1] + d[:, 2:3] * cand[:, 2] + 1.0) / table.dz
    i = jnp.clip(jnp.floor(t), 0, KZ - 1)
    f = t - i
    c = table.zcoef[i.astype(jnp.int32)]
    return c[..., 0] + f * (c[..., 1] + f * (c[..., 2] + f * c[..., 3]))


def _single_fast(table: GridTable, y: jax.Array, mask: jax.Array, levels: int, lobe_deg: float,
                 cone_deg: float | None, margin: bool = True) -> Estimate:
    """The correlation search for one snapshot y, mask (N,) on an axisymmetric table (:func:`_fast_ok`), in few
    fused kernels; margin=False skips the second-lobe search (margin NaN) for callers that drop it."""
    y = y.astype(table.gains.dtype)
    g = table.dirs.shape[0]
    yn, m, n = _centered1(y, mask)
    gt, gt2 = table.gains_t[:, :g], table.gains_t[:, g:]  # (N, G) rows: S^T, (S^2)^T
    num = _usum(yn[:, None] * gt)
    s1 = _usum(m[:, None] * gt)
    grid_score = _rho(num, _usum(m[:, None] * gt2) - s1 * s1 / jnp.maximum(n, 1.0), n)  # (G,)
    dx, dy, dz = table.dirs[:, 0], table.dirs[:, 1], table.dirs[:, 2]
    if cone_deg is not None:
        cen = _centroid1(table, y, mask)
        inside = dx * cen[0] + dy * cen[1] + dz * cen[2] >= np.cos(np.radians(cone_deg))
        grid_score = jnp.where(inside, grid_score, -jnp.inf)
    k, peak = key_argmax(grid_score)
    u = table.dirs[k]
    if margin:
        far = dx * u[0] + dy * u[1] + dz * u[2] < np.cos(np.radians(lobe_deg))
        second = from_key(jnp.max(jnp.where(far, order_key(grid_score), jnp.iinfo(_int_of(y.dtype)).min)), y.dtype)
    step = table.spacing_rad * 0.5
    for level in range(levels):
        cand = _patch1(u, step)
        gc = _cols1(table, cand)  # (N, 9)
        c1 = _usum(m[:, None] * gc)
        sc = _rho(_usum(yn[:, None] * gc), _usum(m[:, None] * (gc * gc)) - c1 * c1 / jnp.maximum(n, 1.0), n)
        if level == levels - 1:
            u, peak = _quadratic_peak(u, cand, sc, step, peak, norm=_norm3, argmax=_uargmax)
        else:
            j, best = _uargmax(sc)
            u = jnp.where(best > peak, cand[j], u)
            peak = jnp.maximum(best, peak)
        step = step * 0.5
    u = jnp.where(n < 3, _centroid1(table, y, mask), u)
    nan = jnp.array(jnp.nan, u.dtype)
    u = jnp.where(n >= 1, u, nan)
    ok = n >= 3
    az = jnp.mod(jnp.arctan2(-u[1], u[0]), 2 * jnp.pi)
    el = jnp.arcsin(jnp.clip(u[2], -1.0, 1.0))
    mg = jnp.where(ok, peak - second, nan) if margin else nan
    return Estimate(u, az, el, jnp.where(ok, peak, nan), mg, n)


def _fast_ok(table: GridTable, score) -> bool:
    """The fused one-snapshot path applies: the paper's correlation on an axisymmetric table."""
    return _is_correlation(score) and table.zcoef.ndim == 2


CHUNK = 64  # snapshots per vmapped grid block: keeps the (chunk, G) scores in cache (5x faster than one vmap)


def _batch_core(table, y, mask, score, levels, lobe_deg, cone_deg=None):
    y = y.astype(table.gains.dtype)
    b, n = y.shape
    c = min(CHUNK, b)
    pad = (-b) % c
    yp = jnp.concatenate([y, jnp.zeros((pad, n), y.dtype)]).reshape(-1, c, n)
    mp = jnp.concatenate([mask, jnp.zeros((pad, n), mask.dtype)]).reshape(-1, c, n)
    def block(am):
        a, m = am
        u, peak, second = _grid_stage(table, a, m, score, lobe_deg, cone_deg)
        return jax.vmap(lambda *x: _refine_stage(table, *x, score, levels))(a, m, u, peak, second)

    out = jax.lax.map(block, (yp, mp))
    return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:])[:b], out)


_batch = jax.jit(_batch_core, static_argnames=("score", "levels", "lobe_deg", "cone_deg"))


def packed(table: GridTable, rss_dbm: jax.Array, floor_dbm: jax.Array, offsets_db: jax.Array | None = None,
           score: Score = correlation_score, levels: int = 3, lobe_deg: float = 30.0,
           cone_deg: float | None = None, margin: bool = True) -> jax.Array:
    """Raw readings in, one array out (the flight loop's call; jit it with the table closed over).

    rss_dbm (..., N) dBm (NaN / <= -127 missing, <= floor_dbm censored); offsets_db (N,) subtracted from
    the readings. Returns (..., 5): az_rad, el_rad, peak, margin, n_valid. margin=False: a caller that drops
    the margin column lets one snapshot (N,) skip the second-lobe search (that column is then NaN).
    """
    y = rss_dbm.astype(table.gains.dtype)
    mask = valid_mask(y) & (y > floor_dbm + 1e-6)
    if offsets_db is not None:
        y = y - offsets_db.astype(y.dtype)
    if y.ndim == 1:
        e = _single_core(table, y, mask, score, levels, lobe_deg, cone_deg, margin)
    else:
        lead, n = y.shape[:-1], y.shape[-1]
        e = _batch_core(table, y.reshape(-1, n), mask.reshape(-1, n), score, levels, lobe_deg, cone_deg)
        e = jax.tree_util.tree_map(lambda a: a.reshape(lead + a.shape[1:]), e)
    return jnp.stack([e.az_rad, e.el_rad, e.peak, e.margin, e.n_valid.astype(e.peak.dtype)], axis=-1)


def estimate(table: GridTable, y: jax.Array, mask: jax.Array, score: Score = correlation_score, levels: int = 3,
             lobe_deg: float = 30.0, cone_deg: float | None = None) -> Estimate:
    """Direction estimates for snapshots y (..., N) dBm with masks (..., N) (see :func:`valid_mask`).

    score: grid score function (static; default the paper's correlation); levels: refinement levels
    (each halves the step, starting at half the grid spacing; the last one ends with a quadratic
    interpolation step, so 3 levels on a 3-deg grid resolve ~0.1 deg); lobe_deg: exclusion radius for the
    margin; cone_deg: search only within this angle of the valid antennas' power centroid (None: all).
    Returns an :class:`Estimate` with leading shape (...). One snapshot (N,) takes the unbatched jitted
    path (lowest latency); any other leading shape is flattened to (B, N) for one vmapped jitted call,
    so it compiles once per (B, N) and settings.
    """
    y = jnp.asarray(y)
    mask = jnp.asarray(mask)
    if y.ndim == 1:
        return _single(table, y, mask, score, levels, lobe_deg, cone_deg)
    lead, n = y.shape[:-1], y.shape[-1]
    out = _batch(table, y.reshape(-1, n), mask.reshape(-1, n), score, levels, lobe_deg, cone_deg)
    return jax.tree_util.tree_map(lambda a: a.reshape(lead + a.shape[1:]), out)
