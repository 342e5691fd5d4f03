"""Target permittivity eps(r) of a lens spec -> PLA volume fraction alpha(r) by the spec's mixing rule."""

from __future__ import annotations

import numpy as np

from wi2sar.spec import LensSpec, fraction_for_eps


def target_fraction(spec: LensSpec, r_m: np.ndarray) -> np.ndarray:
    """PLA volume fraction alpha at radius ``r_m`` (any shape, metres; beyond R: the value at R)."""
    r_over_R = np.clip(np.asarray(r_m, dtype=float) / spec.radius_m, 0.0, 1.0)
    eps = np.asarray(spec.eps_at(r_over_R))
    return np.asarray(fraction_for_eps(eps, spec.material.eps_r, spec.fabrication.mixing_rule))


def shell_target_fractions(spec: LensSpec, edges_m: np.ndarray, samples: int = 200) -> np.ndarray:
    """Volume-averaged target alpha in each radial shell [edges[i], edges[i+1]] (r^2-weighted). (S+1,) -> (S,)."""
    edges_m = np.asarray(edges_m, dtype=float)
    u = (np.arange(samples) + 0.5) / samples
    r = edges_m[:-1, None] + (edges_m[1:] - edges_m[:-1])[:, None] * u[None, :]
    w = r**2
    return (target_fraction(spec, r) * w).sum(axis=1) / w.sum(axis=1)
