"""Safety: geofence/altitude limits checked before any setpoint leaves, and the companion's own failsafes.

``check_setpoint`` refuses a position (or the point a velocity reaches within the vehicle's setpoint
timeout) outside the fence polygon/radius or the altitude band. ``SafetyMonitor.update`` turns telemetry
into one action: ``ok``, ``stop`` (link lost: stop commanding, the vehicle's failsafe owns it), ``rtl``
(low battery) or ``override`` (the pilot/GCS changed mode: stop commanding until re-engaged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class SetpointRefused(ValueError):
    """A setpoint that would leave the geofence or the altitude limits (never sent)."""


@dataclass(frozen=True)
class SafetyLimits:
    """Limits in the local NED frame of the mission (metres, relative to home/LKP).

    ``fence_ned_m``: polygon vertices (K, 2) as (north, east), or None; ``max_radius_m``: circle around the
    origin, or None. Altitudes are heights above home.
    """

    min_alt_m: float = 5.0
    max_alt_m: float = 120.0
    max_radius_m: float | None = 1000.0
    fence_ned_m: tuple[tuple[float, float], ...] | None = None
    max_speed_ms: float = 15.0
    battery_rtl_pct: float = 25.0
    link_timeout_s: float = 3.0
    velocity_horizon_s: float = 3.0  # GUID_TIMEOUT: how far a velocity setpoint can carry the vehicle


def _inside_polygon(pt: tuple[float, float], poly) -> bool:
    """Even-odd rule; hand-written (a few lines) so the flight path needs no geometry library."""
    x, y = pt
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def check_position(limits: SafetyLimits, pos_ned_m) -> None:
    """Raise SetpointRefused when a local NED point (3,) is outside the limits."""
    n, e, d = (float(v) for v in pos_ned_m)
    if not all(math.isfinite(v) for v in (n, e, d)):
        raise SetpointRefused("setpoint not finite")
    alt = -d
    if alt < limits.min_alt_m - 1e-6 or alt > limits.max_alt_m + 1e-6:
        raise SetpointRefused(f"altitude {alt:.1f} m outside [{limits.min_alt_m:g}, {limits.max_alt_m:g}] m")
    if limits.max_radius_m is not None and math.hypot(n, e) > limits.max_radius_m + 1e-6:
        raise SetpointRefused(f"{math.hypot(n, e):.0f} m from home, fence radius {limits.max_radius_m:g} m")
    if limits.fence_ned_m is not None and not _inside_polygon((n, e), limits.fence_ned_m):
        raise SetpointRefused(f"({n:.0f}, {e:.0f}) m NE outside the fence polygon")


def check_setpoint(limits: SafetyLimits, pos_ned_m, vel_ned_ms=None, current_ned_m=None) -> None:
    """Check a position setpoint, or a velocity setpoint from ``current_ned_m`` over the horizon."""
    if vel_ned_ms is None:
        check_position(limits, pos_ned_m)
        return
    v = np.asarray(vel_ned_ms, float)
    if not np.all(np.isfinite(v)):
        raise SetpointRefused("velocity not finite")
    if float(np.linalg.norm(v[:2])) > limits.max_speed_ms + 1e-6:
        raise SetpointRefused(f"speed {np.linalg.norm(v[:2]):.1f} m/s above {limits.max_speed_ms:g} m/s")
    if current_ned_m is None:
        raise SetpointRefused("velocity setpoint without a known position")
    end = np.asarray(current_ned_m, float) + v * limits.velocity_horizon_s
    # only refuse motion that makes things worse: allow moving back inside
    try:
        check_position(limits, end)
    except SetpointRefused:
        try:
            check_position(limits, current_ned_m)
        except SetpointRefused:
            if _violation(limits, end) < _violation(limits, current_ned_m):
                return
        raise


def _violation(limits: SafetyLimits, p) -> float:
    n, e, d = (float(x) for x in p)
    alt = -d
    v = max(0.0, limits.min_alt_m - alt) + max(0.0, alt - limits.max_alt_m)
    if limits.max_radius_m is not None:
        v += max(0.0, math.hypot(n, e) - limits.max_radius_m)
    return v


class SafetyStatus(NamedTuple):
    action: str  # "ok" | "stop" | "rtl" | "override"
    reason: str


class SafetyMonitor:
    """Companion failsafes from telemetry; call :meth:`update` each loop, act on the returned action."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self.commanded_mode: str | None = None
        self.engaged = True
        self.rtl_sent = False

    def engage(self, mode: str | None = None) -> None:
        """(Re-)engage the companion; ``mode`` is the mode it just set (what the pilot may change)."""
        self.engaged = True
        if mode is not None:
            self.commanded_mode = mode

    def update(self, now_s: float, last_heartbeat_s: float | None, mode: str | None, armed: bool,
               battery_pct: float | None) -> SafetyStatus:
        if last_heartbeat_s is None or now_s - last_heartbeat_s > self.limits.link_timeout_s:
            return SafetyStatus("stop", "link lost: no heartbeat for "
                                f"{'ever' if last_heartbeat_s is None else f'{now_s - last_heartbeat_s:.1f} s'}")
        if (self.engaged and self.commanded_mode is not None and mode is not None
                and mode != self.commanded_mode):
            self.engaged = False
            return SafetyStatus("override", f"mode changed to {mode} by pilot/GCS (commanded {self.commanded_mode})")
        if not self.engaged:
            return SafetyStatus("override", "companion disengaged (pilot/GCS override)")
        if armed and battery_pct is not None and 0 <= battery_pct <= self.limits.battery_rtl_pct:
            return SafetyStatus("rtl", f"battery {battery_pct:.0f} % <= {self.limits.battery_rtl_pct:g} %")
        return SafetyStatus("ok", "")
