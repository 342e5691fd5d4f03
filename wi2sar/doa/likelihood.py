"""Likelihood variant of the direction estimator: per-antenna noise, censoring at the floor, elevation prior.

Model for one packet (dBm): ``r_i = c + g_i(u) + e_i`` with an unknown common offset c (transmit power, range,
phone antenna), the gain g_i(u) of antenna i toward the incident direction u, and e_i Student-t noise of
scale sigma_i (heavy tails: multipath). c is profiled out by its weighted least-squares value over the observed
antennas; an antenna read at or below the collection's floor adds the Tobit term log Phi((floor - c - g_i)/sigma_i)
(it says "weaker than the floor", not "equal to it"); a missing antenna adds nothing. A prior over elevation
(depression, fitted on training collections) is added. Scores are log-likelihoods over a grid of directions.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.stats import norm


class GainProfile(NamedTuple):
    """Axisymmetric antenna gain against the off-axis angle: theta_deg (T,) ascending, gain_db (T,)."""

    theta_deg: np.ndarray
    gain_db: np.ndarray


def profile_from_template(template) -> GainProfile:
    """The phi-averaged cut of a :class:`wi2sar.template.format.Template` (peak-normalized dB)."""
    g = np.asarray(template.gain_db, float).mean(axis=0)
    return GainProfile(np.asarray(template.theta_deg, float), g - g.max())


def gains_db(profile: GainProfile, look_dirs, u):
    """Gains (..., K, N) dB toward directions u (..., K, 3) of antennas looking along look_dirs (..., N, 3).

    profile.gain_db: (T,) shared by all antennas, or (N, T) one profile per antenna."""
    cos = jnp.einsum("...ki,...ni->...kn", u, look_dirs)
    theta = jnp.degrees(jnp.arccos(jnp.clip(cos, -1.0, 1.0)))
    t = jnp.asarray(profile.theta_deg, theta.dtype)
    g = jnp.asarray(profile.gain_db, theta.dtype)
    if g.ndim == 1:
        return jnp.interp(theta, t, g)
    per = jax.vmap(lambda th, gi: jnp.interp(th, t, gi), in_axes=(-1, 0), out_axes=-1)
    return per(theta, g)


def log_prior_el(el_deg, bins_deg, log_density):
    """Elevation prior (log density, piecewise linear between bin centres ``bins_deg``) at depressions el_deg."""
    return jnp.interp(el_deg, jnp.asarray(bins_deg, el_deg.dtype), jnp.asarray(log_density, el_deg.dtype))


@jax.jit
def loglik(rss_dbm, censored, floor_dbm, sigma_db, gains, nu):
    """Log-likelihood of each packet for each candidate direction, offset profiled out.

    rss_dbm: (..., N) NaN = missing; censored: (..., N) bool; floor_dbm: (...,); sigma_db: (..., N) noise scale;
    gains: (..., K, N) dB toward each candidate; nu: Student-t degrees of freedom (inf = Gaussian). -> (..., K).
    """
    obs = jnp.isfinite(rss_dbm) & ~censored
    r = jnp.where(obs, rss_dbm, 0.0)[..., None, :]
    w = jnp.where(obs, 1.0 / sigma_db**2, 0.0)[..., None, :]
    wsum = jnp.maximum(jnp.sum(w, axis=-1), 1e-12)
    c = jnp.sum(w * (r - gains), axis=-1) / wsum  # (..., K)
    z2 = w * (r - gains - c[..., None]) ** 2
    nu = jnp.asarray(nu, z2.dtype)
    t_term = jnp.where(jnp.isinf(nu), -0.5 * z2, -0.5 * (nu + 1.0) * jnp.log1p(z2 / jnp.where(jnp.isinf(nu), 1.0, nu)))
    ll = jnp.sum(jnp.where(obs[..., None, :], t_term, 0.0), axis=-1)
    zc = (floor_dbm[..., None, None] - c[..., None] - gains) / sigma_db[..., None, :]
    ll = ll + jnp.sum(jnp.where(censored[..., None, :], norm.logcdf(zc), 0.0), axis=-1)
    return ll


def hemisphere_grid(step_deg: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body grid over the hemisphere below the lens: az (K,), el (K,) degrees and unit vectors (K, 3) FRD."""
    from wi2sar.frames import dir_from_azel

    az, el = np.meshgrid(np.arange(0.0, 360.0, step_deg), np.arange(0.0, 90.0 + 1e-9, step_deg))
    az, el = az.ravel(), el.ravel()
    keep = (el < 90.0 - 1e-9) | (az == 0.0)  # one zenith point
    az, el = az[keep], el[keep]
    return az, el, dir_from_azel(np.radians(az), np.radians(el))


def fibonacci_hemisphere(n: int, min_el_deg: float = -10.0) -> np.ndarray:
    """About-uniform NED unit vectors (K, 3) with depression >= min_el_deg (z >= sin min_el); K ~ n."""
    z0 = np.sin(np.radians(min_el_deg))
    i = np.arange(n) + 0.5
    z = z0 + (1.0 - z0) * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    rho = np.sqrt(1.0 - z**2)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def mean_direction(logp, dirs):
    """Posterior-mean direction (..., 3), normalized, of log-weights (..., K) over unit vectors (K, 3)."""
    p = jax.nn.softmax(logp, axis=-1)
    m = p @ dirs
    return m / jnp.linalg.norm(m, axis=-1, keepdims=True)
