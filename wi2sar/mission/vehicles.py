"""The mission's vehicle: one interface over the built-in MAVLink vehicle (lock-step, loopback) and a real
autopilot (``--vehicle CONN``: ArduPilot SITL or a vehicle), both driven through ``wi2sar.flight.link.AutopilotLink``.

Decisions use only what the autopilot *reports* (:meth:`MavVehicle.reported`: GLOBAL_POSITION_INT, ATTITUDE,
HOME_POSITION -- the EKF's view); the radio world uses the truth (:meth:`MavVehicle.truth_pose`): the built-in
vehicle's state, SITL's SIM_STATE/SIMSTATE (the simulator's true state), or for a real vehicle its report.
All positions are NED metres around the scenario's area centre (a ``LocalFrame``), whatever the home is; for a
real autopilot the scenario is first placed around its home (:func:`placed_center`, :func:`placed_scenario`).

Time is the autopilot's (:class:`~wi2sar.flight.clock.AutopilotClock`): a SITL at ``--speedup 10`` flies the
mission ten times faster than real time. At start (:meth:`MavVehicle.ready`) the vehicle gets ArduPilot's own
failsafes -- GCS link loss (FS_GCS_ENABLE = RTL after ``GCS_FAILSAFE_TIMEOUT_S``), low battery
(BATT_FS_LOW_ACT = RTL) -- and the onboard ``[limits]`` where ArduPilot has a matching parameter (FENCE_RADIUS,
FENCE_ALT_MAX, BATT_LOW_MAH), each read back and logged. Whoever else changes the mode (pilot, GCS, an autopilot
failsafe or fence) takes the vehicle: the mission stops commanding for good (:meth:`MavVehicle.control` says why),
goes on listening and ends once the vehicle has landed; at the end the mission brings it home (RTL) and waits for
the landing and disarm (:meth:`MavVehicle.finish`). Every refused or unanswered command is in
:meth:`MavVehicle.summary` (``command_failures``) and in the telemetry log.
"""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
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
# SYSTEM_TIME keeps the autopilot's clock fed; SIM_STATE/SIMSTATE (SITL only: optional streams) carry the truth
EXTRA_RATES_HZ = {"SYSTEM_TIME": 2.0, "BATTERY_STATUS": 0.5, "SIM_STATE": 10.0, "SIMSTATE": 10.0}
INSTANT_TRIES = 500  # lock-step answers at once; an unanswered request then lets vehicle time pass (timeouts)
# ArduPilot's GCS failsafe (our heartbeat, sysid 255 = SYSID_MYGCS): a 10 s outage rides through (velocity
# setpoints expire after GUID_TIMEOUT, 3 s, and the vehicle holds; AUTO flies on); after 15 s of silence the
# autopilot brings the vehicle home by itself
GCS_FAILSAFE_TIMEOUT_S = 15.0
FS_RTL = 1  # FS_GCS_ENABLE / FENCE_ACTION: RTL
BATT_FS_RTL = 2  # BATT_FS_LOW_ACT: RTL
FENCE_ALT, FENCE_CIRCLE = 1, 2  # FENCE_TYPE bits
ALT_MARGIN_M = 3.0  # the mission flies at least this far below the [limits] ceiling (ArduPilot's FENCE_ALT_MAX)
DIST_MARGIN_M = 5.0  # ... and plans no waypoint closer than this to the FENCE_RADIUS circle
LAND_TIMEOUT_S = 900.0  # vehicle seconds for the trip home and the landing at the end
LINK_GIVE_UP_S = 60.0  # waiting for the landing ends after this long without the autopilot's heartbeat
EKF_RECOVERED_S = 3.0  # the EKF's position healthy this long after its failsafe LAND: bring the vehicle home
RETURN_MODES = ("RTL", "LAND", "SMART_RTL")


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


