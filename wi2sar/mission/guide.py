"""Mission-level decisions: the zigzag survey and the direction-guided approach, as pure step functions.

The paper's dual-phase scheme: a boustrophedon over the area (leg spacing from the scenario or 2 x the
reliable range), then, per proven target, fly along the fused estimate's horizontal component, slowing and
descending as the depression rises, until it stays above the stop threshold for ``stop_count`` decisions.
The located point is the drone's position moved by ``h / tan(el)`` along the estimate's bearing (the paper
reports the drone's own position; this removes most of the stop-geometry error of notes/mavlink.md).

Kept here (not in ``wi2sar.flight``) because the flight package's guidance landed after this loop; the
command kinds (velocity / hold / located) match ``wi2sar.flight.guidance`` so either can drive the vehicle.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def zigzag(width_m: float, height_m: float, spacing_m: float, alt_m: float) -> np.ndarray:
    """Waypoints (K, 3) NED around the area centre: legs north-south, spaced ``spacing_m`` east-west.

    Legs sit at spacing/2 from the east/west edges and run the full north-south extent, so every point of
    the rectangle is within spacing/2 of a leg.
    """
    n_legs = max(1, int(math.ceil(width_m / spacing_m - 1e-9)))
    step = width_m / n_legs
    east = -width_m / 2 + step / 2 + step * np.arange(n_legs)
    n0, n1 = -height_m / 2, height_m / 2
    pts = []
    for k, e in enumerate(east):
        a, b = (n0, n1) if k % 2 == 0 else (n1, n0)
        pts += [(a, e, -alt_m), (b, e, -alt_m)]
    return np.array(pts, float)


class GuideParams(NamedTuple):
    speed_ms: float = 3.0
    stop_el_rad: float = math.radians(80.0)
    stop_count: int = 3
    final_alt_m: float = 20.0
    descend_ms: float = 1.0
    hold_after_s: float = 8.0  # no fresh estimate: hover
    give_up_s: float = 60.0  # no estimate at all for this long: back to exploration
    min_quality: float = 0.85  # fused posterior's mean resultant length needed to act on an estimate


class GuideState(NamedTuple):
    above: int = 0  # consecutive decisions above the stop threshold
    last_est_s: float = -math.inf
    started_s: float = math.nan


class Command(NamedTuple):
    kind: str  # "velocity" | "hold" | "located" | "lost"
    vel_ned_ms: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_ned_m: tuple[float, float, float] | None = None
    uncertainty_m: float | None = None
    reason: str = ""


def guide_step(state: GuideState, est, t_s: float, pos_ned: np.ndarray, ground_down_m: float,
               p: GuideParams) -> tuple[GuideState, Command]:
    """One guided-search decision. est: fused WorldEstimate (bearing_rad, el_rad, quality, t_s) or None."""
    if math.isnan(state.started_s):
        state = state._replace(started_s=t_s)
    fresh = est is not None and est.quality >= p.min_quality and t_s - est.t_s < p.hold_after_s
    if not fresh:
        since = t_s - (state.last_est_s if math.isfinite(state.last_est_s) else state.started_s)
        if since > p.give_up_s:
            return state, Command("lost", reason=f"no estimate for {since:.0f} s")
        return state, Command("hold", reason="waiting for estimates")
    state = state._replace(last_est_s=est.t_s)
    h = max(ground_down_m - pos_ned[2], 1.0)  # height above ground
    above = state.above + 1 if est.el_rad >= p.stop_el_rad else 0
    state = state._replace(above=above)
    horiz = np.array([math.cos(est.bearing_rad), math.sin(est.bearing_rad)])
    if above >= p.stop_count:
        off = h / math.tan(max(est.el_rad, 0.2))
        tgt = (float(pos_ned[0] + off * horiz[0]), float(pos_ned[1] + off * horiz[1]), float(ground_down_m))
        return state, Command("located", target_ned_m=tgt, uncertainty_m=float(h / math.tan(p.stop_el_rad)),
                              reason=f"depression above {math.degrees(p.stop_el_rad):.0f} deg "
                                     f"{above} times")
    # horizontal speed falls as the phone comes below (about the remaining ground distance per second)
    ground_dist = h / math.tan(max(est.el_rad, 0.05))
    v = min(p.speed_ms, max(0.4, 0.25 * ground_dist))
    vd = 0.0
    if est.el_rad > math.radians(45) and h > p.final_alt_m + 0.5:
        vd = p.descend_ms
    return state, Command("velocity", (float(v * horiz[0]), float(v * horiz[1]), vd))


def survey_velocity(pos_ned: np.ndarray, wp: np.ndarray, speed_ms: float) -> np.ndarray:
    """Velocity toward waypoint ``wp`` at ``speed_ms`` (slowing within 3 m), with altitude correction."""
    d = wp - pos_ned
    dist = float(np.linalg.norm(d[:2]))
    v = np.zeros(3)
    if dist > 1e-6:
        v[:2] = d[:2] / dist * min(speed_ms, max(0.5, dist))
    v[2] = float(np.clip(0.5 * d[2], -1.5, 1.5))
    return v


__all__ = ["zigzag", "GuideParams", "GuideState", "Command", "guide_step", "survey_velocity"]
