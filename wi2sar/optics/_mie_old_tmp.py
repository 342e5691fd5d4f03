"""Exact spherical-wave (Mie) solution for a radially graded sphere, in JAX (differentiable, jit-able).

Hand-written because no JAX library solves graded spheres; treams (tests only) is the independent check.
Instead of a staircase of shells, the Debye potentials' radial equations are integrated through the
continuous profile with fixed RK4 steps in x = k0 r (state renormalised every step, since only w/u matters):

    TE (magnetic, b_n):  u' = w,        w' = (n(n+1)/x^2 - eps) u         (u, w continuous at steps)
    TM (electric, a_n):  u' = eps w,    w' = (n(n+1)/(eps x^2) - 1) u     (u, w = u'/eps continuous)

Each order starts inside its evanescent core (x_s ~ 0.6 of the turning point) from the local homogeneous
solution psi_n(m x); the outward-growing regular solution dominates, so start errors decay. At the surface
D = w/u gives c_n = (D psi_n - psi_n') / (D xi_n - xi_n') (Bohren & Huffman conventions, exp(-i w t),
xi_n = x h_n^(1)(x)); a_n from TM, b_n from TE. The optional solid skin is a homogeneous shell integrated
with its own steps, so the index step at its inner radius is exact.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.optics.params import OpticsParams, eps_complex, eps_skin

C0_M_S = 299_792_458.0


class MieCoefficients(NamedTuple):
    """a_n (TM/electric) and b_n (TE/magnetic), n = 1..n_max: complex (n_max,); k0 in rad/m."""

    a: jax.Array
    b: jax.Array
    k0: jax.Array


def n_max_for(radius_m: float, freq_hz: float, probe_factor: float = 1.02) -> int:
    """Number of orders for convergence of the near field at probe_factor * R (Wiscombe + margin)."""
    x = 2 * 3.141592653589793 * freq_hz / C0_M_S * radius_m * probe_factor
    return int(x + 4.05 * x ** (1 / 3) + 10)


def log_derivative(z, n_max: int, extra: int = 25):
    """D_n(z) = psi_n'(z)/psi_n(z) for n = 1..n_max by stable downward recurrence. z: (...,) -> (..., n_max)."""
    z = jnp.asarray(z)
    ns = jnp.arange(n_max + extra, 0, -1)

    def step(d, n):
        nz = n / z
        return nz - 1.0 / (d + nz), d

    _, ds = jax.lax.scan(step, jnp.zeros_like(z), ns)  # ds[j] = D_{N-j}
    ds = ds[::-1]  # D_1 .. D_N
    return jnp.moveaxis(ds[:n_max], 0, -1)


def riccati_bessel(x, n_max: int):
    """psi_n, psi_n', xi_n, xi_n' (n = 1..n_max) at a real scalar x > 0, each (n_max,) (xi complex)."""
    d = log_derivative(x, n_max)
    ns = jnp.arange(1, n_max + 1)

    def up_psi(carry, nd):
        # upward recurrence where it is stable (n <= x), the log-derivative ratio beyond (n > x, no zeros)
        psi_m2, psi_m1 = carry
        n, dn = nd
        upward = (2 * n - 1) / x * psi_m1 - psi_m2
        ratio = psi_m1 / (dn + n / x)
        psi = jnp.where(n <= x, upward, ratio)
        return (psi_m1, psi), (psi, psi_m1)

    psi_minus1 = jnp.cos(x)  # x j_{-1}(x)
    _, (psi, psi_m1) = jax.lax.scan(up_psi, (psi_minus1, jnp.sin(x)), (ns, d))

    def up_y(carry, n):
        y_m1, y = carry  # x y_{n-1}, x y_n
        return (y, (2 * n + 1) / x * y - y_m1), (y, y_m1)

    y0, y1 = -jnp.cos(x), -jnp.cos(x) / x - jnp.sin(x)
    _, (ys, ys_m1) = jax.lax.scan(up_y, (y0, y1), ns)
    dpsi = psi_m1 - ns * psi / x
    xi = psi + 1j * ys
    dxi = (psi_m1 + 1j * ys_m1) - ns * xi / x
    return psi, dpsi, xi, dxi


