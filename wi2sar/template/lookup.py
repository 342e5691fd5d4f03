"""Differentiable template lookup s_i(u) = B(R_u^-1 L_i): the gain antenna i sees from incident direction u.

Each antenna i has a look direction d_i (lens frame, FRD axes) and a local frame (e1, e2, d_i)
(docs/conventions.md): e1 is the component of lens *up* (-z) orthogonal to d_i (+x when d_i is vertical)
and e2 = d_i x e1. The incident direction u has local polar angle theta = angle(u, d_i) and azimuth
phi = atan2(u.e2, u.e1); the gain is the template B(theta, phi).

B is interpolated with a uniform Catmull-Rom cubic (C1: gradients with respect to u, d_i and the gain
values are continuous), reflected through the poles theta = 0 and 180 deg (B(-t, p) = B(t, p + 180))
and periodic in phi. Hand-written rather than scipy/jax.scipy because we need a jittable, vmappable,
differentiable, periodic 2-D cubic with pole reflection, which neither provides.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.template.format import Template


class TemplateArrays(NamedTuple):
    """jnp view of a :class:`Template`, resampled on a uniform grid and padded for cubic lookup.

    gain_db: (P, K + 4) dB on theta_k = (k - 1) * dtheta, k = 0..K+3 (one reflected sample before
        theta = 0, two after theta = 180 deg); P uniform phi samples from phi = 0 (P = 1: axisymmetric).
    dtheta_rad: () theta step, radians (K * dtheta = pi).
    """

    gain_db: jax.Array
    dtheta_rad: jax.Array

    @property
    def axisymmetric(self) -> bool:
        return self.gain_db.shape[0] == 1

    @staticmethod
    def from_template(tpl: Template, dtheta_deg: float | None = None, nphi: int | None = None,
                      dtype=None) -> TemplateArrays:
        """Resample ``tpl`` (any ascending theta/phi grid) onto a uniform grid. numpy -> jnp, once."""
        return template_arrays(tpl, dtheta_deg, nphi, dtype)


def _uniform_rows(theta_deg: np.ndarray, gain: np.ndarray, dtheta: float) -> np.ndarray:
    """(P, T) on any ascending theta -> (P, K+1) on 0..180 step dtheta (PCHIP; constant beyond the ends)."""
    k = int(round(180.0 / dtheta))
    grid = np.linspace(0.0, 180.0, k + 1)
    if theta_deg.size == k + 1 and np.allclose(theta_deg, grid):
        return gain.copy()
    from scipy.interpolate import PchipInterpolator  # only here: the import alone takes 0.3 s

    tq = np.clip(grid, theta_deg[0], theta_deg[-1])
    return PchipInterpolator(theta_deg, gain, axis=1)(tq)


def _uniform_phi(phi_deg: np.ndarray, gain: np.ndarray, nphi: int) -> np.ndarray:
    """(P, K) on any ascending phi in [0, 360) -> (nphi, K) uniform from 0, periodic cubic."""
    grid = np.arange(nphi) * (360.0 / nphi)
    if phi_deg.size == nphi and np.allclose(phi_deg, grid):
        return gain.copy()
    from scipy.interpolate import CubicSpline

    x = np.concatenate([phi_deg, [phi_deg[0] + 360.0]])
    y = np.concatenate([gain, gain[:1]], axis=0)
    return CubicSpline(x, y, axis=0, bc_type="periodic")(np.mod(grid - phi_deg[0], 360.0) + phi_deg[0])


def template_arrays(tpl: Template, dtheta_deg: float | None = None, nphi: int | None = None,
                    dtype=None) -> TemplateArrays:
    """Build the padded uniform grid of :class:`TemplateArrays` from a file-level :class:`Template`.

    dtheta_deg: theta step (default: the template's smallest step, at most 1 deg, dividing 180);
    nphi: phi samples (default: the template's count; must be even unless 1, for the pole reflection).
    """
    theta = np.asarray(tpl.theta_deg, float)
    step = min(float(np.min(np.diff(theta))), 1.0) if dtheta_deg is None else float(dtheta_deg)
    step = 180.0 / max(int(np.ceil(180.0 / step - 1e-9)), 2)
    g = _uniform_rows(theta, np.asarray(tpl.gain_db, float), step)  # (P, K+1)
    p = tpl.phi_deg.size if nphi is None else int(nphi)
    if p > 1:
        if p % 2:
            p += 1
        g = _uniform_phi(np.asarray(tpl.phi_deg, float), g, p)
    half = p // 2 if p > 1 else 0
    flip = np.roll(g, -half, axis=0)  # flip[j] = g at phi_j + 180 deg
    padded = np.concatenate([flip[:, 1:2], g, flip[:, -2:-1], flip[:, -3:-2]], axis=1)  # (P, K+4)
    dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    # converted on the host (jnp.asarray would compile a conversion program per shape: wi2sar.doa.programs.on_device)
    return TemplateArrays(jax.device_put(np.asarray(padded, np.dtype(dtype))),
                          jax.device_put(np.asarray(np.radians(step), np.dtype(dtype))))


def antenna_frames(look_dirs: jax.Array) -> jax.Array:
    """Local frames of antennas: (N, 3) unit look directions -> (N, 3, 3) rows (e1, e2, d).

    e1 = component of up (-z, FRD) orthogonal to d, normalised; +x where d is vertical. e2 = d x e1.
    """
    d = look_dirs / jnp.linalg.norm(look_dirs, axis=-1, keepdims=True)
    up = jnp.array([0.0, 0.0, -1.0], d.dtype)
    v = up + d[..., 2:3] * d  # up - (up.d) d, with up.d = -d_z
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    vertical = n2 < 1e-12
    safe = jnp.where(vertical, 1.0, n2)
    e1 = jnp.where(vertical, jnp.array([1.0, 0.0, 0.0], d.dtype), v / jnp.sqrt(safe))
    e2 = jnp.cross(d, e1)
    return jnp.stack([e1, e2, d], axis=-2)


def local_angles(frames: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(N, 3, 3) frames, (..., 3) directions -> (theta, phi), each (..., N), radians. Gradient-safe at poles."""
    c = jnp.einsum("nij,...j->...ni", frames, u)  # (..., N, 3): components along e1, e2, d
    x, y, z = c[..., 0], c[..., 1], c[..., 2]
    r2 = x * x + y * y
    tiny = jnp.finfo(c.dtype).tiny ** 0.5
    ok = r2 > tiny
    r = jnp.where(ok, jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)
    theta = jnp.arctan2(r, z)
    phi = jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0))
    return theta, phi


