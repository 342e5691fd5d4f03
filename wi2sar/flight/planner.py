"""Exploratory-search planner: lawnmower over a rectangle or polygon around the last known position.

``survey_plan`` -> :class:`SurveyPlan` (legs, waypoints in local NED and WGS-84, length, duration, and the
probability of detection per pass for each phone scan mode). Spacing defaults to 2 x the horizontal reliable
range (the paper's rule); speed defaults to the largest speed that keeps a per-pass detection probability
of ``p_target`` for an idle phone (36 s scans), capped by ``max_speed_ms``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wi2sar.flight import coverage, detection
from wi2sar.flight.geodesy import LocalFrame


@dataclass(frozen=True)
class SurveyPlan:
    center_lat_deg: float
    center_lon_deg: float
    home_lat_deg: float
    home_lon_deg: float
    alt_m: float  # above home
    speed_ms: float
    spacing_m: float  # actual leg spacing (<= requested)
    range_m: float  # reliable slant range the detection figures assume
    sweep_deg: float
    area_ne_m: np.ndarray  # (K, 2) area polygon, local (north, east) around the centre
    legs_ne_m: np.ndarray  # (L, 2, 2)
    waypoints_ne_m: np.ndarray  # (P, 2) in flight order
    waypoints_lla: np.ndarray  # (P, 3) lat_deg, lon_deg, alt above home
    area_lonlat: list[tuple[float, float]]
    detection: dict = field(default_factory=dict)
    accel_ms2: float = 2.5
    climb_ms: float = 2.5

    @property
    def frame(self) -> LocalFrame:
        return LocalFrame(self.center_lat_deg, self.center_lon_deg, 0.0)

    @property
    def length_m(self) -> float:
        """Survey track length, first to last waypoint (legs + turns between them)."""
        d = np.diff(self.waypoints_ne_m, axis=0)
        return float(np.sum(np.hypot(d[:, 0], d[:, 1])))

    @property
    def transit_m(self) -> float:
        """Home -> first waypoint plus last waypoint -> home."""
        fr = self.frame
        hn, he, _ = fr.to_ned(self.home_lat_deg, self.home_lon_deg, 0.0)
        h = np.array([hn, he])
        return float(np.hypot(*(self.waypoints_ne_m[0] - h)) + np.hypot(*(self.waypoints_ne_m[-1] - h)))

    @property
    def duration_s(self) -> float:
        """Takeoff to landing estimate: distance / speed, a stop (v/a) per waypoint, climb and descent."""
        v = self.speed_ms
        stops = len(self.waypoints_ne_m) + 1
        return float((self.length_m + self.transit_m) / v + stops * v / self.accel_ms2
                     + self.alt_m / self.climb_ms + min(self.alt_m, 10.0) / 0.5 + max(self.alt_m - 10.0, 0) / 1.5)

    def summary(self) -> dict:
        return {
            "legs": int(len(self.legs_ne_m)),
            "waypoints": int(len(self.waypoints_ne_m)),
            "length_m": round(self.length_m, 1),
            "transit_m": round(self.transit_m, 1),
            "duration_s": round(self.duration_s, 1),
            "spacing_m": round(self.spacing_m, 2),
            "alt_m": self.alt_m,
            "speed_ms": round(self.speed_ms, 3),
            "range_m": round(self.range_m, 1),
            "sweep_deg": round(self.sweep_deg, 2),
            "area_m2": round(float(_area(self.area_ne_m)), 1),
            "center": [self.center_lat_deg, self.center_lon_deg],
            "detection_probability_per_pass": {k: {kk: round(vv, 4) for kk, vv in v.items()}
                                               for k, v in self.detection.items()},
        }


def _area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


def survey_plan(center_lat_deg: float, center_lon_deg: float, *, width_m: float | None = None,
                height_m: float | None = None, polygon_lonlat: list[tuple[float, float]] | None = None,
                spacing_m: float | None = None, alt_m: float = 30.0, speed_ms: float | None = None,
                range_m: float | None = None, sweep_deg: float | None = None,
                home_lat_deg: float | None = None, home_lon_deg: float | None = None,
                scan_periods_s: dict[str, float] | None = None, p_target: float = 0.9,
                max_speed_ms: float = 10.0, connect_s: float = 1.0) -> SurveyPlan:
    """Plan a lawnmower survey. Rectangle: width_m east-west x height_m north-south, centred on the LKP;
    or ``polygon_lonlat`` [(lon, lat), ...]. ``range_m`` is the reliable slant range (None: spacing / 2
    horizontally). Raises ValueError on impossible inputs (the CLI turns them into UserErrors)."""
    if not alt_m > 0:
        raise ValueError("alt_m: expected a positive altitude in metres")
    frame = LocalFrame(center_lat_deg, center_lon_deg, 0.0)
    if polygon_lonlat is not None:
        pts = [(float(lo), float(la)) for lo, la in polygon_lonlat]
        n, e, _ = frame.to_ned([p[1] for p in pts], [p[0] for p in pts], 0.0)
        area = np.stack([np.atleast_1d(n), np.atleast_1d(e)], axis=1)
        if len(area) < 3:
            raise ValueError("polygon: expected at least 3 vertices")
    else:
        if not (width_m and height_m and width_m > 0 and height_m > 0):
            raise ValueError("width_m/height_m: expected positive sizes in metres (or a polygon)")
        hw, hh = width_m / 2, height_m / 2
        area = np.array([[-hh, -hw], [-hh, hw], [hh, hw], [hh, -hw]], float)
    if spacing_m is None:
        if range_m is None:
            raise ValueError("spacing_m: give a spacing or a reliable range")
        spacing_m = detection.choose_spacing_m(range_m, alt_m)
        if spacing_m <= 0:
            raise ValueError(f"range_m {range_m:g} does not reach the ground from alt_m {alt_m:g}")
    if not spacing_m > 0:
        raise ValueError("spacing_m: expected a positive spacing in metres")
    if range_m is None:
        range_m = math.hypot(spacing_m / 2, alt_m)
    cov = coverage.lawnmower(area, spacing_m, sweep_deg)
    periods = scan_periods_s or detection.SCAN_PERIODS_S
    if speed_ms is None:
        T = periods.get("idle", next(iter(periods.values())))
        speed_ms = detection.max_speed_ms(range_m, alt_m, cov.spacing_m, T, p_target, connect_s,
                                          v_max_ms=max_speed_ms)
        if speed_ms <= 0:
            raise ValueError(f"no speed reaches detection probability {p_target:g} at this spacing/range; "
                             "lower the spacing or the altitude")
    if not speed_ms > 0:
        raise ValueError("speed_ms: expected a positive speed in m/s")
    det = detection.detection_table(range_m, alt_m, cov.spacing_m, speed_ms, periods, connect_s=connect_s)
    lat, lon, _ = frame.from_ned(cov.path_ne_m[:, 0], cov.path_ne_m[:, 1], 0.0)
    wps = np.stack([np.atleast_1d(lat), np.atleast_1d(lon), np.full(len(cov.path_ne_m), float(alt_m))], axis=1)
    alat, alon, _ = frame.from_ned(area[:, 0], area[:, 1], 0.0)
    return SurveyPlan(center_lat_deg, center_lon_deg,
                      center_lat_deg if home_lat_deg is None else home_lat_deg,
                      center_lon_deg if home_lon_deg is None else home_lon_deg,
                      float(alt_m), float(speed_ms), cov.spacing_m, float(range_m), cov.sweep_deg, area, cov.legs_ne_m,
                      cov.path_ne_m, wps,
                      [(float(a), float(b)) for a, b in zip(np.atleast_1d(alon), np.atleast_1d(alat), strict=True)],
                      det)
