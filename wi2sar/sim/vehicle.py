"""Built-in simulated multicopter: ArduCopter-like modes, arming, takeoff, guided setpoints, missions, RTL.

A kinematic point mass with acceleration/tilt limits and quadratic drag, on an explicit virtual clock
(:meth:`SimVehicle.step`). Its attitude follows the thrust vector, so it pitches into accelerations and
into the drag of a fast leg (the radio world must rotate directions with it). The MAVLink side lives in
``wi2sar.sim.mavlink_server``; this module only knows the autopilot's rules (what ArduCopter 4.x accepts,
refuses and does by itself: velocity setpoint timeout, auto-disarm, mission sequencing, failsafes).
Hand-written because no Python ArduPilot model exists that runs >= 100x real time in-process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from wi2sar.flight.geodesy import LocalFrame
from wi2sar.frames import rotation_from_euler

G_MS2 = 9.80665

# ArduCopter custom modes (HEARTBEAT.custom_mode)
MODES: dict[str, int] = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                         "RTL": 6, "CIRCLE": 7, "LAND": 9, "POSHOLD": 16, "BRAKE": 17, "SMART_RTL": 21}
MODE_NAMES: dict[int, str] = {v: k for k, v in MODES.items()}
ARMABLE_MODES = {"STABILIZE", "ACRO", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD"}

# MAVLink command ids / results used by the rules below (numbers from the MAVLink common set)
CMD_NAV_WAYPOINT, CMD_NAV_RTL, CMD_NAV_LAND, CMD_NAV_TAKEOFF = 16, 20, 21, 22
CMD_DO_CHANGE_SPEED = 178
RESULT_ACCEPTED, RESULT_TEMP_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class VehicleParams:
    """Autopilot/airframe parameters (ArduCopter names in comments; SI units)."""

    max_speed_ms: float = 10.0  # WPNAV_SPEED
    accel_ms2: float = 2.5  # WPNAV_ACCEL
    climb_ms: float = 2.5  # WPNAV_SPEED_UP
    descent_ms: float = 1.5  # WPNAV_SPEED_DN
    land_speed_ms: float = 0.5  # LAND_SPEED (final 10 m)
    wp_radius_m: float = 2.0  # WPNAV_RADIUS
    rtl_alt_m: float = 15.0  # RTL_ALT
    max_tilt_deg: float = 30.0  # ANGLE_MAX
    yaw_rate_dps: float = 90.0
    drag_per_m: float = 0.03  # quadratic drag coefficient: a_drag = k v |v| (about 17 deg tilt at 10 m/s)
    guided_timeout_s: float = 3.0  # GUID_TIMEOUT: velocity setpoints expire
    gps_fix_after_s: float = 15.0  # vehicle time until GPS 3D fix
    ready_after_s: float = 42.0  # until EKF absolute position + pre-arm checks pass (ArduCopter SITL: ~42 s)
    disarm_delay_s: float = 10.0  # DISARM_DELAY: armed on the ground without taking off
    endurance_s: float = 1800.0  # armed time from 100 % to 0 % battery
    batt_low_pct: float | None = None  # BATT_LOW failsafe -> RTL (None: off)
    gcs_failsafe: str = "none"  # FS_GCS_ENABLE: "none", "rtl" or "rtl_unless_auto"
    gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT
    wind_ned_ms: tuple[float, float, float] = (0.0, 0.0, 0.0)  # steady wind: the vehicle leans into it
    gust_ms: float = 0.0  # std per horizontal axis of the gusts about it (Gauss-Markov, gust_tau_s)
    gust_tau_s: float = 8.0
    wind_est_tau_s: float = 2.0  # the controller learns the wind's drag this fast (it drifts until then)
    gps_error_m: float = 0.0  # std per horizontal axis of the reported position's error (Gauss-Markov)
    gps_error_tau_s: float = 60.0
    gps_error_vertical_m: float | None = None  # None: half of gps_error_m
    attitude_error_rad: float = 0.0  # std of the reported roll and pitch errors (Gauss-Markov)
    yaw_error_rad: float = 0.0  # std of the reported yaw error
    attitude_error_tau_s: float = 0.2
    seed: int = 0


class VehicleTruth(NamedTuple):
    """The vehicle's true state at virtual time ``t_s`` (for the radio world)."""

    t_s: float
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL (home_alt_m + height above home)
    rel_alt_m: float
    pos_ned_m: np.ndarray  # (3,) relative to home
    vel_ned_ms: np.ndarray  # (3,)
    accel_ned_ms2: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,) body(FRD) -> NED
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    armed: bool
    mode: str
    landed: bool


