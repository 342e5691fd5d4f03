"""Array gain functions: the dB gain of N antennas (look directions d_i) for incident directions u.

The bound, the ambiguity term, the layout optimizer and the Monte Carlo all take a *gain function*

    gain_fn(look_dirs (N, 3), u (..., 3)) -> (..., N) dB

that is pure and differentiable in both arguments (jax). This module builds them from
- an analytic axisymmetric beam (Gaussian in dB with a given HPBW, softly floored), for closed-form tests
  and for design before a template exists;
- a :class:`~wi2sar.template.format.Template`, through the estimator's differentiable lookup
  (:func:`wi2sar.template.lookup.gains_db`);
- a differentiable pattern model ``pattern_db(params, theta_rad) -> dB`` (the optics model), whose params
  then become optimisation variables.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

GainFn = Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray]
_EPS = 1e-12  # keeps d(theta)/du finite where u == d


def off_axis_angle(look_dirs, u):
    """Angle (rad) between each incident u (..., 3) and each look direction (N, 3): (..., N).

    Written with atan2 of a softened cross-product norm so that it is differentiable at theta = 0.
    """
    dot = jnp.einsum("...k,nk->...n", u, look_dirs)
    cross = jnp.cross(u[..., None, :], look_dirs)
    return jnp.arctan2(jnp.sqrt(jnp.sum(cross * cross, axis=-1) + _EPS), dot)


def gaussian_db(theta_rad, hpbw_rad, floor_db: float = -30.0, softness_db: float = 1.0):
    """Gaussian-in-dB beam, 0 dB on axis and -3 dB at theta = hpbw/2, softly floored at ``floor_db``.

    ``g = -12 (theta / hpbw)^2`` above the floor (exact to ~softness_db * exp(-gap/softness) there).
    """
    g = -12.0 * (theta_rad / hpbw_rad) ** 2
    return floor_db + softness_db * jnp.logaddexp(0.0, (g - floor_db) / softness_db)


def gaussian_gain_fn(hpbw_deg: float = 60.0, floor_db: float = -30.0, peak_db: float = 0.0) -> GainFn:
    """Gain function of identical axisymmetric Gaussian-in-dB beams with half-power beamwidth ``hpbw_deg``."""
    hpbw = float(np.radians(hpbw_deg))

    def gain_fn(look_dirs, u):
        return peak_db + gaussian_db(off_axis_angle(look_dirs, u), hpbw, floor_db)

    return gain_fn


def template_gain_fn(template, dtype=None) -> GainFn:
    """Gain function of a :class:`~wi2sar.template.format.Template` (or prebuilt ``TemplateArrays``).

    Uses the estimator's differentiable lookup :func:`wi2sar.template.lookup.gains_db` (C1 Catmull-Rom,
    full phi dependence), so the bound and the estimator see the very same beam.
    """
    from wi2sar.template.lookup import TemplateArrays, gains_db, template_arrays

    arrays = template if isinstance(template, TemplateArrays) else template_arrays(template, dtype=dtype)

    def gain_fn(look_dirs, u):
        return gains_db(arrays, look_dirs, u)

    return gain_fn


def model_gain_fn(pattern_db: Callable) -> Callable:
    """Parametric gain function ``(params, look_dirs, u) -> (..., N)`` from ``pattern_db(params, theta_rad)``."""

    def gain_fn(params, look_dirs, u):
        return pattern_db(params, off_axis_angle(look_dirs, u))

    return gain_fn
