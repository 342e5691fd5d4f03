"""Differentiable expected error of the flight estimator at the fitted noise level (the Monte Carlo's driver).

The Fisher bound (:mod:`wi2sar.array.bound`) is a local, high-SNR quantity: at the flights' 4-9 dB residual
spread the median error of the real estimator (:mod:`wi2sar.doa`: masked de-meaned correlation over a grid,
searched within a cone around the heard antennas' power centroid) is set by how fast the correlation
surface falls off around the truth *under that noise*, by censoring at the floor and by the cone. This
module simulates exactly that estimator, softly, so that optax can descend on it:

    y_ms = g(u_m) - peak + margin_ms + sigma * eps_ms          (dB above the floor; eps ~ N(0, 1), reparameterised)
    h_ms = sigmoid(y_ms / softness)                              (soft "heard above the floor" mask)
    rho_msk = masked de-meaned correlation of y_ms with g(v_k)   (the estimator's score, weights h)
    p_msk = softmax_k(rho_msk / temperature + log cone_msk)      (soft argmax; cone_msk soft 45-deg cone)
    E_m = mean_s sum_k p_msk f(angle(u_m, v_k)),  f(a) = cap tanh(a / cap)

f caps far (ambiguous) candidates so the term tracks the median rather than the tail (the ambiguity term
handles the tail). The angles are constants of the grids, so the gradient flows only through the soft
argmax. Hand-written because no library offers a soft, censored, offset-free correlation search.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.array.beam import GainFn
from wi2sar.array.bound import hemisphere_grid

GAIN_VAR_FLOOR_DB2 = 0.01  # as wi2sar.doa.estimator: a flat candidate pattern carries no direction


class Draws(NamedTuple):
    """One batch of simulated snapshots: truths u (M, 3), standard-normal noise eps (M, S, N), margins (M, S) dB."""

    u: jnp.ndarray
    eps: jnp.ndarray
    margin_db: jnp.ndarray


def uniform_hemisphere(key, m: int, el_min_deg: float = 0.0) -> jnp.ndarray:
    """(m, 3) directions uniform in solid angle with depression in [el_min, 90] deg."""
    kz, kp = jax.random.split(key)
    z = jax.random.uniform(kz, (m,), minval=np.sin(np.radians(el_min_deg)), maxval=1.0)
    phi = jax.random.uniform(kp, (m,), maxval=2 * np.pi)
    r = jnp.sqrt(1.0 - z * z)
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], axis=-1)


def draw(key, m: int, s: int, n: int, margins_db: np.ndarray, pool: np.ndarray | None = None,
         pool_fraction: float = 1.0) -> Draws:
    """Truths, noise, and margins resampled from ``margins_db`` (the flights').

    Truths are uniform on the hemisphere, or, with ``pool`` (P, 3) (e.g. the flights' body-frame directions,
    :func:`wi2sar.array.montecarlo.flight_body_truths`), round(pool_fraction m) of them are resampled from the
    pool and the rest uniform (a fixed split, so shapes stay static)."""
    m_pool = 0 if pool is None else int(round(float(pool_fraction) * m))
    # without a pool the key splits as it did before pools existed, so uniform-only draws are unchanged
    ku, ke, km, *kp = jax.random.split(key, 4 if m_pool else 3)
    marg = jnp.asarray(np.asarray(margins_db, float))
    u = uniform_hemisphere(ku, m - m_pool)
    if m_pool:
        pl = jnp.asarray(np.asarray(pool, float))
        u = jnp.concatenate([pl[jax.random.randint(kp[0], (m_pool,), 0, pl.shape[0])], u], axis=0)
    return Draws(u, jax.random.normal(ke, (m, s, n)), marg[jax.random.randint(km, (m, s), 0, marg.shape[0])])


def soft_correlation(y, h, g_cand):
    """Masked de-meaned correlation of snapshots y (B, N) (weights h (B, N)) with candidates g_cand (K, N) -> (B, K).

    Same algebra as :func:`wi2sar.doa.estimator.correlation_score`, with a soft mask."""
    n = jnp.sum(h, axis=-1, keepdims=True)
    yc = h * (y - jnp.sum(h * y, axis=-1, keepdims=True) / jnp.maximum(n, 1e-6))
    yn = yc / jnp.sqrt(jnp.sum(yc * yc, axis=-1, keepdims=True) + 1e-6)
    num = yn @ g_cand.T
    s1 = h @ g_cand.T
    var = h @ (g_cand * g_cand).T - s1 * s1 / jnp.maximum(n, 1e-6)
    return jnp.clip(num / jnp.sqrt(jnp.maximum(var, GAIN_VAR_FLOOR_DB2 * jnp.maximum(n, 1.0))), -1.0, 1.0)


def soft_centroid(y, h, look_dirs):
    """Power-weighted mean look direction of the heard antennas (as the estimator's cone centre): (B, N) -> (B, 3)."""
    logw = y * (np.log(10.0) / 10.0) + jnp.log(h + 1e-12)
    w = jax.nn.softmax(logw, axis=-1)
    c = w @ look_dirs
    c = c.at[:, 2].set(jax.nn.softplus(c[:, 2] * 20.0) / 20.0)  # z clipped >= 0, smoothly
    return c / jnp.linalg.norm(c, axis=-1, keepdims=True)


def expected_error(gain_fn: GainFn, look_dirs, draws: Draws, cands, sigma_db: float, *, temperature: float = 0.01,
                   cone_deg: float | None = 45.0, cap_deg: float = 45.0, softness_db: float = 1.0,
                   cone_softness: float = 0.02, peak_ref_db=None):
    """E[f(angular error)] (deg) of the soft flight estimator per truth: -> (M,).

    gain_fn: ``(look_dirs (N, 3), u (..., 3)) -> (..., N)`` dB (body frame); cands (K, 3) the search grid.
    peak_ref_db: the on-axis gain that the margins refer to (None: this beam's own peak). With lens parameters
    being optimised, pass the starting lens's peak, so that a lens that trades peak gain for beamwidth also
    loses link margin (fewer antennas heard), as it would in flight."""
    m, s, n = draws.eps.shape
    peak = jnp.max(jnp.diagonal(gain_fn(look_dirs, look_dirs))) if peak_ref_db is None else peak_ref_db
    g_t = gain_fn(look_dirs, draws.u) - peak  # (M, N)
    g_c = gain_fn(look_dirs, cands)  # (K, N)
    y = (g_t[:, None, :] + draws.margin_db[..., None] + sigma_db * draws.eps).reshape(m * s, n)
    h = jax.nn.sigmoid(y / softness_db)
    logits = soft_correlation(y, h, g_c) / temperature
    if cone_deg is not None:
        cen = soft_centroid(y, h, look_dirs)
        logits = logits + jax.nn.log_sigmoid((cen @ cands.T - np.cos(np.radians(cone_deg))) / cone_softness)
    p = jax.nn.softmax(logits, axis=-1).reshape(m, s, -1)
    ang = jnp.degrees(jnp.arccos(jnp.clip(draws.u @ cands.T, -1.0, 1.0)))  # (M, K), constant in the layout
    cost = cap_deg * jnp.tanh(ang / cap_deg) if cap_deg else ang
    return jnp.mean(jnp.einsum("msk,mk->ms", p, cost), axis=-1)


def candidate_grid(n: int = 1500) -> np.ndarray:
    """(n, 3) hemisphere search grid of the surrogate (Fibonacci; 1500 points ~ 3.2 deg spacing)."""
    return hemisphere_grid(n)


__all__ = ["Draws", "draw", "uniform_hemisphere", "soft_correlation", "soft_centroid", "expected_error",
           "candidate_grid"]
