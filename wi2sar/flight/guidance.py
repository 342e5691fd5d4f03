"""Guided search: world-frame direction estimates -> velocity setpoints, as one pure step function.

``guidance_step(state, estimate, vehicle, params) -> (state, command)``; ``estimate`` is None on ticks
without a new estimate. Behaviour:

- fuse the last estimates (quality-weighted circular mean of the bearing over ``window_s``);
- head along the fused bearing; horizontal speed ~ the estimated ground distance ``alt / tan(depression)``
  divided by ``approach_time_s``, within [min_speed_ms, cruise_speed_ms] (slows down as elevation rises);
- descend at ``descend_rate_ms`` toward ``final_alt_m`` once the depression exceeds ``descend_start_deg``,
  gliding so it arrives over the target at the final altitude (hovering down if it gets there early);
- hold (zero velocity) when estimates stop for ``hold_after_s`` or disagree (resultant length below
  ``min_agreement``); give up (``lost``) after ``lost_after_s`` without estimates -> exploration resumes;
- stop when the depression stays >= ``stop_depression_deg`` for ``stop_count`` consecutive estimates and
  report the position with uncertainty ``alt / tan(stop_depression)`` (``../shared/notes/mavlink.md``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Estimate(NamedTuple):
    """A fused world-frame direction: bearing clockwise from north, depression (+ below), radians."""

    bearing_rad: float
    depression_rad: float
    quality: float  # 0..1 (e.g. the estimator's peak score / PR proxy)
    t_s: float


class VehicleState(NamedTuple):
    t_s: float
    pos_ned_m: tuple[float, float, float]  # local NED, z = -height above the ground/home
    vel_ned_ms: tuple[float, float, float] = (0.0, 0.0, 0.0)


class GuidanceParams(NamedTuple):
    cruise_speed_ms: float = 5.0
    min_speed_ms: float = 0.5
    approach_time_s: float = 6.0
    final_alt_m: float = 15.0
    max_alt_m: float = 120.0
    descend_rate_ms: float = 1.0
    descend_start_deg: float = 45.0
    stop_depression_deg: float = 80.0
    stop_count: int = 3
    min_quality: float = 0.2
    window_s: float = 6.0
    min_agreement: float = 0.5  # resultant length of the windowed bearings (1 = all equal)
    descend_for_stop: bool = True  # stop only at final_alt_m (smaller error alt / tan(threshold))
    hold_after_s: float = 4.0
    lost_after_s: float = 45.0


DEFAULT_PARAMS = GuidanceParams()


class GuidanceState(NamedTuple):
    mode: str = "approach"  # approach | hold | located | lost
    recent: tuple[tuple[float, float, float, float], ...] = ()  # (t_s, bearing, depression, quality)
    high_count: int = 0
    last_estimate_s: float | None = None
    started_s: float | None = None
    target_ned_m: tuple[float, float] | None = None
    uncertainty_m: float | None = None

    @staticmethod
    def initial() -> GuidanceState:
        return GuidanceState()


class Command(NamedTuple):
    kind: str  # "velocity" | "hold" | "located" | "lost"
    vel_ned_ms: tuple[float, float, float]
    yaw_rad: float | None
    reason: str = ""
    target_ned_m: tuple[float, float] | None = None
    uncertainty_m: float | None = None
    bearing_rad: float | None = None
    depression_rad: float | None = None


def guidance_init() -> GuidanceState:
    return GuidanceState()


def fuse(recent, now_s: float, window_s: float) -> tuple[float, float, float] | None:
    """(bearing, depression, agreement) of the estimates in the window; None when there are none."""
    sel = [(b, d, q) for (t, b, d, q) in recent if now_s - t <= window_s]
    if not sel:
        return None
    w = np.array([q for _, _, q in sel], float) + 1e-9
    b = np.array([x for x, _, _ in sel], float)
    d = np.array([x for _, x, _ in sel], float)
    c, s = float(np.sum(w * np.cos(b))), float(np.sum(w * np.sin(b)))
    agreement = math.hypot(c, s) / float(np.sum(w))
    return math.atan2(s, c) % (2 * math.pi), float(np.sum(w * d) / np.sum(w)), agreement


def guidance_step(state: GuidanceState, estimate: Estimate | None, vehicle: VehicleState,
                  params: GuidanceParams = DEFAULT_PARAMS) -> tuple[GuidanceState, Command]:
    """One guidance tick (pure): returns the new state and the command to send (see module docstring)."""
    p = params
    now = float(vehicle.t_s)
    n, e, d = (float(x) for x in vehicle.pos_ned_m)
    alt = -d
    zero = (0.0, 0.0, 0.0)
    if state.mode == "located":
        return state, Command("located", zero, None, "located", state.target_ned_m, state.uncertainty_m)
    started = state.started_s if state.started_s is not None else now
    recent = state.recent
    high = state.high_count
    last = state.last_estimate_s
    stop_rad = math.radians(p.stop_depression_deg)
    if estimate is not None and estimate.quality >= p.min_quality and all(
            math.isfinite(x) for x in (estimate.bearing_rad, estimate.depression_rad)):
        recent = tuple(r for r in recent if now - r[0] <= p.window_s) + (
            (float(estimate.t_s), float(estimate.bearing_rad), float(estimate.depression_rad),
             float(estimate.quality)),)
        last = float(estimate.t_s)
        high = high + 1 if estimate.depression_rad >= stop_rad else 0
    st = state._replace(recent=recent, high_count=high, last_estimate_s=last, started_s=started)
    above_final = p.descend_for_stop and alt > p.final_alt_m + 1.0
    if high >= p.stop_count and not above_final:
        sel = recent[-p.stop_count:]
        b = math.atan2(sum(math.sin(r[1]) for r in sel), sum(math.cos(r[1]) for r in sel))
        dep = sum(r[2] for r in sel) / len(sel)
        off = alt / math.tan(dep) if dep < math.pi / 2 - 1e-6 else 0.0
        target = (n + off * math.cos(b), e + off * math.sin(b))
        unc = alt / math.tan(stop_rad)
        st = st._replace(mode="located", target_ned_m=target, uncertainty_m=unc)
        return st, Command("located", zero, None, f"depression >= {p.stop_depression_deg:g} deg for "
                           f"{p.stop_count} estimates", target, unc, b, dep)
    since = now - (last if last is not None else started)
    if since > p.lost_after_s:
        return st._replace(mode="lost"), Command("lost", zero, None, f"no estimate for {since:.0f} s")
    if last is None or since > p.hold_after_s:
        return st._replace(mode="hold"), Command("hold", zero, None, f"no estimate for {since:.1f} s")
    f = fuse(recent, now, p.window_s)
    if f is None:
        return st._replace(mode="hold"), Command("hold", zero, None, "no recent estimate")
    bearing, dep, agreement = f
    if agreement < p.min_agreement:
        return st._replace(mode="hold"), Command("hold", zero, None, f"estimates disagree (agreement {agreement:.2f})",
                                                 bearing_rad=bearing, depression_rad=dep)
    ground_m = alt / math.tan(dep) if dep > 1e-3 else float("inf")
    speed = min(p.cruise_speed_ms, max(p.min_speed_ms, ground_m / p.approach_time_s))
    vd = 0.0
    if dep >= math.radians(p.descend_start_deg) and alt > p.final_alt_m + 0.5:
        vd = min(p.descend_rate_ms, alt - p.final_alt_m)
        # glide: arrive over the target no earlier than at the final altitude; above it at the stop
        # depression, hover down
        t_desc = (alt - p.final_alt_m) / p.descend_rate_ms
        speed = 0.0 if high > 0 else min(speed, max(p.min_speed_ms, ground_m / t_desc))
    elif alt > p.max_alt_m:
        vd = min(p.descend_rate_ms, alt - p.max_alt_m)
    vel = (speed * math.cos(bearing), speed * math.sin(bearing), vd)
    return st._replace(mode="approach"), Command("velocity", vel, bearing, "approach", bearing_rad=bearing,
                                                 depression_rad=dep)


class TargetQueue:
    """Several targets: guide to one at a time (first heard first), then exploration resumes.

    ``add(id, t_s)`` when a target is heard/proven; ``active`` is the one being guided to;
    ``done(id, located)`` finishes it; ``exploring`` is True when nothing is left to guide to."""

    def __init__(self) -> None:
        self.order: list[str] = []
        self.status: dict[str, str] = {}  # queued | active | located | lost
        self.results: dict[str, dict] = {}

    def add(self, target_id: str, t_s: float = 0.0) -> None:
        if target_id not in self.status:
            self.order.append(target_id)
            self.status[target_id] = "queued"
        elif self.status[target_id] == "lost":  # heard again: try again
            self.status[target_id] = "queued"

    @property
    def active(self) -> str | None:
        for t in self.order:
            if self.status[t] == "active":
                return t
        for t in self.order:
            if self.status[t] == "queued":
                self.status[t] = "active"
                return t
        return None

    @property
    def exploring(self) -> bool:
        return all(s in ("located", "lost") for s in self.status.values())

    def done(self, target_id: str, located: bool, **result) -> None:
        self.status[target_id] = "located" if located else "lost"
        self.results[target_id] = result
