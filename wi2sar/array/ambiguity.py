"""Ambiguity (sidelobe) term: how alike the array's signatures are for directions far apart.

The Fisher bound is local; an RSS array can still confuse two distant directions whose de-meaned
signatures s(u) = g(u) - mean_i g_i(u) (the unknown common offset removed) are nearly proportional. For a
true direction u the ambiguity is the largest normalised correlation

    A(u) = max_{v : angle(u, v) > exclude}  <s(u), s(v)> / (|s(u)| |s(v)|)

over candidate directions v outside a neighbourhood of u. A(u) -> 1 means a far direction looks the
same up to scale. A log-sum-exp soft maximum with temperature ``tau`` makes it differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from wi2sar.array.beam import GainFn

EXCLUDE_DEG = 30.0


def signatures(gain_fn: GainFn, look_dirs, u):
    """Unit-norm de-meaned signatures: u (M, 3) -> (M, N)."""
    g = gain_fn(look_dirs, u)
    s = g - jnp.mean(g, axis=-1, keepdims=True)
    return s / jnp.sqrt(jnp.sum(s * s, axis=-1, keepdims=True) + 1e-12)


def far_mask(u, v, exclude_deg: float = EXCLUDE_DEG) -> np.ndarray:
    """(M, K) bool: candidate v_k lies more than ``exclude_deg`` from u_m. Plain numpy (fixed grids)."""
    return np.asarray(u) @ np.asarray(v).T < np.cos(np.radians(exclude_deg))


def ambiguity(gain_fn: GainFn, look_dirs, u, v, mask, tau: float | None = None):
    """A(u) (M,) for truths u (M, 3), candidates v (K, 3), ``mask`` from :func:`far_mask`.

    ``tau`` None: the hard maximum; else the soft maximum tau * logmeanexp(rho / tau) over the far set
    (a lower bound of the max that approaches it as tau -> 0).
    """
    rho = signatures(gain_fn, look_dirs, u) @ signatures(gain_fn, look_dirs, v).T
    if tau is None:
        return jnp.max(jnp.where(mask, rho, -jnp.inf), axis=-1)
    z = jnp.where(mask, rho / tau, -jnp.inf)
    zmax = jnp.max(z, axis=-1, keepdims=True)
    lse = zmax[..., 0] + jnp.log(jnp.sum(jnp.exp(z - zmax), axis=-1))
    return tau * (lse - jnp.log(jnp.sum(mask, axis=-1)))


def posterior_error(gain_fn: GainFn, look_dirs, u, v, sigma_db: float, heard=None):
    """Global (non-local) error surrogate: posterior RMS angle (rad) of a noise-free snapshot, (M,).

    For truth u_m and candidates v_k (a grid covering the search region), the offset-eliminated distance
    D_mk = min_c |g(u_m) - g(v_k) - c|^2 gives the likelihood exp(-D / (2 sigma^2)) of v_k; the posterior RMS
    of angle(u_m, v_k) under it is small only when every far candidate is well separated (no ambiguity) and
    near ones fall off quickly (large Fisher information) -- the smooth counterpart of the ML grid search.
    heard: optional (M, N) weights in [0, 1] of the antennas heard at the truth (censoring at the receiver
    floor: an antenna below it carries no signal, so it neither separates nor confuses candidates).
    """
    gu = gain_fn(look_dirs, u)
    gv = gain_fn(look_dirs, v)
    delta = gu[:, None, :] - gv[None, :, :]  # (M, K, N)
    if heard is None:
        delta = delta - jnp.mean(delta, axis=-1, keepdims=True)
        d2 = jnp.sum(delta * delta, axis=-1)
    else:
        h = heard[:, None, :]
        delta = delta - jnp.sum(h * delta, axis=-1, keepdims=True) / (jnp.sum(h, axis=-1, keepdims=True) + 1e-12)
        d2 = jnp.sum(h * delta * delta, axis=-1)
    logw = -d2 / (2.0 * sigma_db**2)
    w = jnp.exp(logw - jnp.max(logw, axis=-1, keepdims=True))
    cosang = jnp.clip(u @ v.T, -1.0, 1.0)
    ang2 = 2.0 * (1.0 - cosang)  # chord^2 ~ angle^2, smooth at 0
    return jnp.sqrt(jnp.sum(w * ang2, axis=-1) / jnp.sum(w, axis=-1))
