"""Glue between the mission loop and the flight stage: the survey, the guidance parameters and inputs.

The decisions themselves are ``wi2sar.flight``'s: the exploration is ``flight.planner.survey_plan`` uploaded as
a MAVLink mission (``flight.exports.mission_items``) and flown in AUTO; the guided phase is
``flight.guidance.guidance_step`` fed with the mission's fused world-frame estimates; several targets go
through ``flight.guidance.TargetQueue``. This module only converts between the two.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wi2sar.flight.guidance import Estimate, GuidanceParams, VehicleState

MIN_QUALITY = 0.35  # fused posterior mass in the 30-deg cap around its mode needed to act on an estimate
# (60-80 m out, bearing error median 24 deg at cap mass >= 0.3, 26 deg at >= 0.5 and >= 0.7: no reason to wait)
# proximity from the link (best-chain RSS level of the last 8 s of snapshots, wi2sar.mission.estimation.Fusion):
# overhead at 25 m under the forest canopy the level is -71 dBm (median, 10th pct -76) against -83..-87 dBm
# 45-80 m away (90th pct -78..-80; 20 seeds of design/scenarios/paper-forest-trial.toml, design/mission_study.md)
NEAR_MARGIN_DB = 15.0  # a high depression counts toward the stop only this far above the sensitivity ...
NEAR_BELOW_PEAK_DB = 12.0  # ... and within this of the strongest level heard on the approach
DESCEND_MARGIN_DB = 12.0  # descend for the final approach only this far above the sensitivity
STOP_WINDOW = 5  # stop_count high depressions among the last 5 estimates (the estimator reads ~75 deg overhead)
COAST_SPEED_MS = 1.0  # a silent spell: fly back to the strongest-link point (climbing back to the survey height)
COAST_S = 10.0  # ... or, never close yet, on along the last bearing for at most 10 s (10 m: far bearings can be wrong)
RETURN_DROP_DB, RETURN_DIST_M = 10.0, 15.0  # link 10 dB off its peak, 15 m from there: wrong way, fly back
DWELL_COUNT, DWELL_DEPRESSION_DEG, DWELL_WINDOW_S = 20, 70.0, 60.0  # circling the phone: stop at the centroid
WINDOW_S = 3.0  # the guidance's own averaging of the (already filtered) fused estimates; 6 s lags near the phone
# an idle phone sends ~1.5 MPDUs/s and many are lost under canopy: hover longer before giving up than the
# flight defaults (4 s / 45 s), so a quiet spell does not send the drone back to the survey
HOLD_AFTER_S, LOST_AFTER_S = 8.0, 60.0
# ... but a far phone (the link never reached the descent level) that went quiet after the coast is found
# sooner by the survey, resumed at the interrupted leg, than by hovering where it was last heard
LOST_FAR_AFTER_S = 25.0
FRESH_S = HOLD_AFTER_S  # a target enters guidance only with an estimate this recent (an older one: hover, lost)
REQUEUE_AFTER_S = 20.0  # a lost target may be approached again after this long (with a fresh estimate)


def survey(sc, spacing_m: float):
    """(SurveyPlan, mission items without takeoff/RTL) of the scenario's search rectangle around its centre.

    Home is the first survey waypoint (the vehicle takes off there in GUIDED, then flies the items in AUTO)."""
    from wi2sar.flight.exports import mission_items
    from wi2sar.flight.planner import survey_plan

    plan = survey_plan(sc.area.center_lat_deg, sc.area.center_lon_deg, width_m=sc.area.width_m,
                       height_m=sc.area.height_m, spacing_m=spacing_m, alt_m=sc.drone.alt_m,
                       speed_ms=sc.drone.speed_ms, sweep_deg=sc.search.sweep_deg)
    lat0, lon0, _ = plan.waypoints_lla[0]
    plan = dataclasses.replace(plan, home_lat_deg=float(lat0), home_lon_deg=float(lon0))
    return plan, mission_items(plan, takeoff=False, rtl=False)


def guidance_params(sc) -> GuidanceParams:
    q = sc.search
    sens = sc.radio.sensitivity_dbm
    return GuidanceParams(cruise_speed_ms=q.guided_speed_ms, stop_depression_deg=q.stop_elevation_deg,
                          stop_count=q.stop_count, final_alt_m=q.final_alt_m, min_quality=MIN_QUALITY,
                          max_alt_m=max(120.0, sc.drone.alt_m + 1.0), hold_after_s=HOLD_AFTER_S,
                          lost_after_s=LOST_AFTER_S, stop_window=max(STOP_WINDOW, q.stop_count),
                          near_rss_dbm=sens + NEAR_MARGIN_DB, near_below_peak_db=NEAR_BELOW_PEAK_DB,
                          descend_rss_dbm=sens + DESCEND_MARGIN_DB, coast_speed_ms=COAST_SPEED_MS,
                          coast_alt_m=sc.drone.alt_m, coast_s=COAST_S, return_drop_db=RETURN_DROP_DB,
                          return_dist_m=RETURN_DIST_M, window_s=WINDOW_S, dwell_count=DWELL_COUNT,
                          dwell_depression_deg=DWELL_DEPRESSION_DEG, dwell_window_s=DWELL_WINDOW_S,
                          lost_far_after_s=LOST_FAR_AFTER_S)


def may_approach(t_s: float, est, lost_until_s: float, located: bool) -> bool:
    """Queue a target for guidance: not located, not in its post-loss pause, and a fused estimate (``t_s``,
    ``quality``) at most ``FRESH_S`` old with ``MIN_QUALITY`` (guidance ignores weaker ones, so entering on a
    stale or weak one only hovers -- the survey leg flies on toward the phone instead)."""
    return (not located and t_s >= lost_until_s and est is not None and t_s - est.t_s <= FRESH_S
            and est.quality >= MIN_QUALITY)


def resume_item(reported_seq: int, first_wp_seq: int) -> int:
    """The mission item an interrupted survey resumes at: the one it was flying to (MISSION_CURRENT; ArduPilot
    itself resumes there on re-entering AUTO), never before the first survey waypoint."""
    return max(int(reported_seq), first_wp_seq)


def estimate(est) -> Estimate:
    """A fused ``WorldEstimate`` as the guidance's ``Estimate``."""
    return Estimate(float(est.bearing_rad), float(est.el_rad), float(est.quality), float(est.t_s),
                    float(est.rss_dbm))


def vehicle_state(t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray, ground_down_m: float) -> VehicleState:
    """Guidance works in height above the ground: z = -(height above the terrain)."""
    return VehicleState(float(t_s), (float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2] - ground_down_m)),
                        tuple(float(x) for x in vel_ned))


def survey_complete(tel, since_s: float, last_seq: int) -> bool:
    """The autopilot reports the AUTO mission done (ArduPilot's 'Mission complete', or the last item reached)."""
    if any(ts >= since_s and "Mission complete" in txt for ts, _, txt in tel.statustexts[-10:]):
        return True
    return tel.mode == "AUTO" and tel.mission_seq > last_seq


def valid(est) -> bool:
    return est is not None and math.isfinite(est.bearing_rad) and math.isfinite(est.el_rad)


__all__ = ["survey", "guidance_params", "estimate", "vehicle_state", "survey_complete", "may_approach",
           "resume_item", "MIN_QUALITY", "REQUEUE_AFTER_S"]
