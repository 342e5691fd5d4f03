"""Direction grids -- the one grid builder -- and interpolation of a function known on one.

A grid is (G, 3) unit vectors, FRD or NED (z down = below the drone), covering the cap of depression
>= ``min_el_deg``. :func:`fibonacci` is nearly equal-area (every point covers the same solid angle), so sums over
it are integrals over the cap; :func:`azel_grid` has the authors' integer degrees. :func:`neighbour_table` and
:func:`interpolate` read a function sampled on a Fibonacci grid at any direction (inverse-distance weights of
the three nearest grid points, tabulated on a 1-degree az-el raster): the fusion uses it to read each packet's
log-likelihood at the directions of its ground cells. Hand-written: no library interpolates on a Fibonacci
sphere inside jit. :func:`asin` / :func:`atan2` turn directions into angles: in float32 Cephes' polynomials
(hand-written because XLA:CPU evaluates its own asin / atan2 one value at a time, ~25 ns each, 6x slower than
these vectorised ones, which are as accurate: within 2e-7 rad), in float64 jnp's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.frames import dir_from_azel

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def asin(x: jax.Array) -> jax.Array:
    """arcsin of x (...) in [-1, 1] (outside: NaN), elementwise; float32 by Cephes' asinf polynomial."""
    if x.dtype != jnp.float32:
        return jnp.arcsin(x)
    a = jnp.abs(x)
    big = a > 0.5
    z = jnp.where(big, 0.5 * (1.0 - a), a * a)  # asin a = pi/2 - 2 asin(sqrt((1 - a) / 2)) above 1/2
    s = jnp.where(big, jnp.sqrt(z), a)
    p = ((((4.2163199048e-2 * z + 2.4181311049e-2) * z + 4.5470025998e-2) * z + 7.4953002686e-2) * z
         + 1.6666752422e-1) * z * s + s
    return jnp.copysign(jnp.where(big, np.float32(np.pi / 2) - 2.0 * p, p), x)


def atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """atan2(y, x) in [-pi, pi] elementwise (the signs of zeros as jnp.arctan2); float32 by Cephes' atanf
    polynomial on min/max(|x|, |y|)."""
    if jnp.result_type(y, x) != jnp.float32:
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi = jnp.maximum(ax, ay)
    a = jnp.minimum(ax, ay) / jnp.where(hi > 0, hi, 1.0)  # in [0, 1]
    big = a > 0.41421356  # tan(pi/8): reduce by pi/4
    t = jnp.where(big, (a - 1.0) / (a + 1.0), a)
    z = t * t
    r = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * t + t
    r = jnp.where(big, r + np.float32(np.pi / 4), r)
    r = jnp.where(ay > ax, np.float32(np.pi / 2) - r, r)
    r = jnp.where(jnp.signbit(x), np.float32(np.pi) - r, r)
    return jnp.copysign(r, y)


def fibonacci(n: int, min_el_deg: float = 0.0) -> np.ndarray:
    """(n, 3) nearly equal-area unit vectors with depression >= ``min_el_deg`` (z >= sin(min_el)), z down.

    The points are uniform in z over [sin(min_el), 1] (equal area) with the golden-angle spiral in azimuth."""
    z0 = np.sin(np.radians(min_el_deg))
    i = np.arange(n) + 0.5
    z = z0 + (1.0 - z0) * i / n
    phi = i * GOLDEN_ANGLE
    rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def fibonacci_size(spacing_deg: float, min_el_deg: float = 0.0) -> int:
    """Number of Fibonacci points whose mean spacing over the cap is about ``spacing_deg``."""
    area = 2.0 * np.pi * (1.0 - np.sin(np.radians(min_el_deg)))
    return max(int(round(area / np.radians(spacing_deg) ** 2)), 8)


