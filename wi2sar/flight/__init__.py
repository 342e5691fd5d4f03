"""Flight: geodesy, survey planning, guidance and the MAVLink autopilot link (issue 6).

Public API (stable; lazily imported so ``import wi2sar.flight`` stays cheap):

Geodesy (``geodesy.py``, pyproj WGS-84)::

    frame = LocalFrame(lat_deg, lon_deg, alt_m=0.0)       # reference: last known position / home
    n_m, e_m, d_m = frame.to_ned(lat_deg, lon_deg, alt_m)  # arrays broadcast
    lat_deg, lon_deg, alt_m = frame.from_ned(n_m, e_m, d_m)
    frame.to_enu(...), frame.from_enu(...)
    AttitudeBuffer(maxlen).add(time_boot_ms, quat_wxyz) ; .nearest(time_boot_ms) -> (dt_ms, R body->NED)
    lens_to_world(az_rad, el_rad, mount_rotation_deg, R_body_ned) -> (bearing_rad, depression_rad)

Exploratory search (``coverage.py``, ``detection.py``, ``planner.py``)::

    plan = survey_plan(center_lat_deg, center_lon_deg, width_m=, height_m=, spacing_m=, alt_m=, speed_ms=,
                       polygon_lonlat=None, range_m=None, scan_periods_s=SCAN_PERIODS_S)  -> SurveyPlan
    plan.waypoints_ned (N, 3), plan.waypoints_lla (N, 3), plan.legs, plan.length_m, plan.duration_s,
    plan.detection (per scan mode: probability of detection per pass), plan.summary() -> JSON dict
    choose_spacing_m(range_m, alt_m); max_speed_ms(range_m, alt_m, spacing_m, scan_period_s, p_min)

Exports (``exports.py``)::

    mission_items(plan) -> list[MissionItem]   (item 0 = home, 1 = takeoff, waypoints, RTL)
    write_plan(path, plan) -> .plan | .geojson | .kml by suffix ; read_plan(path) -> list[MissionItem]
    read_polygon(path) -> [(lon_deg, lat_deg), ...] from GeoJSON or KML

Guided search (``guidance.py``; a pure step function over a NamedTuple state)::

    state = GuidanceState.initial()        # or guidance_init()
    state, cmd = guidance_step(state, Estimate(bearing_rad, depression_rad, quality, t_s),
                               VehicleState(t_s, pos_ned_m, vel_ned_ms, alt_agl_m), GuidanceParams())
    # estimate may be None (no new estimate this tick). cmd: Command(kind, vel_ned_ms, pos_ned_m, yaw_rad, ...)
    # kind in {"velocity", "hold", "located"}; on "located": cmd.target_ned_m, cmd.uncertainty_m.
    TargetQueue: several targets, then exploration resumes.

Autopilot link (``link.py``, pymavlink)::

    link = AutopilotLink.connect("tcp:127.0.0.1:5760" | "udpout:..." | "/dev/ttyACM0,57600", timeout_s=30,
                                 clock=None, pump=None, log=None)
    link.request_streams(rates_hz) ; link.wait_ready(timeout_s) -> Readiness(ok, reasons)
    link.set_mode("GUIDED") ; link.arm() ; link.takeoff(alt_m) ; link.wait_altitude(alt_m, timeout_s)
    link.send_position(lat, lon, rel_alt_m) ; link.send_velocity_ned(vn, ve, vd, yaw_rad=None)
    link.upload_mission(items, timeout_s) ; link.rtl() ; link.land() ; link.wait_landed(timeout_s)
    link.poll() -> drains telemetry into link.telemetry (Telemetry: position, attitude by time_boot_ms, ...)
    link.statustext(text) ; link.report_target(lat, lon, uncertainty_m, index)

Safety (``safety.py``)::

    SafetyLimits(...) ; check_setpoint(limits, frame, lat, lon, alt) -> None or raises SetpointRefused
    SafetyMonitor.update(telemetry, now_s) -> SafetyStatus(action in {"ok", "stop", "rtl", "override"}, reason)

Simulated vehicle (``wi2sar/sim/vehicle.py``, ``wi2sar/sim/mavlink_server.py``)::

    vehicle = SimVehicle(home_lat_deg, home_lon_deg, home_alt_m, VehicleParams(...)); vehicle.step(dt_s)
    server = VehicleServer(vehicle, "tcp:127.0.0.1:0", speedup=50.0).start()   # thread, or
    server = VehicleServer(vehicle, "tcp:127.0.0.1:0", speedup=None)           # lock-step: server.advance(dt_s)
    server.conn_str -> "tcp:127.0.0.1:PORT"; vehicle.truth() -> VehicleTruth

Flying a survey (``fly.py``)::

    fly_survey(link, items, timeout_s, log=None) -> dict(flown_m, duration_s, max_cross_track_m, ...)
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "LocalFrame": "geodesy",
    "AttitudeBuffer": "geodesy",
    "lens_to_world": "geodesy",
    "SurveyPlan": "planner",
    "survey_plan": "planner",
    "choose_spacing_m": "detection",
    "max_speed_ms": "detection",
    "SCAN_PERIODS_S": "detection",
    "pass_detection_probability": "detection",
    "MissionItem": "exports",
    "mission_items": "exports",
    "write_plan": "exports",
    "read_plan": "exports",
    "read_polygon": "exports",
    "Estimate": "guidance",
    "VehicleState": "guidance",
    "GuidanceParams": "guidance",
    "GuidanceState": "guidance",
    "Command": "guidance",
    "guidance_step": "guidance",
    "TargetQueue": "guidance",
    "AutopilotLink": "link",
    "LinkError": "link",
    "Readiness": "link",
    "SafetyLimits": "safety",
    "SafetyMonitor": "safety",
    "SetpointRefused": "safety",
    "check_setpoint": "safety",
    "TelemetryLog": "telemetry_log",
    "fly_survey": "fly",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"wi2sar.flight.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'wi2sar.flight' has no attribute {name!r}")
