"""Mixing rules: effective permittivity of a PLA/air mixture from the PLA volume fraction, and back.

``linear`` is the paper's rule (Wiener's upper bound, the arithmetic mean); ``hs-upper`` and ``hs-lower``
are the Hashin-Shtrikman bounds for an isotropic two-phase composite; ``bruggeman`` is the symmetric
effective-medium rule, which lies between them. A gyroid sized with ``linear`` lands 10-20 % short of its
contrast (docs/../notes); the bound-respecting rules size it correctly. All functions are jnp-traceable
and broadcast. alpha: PLA volume fraction in [0, 1]; eps_m: PLA relative permittivity (> 1).
"""

from __future__ import annotations

import jax.numpy as jnp


def _linear(alpha, eps_m):
    return alpha * eps_m + (1.0 - alpha)


def _hs_upper(alpha, eps_m):  # PLA as the continuous phase
    return eps_m + (1.0 - alpha) / (1.0 / (1.0 - eps_m) + alpha / (3.0 * eps_m))


def _hs_lower(alpha, eps_m):  # air as the continuous phase
    return 1.0 + alpha / (1.0 / (eps_m - 1.0) + (1.0 - alpha) / 3.0)


def _bruggeman(alpha, eps_m):
    # alpha (em - e)/(em + 2e) + (1 - alpha)(1 - e)/(1 + 2e) = 0  ->  2e^2 - b e - em = 0
    b = (3 * alpha - 1) * eps_m + (2 - 3 * alpha)
    return (b + jnp.sqrt(b * b + 8 * eps_m)) / 4.0


MIXING_RULES = {"linear": _linear, "hs-upper": _hs_upper, "bruggeman": _bruggeman, "hs-lower": _hs_lower}


def effective_eps(alpha, eps_m, rule: str = "linear"):
    """Effective relative permittivity of the mixture. alpha, eps_m: broadcastable arrays."""
    return MIXING_RULES[rule](jnp.asarray(alpha, dtype=float), eps_m)


def fraction_for_eps(eps, eps_m, rule: str = "linear", iterations: int = 40):
    """PLA volume fraction alpha in [0, 1] that gives ``eps`` under ``rule`` (bisection; monotone rules)."""
    eps = jnp.asarray(eps, dtype=float)
    if rule == "linear":
        return jnp.clip((eps - 1.0) / (eps_m - 1.0), 0.0, 1.0)
    f = MIXING_RULES[rule]
    lo, hi = jnp.zeros_like(eps), jnp.ones_like(eps)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        above = f(mid, eps_m) > eps
        lo, hi = jnp.where(above, lo, mid), jnp.where(above, mid, hi)
    return 0.5 * (lo + hi)
