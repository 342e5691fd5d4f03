"""The RSS-only direction estimator: masked, de-meaned template correlation over the lower hemisphere.

For one snapshot y (N,) dBm with valid-antenna mask m (N,), and template gains s_i(u) (dB) of every
antenna for a candidate direction u, the paper's score is the de-meaned normalised correlation

    rho(u) = sum_i m_i (y_i - ybar)(s_i(u) - sbar(u)) / (||y - ybar||_m ||s(u) - sbar(u)||_m),

means and norms over the valid antennas only (missing/censored ones are left out, never replaced).
Since y - ybar sums to zero over the mask, the numerator needs no de-meaned s, and
||s - sbar||^2_m = (s^2 . m) - (s . m)^2 / n: three mat-vecs against a precomputed (G, N) table.

Search: argmax over a grid table (:mod:`wi2sar.doa.grid`), then coarse-to-fine refinement on the
continuous template lookup (5 x 5 tangent-plane patches, step halving each level), so the answer is
sub-grid. Scores are pluggable: any ``score(gains (G, N), y (N,), mask (N,)) -> (G,)``, higher is better
(e.g. the likelihood of :mod:`wi2sar.doa.likelihood`), used for the grid and the refinement alike.
Batched over any leading shape (targets, snapshots, ...) in one jitted call.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.template.lookup import TemplateArrays, antenna_frames, gains_db

MISSING_DBM = -127.0  # the logs' "no reading" (-127, -128); anything <= this is missing
Score = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


class GridTable(NamedTuple):
    """Everything the search needs, as a pytree (pass it to jitted functions, no recompile per table).

    dirs: (G, 3) candidate directions, body frame, z >= 0; gains: (G, N) s_i(u_g) dB; gains_sq: gains^2;
    frames: (N, 3, 3) antenna frames (rows e1, e2, d) rotated into the body frame; tpl: the lookup;
    spacing_rad: () mean grid spacing (the first refinement step is half of it).
    """

    dirs: jax.Array
    gains: jax.Array
    gains_sq: jax.Array
    frames: jax.Array
    tpl: TemplateArrays
    spacing_rad: jax.Array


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
    return GridTable(dirs, gains, gains * gains, fr, tpl, jnp.asarray(np.radians(spacing_deg), dtype))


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


def correlation_score(gains: jax.Array, y: jax.Array, mask: jax.Array, gains_sq: jax.Array | None = None) -> jax.Array:
    """The paper's masked de-meaned correlation rho for each row of ``gains`` (G, N) -> (G,), in [-1, 1]."""
    yn, m, n = _centered(y, mask)
    num = gains @ yn
    s1 = gains @ m
    s2 = (gains * gains if gains_sq is None else gains_sq) @ m
    var = s2 - s1 * s1 / jnp.maximum(n, 1.0)
    return num * jax.lax.rsqrt(jnp.maximum(var, 1e-6))


def _patch(u0: jax.Array, step: jax.Array, half: int = 2) -> jax.Array:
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


def _is_correlation(score) -> bool:
    return score is correlation_score


def _estimate_one(table: GridTable, y: jax.Array, mask: jax.Array, score: Score, levels: int,
                  lobe_deg: float) -> Estimate:
    y = y.astype(table.gains.dtype)
    grid_score = (correlation_score(table.gains, y, mask, table.gains_sq) if _is_correlation(score)
                  else score(table.gains, y, mask))
    g = jnp.argmax(grid_score)
    u = table.dirs[g]
    peak = grid_score[g]
    far = table.dirs @ u < np.cos(np.radians(lobe_deg))
    second = jnp.max(jnp.where(far, grid_score, -jnp.inf))
    step = table.spacing_rad * 0.5
    for _ in range(levels):
        cand = _patch(u, step)
        gc = gains_db(table.tpl, table.frames[:, 2], cand, table.frames)
        sc = score(gc, y, mask)
        k = jnp.argmax(sc)
        better = sc[k] > peak
        u = jnp.where(better, cand[k], u)
        peak = jnp.maximum(sc[k], peak)
        step = step * 0.5
    n = jnp.sum(mask)
    # fewer than 3 antennas: the correlation is undefined/degenerate; fall back to the power-weighted
    # mean of the valid antennas' look directions (1-2 antennas heard: the source is near them)
    w = jnp.where(mask, jnp.exp((jnp.where(mask, y, -1e3) - jnp.max(jnp.where(mask, y, -1e3))) * 0.2303), 0.0)
    uf = w @ table.frames[:, 2]
    uf = uf.at[2].set(jnp.maximum(uf[2], 0.0))
    uf = uf / jnp.maximum(jnp.linalg.norm(uf), 1e-9)
    few = n < 3
    u = jnp.where(few, uf, u)
    nan = jnp.array(jnp.nan, u.dtype)
    u = jnp.where(n >= 1, u, nan)
    ok = n >= 3
    az = jnp.mod(jnp.arctan2(-u[1], u[0]), 2 * jnp.pi)
    el = jnp.arcsin(jnp.clip(u[2], -1.0, 1.0))
    return Estimate(u, az, el, jnp.where(ok, peak, nan), jnp.where(ok, peak - second, nan), n)


@partial(jax.jit, static_argnames=("score", "levels", "lobe_deg"))
def estimate(table: GridTable, y: jax.Array, mask: jax.Array, score: Score = correlation_score, levels: int = 4,
             lobe_deg: float = 30.0) -> Estimate:
    """Direction estimates for snapshots y (..., N) dBm with masks (..., N) (see :func:`valid_mask`).

    score: grid score function (static; default the paper's correlation); levels: refinement levels
    (each halves the step, starting at half the grid spacing); lobe_deg: exclusion radius for the margin.
    Returns an :class:`Estimate` with leading shape (...). Compiled once per input shape and settings.
    """
    lead = y.shape[:-1]
    n = y.shape[-1]
    fn = partial(_estimate_one, table, score=score, levels=levels, lobe_deg=lobe_deg)
    if not lead:
        return fn(y, mask)
    out = jax.vmap(fn)(y.reshape(-1, n), mask.reshape(-1, n))
    return jax.tree_util.tree_map(lambda a: a.reshape(lead + a.shape[1:]), out)
