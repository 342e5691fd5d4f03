"""The mission's vehicle: one interface over the built-in MAVLink vehicle (lock-step, loopback) and a real
autopilot (``--vehicle CONN``), both driven through ``wi2sar.flight.link.AutopilotLink``.

Decisions use only what the autopilot *reports* (:meth:`MavVehicle.reported`); the radio world uses the
truth (:meth:`MavVehicle.truth_pose`) -- for a real autopilot (e.g. ArduPilot SITL) the truth is its report.
All positions are NED metres around the scenario's area centre (a ``LocalFrame``), whatever the home is; for a
real autopilot the scenario is first placed around its home (:func:`placed_center`, :func:`placed_scenario`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from wi2sar.frames import rotation_from_euler

if TYPE_CHECKING:
    from wi2sar.sim.scenario import Scenario

# streams the mission needs (vehicle-time rates): attitude with every radio tick, position at 5 Hz; the
# survey's current item at 2 Hz (the item an interrupted survey resumes at, and 'plan complete')
MISSION_RATES_HZ = {"ATTITUDE": 10.0, "GLOBAL_POSITION_INT": 5.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0,
                    "EKF_STATUS_REPORT": 1.0, "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.2,
                    "MISSION_CURRENT": 2.0}


class Reported(NamedTuple):
    t_s: float
    pos_ned: np.ndarray | None  # (3,) around the area centre (None until the first position)
    rotation: np.ndarray  # (3, 3) body -> NED from the latest ATTITUDE
    vel_ned: np.ndarray
    link_ok: bool
    mode: str | None


def frame_map(src, dst, span_m: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal map between two local frames (``LocalFrame``): dst (north, east) = A @ src (north, east) + b.

    Both are topocentric frames of one ellipsoid, so the map is rigid; it is fitted through three points of
    src's ground plane with pyproj once (the truth pose needs it every step; two transforms per step cost
    more than the vehicle's physics). Off the plane (flight altitude) it differs from projecting the geodetic
    point to the ground by altitude x distance / earth radius: millimetres over a search area.
    """
    pts = np.array([[0.0, 0.0], [span_m, 0.0], [0.0, span_m]])
    lat, lon, _ = src.from_ned(pts[:, 0], pts[:, 1], np.zeros(3))
    n, e, _ = dst.to_ned(lat, lon, np.zeros(3))
    q = np.c_[n, e]
    return (q[1:] - q[0]).T / span_m, q[0]


def placed_center(home_lat_deg: float, home_lon_deg: float, home_ne_m: tuple[float, float],
                  iterations: int = 3) -> tuple[float, float]:
    """The area centre (lat_deg, lon_deg) that puts a vehicle's home at ``home_ne_m`` (north, east metres from
    the centre in the centre's ``LocalFrame``): a fixed point (each step moves the centre by the residual;
    sub-millimetre after two steps over a search area)."""
    from wi2sar.flight.geodesy import LocalFrame

    lat, lon, _ = LocalFrame(home_lat_deg, home_lon_deg, 0.0).from_ned(-home_ne_m[0], -home_ne_m[1], 0.0)
    for _ in range(iterations):
        c = LocalFrame(float(lat), _wrap_lon(float(lon)), 0.0)
        n, e, _ = c.to_ned(home_lat_deg, home_lon_deg, 0.0)
        lat, lon, _ = c.from_ned(n - home_ne_m[0], e - home_ne_m[1], 0.0)
    return float(lat), _wrap_lon(float(lon))


def placed_scenario(sc: Scenario, center_lat_deg: float, center_lon_deg: float) -> Scenario:
    """``sc`` with its area centre moved to (lat, lon); everything given relative to the centre (victims,
    bystanders, vegetation, the survey) keeps its geometry."""
    return dataclasses.replace(sc, area=dataclasses.replace(sc.area, center_lat_deg=float(center_lat_deg),
                                                            center_lon_deg=float(center_lon_deg)))


def _wrap_lon(lon_deg: float) -> float:
    return (lon_deg + 180.0) % 360.0 - 180.0


