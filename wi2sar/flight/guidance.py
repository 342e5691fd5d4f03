"""Guided search: world-frame direction estimates -> velocity setpoints, as one pure step function.

``guidance_step(state, estimate, vehicle, params) -> (state, command)``; ``estimate`` is None on ticks
without a new estimate. Behaviour:

- fuse the last estimates (quality-weighted circular mean of the bearing over ``window_s``);
- head along the fused bearing; horizontal speed ~ the estimated ground distance ``alt / tan(depression)``
  divided by ``approach_time_s``, within [min_speed_ms, cruise_speed_ms] (slows down as elevation rises);
- descend at ``descend_rate_ms`` toward ``final_alt_m`` once the depression exceeds ``descend_start_deg``,
  gliding so it arrives over the target at the final altitude (hovering down if it gets there early);
- hold (zero velocity) when estimates stop for ``hold_after_s`` or disagree (resultant length below
  ``min_agreement``); give up (``lost``) after ``lost_after_s`` without estimates (``lost_far_after_s`` when
  the link never reached ``descend_rss_dbm``) -> exploration resumes;
- stop when the depression is >= ``stop_depression_deg`` on ``stop_count`` of the last ``stop_window``
  estimates (default: consecutive) and report the mean of their ground points (each ``alt / tan(depression)``
  along its bearing from where it was taken) with uncertainty ``alt / tan(stop_depression)``
  (``../shared/notes/mavlink.md``); or (``dwell_count`` > 0) when ``dwell_count`` estimates within
``dwell_window_s`` were at >= ``dwell_depression_deg`` with a near link: the drone has been circling the phone
(the estimator reads ~75 deg overhead and the bearing lags), so the centroid of where they were taken is the
report, with uncertainty ``alt / tan(dwell_depression)``.

Proximity from the link (estimates that carry ``rss_dbm``, the best-chain RSS level): a high depression only
counts toward the stop, and the descent only starts, when the level is at least ``near_rss_dbm`` /
``descend_rss_dbm`` and within ``near_below_peak_db`` of the strongest level of this approach. Far from the
phone the single estimates scatter and their fusion can read "straight below" at 60 m; the RSS is then 10-15 dB
below what it is overhead, so a weak link vetoes the stop. The level also catches a wrong heading: when it has
dropped ``return_drop_db`` below the approach's peak, more than ``return_dist_m`` from where that peak was heard,
the drone flies back there instead of along the (lagging, or flipped) bearing. With ``coast_speed_ms`` > 0 a silent
spell is flown (a "hold" command with that velocity, climbing back to ``coast_alt_m``) instead of hovered: back to
the peak point when that peak reached ``descend_rss_dbm`` (the phone was close), else on along the last bearing
for at most ``coast_s`` (a single far estimate can point the wrong way).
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
    rss_dbm: float = math.nan  # best-chain RSS level behind the estimate (NaN: unknown, no link checks)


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
    stop_window: int = 0  # stop on stop_count high depressions among the last stop_window (0: consecutive)
    near_rss_dbm: float = -math.inf  # a high depression counts only with the RSS level at least this ...
    near_below_peak_db: float = math.inf  # ... and at most this below the strongest level of the approach
    descend_rss_dbm: float = -math.inf  # start the descent only with the RSS level at least this
    coast_speed_ms: float = 0.0  # silent spell: fly back toward the strongest-link point at this speed (0: hover)
    coast_alt_m: float = 0.0  # silent spell: climb back to at least this height (0: stay)
    coast_s: float = math.inf  # ... on along the last bearing for at most this long (then hover)
    return_drop_db: float = math.inf  # link this far below the approach's peak: fly back to where the peak was
    return_dist_m: float = 15.0  # ... when farther than this from it
    dwell_count: int = 0  # dwell stop (0: off): this many near estimates at >= dwell_depression_deg ...
    dwell_depression_deg: float = 70.0
    dwell_window_s: float = 60.0  # ... within this long: located at the centroid of where they were taken
    lost_far_after_s: float = math.inf  # give up sooner when the link never got near (peak < descend_rss_dbm)


DEFAULT_PARAMS = GuidanceParams()


class GuidanceState(NamedTuple):
    mode: str = "approach"  # approach | hold | located | lost
    recent: tuple[tuple[float, float, float, float], ...] = ()  # (t_s, bearing, depression, quality)
    high_count: int = 0
    last_estimate_s: float | None = None
    started_s: float | None = None
    target_ned_m: tuple[float, float] | None = None
    uncertainty_m: float | None = None
    rss_peak_dbm: float = -math.inf  # strongest RSS level of this approach
    rss_last_dbm: float = math.nan  # RSS level of the last estimate
    peak_ned_m: tuple[float, float] | None = None  # where the drone was when the peak level was heard
    highs: tuple[bool, ...] = ()  # "high and near" flags of the last max(stop_window, stop_count) estimates
    high_est: tuple[tuple[float, float, float, float], ...] = ()  # last stop_count high ones: (bearing,
    # depression, ground point north, east) with the ground point alt / tan(depression) along the bearing
    dwell: tuple[tuple[float, float, float], ...] = ()  # (t_s, north, east) of the near, steep estimates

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


def near(rss_dbm: float, peak_dbm: float, params: GuidanceParams) -> bool:
    """Does the link say the phone is close? (always True without an RSS level)"""
    if not math.isfinite(rss_dbm):
        return True
    return rss_dbm >= params.near_rss_dbm and rss_dbm >= peak_dbm - params.near_below_peak_db


def lost_after(peak_dbm: float, params: GuidanceParams) -> float:
    """Seconds without an estimate before giving up: ``lost_after_s``, or ``lost_far_after_s`` when the
    approach never heard a link good enough to descend on (a far phone gone quiet: the survey finds it
    sooner than hovering does)."""
    if peak_dbm >= params.descend_rss_dbm:
        return params.lost_after_s
    return min(params.lost_after_s, params.lost_far_after_s)


def _toward(point: tuple[float, float] | None, n: float, e: float, min_dist_m: float) -> float | None:
    """Bearing from (n, e) to ``point`` when it is farther than ``min_dist_m``, else None."""
    if point is None or math.hypot(point[0] - n, point[1] - e) <= min_dist_m:
        return None
    return math.atan2(point[1] - e, point[0] - n) % (2 * math.pi)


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
    highs = state.highs
    last = state.last_estimate_s
    peak = state.rss_peak_dbm
    peak_ned = state.peak_ned_m
    rss_last = state.rss_last_dbm
    high_est = state.high_est
    dwell = state.dwell
    stop_rad = math.radians(p.stop_depression_deg)
    window = max(p.stop_window, p.stop_count)
    if estimate is not None and estimate.quality >= p.min_quality and all(
            math.isfinite(x) for x in (estimate.bearing_rad, estimate.depression_rad)):
        recent = tuple(r for r in recent if now - r[0] <= p.window_s) + (
            (float(estimate.t_s), float(estimate.bearing_rad), float(estimate.depression_rad),
             float(estimate.quality)),)
        last = float(estimate.t_s)
        rss_last = float(estimate.rss_dbm)
        if math.isfinite(rss_last) and rss_last > peak:
            peak, peak_ned = rss_last, (n, e)
        is_high = estimate.depression_rad >= stop_rad and near(rss_last, peak, p)
        highs = (highs + (is_high,))[-window:]
        high = high + 1 if is_high else 0
        if p.dwell_count > 0:
            dwell = tuple(x for x in dwell if now - x[0] <= p.dwell_window_s)
            if estimate.depression_rad >= math.radians(p.dwell_depression_deg) and near(rss_last, peak, p):
                dwell = dwell + ((now, n, e),)
        if is_high:
            b, dep = float(estimate.bearing_rad), float(estimate.depression_rad)
            off = alt / math.tan(dep) if dep < math.pi / 2 - 1e-6 else 0.0
            high_est = (high_est + ((b, dep, n + off * math.cos(b), e + off * math.sin(b)),))[-p.stop_count:]
    st = state._replace(recent=recent, high_count=high, last_estimate_s=last, started_s=started, highs=highs,
                        rss_peak_dbm=peak, peak_ned_m=peak_ned, rss_last_dbm=rss_last, high_est=high_est,
                        dwell=dwell)
    above_final = p.descend_for_stop and alt > p.final_alt_m + 1.0
    enough = sum(highs) >= p.stop_count if p.stop_window > p.stop_count else high >= p.stop_count
    if enough and not above_final:
        sel = high_est
        b = math.atan2(sum(math.sin(r[0]) for r in sel), sum(math.cos(r[0]) for r in sel))
        dep = sum(r[1] for r in sel) / len(sel)
        target = (sum(r[2] for r in sel) / len(sel), sum(r[3] for r in sel) / len(sel))
        unc = alt / math.tan(stop_rad)
        st = st._replace(mode="located", target_ned_m=target, uncertainty_m=unc)
        return st, Command("located", zero, None, f"depression >= {p.stop_depression_deg:g} deg for "
                           f"{p.stop_count} estimates", target, unc, b, dep)
    if 0 < p.dwell_count <= len(dwell) and not above_final:
        target = (sum(x[1] for x in dwell) / len(dwell), sum(x[2] for x in dwell) / len(dwell))
        unc = alt / math.tan(math.radians(p.dwell_depression_deg))
        st = st._replace(mode="located", target_ned_m=target, uncertainty_m=unc)
        return st, Command("located", zero, None, f"dwell: depression >= {p.dwell_depression_deg:g} deg on "
                           f"{len(dwell)} near estimates in {p.dwell_window_s:g} s", target, unc)
    since = now - (last if last is not None else started)
    if since > lost_after(peak, p):
        return st._replace(mode="lost"), Command("lost", zero, None, f"no estimate for {since:.0f} s")
    if last is None or since > p.hold_after_s:
        if p.coast_speed_ms > 0 and recent:
            vd = -min(p.descend_rate_ms, p.coast_alt_m - alt) if alt < p.coast_alt_m - 0.5 else 0.0
            # been close (a peak good enough to descend on): back there; never close: on along the last bearing
            back = _toward(peak_ned, n, e, p.return_dist_m) if peak >= p.descend_rss_dbm else None
            if back is not None or since <= p.hold_after_s + p.coast_s:
                b = back if back is not None else recent[-1][1]
                vel = (p.coast_speed_ms * math.cos(b), p.coast_speed_ms * math.sin(b), vd)
                return st._replace(mode="hold"), Command("hold", vel, b, f"coast: no estimate for {since:.1f} s",
                                                         bearing_rad=b)
            if vd:
                return st._replace(mode="hold"), Command("hold", (0.0, 0.0, vd), None,
                                                         f"no estimate for {since:.1f} s")
        return st._replace(mode="hold"), Command("hold", zero, None, f"no estimate for {since:.1f} s")
    f = fuse(recent, now, p.window_s)
    if f is None:
        return st._replace(mode="hold"), Command("hold", zero, None, "no recent estimate")
    bearing, dep, agreement = f
    if agreement < p.min_agreement:
        return st._replace(mode="hold"), Command("hold", zero, None, f"estimates disagree (agreement {agreement:.2f})",
                                                 bearing_rad=bearing, depression_rad=dep)
    if math.isfinite(rss_last) and rss_last < peak - p.return_drop_db:
        back = _toward(peak_ned, n, e, p.return_dist_m)
        if back is not None:  # the link says this is the wrong way: back to where it was strongest
            vel = (p.cruise_speed_ms * math.cos(back), p.cruise_speed_ms * math.sin(back), 0.0)
            return st._replace(mode="approach"), Command("velocity", vel, back, "approach", bearing_rad=back,
                                                         depression_rad=dep)
    ground_m = alt / math.tan(dep) if dep > 1e-3 else float("inf")
    speed = min(p.cruise_speed_ms, max(p.min_speed_ms, ground_m / p.approach_time_s))
    vd = 0.0
    close = not math.isfinite(rss_last) or rss_last >= p.descend_rss_dbm
    if dep >= math.radians(p.descend_start_deg) and alt > p.final_alt_m + 0.5 and close:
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