def _catmull_rom(f: jax.Array) -> jax.Array:
    """Weights of the 4 samples at offsets -1, 0, 1, 2 for fraction f (...,) -> (..., 4)."""
    f2, f3 = f * f, f * f * f
    return 0.5 * jnp.stack([-f3 + 2 * f2 - f, 3 * f3 - 5 * f2 + 2, -3 * f3 + 4 * f2 + f, f3 - f2], axis=-1)


def interp(tpl: TemplateArrays, theta: jax.Array, phi: jax.Array) -> jax.Array:
    """B(theta, phi) in dB for radians theta in [0, pi], phi any; same shape as theta."""
    g = tpl.gain_db
    p, kp = g.shape
    k = kp - 4
    t = theta.astype(g.dtype) / tpl.dtheta_rad
    i = jnp.clip(jnp.floor(t), 0, k - 1)
    ft = t - i
    i = i.astype(jnp.int32)
    wt = _catmull_rom(ft)  # (..., 4)
    cols = i[..., None] + jnp.arange(4)  # padded column indices of theta samples i-1..i+2
    if p == 1:
        return jnp.sum(wt * g[0][cols], axis=-1)
    s = jnp.mod(phi.astype(g.dtype), 2 * jnp.pi) * (p / (2 * jnp.pi))
    j = jnp.floor(s)
    fp = s - j
    j = j.astype(jnp.int32)
    wp = _catmull_rom(fp)
    rows = jnp.mod(j[..., None] + jnp.arange(-1, 3), p)  # (..., 4)
    vals = g[rows[..., :, None], cols[..., None, :]]  # (..., 4, 4)
    return jnp.einsum("...a,...ab,...b->...", wp, vals, wt)


def gains_db(tpl: TemplateArrays, look_dirs: jax.Array, u: jax.Array, frames: jax.Array | None = None) -> jax.Array:
    """s_i(u) in dB: template gain of each antenna for incident directions u.

    look_dirs: (N, 3) unit look directions (lens frame); u: (..., 3) unit incident directions;
    frames: optional precomputed :func:`antenna_frames` (N, 3, 3). Returns (..., N).
    Differentiable in u, look_dirs and tpl.gain_db.
    """
    if frames is None:
        frames = antenna_frames(look_dirs)
    theta, phi = local_angles(frames, u)
    return interp(tpl, theta, phi)