def sim_vehicle_params(sc: Scenario, seed: int):
    """The built-in vehicle's :class:`~wi2sar.sim.vehicle.VehicleParams` for scenario ``sc`` and mission ``seed``:
    the ``[drone]`` reporting errors (GPS, attitude; Gauss-Markov) and wind (from ``wind_from_deg``, NED), their
    draws seeded from the mission seed (the same (scenario, seed), the same flight)."""
    from wi2sar.sim.vehicle import VehicleParams

    d = sc.drone
    frm = math.radians(d.wind_from_deg)
    return VehicleParams(endurance_s=3600.0, wind_ned_ms=(-d.wind_ms * math.cos(frm), -d.wind_ms * math.sin(frm), 0.0),
                         gust_ms=d.gust_ms, gps_error_m=d.gps_noise_m, gps_error_vertical_m=d.gps_noise_vertical_m,
                         gps_error_tau_s=d.gps_corr_s, attitude_error_rad=math.radians(d.attitude_noise_deg),
                         yaw_error_rad=math.radians(d.yaw_noise_deg), attitude_error_tau_s=d.attitude_corr_s,
                         seed=int(np.random.SeedSequence([int(seed), 0x7E41]).generate_state(1)[0]))


def _wrap_lon(lon_deg: float) -> float:
    return (lon_deg + 180.0) % 360.0 - 180.0