def azel_grid(step_deg: float = 1.0) -> np.ndarray:
    """Regular az x el grid, az 0..360 (exclusive), el 0..90, degrees step -> (G, 3); one nadir point.
    Order: el-major, az within (the authors' integer degrees)."""
    az = np.arange(0.0, 360.0, step_deg)
    el = np.arange(0.0, 90.0 + 1e-9, step_deg)
    el = el[el < 90.0 - 1e-9]
    a, e = np.meshgrid(np.radians(az), np.radians(el))
    return np.vstack([dir_from_azel(a.ravel(), e.ravel()), [[0.0, 0.0, 1.0]]])


class Neighbours(NamedTuple):
    """Interpolation table of a grid: for raster node (i_el, i_az) at el = el0 + i_el * step, az = i_az * step
    (az as atan2(-y, x), the conventions' azimuth), the indices (E, A, 3) of the three nearest grid points and
    their normalised inverse-distance weights (E, A, 3); step_rad / el0_rad: () the raster's step and first
    elevation (directions below it read the first row)."""

    idx: jax.Array
    w: jax.Array
    step_rad: jax.Array
    el0_rad: jax.Array


def neighbour_table(dirs: np.ndarray, step_deg: float = 2.0, min_el_deg: float = -60.0, dtype=jnp.float32
                    ) -> Neighbours:
    """Build :class:`Neighbours` for grid ``dirs`` (G, 3) over depressions >= ``min_el_deg`` (scipy's KD-tree,
    once, kept in the user's cache, :mod:`wi2sar.cache`: importing scipy.spatial alone took 0.3 s of a mission's
    startup). A 2-degree raster of a 6-degree grid: small enough to stay in cache for the fusion's gathers."""
    from wi2sar import cache
    from wi2sar.doa.programs import on_device

    el = np.radians(np.arange(min_el_deg, 90.0 + 1e-9, step_deg))
    az = np.radians(np.arange(0.0, 360.0, step_deg))

    def nearest() -> tuple[np.ndarray, np.ndarray]:
        from scipy.spatial import cKDTree

        e, a = np.meshgrid(el, az, indexing="ij")
        q = dir_from_azel(a.ravel(), e.ravel())
        dist, idx = cKDTree(np.asarray(dirs, float)).query(q, k=3)
        return dist, idx

    dirs64 = np.asarray(dirs, float)
    dist, idx = cache.cached_arrays("neighbours", cache.content_key(b"neighbours-v1", dirs64, el, az), nearest)
    w = 1.0 / np.maximum(dist, 1e-6) ** 2
    w = w / w.sum(axis=1, keepdims=True)
    shape = (el.size, az.size, 3)
    return Neighbours(on_device(idx.reshape(shape), jnp.int32), on_device(w.reshape(shape), dtype),
                      on_device(np.radians(step_deg), dtype), on_device(np.radians(min_el_deg), dtype))


def interpolate(tab: Neighbours, values: jax.Array, u: jax.Array) -> jax.Array:
    """``values`` (G,) on the table's grid, read at unit vectors u (..., 3) -> (...,) (nearest raster node)."""
    az = atan2(-u[..., 1], u[..., 0])
    el = asin(jnp.clip(u[..., 2], -1.0, 1.0))
    n_el, n_az = tab.idx.shape[:2]
    i_el = jnp.clip(jnp.round((el - tab.el0_rad) / tab.step_rad), 0, n_el - 1).astype(jnp.int32)
    i_az = (jnp.round(jnp.mod(az, 2 * jnp.pi) / tab.step_rad).astype(jnp.int32)) % n_az
    # one flat index, computed once per direction: XLA fuses a lone index into each of the six gathers, and a
    # pair (i_el, i_az) is a concatenate it evaluates per half; (node, 0) is a pair whose second half is free
    node = i_el * n_az + i_az
    at = (node, jnp.zeros_like(node))
    return jnp.sum(values[tab.idx.reshape(-1, 1, 3)[at]] * tab.w.reshape(-1, 1, 3)[at], axis=-1)


__all__ = ["asin", "atan2", "fibonacci", "fibonacci_size", "azel_grid", "Neighbours", "neighbour_table", "interpolate"]
