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

MIN_QUALITY = 0.85  # fused posterior's mean resultant length needed to act on an estimate
# an idle phone sends ~1.5 MPDUs/s and many are lost under canopy: hover longer before giving up than the
# flight defaults (4 s / 45 s), so a quiet spell does not send the drone back to the survey
HOLD_AFTER_S, LOST_AFTER_S = 8.0, 60.0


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
    return GuidanceParams(cruise_speed_ms=q.guided_speed_ms, stop_depression_deg=q.stop_elevation_deg,
                          stop_count=q.stop_count, final_alt_m=q.final_alt_m, min_quality=MIN_QUALITY,
                          max_alt_m=max(120.0, sc.drone.alt_m + 1.0), hold_after_s=HOLD_AFTER_S,
                          lost_after_s=LOST_AFTER_S)


def estimate(est) -> Estimate:
    """A fused ``WorldEstimate`` as the guidance's ``Estimate``."""
    return Estimate(float(est.bearing_rad), float(est.el_rad), float(est.quality), float(est.t_s))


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


__all__ = ["survey", "guidance_params", "estimate", "vehicle_state", "survey_complete", "MIN_QUALITY"]