class MavVehicle:
    """AutopilotLink to the built-in SimVehicle (``conn=None``, lock-step) or to a live autopilot ``conn``.

    ``limits``: the onboard ``[limits]`` (:class:`wi2sar.runtime.onboard.Limits`) or None. ``sim_params``: the
    built-in vehicle's :class:`~wi2sar.sim.vehicle.VehicleParams` (:func:`sim_vehicle_params` of the scenario and
    seed: its reporting errors and wind); None: an error-free, windless vehicle."""

    def __init__(self, center_lat_deg: float, center_lon_deg: float, home_ne_m: tuple[float, float] = (0.0, 0.0),
                 conn: str | None = None, log=None, physics_hz: float = 10.0, limits=None, sim_params=None):
        from wi2sar.flight.geodesy import LocalFrame
        from wi2sar.flight.link import AutopilotLink

        self.center = LocalFrame(center_lat_deg, center_lon_deg, 0.0)
        self.limits = limits
        safety = safety_limits(limits)
        self.server = None
        self.sim = conn is None
        if self.sim:
            from wi2sar.sim.mavlink_server import VehicleServer
            from wi2sar.sim.vehicle import SimVehicle, VehicleParams

            lat, lon, _ = self.center.from_ned(home_ne_m[0], home_ne_m[1], 0.0)
            params = sim_params if sim_params is not None else VehicleParams(endurance_s=3600.0)
            self.vehicle = SimVehicle(float(lat), float(lon), 0.0, params)
            self._home_to_center = frame_map(self.vehicle.frame, self.center)
            self.server = VehicleServer(self.vehicle, "tcp:127.0.0.1:0", speedup=None, physics_hz=physics_hz)
            conn = self.server.conn_str
            self.link = AutopilotLink.connect(conn, timeout_s=30, clock=self.server.clock, pump=self.server.pump,
                                              log=log, limits=safety)
        else:  # the autopilot's own clock (time_boot_ms): a faster SITL is a faster mission
            self.link = AutopilotLink.connect(conn, timeout_s=30, log=log, limits=safety)
        self.conn = conn
        self.autopilot_params: dict[str, float] = {}
        self.survey_speed_ms: float | None = None
        self._t_takeoff: float | None = None
        self._airborne = False
        self._returning: str | None = None  # why the mission no longer commands the vehicle (latched)
        self._ekf_ok_since: float | None = None
        self._ekf_rtl_sent = False
        self._truth_ground_alt_m: float | None = None
        self._landed_result: dict | None = None

    # -- time ------------------------------------------------------------------------------------------------
    def now(self) -> float:
        """The vehicle's clock (s): lock-step virtual time, or the autopilot's time_boot_ms clock."""
        return self.link.clock()

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds of vehicle time pass while draining telemetry (lock-step: run the built-in
        vehicle; live: poll until the autopilot's clock has moved on ``dt_s``, sleeping the wall time that takes
        at its measured rate -- the autopilot's clock runs on while the link is silent)."""
        if self.server is not None:
            self._inject_due()
            self.server.advance(dt_s)
            self.link.poll()
        else:
            end = self.now() + dt_s
            clk = self.link.autopilot_clock
            while True:
                self.link.poll()
                left = end - self.now()
                if left <= 0:
                    break
                time.sleep(min(0.005, max(0.0005, left / (clk.rate if clk is not None else 1.0))))
        self._supervise()

    # -- start -----------------------------------------------------------------------------------------------
    def start(self, alt_m: float, timeout_s: float = 180.0) -> None:
        """Streams, readiness, GUIDED, arm, takeoff to ``alt_m`` (every wait bounded)."""
        self.ready(timeout_s)
        self.take_off(alt_m)

    def ready(self, timeout_s: float = 180.0) -> None:
        """Streams, the autopilot's failsafes and limits (set, read back, logged: while it boots), then readiness
        (GPS, EKF, home, pre-arm); bounded. LinkError when the autopilot refuses any of them."""
        self.link.request_streams(MISSION_RATES_HZ)
        with self._instant():
            self.link.request_streams(EXTRA_RATES_HZ)
            self.configure_autopilot()
        self.link.wait_ready(timeout_s)

    @contextmanager
    def _instant(self):
        """Lock-step: the built-in vehicle answers these requests without its clock moving, so the mission's
        timeline (and every seeded study of it) is the same with or without them. A live autopilot: as is."""
        if self.server is None:
            yield
            return
        pump, tries = self.link.pump, [0]

        def respond() -> None:
            tries[0] += 1
            if tries[0] <= INSTANT_TRIES:
                self.server.advance(0.0)  # read and answer what came in; no physics step
            else:
                pump()

        self.link.pump = respond
        try:
            yield
        finally:
            self.link.pump = pump

    def configure_autopilot(self) -> dict[str, float]:
        """ArduPilot's GCS and battery failsafes (RTL) and the ``[limits]`` it has parameters for; returns the
        values read back (also in :attr:`autopilot_params`, the telemetry log and :meth:`summary`)."""
        params: dict[str, float] = {"FS_GCS_ENABLE": FS_RTL, "FS_GCS_TIMEOUT": GCS_FAILSAFE_TIMEOUT_S,
                                    "BATT_FS_LOW_ACT": BATT_FS_RTL}
        lim = self.limits
        fence = 0
        if lim is not None and lim.max_distance_m is not None:
            params["FENCE_RADIUS"] = lim.max_distance_m
            fence |= FENCE_CIRCLE
        if lim is not None and lim.alt_m is not None:
            params["FENCE_ALT_MAX"] = lim.alt_m
            fence |= FENCE_ALT
        if fence:
            params.update(FENCE_TYPE=fence, FENCE_ACTION=FS_RTL, FENCE_ENABLE=1)
        if lim is not None and lim.min_battery_pct is not None:
            cap = self.link.param_get("BATT_CAPACITY")
            if cap > 0:
                params["BATT_LOW_MAH"] = round(cap * lim.min_battery_pct / 100.0)
            else:
                self.link.log.write("limits", self.now(), note="BATT_CAPACITY 0: min_battery_pct honoured by the "
                                    "mission only (SYS_STATUS battery_remaining)")
        self.autopilot_params = self.link.configure(params)
        self.link.log.write("limits", self.now(), limits=None if lim is None else lim._asdict(),
                            autopilot=self.autopilot_params,
                            companion={"max_radius_m": self.link.limits.max_radius_m,
                                       "max_alt_m": self.link.limits.max_alt_m,
                                       "battery_rtl_pct": self.link.limits.battery_rtl_pct,
                                       "max_flight_time_s": None if lim is None else lim.max_flight_time_s})
        return self.autopilot_params

    def check_altitude(self, alt_m: float) -> None:
        """UserError when ``alt_m`` (above home) is not at least ALT_MARGIN_M under the ``[limits]`` ceiling."""
        from wi2sar.errors import UserError

        lim = self.limits
        if lim is not None and lim.alt_m is not None and alt_m > lim.alt_m - ALT_MARGIN_M:
            raise UserError(f"[limits] alt_m: {lim.alt_m:g} m is the ceiling; the mission flies at {alt_m:g} m and "
                            f"needs {ALT_MARGIN_M:g} m below it (raise alt_m or lower the scenario's altitude)")

    def take_off(self, alt_m: float) -> None:
        """GUIDED, arm, takeoff to ``alt_m`` above home (bounded)."""
        self.check_altitude(alt_m)
        tel = self.link.telemetry
        if tel.sim_alt_m is not None:  # the simulator's ground under the vehicle: truth heights are above it
            self._truth_ground_alt_m = tel.sim_alt_m
        self.link.set_mode("GUIDED")
        self.link.arm()
        self._t_takeoff = self.now()
        self.link.takeoff(alt_m)
        self.link.wait_altitude(alt_m, timeout_s=120.0)
        self._airborne = True

    def start_survey(self, items) -> None:
        """Upload the survey (checked against the ``[limits]`` first: UserError) and fly it in AUTO."""
        from wi2sar.flight.mission_item import CMD_CHANGE_SPEED

        self.check_items(items)
        speeds = [it.param2 for it in items if it.command == CMD_CHANGE_SPEED and it.param2 > 0]
        self.survey_speed_ms = float(speeds[-1]) if speeds else None
        self.link.upload_mission(items)
        self.link.set_mode("AUTO")

    def check_items(self, items) -> None:
        """UserError when a survey item lies outside the ``[limits]`` (distance from home, ceiling)."""
        from wi2sar.errors import UserError

        lim = self.limits
        if lim is None or self.link.frame is None:
            return
        for it in items[1:]:
            if not (it.lat_deg or it.lon_deg):
                continue
            if lim.max_distance_m is not None:
                n, e, _ = self.link.frame.to_ned(it.lat_deg, it.lon_deg, self.link.frame.alt_m)
                d = float(np.hypot(n, e))
                if d > lim.max_distance_m - DIST_MARGIN_M:
                    raise UserError(f"[limits] max_distance_m: survey item {it.seq} is {d:.0f} m from home, beyond "
                                    f"{lim.max_distance_m:g} m less {DIST_MARGIN_M:g} m")
            self.check_altitude(float(it.alt_m))

    def resume_survey(self, seq: int) -> None:
        """Back to the survey at item ``seq``: MAV_CMD_DO_SET_MISSION_CURRENT (acked, MISSION_CURRENT confirms),
        AUTO, and the survey speed again (ArduCopter re-initialises its waypoint speed on entering AUTO)."""
        self.link.set_current_item(seq)
        self.link.set_mode("AUTO")
        if self.survey_speed_ms is not None:
            self.link.set_speed(self.survey_speed_ms)

    def survey_done(self, n_items: int, since_s: float) -> bool:
        """The autopilot reports the survey (``n_items`` items after home) flown to its end since ``since_s``."""
        return self.link.telemetry.mission_complete(n_items, since_s)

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
        """What the autopilot reports (the EKF): position around the area centre, attitude, velocity, link."""
        tel = self.link.telemetry
        pos = None
        if tel.lat_deg is not None:
            n, e, _ = self.center.to_ned(tel.lat_deg, tel.lon_deg, 0.0)
            pos = np.array([float(n), float(e), -(tel.rel_alt_m or 0.0)])
        rot = rotation_from_euler(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
        return Reported(self.now(), pos, np.asarray(rot), np.asarray(tel.vel_ned_ms, float), self.link_ok(), tel.mode)

    def link_ok(self) -> bool:
        """The autopilot's heartbeat within the last 3 s (vehicle time). A live link is drained first: a loop
        busier than the autopilot (SITL at 20x: 3 vehicle seconds are 150 ms of wall) must not read its own
        delay as a lost link. Through a silence the autopilot's clock runs at the wall's pace at most
        (:mod:`wi2sar.flight.clock`), so the heartbeat is also overdue once the wall time since it, at the
        autopilot's last measured pace, is 3 vehicle seconds (SITL at 20x: a 10 s outage is half a wall second)."""
        if self.server is None:
            self.link.poll()
        tel = self.link.telemetry
        hb = tel.last_heartbeat_s
        if hb is None or self.now() - hb >= 3.0:
            return False
        clk = self.link.autopilot_clock
        if self.server is None and clk is not None and tel.last_heartbeat_wall_s is not None:
            return (time.monotonic() - tel.last_heartbeat_wall_s) * clk.rate < 3.0
        return True

    def truth_pose(self):
        """(pos_ned (3,), R body->NED) of the real vehicle, for the radio world: the built-in vehicle's state,
        SITL's SIM_STATE/SIMSTATE (height above the ground it took off from; SIMSTATE alone has no altitude: the
        reported one), else (a real vehicle) its report."""
        if self.server is None:
            tel = self.link.telemetry
            r = self.reported()
            if tel.sim_lat_deg is None:
                return (r.pos_ned if r.pos_ned is not None else np.zeros(3)), r.rotation
            n, e, _ = self.center.to_ned(tel.sim_lat_deg, tel.sim_lon_deg, 0.0)
            if tel.sim_alt_m is not None and self._truth_ground_alt_m is not None:
                d = -(tel.sim_alt_m - self._truth_ground_alt_m)
            else:
                d = -(tel.rel_alt_m or 0.0)
            return np.array([float(n), float(e), float(d)]), np.asarray(rotation_from_euler(*tel.sim_euler_rad))
        with self.server.lock:  # the built-in vehicle's state, mapped from its home frame to the area's
            v = self.server.vehicle
            pos, rot = v.pos.copy(), v.R.copy()
        a, b = self._home_to_center
        ne = a @ pos[:2] + b
        return np.array([float(ne[0]), float(ne[1]), float(pos[2])]), rot

    def control(self) -> str | None:
        """None while the mission commands the vehicle; else why not: someone else took it (pilot, GCS, an
        autopilot failsafe or fence: latched, the mission does not take it back), the mission's own return
        (battery, flight time), or the EKF without a usable position (GPS loss or glitch: until it recovers).
        A lost link is :meth:`link_ok`'s."""
        if self._returning is not None:
            return self._returning
        link = self.link
        if link.rtl_reason is not None:  # the companion's own return (low battery), then disengaged
            self._returning = f"returning home: {link.rtl_reason}"
            return self._returning
        if link.safety_action == "override" and self._airborne:
            self._returning = self._taken(link.monitor_changed_s)
            return self._returning
        ok, why = link.telemetry.position_ok()
        return None if ok else why

    def _taken(self, since_s: float | None) -> str:
        """Who took the vehicle at ``since_s``: the autopilot (its warnings just before: a failsafe, the fence,
        the battery ...) or, without such a warning, the pilot or a GCS."""
        tel, mon = self.link.telemetry, self.link.monitor
        t = since_s if since_s is not None else self.now()
        texts = [x for ts, x in self.link.autopilot_events if t - 10.0 <= ts <= t + 2.0]
        out, fs_s = self.link.last_outage, self.autopilot_params.get("FS_GCS_TIMEOUT")
        if out is not None and fs_s and abs(out[1] - t) < 2.0 and out[1] - out[0] + 3.0 >= fs_s:
            # the mode changed while the link was down for longer than the autopilot's GCS failsafe timeout
            texts.insert(0, f"GCS failsafe: no link for {out[1] - out[0]:.0f} s, FS_GCS_TIMEOUT {fs_s:g} s")
        if texts:
            return f"autopilot took the vehicle: {tel.mode} ({'; '.join(dict.fromkeys(texts))})"
        return f"pilot/GCS took the vehicle: {tel.mode} (the mission was flying {mon.commanded_mode or 'it'})"

    def _supervise(self) -> None:
        """Each step: the flight-time limit, and after ArduPilot's EKF failsafe (LAND where it is), RTL once the
        EKF's position has been healthy again for EKF_RECOVERED_S (the operator's move: the GPS is back)."""
        if not self._airborne or self._landed_result is not None:
            return
        tel = self.link.telemetry
        lim = self.limits
        if (self._returning is None and lim is not None and lim.max_flight_time_s is not None
                and self._t_takeoff is not None and self.now() - self._t_takeoff >= lim.max_flight_time_s):
            self._returning = f"flight time limit {lim.max_flight_time_s:g} s: returning home"
            self.link.log.write("limit", self.now(), what=self._returning)
        if (self._returning is None or self._ekf_rtl_sent or tel.mode != "LAND" or not tel.armed
                or not any("EKF Failsafe" in t for _, t in self.link.autopilot_events[-10:])):
            return
        ok, _ = tel.position_ok()
        if not ok or (tel.rel_alt_m or 0.0) < 3.0:
            self._ekf_ok_since = None
            return
        self._ekf_ok_since = self._ekf_ok_since if self._ekf_ok_since is not None else self.now()
        if self.now() - self._ekf_ok_since >= EKF_RECOVERED_S and self.link_ok():
            from wi2sar.flight.link import LinkError

            self._ekf_rtl_sent = True
            try:
                self.link.rtl()
                self._returning = "EKF position back after the autopilot's EKF failsafe: RTL (not landing where it was)"
            except LinkError:
                pass  # recorded by the link; the autopilot lands where it is
            self.link.log.write("ekf_recovered", self.now(), what=self._returning)

    def stop_reason(self) -> str | None:
        """Why the mission must end now: the vehicle landed and disarmed (whoever brought it down), or the
        flight-time limit is reached (the mission returns home). None otherwise."""
        if not self._airborne:
            return None
        tel = self.link.telemetry
        if _on_ground(tel):
            return f"landed in {tel.mode}" + (f": {self._returning}" if self._returning else "")
        if self._returning is not None and self._returning.startswith("flight time limit"):
            return self._returning
        return None

    # -- commands --------------------------------------------------------------------------------------------
    def velocity(self, v_ned: np.ndarray, yaw_rad: float | None = None) -> bool:
        return bool(self.link.send_velocity_ned(float(v_ned[0]), float(v_ned[1]), float(v_ned[2]), yaw_rad))

    def report(self, lat: float, lon: float, uncertainty_m: float, index: int,
               all_targets: tuple | list = ()) -> None:
        """``link.report_target``: STATUSTEXT and NAMED_VALUE_FLOATs per located target. No rally-point marker:
        ArduPilot's RTL flies to the nearest rally point, so a marker at the victim would land the drone there."""
        try:
            self.link.report_target(lat, lon, uncertainty_m, index, all_targets, marker="none")
        except OSError as exc:  # the socket went away: recorded, the mission log has the result
            self.link.record_failure(f"target {index} report", str(exc))

    def drop_link(self, duration_s: float) -> bool:
        if self.server is None:
            return False
        self.server.drop_link(duration_s)
        return True

    def inject(self, faults, t0_s: float) -> None:
        """The scenario's ``mavlink-loss`` faults (start_s, duration_s in mission time from ``t0_s``), applied by the
        built-in vehicle as its clock passes them (a real autopilot's link fails by itself): fault injection
        belongs to the simulated vehicle, not to the mission loop."""
        self._drops = sorted((t0_s + f.start_s, f.duration_s) for f in faults if f.kind == "mavlink-loss")

    def _inject_due(self) -> None:
        drops = getattr(self, "_drops", None)
        while drops and self.now() >= drops[0][0]:
            start, dur = drops.pop(0)
            if self.drop_link(dur):
                self.link.log.write("fault-injected", self.now(), what=f"MAVLink link dropped for {dur:g} s")

    def finish(self, timeout_s: float = LAND_TIMEOUT_S) -> None:
        """End of the mission: RTL unless someone else flies it or it is already returning or landing, then wait
        (bounded) until it has landed and disarmed; close. Never raises: failures are recorded
        (:meth:`summary`)."""
        from wi2sar.flight.link import LinkError

        tel = self.link.telemetry
        try:
            if self._airborne and tel.armed:
                mine = self._returning is None or self._returning.startswith(("flight time limit", "returning home"))
                if tel.mode in RETURN_MODES:
                    self.link.log.write("finish", self.now(), what=f"already in {tel.mode}")
                elif mine and self.link_ok():
                    self.link.rtl()
                else:
                    self.link.log.write("finish", self.now(),
                                        what=f"not commanding RTL in {tel.mode}: {self._returning}")
                self._wait_landed(timeout_s)
        except LinkError as exc:
            self.link.log.write("error", self.now(), what="finish", error=str(exc))
        finally:
            self._landed_result = self._landing()
            self.link.close()
            if self.server is not None:
                self.server.close()

    def _wait_landed(self, timeout_s: float) -> None:
        """Poll until landed and disarmed; give up (recorded) after ``timeout_s`` or LINK_GIVE_UP_S of silence."""
        t_end = self.now() + timeout_s
        tel = self.link.telemetry
        while True:
            if _on_ground(tel):
                return
            hb = tel.last_heartbeat_s
            silent = hb is None or self.now() - hb > LINK_GIVE_UP_S
            if self.now() > t_end or silent:
                self.link.record_failure("landing", "no link to the autopilot" if silent else
                                         f"not landed and disarmed after {timeout_s:g} s (mode {tel.mode})")
                return
            self.advance(0.5)

    def _landing(self) -> dict:
        tel = self.link.telemetry
        landed = bool(self._airborne and _on_ground(tel))
        dist = None
        if tel.home is not None and tel.lat_deg is not None:
            from wi2sar.flight.geodesy import LocalFrame

            n, e, _ = LocalFrame(*tel.home).to_ned(tel.lat_deg, tel.lon_deg, tel.home[2])
            dist = round(float(np.hypot(n, e)), 2)
        return {"landed": landed, "mode": tel.mode, "armed": tel.armed, "distance_from_home_m": dist}

    def summary(self) -> dict:
        """The flight, for the mission's JSON: landing, who had the vehicle, every command failure, the
        autopilot parameters set and read back, the autopilot's warnings, the clock. ``ok``: every command
        acknowledged and the vehicle landed and disarmed."""
        link = self.link
        landing = self._landed_result or self._landing()
        clk = link.autopilot_clock
        return {
            "ok": not link.failures and landing["landed"],
            **landing,
            "control": self._returning,
            "command_failures": list(link.failures),
            "commands": link.counters["commands"], "commands_accepted": link.counters["commands_accepted"],
            "autopilot_params": dict(self.autopilot_params),
            "autopilot_events": [{"t_s": round(t, 2), "text": x} for t, x in link.autopilot_events[-30:]],
            "clock": "lock-step" if clk is None else "autopilot",
            "clock_rate": None if clk is None else round(clk.rate, 2),
            "bad_messages": link.counters["bad_messages"], "console_lines": link.counters["console_lines"],
        }


def _on_ground(tel) -> bool:
    """Disarmed and on the ground (EXTENDED_SYS_STATE; without it, the height above home under 1 m)."""
    if tel.armed:
        return False
    if tel.landed_state is not None:
        return tel.landed_state == 1  # MAV_LANDED_STATE_ON_GROUND
    return (tel.rel_alt_m or 0.0) < 1.0


def safety_limits(limits):
    """The companion's SafetyLimits from the onboard ``[limits]`` (None: the defaults)."""
    import dataclasses as dc

    from wi2sar.flight.safety import SafetyLimits

    base = SafetyLimits()
    if limits is None:
        return base
    return dc.replace(base, max_radius_m=limits.max_distance_m if limits.max_distance_m is not None
                      else base.max_radius_m,
                      max_alt_m=limits.alt_m if limits.alt_m is not None else base.max_alt_m,
                      battery_rtl_pct=limits.min_battery_pct if limits.min_battery_pct is not None
                      else base.battery_rtl_pct)


__all__ = ["MavVehicle", "Reported", "MISSION_RATES_HZ", "EXTRA_RATES_HZ", "frame_map", "placed_center",
           "placed_scenario", "safety_limits", "GCS_FAILSAFE_TIMEOUT_S"]
