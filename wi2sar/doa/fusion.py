"""Causal temporal fusion of snapshots of one target: a grid (histogram) Bayes filter over world directions.

The state is a log-posterior over K fixed world (NED) directions. Each step diffuses it with a von Mises-Fisher
kernel whose variance grows with the elapsed time and with the vehicle's motion (the direction to a fixed phone
turns by about speed * dt / range), then adds the new snapshot's log-likelihood, evaluated in the world frame
with the full vehicle attitude (the caller rotates the world grid into the body frame with the quaternion).
Only past and present snapshots enter; a time gap (or a new collection/target, handled by the caller) resets.

API in the optax style: ``grid = make_grid(n)``, ``state = init(grid)``,
``state, est = update(state, loglik, t_s, speed_ms, grid, params)`` with ``est`` the (3,) NED unit vector and
``loglik`` (K,) over ``grid.dirs`` (use :func:`body_dirs` to evaluate a body-frame model with the attitude), or
``update_estimate(state, az_deg, el_deg, quat, t_s, speed_ms, grid)`` from any estimator's body-frame answer.
Hand-written because no library offers a jit-friendly histogram filter on the sphere.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class FusionGrid(NamedTuple):
    """dirs: (K, 3) NED unit vectors; cos: (K, K) their pairwise dot products; el_deg: (K,) depressions."""

    dirs: jax.Array
    cos: jax.Array
    el_deg: jax.Array


class FusionParams(NamedTuple):
    """Process noise: ``q_rad2_s`` (rad^2/s) random turn rate, ``range_m`` assumed range for the motion term,
    ``min_var_rad2`` per-step floor; ``beta`` tempers each snapshot's log-likelihood (successive packets share
    multipath, so they are not independent); ``max_gap_s`` resets the filter; ``look_kappa``: concentration of
    the per-packet look prior (vMF around the power-weighted look direction) that the flight replay adds to each
    snapshot's likelihood (unused by :func:`update` itself). These defaults are the generic filter's (used by the
    mission loop); the replay's tuned values are ``wi2sar.doa.replay.DEFAULT_PARAMS``."""

    q_rad2_s: float = 0.002
    range_m: float = 60.0
    min_var_rad2: float = 0.002
    beta: float = 1.0
    max_gap_s: float = 60.0
    look_kappa: float = 0.0


class FusionState(NamedTuple):
    """logp: (K,) normalized log-posterior; t_s: time of the last update (scalar); n: updates since reset."""

    logp: jax.Array
    t_s: jax.Array
    n: jax.Array


def make_grid(n: int = 1200, min_el_deg: float = -10.0, dtype=None) -> FusionGrid:
    """About-uniform world directions with depression >= min_el_deg (Fibonacci lattice), K ~ n."""
    from wi2sar.doa.likelihood import fibonacci_hemisphere

    d = fibonacci_hemisphere(n, min_el_deg)
    dt = dtype or jnp.asarray(0.0).dtype
    d = jnp.asarray(d, dt)
    return FusionGrid(d, d @ d.T, jnp.degrees(jnp.arcsin(jnp.clip(d[:, 2], -1, 1))))


def init(grid: FusionGrid, log_prior=None) -> FusionState:
    """Fresh state: the prior (K,) log density (default flat), normalized; no update yet."""
    lp = jnp.zeros(grid.dirs.shape[0], grid.dirs.dtype) if log_prior is None else jnp.asarray(log_prior)
    lp = lp - jax.scipy.special.logsumexp(lp)
    return FusionState(lp, jnp.asarray(-jnp.inf, lp.dtype), jnp.asarray(0, jnp.int32))


def estimate_loglik(direction, kappa, grid: FusionGrid):
    """A point estimate as a likelihood: vMF log density (K,) around a (3,) NED unit vector, concentration kappa."""
    return kappa * (grid.dirs @ direction)


def robust_loglik(direction, kappa, grid: FusionGrid, outlier: float = 0.2):
    """A point estimate that may be an outlier: log of a vMF (concentration kappa, peak 1) mixed with a flat
    floor ``outlier`` (K,). Unlike :func:`estimate_loglik`, an estimate far from the others only adds a constant
    instead of dragging the product toward their vector mean (scattered bearings would otherwise average to
    straight down)."""
    return jnp.log((1.0 - outlier) * jnp.exp(kappa * (grid.dirs @ direction - 1.0)) + outlier)


def mean_direction(logp, dirs):
    p = jax.nn.softmax(logp)
    m = p @ dirs
    return m / jnp.linalg.norm(m)


def _mode(logp, grid: FusionGrid, radius_rad=0.5):
    p = jax.nn.softmax(logp)
    k = jnp.argmax(logp)
    cap = grid.cos[k] >= jnp.cos(radius_rad)
    w = jnp.where(cap, p, 0.0)
    m = w @ grid.dirs
    return m / jnp.linalg.norm(m), jnp.sum(w)


@jax.jit
def mode_direction(logp, grid: FusionGrid, radius_rad=0.5):
    """(direction (3,), mass): posterior mean of the cap of ``radius_rad`` around the most probable grid
    direction, and the posterior mass in that cap (1 = concentrated). On a multi-modal posterior the plain mean
    lies between the modes (toward straight down on the lower hemisphere); the cap mean stays on one."""
    return _mode(logp, grid, radius_rad)