def mie_coefficients(p: OpticsParams, n_max: int, n_core: int = 240, n_skin: int = 8) -> MieCoefficients:
    """Mie coefficients of the graded sphere ``p`` (profile, skin, loss) at p.freq_hz, n = 1..n_max."""
    k0 = 2 * jnp.pi * p.freq_hz / C0_M_S
    x_r = k0 * p.radius_m
    x_c = k0 * (p.radius_m - p.skin_m)
    ns = jnp.arange(1, n_max + 1)
    ell = (ns * (ns + 1)).astype(x_r.dtype)
    h = x_c / n_core

    def eps_at(x):
        return eps_complex(p, x / x_r)

    # start of each order: inside the evanescent core, snapped to the grid
    m0 = jnp.sqrt(eps_at(jnp.zeros_like(x_r)).real)
    x_turn = jnp.sqrt(ell) / m0
    k_s = jnp.clip(jnp.ceil(jnp.minimum(0.6 * x_turn, 0.5 * x_c) / h), 1, n_core // 2).astype(jnp.int32)
    x_s = k_s * h
    m_s = jnp.sqrt(eps_at(x_s))
    d_s = jnp.diagonal(log_derivative(m_s * x_s, n_max), axis1=-2, axis2=-1)
    one = jnp.ones_like(d_s)
    init = jnp.stack([jnp.stack([one, m_s * d_s], -1),  # TE: w/u = m D_n(m x)
                      jnp.stack([one, d_s / m_s], -1)])  # TM: w/u = D_n(m x)/m      -> (2, n_max, 2)

    def deriv(x, y, eps):
        u, w = y[..., 0], y[..., 1]
        te = jnp.stack([w[0], (ell / x**2 - eps) * u[0]], -1)
        tm = jnp.stack([eps * w[1], (ell / (eps * x**2) - 1.0) * u[1]], -1)
        return jnp.stack([te, tm])

    def rk4(y, x, dx, eps_fn):
        k1 = deriv(x, y, eps_fn(x))
        k2 = deriv(x + dx / 2, y + dx / 2 * k1, eps_fn(x + dx / 2))
        k3 = deriv(x + dx / 2, y + dx / 2 * k2, eps_fn(x + dx / 2))
        k4 = deriv(x + dx, y + dx * k3, eps_fn(x + dx))
        y = y + dx / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y / jnp.max(jnp.abs(y), axis=-1, keepdims=True)

    def core_step(y, k):
        x = jnp.maximum(k * h, x_s)  # (n_max,); clamped so masked orders stay finite
        stepped = rk4(y, x, h, eps_at)
        keep_init = (k + 1 <= k_s)[None, :, None]
        return jnp.where(keep_init, init, stepped), None

    y, _ = jax.lax.scan(core_step, init, jnp.arange(n_core))
    hs = (x_r - x_c) / n_skin
    es = eps_skin(p)

    def skin_step(y, j):
        return rk4(y, x_c + j * hs, hs, lambda xx: es), None

    y, _ = jax.lax.scan(skin_step, y, jnp.arange(n_skin))
    dd = y[..., 1] / y[..., 0]  # (2, n_max): TE, TM
    psi, dpsi, xi, dxi = riccati_bessel(x_r, n_max)
    coef = (dd * psi - dpsi) / (dd * xi - dxi)
    return MieCoefficients(a=coef[1], b=coef[0], k0=k0)


def angular_functions(mu, n_max: int):
    """pi_n(mu), tau_n(mu) for n = 1..n_max. mu: (...,) -> two (..., n_max) arrays (Bohren & Huffman 4.47)."""
    mu = jnp.asarray(mu)
    ns = jnp.arange(1, n_max + 1)

    def step(carry, n):
        p_m2, p_m1 = carry
        p_n = jnp.where(n == 1, jnp.ones_like(mu), ((2 * n - 1) * mu * p_m1 - n * p_m2) / jnp.maximum(n - 1, 1))
        tau = n * mu * p_n - (n + 1) * p_m1
        return (p_m1, p_n), (p_n, tau)

    _, (pis, taus) = jax.lax.scan(step, (jnp.zeros_like(mu), jnp.zeros_like(mu)), ns)
    return jnp.moveaxis(pis, 0, -1), jnp.moveaxis(taus, 0, -1)


def total_field(coef: MieCoefficients, r_m, unit_dirs):
    """Total E (incident x-polarised unit plane wave along +z, plus scattered) at r_m * unit_dirs.

    r_m: scalar radius outside the sphere; unit_dirs: (..., 3). Returns complex (..., 3) Cartesian field.
    """
    n_max = coef.a.shape[-1]
    rho = coef.k0 * r_m
    _, _, xi, dxi = riccati_bessel(rho, n_max)
    x, y, z = unit_dirs[..., 0], unit_dirs[..., 1], unit_dirs[..., 2]
    s2 = x * x + y * y
    ok = s2 > 1e-24
    s2_safe = jnp.where(ok, s2, 1.0)
    sin_t = jnp.where(ok, jnp.sqrt(s2_safe), 0.0)
    cos_p = jnp.where(ok, x / jnp.sqrt(s2_safe), 1.0)
    sin_p = jnp.where(ok, y / jnp.sqrt(s2_safe), 0.0)
    cos_t = z
    pi_n, tau_n = angular_functions(cos_t, n_max)
    ns = jnp.arange(1, n_max + 1, dtype=x.dtype)
    i_pow_n = np.array([1, 1j, -1, -1j] * (n_max // 4 + 2))[1:n_max + 1]  # i^n, n = 1..n_max
    en = jnp.asarray(i_pow_n, dtype=xi.dtype)
    en = en * (2 * ns + 1) / (ns * (ns + 1))
    a, b = coef.a, coef.b
    e_th = cos_p * jnp.sum(en * (1j * a * tau_n * dxi / rho - b * pi_n * xi / rho), -1)
    e_ph = sin_p * jnp.sum(en * (-1j * a * pi_n * dxi / rho + b * tau_n * xi / rho), -1)
    e_r = cos_p * sin_t * jnp.sum(en * 1j * a * ns * (ns + 1) * pi_n * xi / rho**2, -1)
    er_v = jnp.stack([sin_t * cos_p, sin_t * sin_p, cos_t], -1)
    et_v = jnp.stack([cos_t * cos_p, cos_t * sin_p, -sin_t], -1)
    ep_v = jnp.stack([-sin_p, cos_p, jnp.zeros_like(sin_p)], -1)
    scat = e_r[..., None] * er_v + e_th[..., None] * et_v + e_ph[..., None] * ep_v
    inc = jnp.exp(1j * rho * cos_t)[..., None] * jnp.array([1.0, 0.0, 0.0], dtype=x.dtype)
    return inc + scat
