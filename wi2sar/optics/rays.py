"""GRIN ray tracer for radial lenses (Sharma's form), jitted, vmapped over rays, differentiable.

With dt = ds/n and T = n dr/ds the ray equation becomes d^2 r/dt^2 = grad(eps)/2 (Sharma, Appl. Opt. 21,
984, 1982); we integrate (r, T, optical path) with fixed RK4 steps in t. The exit from the graded core is
found by iterating to the crossing without gradient, then one differentiable Newton step in the step
length (the DeepLens trick), so gradients w.r.t. profile parameters, radius and frequency-dependent terms
are clean (diffrax's terminating events lose them). Index steps -- the surface and the inner face of the
optional solid skin -- refract by the vector Snell law; the skin is homogeneous, so rays cross it straight.
Hand-written because no JAX GRIN tracer exists as a library.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from wi2sar.optics.params import OpticsParams, as_arrays, eps_real


class RayResult(NamedTuple):
    """Per ray: exit point (..., 3) m, exit direction (..., 3) unit, optical path (...,) m, valid (...,)."""

    exit_pos: jax.Array
    exit_dir: jax.Array
    opl_m: jax.Array
    valid: jax.Array


def refract(d, normal, n1, n2):
    """Vector Snell law. d: unit direction (3,), normal: unit (3,) (either side), n1 -> n2.

    Returns (new unit direction, ok) where ok is False on total internal reflection.
    """
    nrm = jnp.where(jnp.dot(normal, d) > 0, -normal, normal)  # against the incident ray
    cos_i = -jnp.dot(nrm, d)
    eta = n1 / n2
    k = 1.0 - eta**2 * (1.0 - cos_i**2)
    ok = k >= 0
    t = eta * d + (eta * cos_i - jnp.sqrt(jnp.where(ok, k, 1.0))) * nrm
    return t / jnp.linalg.norm(t), ok


def _sphere_hit(o, d, radius, far: bool):
    """Distance along unit d from o to the sphere |x| = radius (near or far root), and whether it hits."""
    b = jnp.dot(o, d)
    c = jnp.dot(o, o) - radius**2
    disc = b * b - c
    ok = disc >= 0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    return (-b + sq) if far else (-b - sq), ok


def _core_eps(p: OpticsParams, r_core, pos):
    rr = jnp.sqrt(jnp.sum(pos * pos) + 1e-300)
    return eps_real(p, jnp.minimum(rr, r_core) / p.radius_m)


def _rk4(p, r_core, y, h):
    """One RK4 step of y = (r (3), T (3), opl) in t."""
    grad_eps = jax.grad(lambda x: _core_eps(p, r_core, x))

    def f(y):
        r, tt = y[:3], y[3:6]
        return jnp.concatenate([tt, 0.5 * grad_eps(r), _core_eps(p, r_core, r)[None]])

    k1 = f(y)
    k2 = f(y + h / 2 * k1)
    k3 = f(y + h / 2 * k2)
    k4 = f(y + h * k3)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _trace_one(p: OpticsParams, origin, direction, n_steps: int, newton_iters: int):
    r_out = p.radius_m
    r_core = p.radius_m - p.skin_m
    n_skin = jnp.sqrt(p.material_eps) * jnp.where(p.skin_m > 0, 1.0, 0.0) + jnp.where(p.skin_m > 0, 0.0, 1.0)
    d = direction / jnp.linalg.norm(direction)
    # outer surface -> skin -> core face
    s1, hit = _sphere_hit(origin, d, r_out, far=False)
    p1 = origin + s1 * d
    d1, ok1 = refract(d, p1 / r_out, 1.0, n_skin)
    s2, hit2 = _sphere_hit(p1, d1, r_core, far=False)
    s2 = jnp.where(p.skin_m > 0, s2, 0.0)
    p2 = p1 + s2 * d1
    n_in = jnp.sqrt(_core_eps(p, r_core, p2))
    d2, ok2 = refract(d1, p2 / r_core, n_skin, n_in)
    opl = n_skin * s2
    # graded core: fixed steps, then the exit crossing
    h = 2.2 * r_core / n_steps
    y0 = jnp.concatenate([p2, n_in * d2, opl[None]])

    def step(carry, _):
        y, last, done = carry
        y_new = _rk4(p, r_core, y, h)
        out = jnp.sum(y_new[:3] ** 2) > r_core**2
        exit_now = (~done) & out
        last = jnp.where(exit_now, y, last)
        return (jnp.where(done, y, y_new), last, done | exit_now), None

    (_, last, done), _ = jax.lax.scan(step, (y0, y0, jnp.array(False)), None, length=n_steps)

    def radial_excess(tau, pp):
        y = _rk4(pp, pp.radius_m - pp.skin_m, last, tau)
        return jnp.sum(y[:3] ** 2) - (pp.radius_m - pp.skin_m) ** 2

    p_ng = jax.lax.stop_gradient(p)
    last_ng = jax.lax.stop_gradient(last)

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        fm = jnp.sum(_rk4(p_ng, p_ng.radius_m - p_ng.skin_m, last_ng, mid)[:3] ** 2) - (
            p_ng.radius_m - p_ng.skin_m) ** 2
        return jnp.where(fm > 0, lo, mid), jnp.where(fm > 0, mid, hi)

    lo, hi = jax.lax.fori_loop(0, newton_iters, bisect, (jnp.zeros_like(h), jax.lax.stop_gradient(h)))
    tau0 = jax.lax.stop_gradient(0.5 * (lo + hi))
    f0, df0 = jax.value_and_grad(radial_excess)(tau0, p)
    tau = tau0 - f0 / df0  # one differentiable Newton step: carries d tau / d params
    y_exit = _rk4(p, r_core, last, tau)
    p3, t3 = y_exit[:3], y_exit[3:6]
    n3 = jnp.linalg.norm(t3)
    d3, ok3 = refract(t3 / n3, p3 / r_core, n3, n_skin)
    s4, _ = _sphere_hit(p3, d3, r_out, far=True)
    s4 = jnp.where(p.skin_m > 0, s4, 0.0)
    p4 = p3 + s4 * d3
    d4, ok4 = refract(d3, p4 / r_out, n_skin, 1.0)
    opl = y_exit[6] + n_skin * s4 + s1
    valid = hit & hit2 & ok1 & ok2 & ok3 & ok4 & done
    return RayResult(p4, d4, opl, valid)


def trace(p: OpticsParams, origins, directions, n_steps: int = 256, newton_iters: int = 40) -> RayResult:
    """Trace rays through the lens. origins, directions: (N, 3) m / unit, outside the lens, toward it.

    Optical path is counted from each origin to the exit point. Jit-friendly (n_steps static).
    """
    p = as_arrays(p)
    return jax.vmap(lambda o, d: _trace_one(p, o, d, n_steps, newton_iters))(origins, directions)


def parallel_rays(radius_m, impact_m, direction=(0.0, 0.0, 1.0), start_factor: float = 1.5):
    """Origins (N, 3) of rays along +z with impact parameters impact_m (N,) in the x direction."""
    b = jnp.asarray(impact_m)
    z0 = -start_factor * radius_m * jnp.ones_like(b)
    origins = jnp.stack([b, jnp.zeros_like(b), z0], -1)
    return origins, jnp.broadcast_to(jnp.asarray(direction, b.dtype), origins.shape)


def defocus_rad(p: OpticsParams, impact_m, n_steps: int = 256):
    """Angle (rad, from the centre) between where rays of impact b hit the back surface and the ideal focus."""
    p = as_arrays(p)
    o, d = parallel_rays(p.radius_m, impact_m)
    res = trace(p, o, d, n_steps)
    z = res.exit_pos[:, 2] / jnp.linalg.norm(res.exit_pos, axis=-1)
    return jnp.arccos(jnp.clip(z, -1.0, 1.0))


def trajectory(p: OpticsParams, origin, direction, n_steps: int = 256):
    """States (n_steps + 1, 7) = (r, T, opl) of one ray in the core (for invariant checks), no exit step."""
    p = as_arrays(p)
    r_core = p.radius_m - p.skin_m
    d = direction / jnp.linalg.norm(direction)
    s1, _ = _sphere_hit(origin, d, p.radius_m, far=False)
    p1 = origin + s1 * d
    n_in = jnp.sqrt(_core_eps(p, r_core, p1))
    d1, _ = refract(d, p1 / p.radius_m, 1.0, n_in)
    y0 = jnp.concatenate([p1, n_in * d1, jnp.zeros(1, p1.dtype)])
    h = 2.2 * r_core / n_steps

    def step(y, _):
        y2 = _rk4(p, r_core, y, h)
        return y2, y2

    _, ys = jax.lax.scan(step, y0, None, length=n_steps)
    return jnp.concatenate([y0[None], ys])
