"""Detection probability of a survey pass for a phone that scans for known networks every T seconds.

Geometry: reliable slant range R at altitude h gives a horizontal range r = sqrt(R^2 - h^2). A phone at
cross-track offset d from a leg is in range along a chord c(d) = 2 sqrt(r^2 - d^2), for c/v seconds at
speed v; it must start a scan at least ``connect_s`` before leaving (association + 4-way handshake).
Scan model ``periodic`` (period T, uniform random phase): P = min(1, (c/v - connect_s)/T); ``poisson``
(exponential intervals of mean T): P = 1 - exp(-(c/v - connect_s)/T). The paper's medians (section 6):
9 / 36 / 165 s for active / idle / power-saving phones.
"""

from __future__ import annotations

import math

import numpy as np

SCAN_PERIODS_S: dict[str, float] = {"active": 9.0, "idle": 36.0, "power_saving": 165.0}


def horizontal_range_m(range_m: float, alt_m: float) -> float:
    return math.sqrt(max(range_m * range_m - alt_m * alt_m, 0.0))


def range_from_link_budget(tx_dbm: float, rx_gain_db: float, sensitivity_dbm: float, freq_hz: float,
                           exponent: float = 2.0, margin_db: float = 10.0) -> float:
    """Reliable slant range (m) of a log-distance link: free space to 1 m, then exponent n, with a margin."""
    lam = 299_792_458.0 / freq_hz
    pl1_db = 20 * math.log10(4 * math.pi / lam)
    budget = tx_dbm + rx_gain_db - sensitivity_dbm - margin_db - pl1_db
    return 10 ** (budget / (10 * exponent))


def choose_spacing_m(range_m: float, alt_m: float) -> float:
    """The paper's rule: leg spacing = 2 x the (horizontal) reliable range."""
    return 2.0 * horizontal_range_m(range_m, alt_m)


def _p_scan(dwell_s, period_s: float, connect_s: float, model: str):
    eff = np.maximum(np.asarray(dwell_s, float) - connect_s, 0.0)
    if model == "periodic":
        return np.minimum(1.0, eff / period_s)
    if model == "poisson":
        return 1.0 - np.exp(-eff / period_s)
    raise ValueError(f"scan model {model!r}: expected 'periodic' or 'poisson'")


def pass_detection_probability(range_m: float, alt_m: float, spacing_m: float, speed_ms: float, period_s: float,
                               connect_s: float = 1.0, model: str = "periodic", n: int = 401) -> dict[str, float]:
    """Probability that one pass detects a phone placed uniformly in the area.

    Returns ``mean`` (nearest leg only, offset uniform in [0, s/2]), ``worst`` (offset s/2),
    ``with_neighbours`` (all legs within range, independent scan phases) and ``horizontal_range_m``."""
    r = horizontal_range_m(range_m, alt_m)
    d = np.linspace(0.0, spacing_m / 2, n)

    def p_at(offset):
        chord = 2.0 * np.sqrt(np.maximum(r * r - offset * offset, 0.0))
        return _p_scan(chord / max(speed_ms, 1e-9), period_s, connect_s, model)

    p_near = p_at(d)
    miss = 1.0 - p_near
    k = 1
    while k * spacing_m - spacing_m / 2 < r:  # further legs on both sides
        miss = miss * (1.0 - p_at(k * spacing_m - d)) * (1.0 - p_at(k * spacing_m + d))
        k += 1
    return {"mean": float(np.mean(p_near)), "worst": float(p_near[-1]),
            "with_neighbours": float(np.mean(1.0 - miss)), "horizontal_range_m": r}


def detection_table(range_m: float, alt_m: float, spacing_m: float, speed_ms: float,
                    periods_s: dict[str, float] | None = None, **kw) -> dict[str, dict[str, float]]:
    """:func:`pass_detection_probability` for each scan mode (default: the paper's three medians)."""
    return {name: pass_detection_probability(range_m, alt_m, spacing_m, speed_ms, T, **kw)
            for name, T in (periods_s or SCAN_PERIODS_S).items()}


def max_speed_ms(range_m: float, alt_m: float, spacing_m: float, period_s: float, p_target: float = 0.9,
                 connect_s: float = 1.0, model: str = "periodic", v_max_ms: float = 15.0) -> float:
    """Largest speed whose mean per-pass probability (nearest leg) is >= p_target (bisection; 0 if none)."""
    def p(v):
        return pass_detection_probability(range_m, alt_m, spacing_m, v, period_s, connect_s, model)["mean"]

    lo, hi = 0.05, v_max_ms
    if p(lo) < p_target:
        return 0.0
    if p(hi) >= p_target:
        return hi
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if p(mid) >= p_target else (lo, mid)
    return lo