def _step(state: FusionState, loglik, t_s, speed_ms, grid: FusionGrid, params: FusionParams, log_prior=None):
    """The body of :func:`update` (traced inside its callers' jit): (new state, (K,) normalized log-posterior)."""
    dt = t_s - state.t_s
    # time running backwards by more than clock jitter (1 s; float32 rounds large timestamps) also resets
    fresh = (state.n == 0) | ~(dt >= -1.0) | (dt > params.max_gap_s)
    prior = jnp.zeros_like(state.logp) if log_prior is None else log_prior
    prior = prior - jax.scipy.special.logsumexp(prior)
    dt = jnp.where(fresh, 0.0, jnp.maximum(dt, 0.0))
    var = params.min_var_rad2 + params.q_rad2_s * dt + (speed_ms * dt / params.range_m) ** 2
    kern = jnp.exp((grid.cos - 1.0) / var)
    kern = kern / jnp.sum(kern, axis=1, keepdims=True)
    m = jnp.max(state.logp)
    pred = jnp.log(jnp.maximum(kern.T @ jnp.exp(state.logp - m), jnp.finfo(kern.dtype).tiny)) + m
    pred = jnp.where(fresh, prior, pred)
    post = pred + params.beta * loglik
    post = post - jax.scipy.special.logsumexp(post)
    new = FusionState(post, jnp.asarray(t_s, state.t_s.dtype), jnp.where(fresh, 1, state.n + 1).astype(jnp.int32))
    return new, post


@jax.jit
def update(state: FusionState, loglik, t_s, speed_ms, grid: FusionGrid, params: FusionParams,
           log_prior=None):
    """One causal step. loglik: (K,) log-likelihood of the new snapshot over ``grid.dirs``; t_s: its time (s);
    speed_ms: vehicle ground speed. Returns (new state, (3,) posterior-mean NED direction)."""
    new, post = _step(state, loglik, t_s, speed_ms, grid, params, log_prior)
    return new, mean_direction(post, grid.dirs)


@partial(jax.jit, static_argnames=("outlier",))
def robust_step(state: FusionState, dirs, kappa, count, t_s, speed_ms, grid: FusionGrid, params: FusionParams,
                radius_rad, outlier: float = 0.2) -> jax.Array:
    """One tick of the mission's fusion in one call: :func:`robust_loglik` of the first ``count`` rows of dirs
    (M, 3) NED unit vectors with concentrations kappa (M,) (rows past ``count`` are padding), summed in row
    order, then :func:`update` and :func:`mode_direction` (cap ``radius_rad``). The same formulas as calling
    those one by one, packed into one (K + 6,) array so the caller converts to numpy once: [logp (K), t_s, n,
    direction (3), mass]; :func:`unpack_step` splits it."""

    def add(i, acc):
        return acc + robust_loglik(dirs[i], kappa[i], grid, outlier)

    ll = jax.lax.fori_loop(0, count, add, jnp.zeros_like(state.logp))
    new, post = _step(state, ll, t_s, speed_ms, grid, params)
    d, mass = _mode(post, grid, radius_rad)
    tail = jnp.stack([new.t_s, new.n.astype(post.dtype)])
    return jnp.concatenate([post, tail, d, mass[None]])


def unpack_step(out: np.ndarray) -> tuple[FusionState, np.ndarray, float]:
    """(state with numpy leaves, direction (3,), mass) from :func:`robust_step`'s (K + 6,) output."""
    k = out.shape[0] - 6
    state = FusionState(out[:k], out[k].copy(), np.asarray(int(out[k + 1]), np.int32))
    return state, out[k + 2:k + 5], float(out[k + 5])


def update_estimate(state: FusionState, az_deg, el_deg, quat, t_s, speed_ms, grid: FusionGrid,
                    params: FusionParams | None = None, kappa: float = 6.0, log_prior=None):
    """Online step from any estimator's body-frame answer (az CCW from nose, el depression, degrees): rotated into
    the world with the attitude quaternion (w, x, y, z, body->NED), then a vMF likelihood of concentration kappa.
    Returns (new state, (3,) NED direction)."""
    from wi2sar.frames import dir_from_azel, rotation_from_quaternion

    dt = grid.dirs.dtype
    u = dir_from_azel(jnp.radians(jnp.asarray(az_deg, dt)), jnp.radians(jnp.asarray(el_deg, dt)))
    v = rotation_from_quaternion(jnp.asarray(quat, dt)) @ u
    return update(state, estimate_loglik(v, kappa, grid), t_s, speed_ms, grid, params or FusionParams(), log_prior)


def body_dirs(grid: FusionGrid, quat) -> jax.Array:
    """World grid seen from the body: (..., K, 3) = R^T dirs with R (..., 3, 3) from quat (..., 4) w, x, y, z."""
    from wi2sar.frames import rotation_from_quaternion

    rot = rotation_from_quaternion(jnp.asarray(quat, grid.dirs.dtype))
    return jnp.einsum("...ji,kj->...ki", rot, grid.dirs)


def run_tracks(logliks: np.ndarray, t_s: np.ndarray, speed_ms: np.ndarray, track: np.ndarray, grid: FusionGrid,
               params: FusionParams, log_prior=None) -> np.ndarray:
    """Replay helper: rows in time order, each (K,) log-likelihood with its track id (R,); returns (R, 3).

    Each track keeps its own state; a track id seen for the first time starts fresh (init), so no row ever sees
    a later row.
    """
    states: dict = {}
    out = np.zeros((len(track), 3))
    lp = None if log_prior is None else jnp.asarray(log_prior)
    for r in range(len(track)):
        s = states.get(track[r])
        if s is None:
            s = init(grid)
        s, est = update(s, logliks[r], t_s[r], speed_ms[r], grid, params, lp)
        states[track[r]] = s
        out[r] = np.asarray(est)
    return out