class MavVehicle:
    """AutopilotLink to the built-in SimVehicle (``conn=None``, lock-step) or to a live autopilot ``conn``."""

    def __init__(self, center_lat_deg: float, center_lon_deg: float, home_ne_m: tuple[float, float] = (0.0, 0.0),
                 conn: str | None = None, log=None, physics_hz: float = 10.0):
        from wi2sar.flight.geodesy import LocalFrame
        from wi2sar.flight.link import AutopilotLink

        self.center = LocalFrame(center_lat_deg, center_lon_deg, 0.0)
        self.server = None
        self.sim = conn is None
        if self.sim:
            from wi2sar.sim.mavlink_server import VehicleServer
            from wi2sar.sim.vehicle import SimVehicle, VehicleParams

            lat, lon, _ = self.center.from_ned(home_ne_m[0], home_ne_m[1], 0.0)
            self.vehicle = SimVehicle(float(lat), float(lon), 0.0, VehicleParams(endurance_s=3600.0))
            self._home_to_center = frame_map(self.vehicle.frame, self.center)
            self.server = VehicleServer(self.vehicle, "tcp:127.0.0.1:0", speedup=None, physics_hz=physics_hz)
            conn = self.server.conn_str
            self.link = AutopilotLink.connect(conn, timeout_s=30, clock=self.server.clock, pump=self.server.pump,
                                              log=log)
        else:
            self.link = AutopilotLink.connect(conn, timeout_s=30, log=log)
        self.conn = conn

    # -- time ------------------------------------------------------------------------------------------------
    def now(self) -> float:
        return self.link.clock()

    def advance(self, dt_s: float) -> None:
        """Lock-step: run the vehicle dt_s; live: wait dt_s of wall time while draining telemetry."""
        if self.server is not None:
            self.server.advance(dt_s)
            self.link.poll()
        else:
            end = time.monotonic() + dt_s
            while time.monotonic() < end:
                self.link.poll()
                time.sleep(0.01)

    # -- start -----------------------------------------------------------------------------------------------
    def start(self, alt_m: float, timeout_s: float = 180.0) -> None:
        """Streams, readiness, GUIDED, arm, takeoff to ``alt_m`` (every wait bounded)."""
        self.ready(timeout_s)
        self.take_off(alt_m)

    def ready(self, timeout_s: float = 180.0) -> None:
        """Streams and readiness (GPS, EKF, home, pre-arm); bounded."""
        self.link.request_streams(MISSION_RATES_HZ)
        self.link.wait_ready(timeout_s)

    def take_off(self, alt_m: float) -> None:
        """GUIDED, arm, takeoff to ``alt_m`` above home (bounded)."""
        self.link.set_mode("GUIDED")
        self.link.arm()
        self.link.takeoff(alt_m)
        self.link.wait_altitude(alt_m, timeout_s=120.0)

    def home(self) -> tuple[float, float]:
        """The autopilot's home (lat_deg, lon_deg): HOME_POSITION, else its current (first) reported position."""
        from wi2sar.flight.link import LinkError

        tel = self.link.telemetry
        if tel.home is not None:
            return float(tel.home[0]), float(tel.home[1])
        if tel.lat_deg is not None:
            return float(tel.lat_deg), float(tel.lon_deg)
        raise LinkError("no HOME_POSITION and no GLOBAL_POSITION_INT yet")

    def place(self, center_lat_deg: float, center_lon_deg: float) -> None:
        """Re-centre the local frame (an external vehicle: before takeoff, once the scenario is placed)."""
        from wi2sar.flight.geodesy import LocalFrame

        if self.server is not None:
            raise ValueError("MavVehicle.place: the built-in vehicle starts at the scenario's home already")
        self.center = LocalFrame(float(center_lat_deg), float(center_lon_deg), 0.0)

    # -- state -----------------------------------------------------------------------------------------------
    def reported(self) -> Reported:
        tel = self.link.telemetry
        pos = None
        if tel.lat_deg is not None:
            n, e, _ = self.center.to_ned(tel.lat_deg, tel.lon_deg, 0.0)
            pos = np.array([float(n), float(e), -(tel.rel_alt_m or 0.0)])
        rot = rotation_from_euler(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
        return Reported(self.now(), pos, np.asarray(rot), np.asarray(tel.vel_ned_ms, float), self.link_ok(), tel.mode)

    def link_ok(self) -> bool:
        hb = self.link.telemetry.last_heartbeat_s
        return hb is not None and self.now() - hb < 3.0

    def truth_pose(self):
        """(pos_ned (3,), R body->NED) of the real vehicle, for the radio world."""
        if self.server is None:
            r = self.reported()
            return (r.pos_ned if r.pos_ned is not None else np.zeros(3)), r.rotation
        with self.server.lock:  # the built-in vehicle's state, mapped from its home frame to the area's
            v = self.server.vehicle
            pos, rot = v.pos.copy(), v.R.copy()
        a, b = self._home_to_center
        ne = a @ pos[:2] + b
        return np.array([float(ne[0]), float(ne[1]), float(pos[2])]), rot

    # -- commands --------------------------------------------------------------------------------------------
    def velocity(self, v_ned: np.ndarray, yaw_rad: float | None = None) -> bool:
        return bool(self.link.send_velocity_ned(float(v_ned[0]), float(v_ned[1]), float(v_ned[2]), yaw_rad))

    def report(self, lat: float, lon: float, uncertainty_m: float, index: int,
               all_targets: tuple | list = ()) -> None:
        """``link.report_target``: STATUSTEXT, NAMED_VALUE_FLOATs and a rally-point marker per located target."""
        try:
            self.link.report_target(lat, lon, uncertainty_m, index, all_targets)
        except Exception:  # noqa: BLE001 -- a GCS marker is best effort; the mission log has the result
            self.link.statustext(f"wi2sar: target {index} at {lat:.6f},{lon:.6f} +-{uncertainty_m:.0f} m")

    def drop_link(self, duration_s: float) -> bool:
        if self.server is None:
            return False
        self.server.drop_link(duration_s)
        return True

    def finish(self) -> None:
        """RTL (best effort) and close."""
        try:
            self.link.rtl(timeout_s=5.0)
        except Exception:  # noqa: BLE001 -- the mission result does not depend on the trip home
            pass
        self.link.close()
        if self.server is not None:
            self.server.close()


__all__ = ["MavVehicle", "Reported", "MISSION_RATES_HZ", "frame_map", "placed_center", "placed_scenario"]