@dataclass
class MissionCmd:
    seq: int
    command: int
    frame: int
    params: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float  # as given in ``frame`` (relative for 3/6, AMSL for 0/5)


@dataclass
class SimVehicle:
    """Kinematic multicopter at home (lat, lon, alt AMSL), on the ground, disarmed, at t = 0."""

    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float = 0.0
    params: VehicleParams = field(default_factory=VehicleParams)
    boot_ms: int = 1000

    def __post_init__(self) -> None:
        self.frame = LocalFrame(self.home_lat_deg, self.home_lon_deg, self.home_alt_m)
        self._ne_cache: dict[tuple[float, float, float], tuple[float, float]] = {}
        self.t_s = 0.0
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.acc = np.zeros(3)
        self.yaw = 0.0
        self.yaw_target: float | None = None
        self.R = np.eye(3)
        self.rates = np.zeros(3)
        self.armed = False
        self.mode = "STABILIZE"
        self.landed = True
        self.armed_on_ground_s = 0.0
        self.flight_s = 0.0
        self.battery_pct_override: float | None = None
        self.home_set = False
        self.takeoff_alt_m: float | None = None
        self.guided_pos: np.ndarray | None = None
        self.guided_vel: np.ndarray | None = None
        self.guided_vel_t = -1e9
        self.speed_ms = self.params.max_speed_ms
        self.mission: list[MissionCmd] = []  # index 0 = home
        self.mission_seq = 0
        self.mission_origin: np.ndarray | None = None
        self.mission_reached: list[int] = []
        self.hold_until_s: float | None = None
        self.rtl_phase = ""
        self.land_xy: np.ndarray | None = None
        self.last_gcs_heartbeat_s: float | None = None
        self.failsafe = ""
        self.statustexts: list[tuple[int, str]] = []  # (severity, text) for the server to send
        self.events: list[tuple[float, str]] = []  # everything the autopilot did by itself
        p = self.params
        # one stream per error process: switching one on leaves the others' draws as they were
        self._rng, self._att_rng, self._gust_rng = (np.random.default_rng(s)
                                                    for s in np.random.SeedSequence(p.seed).spawn(3))
        self.gps_sd = np.array([p.gps_error_m, p.gps_error_m,
                                0.5 * p.gps_error_m if p.gps_error_vertical_m is None else p.gps_error_vertical_m])
        self.att_sd = np.array([p.attitude_error_rad, p.attitude_error_rad, p.yaw_error_rad])
        self.gust_sd = np.array([p.gust_ms, p.gust_ms, 0.0])
        self.gps_err = self._rng.normal(0.0, 1.0, 3) * self.gps_sd  # stationary from the start
        self.att_err = self._att_rng.normal(0.0, 1.0, 3) * self.att_sd  # (roll, pitch, yaw) rad
        self.gust = self._gust_rng.normal(0.0, 1.0, 3) * self.gust_sd
        self.wind = np.asarray(p.wind_ned_ms, float) + self.gust  # true wind now (NED m/s)
        self.wind_est = np.zeros(3)  # the controller's estimate (learnt in the air)
        self._steps = 0  # physics steps so far: the reported values below are kept for the step they were made in
        self._reported: dict[str, object] = {}
        self._reported_step = 0

    # ------------------------------------------------------------------ readiness
    @property
    def gps_fix_type(self) -> int:
        return 3 if self.t_s >= self.params.gps_fix_after_s else 1

    @property
    def ekf_ok(self) -> bool:
        return self.t_s >= self.params.ready_after_s

    def prearm_failures(self) -> list[str]:
        out = []
        if self.gps_fix_type < 3:
            out.append("GPS 1: Bad fix")
        if not self.ekf_ok:
            out.append("EKF3 waiting for GPS config data" if self.gps_fix_type >= 3 else "Need Position Estimate")
        if not self.home_set:
            out.append("AHRS: waiting for home")
        return out

    @property
    def battery_pct(self) -> float:
        if self.battery_pct_override is not None:
            return self.battery_pct_override
        return max(0.0, 100.0 * (1.0 - self.flight_s / self.params.endurance_s))

    @property
    def time_boot_ms(self) -> int:
        return self.boot_ms + int(round(self.t_s * 1000.0))

    # ------------------------------------------------------------------ commands (return MAV_RESULT)
    def _text(self, text: str, severity: int = 6) -> None:
        self.statustexts.append((severity, text))
        self.events.append((self.t_s, text))

    def set_mode(self, mode: str) -> int:
        mode = mode.upper()
        if mode not in MODES:
            return RESULT_UNSUPPORTED
        if mode in ("GUIDED", "AUTO", "RTL", "LOITER", "POSHOLD") and not self.ekf_ok:
            self._text(f"Flight mode change failed: {mode} requires position", 4)
            return RESULT_FAILED
        if mode == "AUTO":
            nav = [c for c in self.mission[1:]]
            if not nav:
                self._text("Flight mode change failed: AUTO requires a mission", 4)
                return RESULT_FAILED
            if self.armed and self.landed and nav[0].command != CMD_NAV_TAKEOFF:
                self._text("Auto: Missing Takeoff Cmd", 4)
                return RESULT_FAILED
        if mode == self.mode:
            return RESULT_ACCEPTED
        self._enter(mode)
        return RESULT_ACCEPTED

    def _enter(self, mode: str) -> None:
        self.events.append((self.t_s, f"mode {self.mode} -> {mode}"))
        self.mode = mode
        self.guided_vel = None
        self.guided_pos = None
        self.takeoff_alt_m = None if mode != "GUIDED" else self.takeoff_alt_m
        self.hold_until_s = None
        self.land_xy = None
        if mode == "AUTO":
            if self.mission_seq < 1 or self.mission_seq >= len(self.mission):
                self.mission_seq = 1
            self.mission_origin = self.pos.copy()
        if mode == "RTL":
            self.rtl_phase = "climb"
        if mode in ("LOITER", "POSHOLD", "BRAKE", "ALT_HOLD", "GUIDED"):
            self.guided_pos = self._stopping_point() if not self.landed else None

    def pilot_set_mode(self, mode: str) -> None:
        """Fault injection: the pilot flips the mode switch (or a GCS changes mode) -- always obeyed."""
        self._enter(mode.upper())
        self._text(f"Mode changed by RC to {mode.upper()}")

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return RESULT_ACCEPTED
        if self.mode not in ARMABLE_MODES:
            self._text("Arm: Mode not armable", 3)
            return RESULT_FAILED
        fails = self.prearm_failures()
        if fails and not force:
            for f in fails:
                self._text(f"PreArm: {f}", 3)
            return RESULT_FAILED
        self.armed = True
        self.armed_on_ground_s = 0.0
        self.events.append((self.t_s, "armed"))
        return RESULT_ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return RESULT_ACCEPTED
        if not self.landed and not force:
            self._text("Disarm: vehicle in the air", 3)
            return RESULT_FAILED
        self._disarm("disarmed")
        return RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.takeoff_alt_m = None
        self.vel[:] = 0.0
        self._text(f"Disarming motors ({why})")

    def takeoff(self, alt_m: float) -> int:
        if self.mode != "GUIDED":
            self._text("Takeoff: not in GUIDED", 4)
            return RESULT_FAILED
        if not self.armed:
            self._text("Takeoff: not armed", 4)
            return RESULT_FAILED
        if not self.landed or self.takeoff_alt_m is not None:
            return RESULT_FAILED
        if not (alt_m > 0 and math.isfinite(alt_m)):
            return RESULT_DENIED
        self.takeoff_alt_m = float(alt_m)
        self.landed = False
        self.guided_pos = np.array([self.pos[0], self.pos[1], -float(alt_m)])
        self.events.append((self.t_s, f"takeoff to {alt_m:.1f} m"))
        return RESULT_ACCEPTED

    def set_guided_position(self, pos_ned_m, yaw_rad: float | None = None) -> bool:
        """Position target (NED relative to home). Ignored outside GUIDED or on the ground (as ArduCopter)."""
        if self.mode != "GUIDED" or not self.armed or self.landed:
            return False
        self.guided_pos = np.asarray(pos_ned_m, float).copy()
        self.guided_vel = None
        self.takeoff_alt_m = None
        self.yaw_target = yaw_rad
        return True

    def set_guided_velocity(self, vel_ned_ms, yaw_rad: float | None = None) -> bool:
        if self.mode != "GUIDED" or not self.armed or self.landed:
            return False
        self.guided_vel = np.asarray(vel_ned_ms, float).copy()
        self.guided_vel_t = self.t_s
        self.guided_pos = None
        self.takeoff_alt_m = None
        self.yaw_target = yaw_rad
        return True

    def stop(self, why: str) -> None:
        """What ArduCopter does with a malformed setpoint: stop where it is."""
        self._text(f"Guided: {why}; stopping", 4)
        self.guided_vel = None
        if not self.landed:
            self.guided_pos = self._stopping_point()

    def _stopping_point(self) -> np.ndarray:
        """Where braking at the acceleration limit ends (ArduCopter's stopping point)."""
        v = self.vel.copy()
        v[2] = 0.0
        return self.pos + v * np.linalg.norm(v) / (2.0 * self.params.accel_ms2)

    def set_mission(self, items: list[MissionCmd]) -> None:
        self.mission = list(items)
        self.mission_seq = 1 if len(items) > 1 else 0
        self.mission_reached = []
        self._auto_rtl_phase = "climb"

    def set_current(self, seq: int) -> bool:
        if 0 < seq < len(self.mission):
            self.mission_seq = seq
            self.mission_origin = self.pos.copy()
            return True
        return False

    def gcs_heartbeat(self) -> None:
        self.last_gcs_heartbeat_s = self.t_s
        if self.failsafe == "gcs":
            self.failsafe = ""
            self._text("GCS Failsafe Cleared")

    # ------------------------------------------------------------------ dynamics
    def step(self, dt_s: float) -> None:
        """Advance the virtual clock by dt_s (keep dt_s <= 0.05 s for smooth attitude)."""
        p = self.params
        if self.ekf_ok and self.gps_fix_type >= 3 and not self.home_set:
            self.home_set = True
            self._text("EKF3 IMU0 is using GPS")
        self._failsafes()
        v_des = self._desired_velocity()
        # acceleration-limited velocity tracking (horizontal and vertical separately); scalar math for speed
        tau = max(dt_s, 0.25)
        ax = (float(v_des[0]) - float(self.vel[0])) / tau
        ay = (float(v_des[1]) - float(self.vel[1])) / tau
        az = (float(v_des[2]) - float(self.vel[2])) / tau
        n = math.hypot(ax, ay)
        if n > p.accel_ms2:
            ax, ay = ax * p.accel_ms2 / n, ay * p.accel_ms2 / n
        az = min(max(az, -p.accel_ms2), p.accel_ms2)
        if not self.landed:  # the drag the controller does not yet compensate pushes it downwind
            dx, dy, dz = self._unmodelled_drag(dt_s)
            ax, ay, az = ax + dx, ay + dy, az + dz
        else:
            self.wind_est = np.zeros(3)
        if self.landed:
            ax = ay = az = 0.0
            self.vel = np.zeros(3)
        vx, vy, vz = float(self.vel[0]) + ax * dt_s, float(self.vel[1]) + ay * dt_s, float(self.vel[2]) + az * dt_s
        px, py, pz = float(self.pos[0]) + vx * dt_s, float(self.pos[1]) + vy * dt_s, float(self.pos[2]) + vz * dt_s
        if pz > 0.0:  # ground (flat, at home height)
            pz, vz = 0.0, min(vz, 0.0)
        self.acc = np.array([ax, ay, az])
        self.vel = np.array([vx, vy, vz])
        self.pos = np.array([px, py, pz])
        self._landing_detector(dt_s)
        self._update_attitude(dt_s)
        self.gps_err = _gauss_markov(self.gps_err, self.gps_sd, dt_s, p.gps_error_tau_s, self._rng)
        self.att_err = _gauss_markov(self.att_err, self.att_sd, dt_s, p.attitude_error_tau_s, self._att_rng)
        if p.gust_ms > 0:
            self.gust = _gauss_markov(self.gust, self.gust_sd, dt_s, p.gust_tau_s, self._gust_rng)
            self.wind = np.asarray(p.wind_ned_ms, float) + self.gust
        self.t_s += dt_s
        self._steps += 1
        if self.armed:
            self.flight_s += dt_s

    def _unmodelled_drag(self, dt_s: float) -> tuple[float, float, float]:
        """Acceleration (NED m/s^2) of the drag on the true airspeed minus the drag the controller feeds forward
        on its wind estimate, which then moves toward the true wind (first order, wind_est_tau_s)."""
        k = self.params.drag_per_m
        v, w, e = self.vel, self.wind, self.wind_est
        tx, ty, tz = float(v[0] - w[0]), float(v[1] - w[1]), float(v[2] - w[2])
        ex, ey, ez = float(v[0] - e[0]), float(v[1] - e[1]), float(v[2] - e[2])
        nt, ne = math.sqrt(tx * tx + ty * ty + tz * tz), math.sqrt(ex * ex + ey * ey + ez * ez)
        self.wind_est = e + (w - e) * (1.0 - math.exp(-dt_s / self.params.wind_est_tau_s))
        return k * (ex * ne - tx * nt), k * (ey * ne - ty * nt), k * (ez * ne - tz * nt)

    def _failsafes(self) -> None:
        p = self.params
        if not self.armed or self.landed:
            return
        if (p.batt_low_pct is not None and self.battery_pct <= p.batt_low_pct and self.failsafe != "battery"
                and self.mode not in ("RTL", "LAND")):
            self.failsafe = "battery"
            self._text("Battery 1 is low", 2)
            self._enter("RTL")
        if (p.gcs_failsafe != "none" and self.last_gcs_heartbeat_s is not None and self.failsafe != "gcs"
                and self.t_s - self.last_gcs_heartbeat_s > p.gcs_timeout_s):
            self.failsafe = "gcs"
            self._text("GCS Failsafe", 2)
            if not (p.gcs_failsafe == "rtl_unless_auto" and self.mode == "AUTO") and self.mode not in ("RTL", "LAND"):
                self._enter("RTL")

    def _goto(self, target: np.ndarray, speed_ms: float, origin: np.ndarray | None = None) -> np.ndarray:
        """Velocity toward a point (sqrt-controller so it stops there), tracking the origin->target line.

        Scalar math: this runs every physics step."""
        p = self.params
        px, py, pz = float(self.pos[0]), float(self.pos[1]), float(self.pos[2])
        dx, dy, dz = float(target[0]) - px, float(target[1]) - py, float(target[2]) - pz
        dist_h = math.hypot(dx, dy)
        vx = vy = 0.0
        if dist_h > 1e-6:
            s = min(speed_ms, math.sqrt(2.0 * p.accel_ms2 * 0.8 * dist_h), 1.2 * dist_h)
            vx, vy = dx / dist_h * s, dy / dist_h * s
            if origin is not None:
                sx, sy = float(target[0]) - float(origin[0]), float(target[1]) - float(origin[1])
                L = math.hypot(sx, sy)
                if L > 1.0:
                    tx, ty = sx / L, sy / L
                    rx, ry = px - float(origin[0]), py - float(origin[1])
                    along = rx * tx + ry * ty
                    cx, cy = rx - tx * along, ry - ty * along
                    vx, vy = tx * s - 0.8 * cx, ty * s - 0.8 * cy
                    sn = math.hypot(vx, vy)
                    if sn > s > 0:
                        vx, vy = vx * s / sn, vy * s / sn
        vz_lim = p.descent_ms if dz > 0 else p.climb_ms
        return np.array([vx, vy, min(max(dz, -vz_lim), vz_lim)])

    def _desired_velocity(self) -> np.ndarray:
        p = self.params
        if not self.armed or (self.landed and self.takeoff_alt_m is None):
            return np.zeros(3)
        mode = self.mode
        if mode == "GUIDED":
            if self.guided_vel is not None:
                if self.t_s - self.guided_vel_t > p.guided_timeout_s:
                    self.events.append((self.t_s, "guided velocity timeout: stopping"))
                    self.guided_vel = None
                    self.guided_pos = self._stopping_point()
                else:
                    v = self.guided_vel.copy()
                    sh = float(np.linalg.norm(v[:2]))
                    if sh > p.max_speed_ms:
                        v[:2] *= p.max_speed_ms / sh
                    v[2] = float(np.clip(v[2], -p.climb_ms, p.descent_ms))
                    return v
            if self.guided_pos is not None:
                v = self._goto(self.guided_pos, self.speed_ms)
                if self.takeoff_alt_m is not None and -self.pos[2] >= self.takeoff_alt_m - 0.1:
                    self.takeoff_alt_m = None
                return v
            return np.zeros(3)
        if mode == "AUTO":
            return self._auto()
        if mode == "RTL":
            return self._rtl()
        if mode == "LAND":
            return self._land_velocity()
        # pilot modes with sticks centred: hold position
        hold = self.guided_pos if self.guided_pos is not None else self.pos
        return self._goto(hold, p.max_speed_ms)

    def _land_velocity(self) -> np.ndarray:
        p = self.params
        if self.land_xy is None:
            self.land_xy = self.pos[:2].copy()
        v = self._goto(np.array([self.land_xy[0], self.land_xy[1], self.pos[2]]), p.max_speed_ms)
        v[2] = p.land_speed_ms if -self.pos[2] < 10.0 else p.descent_ms
        return v

    def _rtl(self) -> np.ndarray:
        p = self.params
        alt = -self.pos[2]
        if self.rtl_phase == "climb":
            target_alt = max(p.rtl_alt_m, alt)
            self._rtl_alt = target_alt
            if alt >= target_alt - 0.5:
                self.rtl_phase = "return"
                self.rtl_origin = self.pos.copy()
            return self._goto(np.array([self.pos[0], self.pos[1], -target_alt]), p.max_speed_ms)
        if self.rtl_phase == "return":
            target = np.array([0.0, 0.0, -self._rtl_alt])
            if np.linalg.norm(target[:2] - self.pos[:2]) < p.wp_radius_m and np.linalg.norm(self.vel[:2]) < 0.5:
                self.rtl_phase = "land"
                self.land_xy = np.zeros(2)
            return self._goto(target, p.max_speed_ms, self.rtl_origin)
        return self._land_velocity()

    def _auto(self) -> np.ndarray:
        p = self.params
        while 0 < self.mission_seq < len(self.mission):
            item = self.mission[self.mission_seq]
            if item.command == CMD_DO_CHANGE_SPEED:
                if item.params[1] > 0:
                    self.speed_ms = min(float(item.params[1]), p.max_speed_ms)
                self._advance_mission()
                continue
            if item.command == CMD_NAV_TAKEOFF:
                alt = self._item_rel_alt(item)
                if self.landed and self.armed:
                    self.landed = False
                if -self.pos[2] >= alt - 0.5:
                    self._advance_mission()
                    continue
                return self._goto(np.array([self.pos[0], self.pos[1], -alt]), self.speed_ms)
            if item.command == CMD_NAV_WAYPOINT:
                target = self._item_ned(item)
                dx, dy, dz = (float(target[0] - self.pos[0]), float(target[1] - self.pos[1]),
                              float(target[2] - self.pos[2]))
                if math.sqrt(dx * dx + dy * dy + dz * dz) <= p.wp_radius_m:
                    if self.hold_until_s is None:
                        self.hold_until_s = self.t_s + max(0.0, item.params[0])
                    if self.t_s >= self.hold_until_s:
                        self.hold_until_s = None
                        self._advance_mission()
                        continue
                origin = self.mission_origin if self.mission_origin is not None else self.pos
                return self._goto(target, self.speed_ms, origin)
            if item.command == CMD_NAV_RTL:
                self.rtl_phase = getattr(self, "_auto_rtl_phase", "climb")
                v = self._rtl()
                self._auto_rtl_phase = self.rtl_phase
                return v
            if item.command == CMD_NAV_LAND:
                return self._land_velocity()
            self._advance_mission()  # other DO_ commands: no effect here
        # mission complete: hold where we are
        return self._goto(self.pos.copy(), self.speed_ms)

    def _advance_mission(self) -> None:
        self.mission_reached.append(self.mission_seq)
        self.events.append((self.t_s, f"Reached command #{self.mission_seq}"))
        self.statustexts.append((6, f"Reached command #{self.mission_seq}"))
        self.mission_origin = self.pos.copy()
        self._auto_rtl_phase = "climb"
        self.mission_seq += 1
        if self.mission_seq >= len(self.mission):
            self._text("Mission complete")

    def _item_rel_alt(self, item: MissionCmd) -> float:
        if item.frame in (0, 5):  # AMSL
            return item.alt_m - self.home_alt_m
        return item.alt_m

    def _item_ned(self, item: MissionCmd) -> np.ndarray:
        if item.lat_deg == 0.0 and item.lon_deg == 0.0:  # "here"
            n, e = self.pos[0], self.pos[1]
        else:  # the projection of a mission item is evaluated every physics step: cached per (lat, lon)
            key = (item.lat_deg, item.lon_deg, self.home_alt_m)
            ne = self._ne_cache.get(key)
            if ne is None:
                n, e, _ = self.frame.to_ned(item.lat_deg, item.lon_deg, self.home_alt_m)
                ne = self._ne_cache[key] = (float(n), float(e))
            n, e = ne
        return np.array([n, e, -self._item_rel_alt(item)])

    def _landing_detector(self, dt_s: float) -> None:
        if not self.armed:
            self.landed = self.pos[2] >= -0.05
            return
        if self.landed:
            if self.takeoff_alt_m is None and not (self.mode == "AUTO" and self._auto_wants_takeoff()):
                self.armed_on_ground_s += dt_s
                if self.armed_on_ground_s > self.params.disarm_delay_s:
                    self._disarm("auto-disarm")
            return
        descending_mode = self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land") or (
            self.mode == "AUTO" and 0 < self.mission_seq < len(self.mission)
            and self.mission[self.mission_seq].command in (CMD_NAV_LAND, CMD_NAV_RTL))
        if self.pos[2] >= -0.02 and descending_mode:
            self.landed = True
            self.vel[:] = 0.0
            self._text("Land complete")
            self._disarm("landed")

    def _auto_wants_takeoff(self) -> bool:
        return 0 < self.mission_seq < len(self.mission) and self.mission[self.mission_seq].command == CMD_NAV_TAKEOFF

    def _update_attitude(self, dt_s: float) -> None:
        p = self.params
        speed_h = math.hypot(float(self.vel[0]), float(self.vel[1]))
        # heading: requested yaw, else face the direction of travel (WP_YAW_BEHAVIOR), rate-limited
        want = self.yaw_target if self.yaw_target is not None else (
            math.atan2(self.vel[1], self.vel[0]) if speed_h > 1.0 else self.yaw)
        err = (want - self.yaw + math.pi) % (2 * math.pi) - math.pi
        max_step = math.radians(p.yaw_rate_dps) * dt_s
        dyaw = min(max(float(err), -max_step), max_step)
        self.yaw = (self.yaw + dyaw) % (2 * math.pi)
        if self.landed:
            R = _rotation_from_thrust((0.0, 0.0, -G_MS2), self.yaw)
        else:
            w = self.wind  # drag acts on the airspeed
            vx, vy, vz = float(self.vel[0] - w[0]), float(self.vel[1] - w[1]), float(self.vel[2] - w[2])
            k = p.drag_per_m * math.sqrt(vx * vx + vy * vy + vz * vz)
            # specific force the rotors make (NED): acceleration + drag compensation - gravity
            tx, ty = float(self.acc[0]) + k * vx, float(self.acc[1]) + k * vy
            tz = float(self.acc[2]) + k * vz - G_MS2
            h = math.hypot(tx, ty)
            lim = -tz * math.tan(math.radians(p.max_tilt_deg))
            if h > lim > 0:
                tx, ty = tx * lim / h, ty * lim / h
            R = _rotation_from_thrust((tx, ty, tz), self.yaw)
        # body rates (small-angle from the rotation change): the antisymmetric part of R_old^T R
        a, b = self.R.tolist(), R.tolist()
        d21 = a[0][2] * b[0][1] + a[1][2] * b[1][1] + a[2][2] * b[2][1]
        d12 = a[0][1] * b[0][2] + a[1][1] * b[1][2] + a[2][1] * b[2][2]
        d02 = a[0][0] * b[0][2] + a[1][0] * b[1][2] + a[2][0] * b[2][2]
        d20 = a[0][2] * b[0][0] + a[1][2] * b[1][0] + a[2][2] * b[2][0]
        d10 = a[0][1] * b[0][0] + a[1][1] * b[1][0] + a[2][1] * b[2][0]
        d01 = a[0][0] * b[0][1] + a[1][0] * b[1][1] + a[2][0] * b[2][1]
        self.rates = np.array([d21 - d12, d02 - d20, d10 - d01]) / (2 * max(dt_s, 1e-6))
        self.R = R

    # ------------------------------------------------------------------ truth
    def euler(self) -> tuple[float, float, float]:
        return _euler(self.R)

    def quaternion(self) -> np.ndarray:
        return _quat_from_rotation(self.R)

    def _kept(self, key: str, make):
        """``make()``, made once per physics step: the reported position and attitude are functions of the state,
        which only :meth:`step` changes, and several messages of a tick report them (GLOBAL_POSITION_INT, ATTITUDE,
        GPS_RAW_INT). Arrays are kept read-only."""
        if self._reported_step != self._steps:
            self._reported.clear()
            self._reported_step = self._steps
        out = self._reported.get(key)
        if out is None:
            out = self._reported[key] = make()
            if isinstance(out, np.ndarray):
                out.flags.writeable = False
        return out

    def reported_pos(self) -> np.ndarray:
        """(3,) NED m the autopilot reports (GPS/EKF): the truth plus the Gauss-Markov GPS error (read-only)."""
        return self._kept("pos", lambda: self.pos + self.gps_err if self.gps_sd.any() else self.pos.copy())

    def reported_lla(self) -> tuple[float, float, float]:
        """What the autopilot reports (GPS/EKF): the truth plus the slowly varying GPS error."""
        if not self.gps_sd.any():
            return self.lla()

        def make() -> tuple[float, float, float]:
            lat, lon, alt = self.frame.from_ned(*self.reported_pos())
            return float(lat), float(lon), float(alt)

        return self._kept("lla", make)

    def reported_rotation(self) -> np.ndarray:
        """(3, 3) body -> NED rotation the autopilot reports: the true Euler angles plus the attitude error
        (read-only)."""
        if not self.att_sd.any():
            return self.R

        def make() -> np.ndarray:
            r, p, y = self.euler()
            return rotation_from_euler(r + float(self.att_err[0]), p + float(self.att_err[1]),
                                       y + float(self.att_err[2]))

        return self._kept("rotation", make)

    def reported_euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw rad) the autopilot reports (ATTITUDE; the same error as reported_quaternion)."""
        return self._kept("euler", lambda: _euler(self.reported_rotation()))

    def reported_quaternion(self) -> np.ndarray:
        """(4,) w, x, y, z the autopilot reports (ATTITUDE_QUATERNION; read-only)."""
        return self._kept("quaternion", lambda: _quat_from_rotation(self.reported_rotation()))

    def lla(self) -> tuple[float, float, float]:
        lat, lon, alt = self.frame.from_ned(self.pos[0], self.pos[1], self.pos[2])
        return float(lat), float(lon), float(alt)

    def truth(self) -> VehicleTruth:
        lat, lon, alt = self.lla()
        r, pch, y = self.euler()
        return VehicleTruth(self.t_s, self.time_boot_ms, lat, lon, alt, float(-self.pos[2]), self.pos.copy(),
                            self.vel.copy(), self.acc.copy(), self.quaternion(), r, pch, y, self.armed, self.mode,
                            self.landed)


def _gauss_markov(x: np.ndarray, sd: np.ndarray, dt_s: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """One dt_s step of a stationary first-order Gauss-Markov process ((3,), std sd, correlation time tau_s)."""
    if not sd.any():
        return x
    a = math.exp(-dt_s / tau_s)
    return a * x + rng.normal(0.0, 1.0, 3) * sd * math.sqrt(1.0 - a * a)


def _euler(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw in [0, 2 pi)) rad, ZYX, of a body -> NED rotation (3, 3)."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0]) % (2 * math.pi)
    return roll, pitch, yaw


def _rotation_from_thrust(thrust_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Body->NED rotation whose body -z axis is along the thrust (specific force) and whose nose has heading yaw.

    Scalar math on purpose: this runs every physics step and numpy's small-array overhead dominates.
    """
    tx, ty, tz = float(thrust_ned[0]), float(thrust_ned[1]), float(thrust_ned[2])
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    zx, zy, zz = -tx / n, -ty / n, -tz / n
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z_b x x_c  (x_c = (cx, cy, 0))
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    m = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / m, yy / m, yz / m
    # x_b = y_b x z_b
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


def _quat_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method; scalar for speed)."""
    r00, r01, r02 = float(R[0, 0]), float(R[0, 1]), float(R[0, 2])
    r10, r11, r12 = float(R[1, 0]), float(R[1, 1]), float(R[1, 2])
    r20, r21, r22 = float(R[2, 0]), float(R[2, 1]), float(R[2, 2])
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    a = np.array(q)
    a /= math.sqrt(float(a @ a))
    return a if a[0] >= 0 else -a
