"""Autopilot link over MAVLink 2 (pymavlink): connect, readiness, modes, arming, setpoints, missions, RTL.

Rules from ``../shared/notes/mavlink.md``: every wait has a timeout (``LinkError`` names what it waited
for); target_component comes from the autopilot's heartbeat (ground-station heartbeats are ignored);
telemetry streams are requested with MAV_CMD_SET_MESSAGE_INTERVAL; missions answer both MISSION_REQUEST
and MISSION_REQUEST_INT with MISSION_ITEM_INT; GUIDED setpoints are SET_POSITION_TARGET_GLOBAL_INT in frame 6
with type_mask 3576 (position) or 3527 (velocity), checked against the safety limits before they leave.

Clock: ``clock()`` gives seconds (default ``time.monotonic``); in lock-step simulation pass the vehicle's
virtual clock and ``pump`` (advances the simulation while a wait spins) so timeouts are in vehicle time.
Safety: a :class:`~wi2sar.flight.safety.SafetyMonitor` runs in every :meth:`poll`; while the link is lost or
the pilot has overridden (mode changed by someone else), no setpoint is sent until :meth:`engage`.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from wi2sar.flight.geodesy import AttitudeBuffer, LocalFrame, lens_to_world  # noqa: E402
from wi2sar.flight.mission_item import MISSION_TYPE_MISSION, MISSION_TYPE_RALLY, MissionItem  # noqa: E402
from wi2sar.flight.safety import SafetyLimits, SafetyMonitor, SetpointRefused, check_setpoint  # noqa: E402
from wi2sar.flight.telemetry_log import TelemetryLog  # noqa: E402

mavlink = mavutil.mavlink
MASK_POSITION = 3576  # use lat/lon/alt only
MASK_VELOCITY = 3527  # use vx/vy/vz only
YAW_IGNORE = 0x400
FRAME_REL_ALT_INT = 6
EKF_POS_HORIZ_ABS, EKF_CONST_POS_MODE = 16, 128
LOGGED_TYPES = {"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "ATTITUDE_QUATERNION", "STATUSTEXT", "COMMAND_ACK",
                "MISSION_ACK", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "SYS_STATUS", "GPS_RAW_INT",
                "EKF_STATUS_REPORT", "HOME_POSITION", "EXTENDED_SYS_STATE", "BATTERY_STATUS"}

DEFAULT_RATES_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 5.0, "ATTITUDE_QUATERNION": 10.0, "ATTITUDE": 1.0, "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 1.0, "EKF_STATUS_REPORT": 1.0, "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5, "MISSION_CURRENT": 1.0,
}


class LinkError(RuntimeError):
    """A wait timed out, a command was refused, or the link failed (message says which and why)."""


class Readiness(NamedTuple):
    ok: bool
    reasons: tuple[str, ...]


@dataclass
class Telemetry:
    """The latest state the autopilot reported (clock seconds in ``*_rx_s``)."""

    mode: str | None = None
    armed: bool = False
    system_status: int = 0
    last_heartbeat_s: float | None = None
    time_boot_ms: int = 0
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None  # AMSL
    rel_alt_m: float | None = None
    vel_ned_ms: np.ndarray = field(default_factory=lambda: np.zeros(3))
    heading_deg: float | None = None
    position_rx_s: float | None = None
    attitude: AttitudeBuffer = field(default_factory=AttitudeBuffer)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    gps_fix: int = 0
    ekf_flags: int | None = None
    home: tuple[float, float, float] | None = None  # lat, lon, alt AMSL
    prearm_ok: bool | None = None
    battery_pct: float | None = None
    landed_state: int | None = None
    mission_seq: int = 0
    reached: list[int] = field(default_factory=list)
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    received: int = 0

    def pos_ned(self, frame: LocalFrame) -> np.ndarray | None:
        """Position in ``frame`` (NED metres), altitude from the relative altitude above home."""
        if self.lat_deg is None:
            return None
        n, e, _ = frame.to_ned(self.lat_deg, self.lon_deg, frame.alt_m)
        return np.array([n, e, -(self.rel_alt_m or 0.0)])


class AutopilotLink:
    """One MAVLink connection to one autopilot. Build with :meth:`connect`."""

    def __init__(self, master: Any, *, clock: Callable[[], float] | None = None,
                 pump: Callable[[], None] | None = None, log: TelemetryLog | None = None,
                 limits: SafetyLimits | None = None, verbose: bool = False):
        self.master = master
        self.clock = clock or time.monotonic
        self.pump = pump
        self.log = log or TelemetryLog(None, keep=False)
        self.limits = limits or SafetyLimits()
        self.monitor = SafetyMonitor(self.limits)
        self.verbose = verbose
        self.telemetry = Telemetry()
        self.frame: LocalFrame | None = None  # around home once known
        self.next_heartbeat_s = -1e9
        self.safety_action = "ok"
        self.safety_reason = ""
        self.counters: dict[str, int] = {"sent_setpoints": 0, "refused_setpoints": 0, "suppressed_setpoints": 0,
                                         "bad_messages": 0}
        self._stream: tuple[tuple[float, float, float], float | None, float] | None = None  # (v, yaw, until)
        self._stream_next_s = -1e9
        self.stream_resend_s = 0.5
        self._boot_off_ms: float | None = None
        self._last_boot_ms = 0

    # ------------------------------------------------------------------ connect
    @classmethod
    def connect(cls, conn_str: str, timeout_s: float = 30.0, *, clock: Callable[[], float] | None = None,
                pump: Callable[[], None] | None = None, log: TelemetryLog | None = None,
                limits: SafetyLimits | None = None, source_system: int = 255,
                source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, verbose: bool = False) -> AutopilotLink:
        """Open ``tcp:HOST:PORT``, ``udp:HOST:PORT`` (listen), ``udpout:HOST:PORT`` or a serial device
        (``/dev/ttyACM0`` or ``/dev/ttyACM0,57600``) and wait for the autopilot's heartbeat."""
        device, baud = conn_str, 57600
        if not conn_str.startswith(("tcp:", "udp:", "udpin:", "udpout:", "tcpin:")):
            dev, _, b = conn_str.partition(",")
            device = dev.removeprefix("serial:")
            if b:
                try:
                    baud = int(b)
                except ValueError:
                    raise LinkError(f"connection {conn_str!r}: baud {b!r} is not an integer") from None
        try:
            master = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                                source_component=source_component, autoreconnect=True,
                                                retries=max(1, int(timeout_s)))
        except Exception as exc:  # noqa: BLE001 -- pymavlink raises bare OSError/SerialException
            raise LinkError(f"connection {conn_str!r}: {exc}") from None
        link = cls(master, clock=clock, pump=pump, log=log, limits=limits, verbose=verbose)
        link.log.write("connect", link.clock(), conn=conn_str)
        link.wait_heartbeat(timeout_s)
        return link

    def close(self) -> None:
        try:
            self.master.close()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------------ receive
    def _idle(self) -> None:
        if self.pump is not None:
            self.pump()
        else:
            time.sleep(0.005)

    def poll(self) -> list[Any]:
        """Drain received messages into :attr:`telemetry`; send the companion heartbeat; run safety."""
        now = self.clock()
        if now >= self.next_heartbeat_s:
            self.next_heartbeat_s = now + 1.0
            try:
                self.master.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                               0, 0, mavlink.MAV_STATE_ACTIVE)
            except OSError:
                pass
        out = []
        for _ in range(10000):
            try:
                msg = self.master.recv_msg()
            except Exception:  # noqa: BLE001 -- a malformed frame or a dropped socket never stops the loop
                self.counters["bad_messages"] += 1
                break
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_messages"] += 1
                continue
            if self._accept(msg):
                out.append(msg)
        self._run_safety()
        self._keep_streaming(now)
        return out

    def _keep_streaming(self, now: float) -> None:
        if self._stream is None or now < self._stream_next_s:
            return
        vel, yaw, until = self._stream
        if now > until or not self.may_command:
            self._stream = None
            self.log.write("stream_end", now, why="expired" if now > until else self.safety_action)
            return
        self._stream_next_s = now + self.stream_resend_s
        if not self.send_velocity_ned(*vel, yaw_rad=yaw):
            self._stream = None

    def stream_velocity(self, vn_ms: float, ve_ms: float, vd_ms: float, yaw_rad: float | None = None,
                        hold_s: float = 2.0) -> bool:
        """Send a velocity setpoint now and keep re-sending it from :meth:`poll` every ``stream_resend_s``
        (inside ArduPilot's ~3 s GUID_TIMEOUT) for ``hold_s``; call again to renew. If the caller stops
        renewing (a stuck loop), the stream ends and the vehicle stops by itself."""
        ok = self.send_velocity_ned(vn_ms, ve_ms, vd_ms, yaw_rad)
        now = self.clock()
        self._stream = ((float(vn_ms), float(ve_ms), float(vd_ms)), yaw_rad, now + hold_s) if ok else None
        self._stream_next_s = now + self.stream_resend_s
        return ok

    def stop_stream(self) -> None:
        self._stream = None

    def _accept(self, msg) -> bool:
        """Update telemetry from one message of our autopilot; False for other systems' messages."""
        t = msg.get_type()
        ts = self.master.target_system
        if ts and msg.get_srcSystem() != ts:
            return False
        now = self.clock()
        tel = self.telemetry
        tel.received += 1
        if t == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return False
            if self.master.target_component and msg.get_srcComponent() != self.master.target_component:
                return False
            mode = mavutil.mode_string_v10(msg)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != tel.mode or armed != tel.armed:
                self.log.write("state", now, mode=mode, armed=armed)
                self._say(f"vehicle: mode {mode}, {'armed' if armed else 'disarmed'}")
            tel.mode, tel.armed, tel.system_status, tel.last_heartbeat_s = mode, armed, msg.system_status, now
            self._autopilot = msg.autopilot
            self._vehicle_type = msg.type
        elif t == "GLOBAL_POSITION_INT":
            tel.time_boot_ms = msg.time_boot_ms
            tel.lat_deg, tel.lon_deg = msg.lat / 1e7, msg.lon / 1e7
            tel.alt_m, tel.rel_alt_m = msg.alt / 1000.0, msg.relative_alt / 1000.0
            tel.vel_ned_ms = np.array([msg.vx, msg.vy, msg.vz], float) / 100.0
            tel.heading_deg = None if msg.hdg == 65535 else msg.hdg / 100.0
            tel.position_rx_s = now
        elif t == "ATTITUDE_QUATERNION":
            tel.attitude.add_quaternion(msg.time_boot_ms, [msg.q1, msg.q2, msg.q3, msg.q4])
            self._boot_offset(msg.time_boot_ms, now)
        elif t == "ATTITUDE":
            tel.roll_rad, tel.pitch_rad, tel.yaw_rad = msg.roll, msg.pitch, msg.yaw
            tel.attitude.add_euler(msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw)
            self._boot_offset(msg.time_boot_ms, now)
        elif t == "GPS_RAW_INT":
            tel.gps_fix = msg.fix_type
        elif t == "EKF_STATUS_REPORT":
            tel.ekf_flags = msg.flags
        elif t == "HOME_POSITION":
            home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
            if home != tel.home:
                self.log.write("home", now, lat_deg=home[0], lon_deg=home[1], alt_m=home[2])
            tel.home = home
            if self.frame is None or (self.frame.lat_deg, self.frame.lon_deg, self.frame.alt_m) != home:
                self.frame = LocalFrame(*home)
        elif t == "SYS_STATUS":
            if msg.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
                tel.prearm_ok = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            if msg.battery_remaining >= 0:
                tel.battery_pct = float(msg.battery_remaining)
        elif t == "BATTERY_STATUS":
            if msg.battery_remaining >= 0:
                tel.battery_pct = float(msg.battery_remaining)
        elif t == "EXTENDED_SYS_STATE":
            tel.landed_state = msg.landed_state
        elif t == "MISSION_CURRENT":
            tel.mission_seq = msg.seq
        elif t == "MISSION_ITEM_REACHED":
            tel.reached.append(msg.seq)
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            tel.statustexts.append((now, msg.severity, text))
            del tel.statustexts[:-200]
            self._say(f"vehicle says: {text}")
        if t in LOGGED_TYPES:
            d = msg.to_dict()
            d.pop("mavpackettype", None)
            self.log.write("rx", now, msg=t, **d)
        return True

    def _boot_offset(self, time_boot_ms: int, now_s: float) -> None:
        # time_boot_ms - clock, smallest-latency sample (the largest offset) over the recent past
        off = time_boot_ms - now_s * 1000.0
        prev = self._boot_off_ms
        if prev is None or off > prev or time_boot_ms < self._last_boot_ms - 10_000:  # better sample, or reboot
            self._boot_off_ms = off
        else:
            self._boot_off_ms = prev - 0.001 * (prev - off)  # drift slowly toward new samples (clock skew)
        self._last_boot_ms = time_boot_ms

    def boot_ms_at(self, t_s: float) -> int | None:
        """The autopilot's time_boot_ms at link-clock time t_s (e.g. a packet's capture time), or None."""
        return None if self._boot_off_ms is None else int(round(t_s * 1000.0 + self._boot_off_ms))

    def attitude_at(self, time_boot_ms: int, max_dt_ms: int = 200) -> np.ndarray | None:
        """Body->NED rotation (3, 3) nearest in time_boot_ms, or None when none is within max_dt_ms."""
        near = self.telemetry.attitude.nearest(time_boot_ms)
        if near is None or near[0] > max_dt_ms:
            return None
        return near[1]

    def to_world(self, az_rad: float, el_rad: float, time_boot_ms: int,
                 mount_rotation_deg=(0.0, 0.0, 0.0), max_dt_ms: int = 200) -> tuple[float, float] | None:
        """Lens (az, el) -> world (bearing, depression), radians, with the attitude paired by time_boot_ms."""
        R = self.attitude_at(time_boot_ms, max_dt_ms)
        if R is None:
            return None
        b, el = lens_to_world(az_rad, el_rad, mount_rotation_deg, R)
        return float(b), float(el)

    def _say(self, text: str) -> None:
        if self.verbose:
            print(f"[link] {text}", file=sys.stderr)

    def _wait(self, what: str, timeout_s: float, check: Callable[[list[Any]], Any]) -> Any:
        """Poll until ``check(new_messages)`` returns something not None; LinkError after timeout_s."""
        t_end = self.clock() + timeout_s
        while True:
            msgs = self.poll()
            r = check(msgs)
            if r is not None:
                return r
            if self.clock() > t_end:
                self.log.write("timeout", self.clock(), what=what, timeout_s=timeout_s)
                raise LinkError(f"timeout after {timeout_s:g} s waiting for {what}")
            self._idle()

    def wait_heartbeat(self, timeout_s: float = 30.0) -> None:
        def check(msgs):
            for m in msgs:
                if m.get_type() == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS and \
                        m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    return m
            return None

        # _accept filters by target once set; before, accept any autopilot heartbeat
        self.master.target_system = 0
        self.master.target_component = 0
        self.next_heartbeat_s = -1e9
        m = self._wait("the autopilot's HEARTBEAT", timeout_s, check)
        self.master.target_system = m.get_srcSystem()
        self.master.target_component = m.get_srcComponent()
        self.log.write("target", self.clock(), system=m.get_srcSystem(), component=m.get_srcComponent(),
                       autopilot=m.autopilot, type=m.type)

    # ------------------------------------------------------------------ safety
    def _run_safety(self) -> None:
        tel = self.telemetry
        st = self.monitor.update(self.clock(), tel.last_heartbeat_s, tel.mode, tel.armed, tel.battery_pct)
        if st.action != self.safety_action:
            self.log.write("safety", self.clock(), action=st.action, reason=st.reason)
            self._say(f"safety: {st.action} {st.reason}")
            self.safety_action, self.safety_reason = st.action, st.reason
        if st.action == "rtl" and not self.monitor.rtl_sent:
            self.monitor.rtl_sent = True
            self.statustext(f"wi2sar: {st.reason}: RTL", severity=mavlink.MAV_SEVERITY_WARNING)
            try:
                self.set_mode("RTL", timeout_s=5.0)
            except LinkError as exc:
                self.log.write("error", self.clock(), what="low-battery RTL", error=str(exc))
            self.monitor.engaged = False

    @property
    def may_command(self) -> bool:
        """True when setpoints may leave: link up, no override, no failsafe RTL."""
        return self.safety_action == "ok"

    def engage(self) -> None:
        """Re-engage after a pilot/GCS override: the current mode becomes the commanded one."""
        self.monitor.rtl_sent = False
        self.monitor.engage(self.telemetry.mode)
        self.log.write("engage", self.clock(), mode=self.telemetry.mode)

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, params: Sequence[float] = (), timeout_s: float = 3.0,
                     retries: int = 3) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT (LinkError on no answer)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.log.write("cmd", self.clock(), command=command, params=p, attempt=attempt)
            self.master.mav.command_long_send(self.master.target_system, self.master.target_component, command,
                                              attempt, *p)

            def check(msgs):
                for m in msgs:
                    if m.get_type() == "COMMAND_ACK" and m.command == command:
                        if m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            continue
                        return m.result
                return None

            try:
                return self._wait(f"COMMAND_ACK of command {command}", timeout_s / retries, check)
            except LinkError:
                continue
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries} tries ({timeout_s:g} s)")

    def _recent_texts(self, since_s: float, prefix: Iterable[str] = ()) -> list[str]:
        pre = tuple(prefix)
        return [t for (ts, _, t) in self.telemetry.statustexts if ts >= since_s and (not pre or t.startswith(pre))]

    def _mode_args(self, mode: str) -> list[float]:
        autopilot = getattr(self, "_autopilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        if autopilot == mavlink.MAV_AUTOPILOT_PX4:
            if mode not in mavutil.px4_map:
                raise LinkError(f"mode {mode!r}: PX4 modes are {', '.join(mavutil.px4_map)}")
            base, main, sub = mavutil.px4_map[mode]
            return [float(base), float(main), float(sub)]
        mapping = mavutil.mode_mapping_byname(getattr(self, "_vehicle_type", mavlink.MAV_TYPE_QUADROTOR)) or \
            {v: k for k, v in mavutil.mode_mapping_acm.items()}
        if mode not in mapping:
            raise LinkError(f"mode {mode!r}: expected one of {', '.join(sorted(mapping))}")
        return [float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mapping[mode])]

    def set_mode(self, mode: str, timeout_s: float = 10.0) -> None:
        """Change mode (MAV_CMD_DO_SET_MODE) and wait until the heartbeat shows it."""
        mode = mode.upper()
        t0 = self.clock()
        # no override detection while the change is in flight; engaged in the new mode once confirmed
        self.monitor.commanded_mode = None
        result = self.command_long(mavlink.MAV_CMD_DO_SET_MODE, self._mode_args(mode), timeout_s=min(3.0, timeout_s))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            texts = self._recent_texts(t0)
            raise LinkError(f"mode {mode} refused (MAV_RESULT {result}){': ' + '; '.join(texts) if texts else ''}")
        self._wait(f"mode {mode} in HEARTBEAT", timeout_s, lambda _m: True if self.telemetry.mode == mode else None)
        self.monitor.engage(mode)
        self.log.write("mode_set", self.clock(), mode=mode)

    def request_streams(self, rates_hz: dict[str, float] | None = None) -> dict[str, int]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each message (vehicle-time intervals); returns the MAV_RESULTs."""
        out = {}
        for name, hz in (rates_hz or DEFAULT_RATES_HZ).items():
            mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            interval_us = -1 if hz <= 0 else int(1e6 / hz)
            try:
                out[name] = self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mid, interval_us])
            except LinkError as exc:
                self.log.write("error", self.clock(), what=f"stream {name}", error=str(exc))
                out[name] = -1
        return out

    def readiness(self) -> Readiness:
        """Ready to arm for GUIDED flight? With the reasons why not (GPS fix, EKF position, home, pre-arm)."""
        tel = self.telemetry
        reasons = []
        if tel.gps_fix < 3:
            reasons.append(f"GPS fix {tel.gps_fix} < 3")
        if tel.ekf_flags is None:
            reasons.append("no EKF_STATUS_REPORT yet")
        elif not (tel.ekf_flags & EKF_POS_HORIZ_ABS) or tel.ekf_flags & EKF_CONST_POS_MODE:
            reasons.append("EKF has no absolute position")
        if tel.home is None:
            reasons.append("no HOME_POSITION yet")
        if tel.prearm_ok is not True:
            reasons.append("pre-arm checks not passing" if tel.prearm_ok is False else "no SYS_STATUS yet")
        return Readiness(not reasons, tuple(reasons))

    def wait_ready(self, timeout_s: float = 120.0) -> Readiness:
        """Wait for :meth:`readiness`; prints (stderr) and logs each change of the reasons. Raises on timeout."""
        last: tuple[str, ...] | None = None
        next_home_req = [-1e9]

        def check(_msgs):
            nonlocal last
            r = self.readiness()
            if r.reasons != last:
                last = r.reasons
                self.log.write("readiness", self.clock(), ok=r.ok, reasons=list(r.reasons))
                print(f"wi2sar: vehicle {'ready' if r.ok else 'not ready: ' + '; '.join(r.reasons)}", file=sys.stderr)
            if self.telemetry.home is None and self.clock() >= next_home_req[0]:
                next_home_req[0] = self.clock() + 2.0
                self.master.mav.command_long_send(self.master.target_system, self.master.target_component,
                                                  mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            return r if r.ok else None

        try:
            return self._wait("vehicle readiness", timeout_s, check)
        except LinkError:
            r = self.readiness()
            texts = self._recent_texts(-1e18, ("PreArm", "EKF", "GPS"))[-3:]
            raise LinkError(f"vehicle not ready after {timeout_s:g} s: {'; '.join(r.reasons + tuple(texts))}") from None

    def arm(self, timeout_s: float = 10.0) -> None:
        t0 = self.clock()
        result = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1], timeout_s=min(3.0, timeout_s))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.poll()
            texts = self._recent_texts(t0)
            raise LinkError(f"arming refused (MAV_RESULT {result}){': ' + '; '.join(texts) if texts else ''}")
        self._wait("armed in HEARTBEAT", timeout_s, lambda _m: True if self.telemetry.armed else None)

    def disarm(self, timeout_s: float = 10.0) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0], timeout_s=min(3.0, timeout_s))
        self._wait("disarmed in HEARTBEAT", timeout_s, lambda _m: True if not self.telemetry.armed else None)

    def takeoff(self, alt_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to alt_m above home (GUIDED, armed, on the ground -- send it promptly)."""
        check_setpoint(self.limits, (0.0, 0.0, -alt_m)) if alt_m >= self.limits.min_alt_m else None
        t0 = self.clock()
        result = self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, 0, 0, alt_m])
        if result != mavlink.MAV_RESULT_ACCEPTED:
            texts = self._recent_texts(t0)
            raise LinkError(f"takeoff refused (MAV_RESULT {result}){': ' + '; '.join(texts) if texts else ''}")

    def wait_altitude(self, alt_m: float, timeout_s: float = 60.0, tol_m: float = 1.0) -> None:
        self._wait(f"altitude {alt_m:g} m", timeout_s,
                   lambda _m: True if (self.telemetry.rel_alt_m or 0.0) >= alt_m - tol_m else None)

    def rtl(self, timeout_s: float = 10.0) -> None:
        self.set_mode("RTL", timeout_s)

    def land(self, timeout_s: float = 10.0) -> None:
        self.set_mode("LAND", timeout_s)

    def wait_landed(self, timeout_s: float = 600.0, on_poll: Callable[[], None] | None = None) -> None:
        def check(_m):
            if on_poll is not None:
                on_poll()
            tel = self.telemetry
            on_ground = tel.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND if tel.landed_state is not None \
                else (tel.rel_alt_m is not None and tel.rel_alt_m < 0.5)
            return True if on_ground and not tel.armed else None

        self._wait("landed and disarmed", timeout_s, check)

    # ------------------------------------------------------------------ setpoints
    def position_ned(self) -> np.ndarray | None:
        return None if self.frame is None else self.telemetry.pos_ned(self.frame)

    def _send_target(self, mask: int, lat_deg: float, lon_deg: float, alt_m: float, vel: Sequence[float],
                     yaw_rad: float | None) -> None:
        if yaw_rad is not None:
            mask &= ~YAW_IGNORE
        tb = self.telemetry.time_boot_ms
        self.master.mav.set_position_target_global_int_send(
            tb, self.master.target_system, self.master.target_component, FRAME_REL_ALT_INT, mask,
            int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(alt_m), float(vel[0]), float(vel[1]),
            float(vel[2]), 0.0, 0.0, 0.0, 0.0 if yaw_rad is None else float(yaw_rad), 0.0)
        self.counters["sent_setpoints"] += 1

    def send_position(self, lat_deg: float, lon_deg: float, rel_alt_m: float, yaw_rad: float | None = None) -> bool:
        """GUIDED position target (frame 6, type_mask 3576); False when refused by safety or suppressed."""
        now = self.clock()
        if not self.may_command:
            self.counters["suppressed_setpoints"] += 1
            return False
        if self.frame is None:
            raise LinkError("no HOME_POSITION yet: cannot check a setpoint against the fence")
        n, e, _ = self.frame.to_ned(lat_deg, lon_deg, self.frame.alt_m)
        try:
            check_setpoint(self.limits, (n, e, -rel_alt_m))
        except SetpointRefused as exc:
            self.counters["refused_setpoints"] += 1
            self.log.write("refused", now, sp="position", lat_deg=lat_deg, lon_deg=lon_deg, rel_alt_m=rel_alt_m,
                           why=str(exc))
            return False
        self.log.write("setpoint", now, sp="position", lat_deg=lat_deg, lon_deg=lon_deg, rel_alt_m=rel_alt_m,
                       yaw_rad=yaw_rad)
        self._send_target(MASK_POSITION, lat_deg, lon_deg, rel_alt_m, (0.0, 0.0, 0.0), yaw_rad)
        return True

    def send_position_ned(self, pos_ned_m: Sequence[float], yaw_rad: float | None = None) -> bool:
        if self.frame is None:
            raise LinkError("no HOME_POSITION yet: no local frame")
        lat, lon, _ = self.frame.from_ned(pos_ned_m[0], pos_ned_m[1], 0.0)
        return self.send_position(lat, lon, -float(pos_ned_m[2]), yaw_rad)

    def send_velocity_ned(self, vn_ms: float, ve_ms: float, vd_ms: float, yaw_rad: float | None = None) -> bool:
        """GUIDED velocity target (frame 6, type_mask 3527). Re-send at >= 1 Hz: ArduPilot stops after ~3 s.

        Refused (and a stop sent instead) when the point it reaches within the setpoint timeout leaves the
        fence/altitude band."""
        now = self.clock()
        if not self.may_command:
            self.counters["suppressed_setpoints"] += 1
            return False
        v = (float(vn_ms), float(ve_ms), float(vd_ms))
        try:
            check_setpoint(self.limits, None, v, self.position_ned())
        except SetpointRefused as exc:
            self.counters["refused_setpoints"] += 1
            self.log.write("refused", now, sp="velocity", vel_ned_ms=v, why=str(exc))
            self._send_target(MASK_VELOCITY, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), None)
            return False
        self.log.write("setpoint", now, sp="velocity", vel_ned_ms=v, yaw_rad=yaw_rad)
        self._send_target(MASK_VELOCITY, 0.0, 0.0, 0.0, v, yaw_rad)
        return True

    # ------------------------------------------------------------------ missions
    def upload_mission(self, items: Sequence[MissionItem], mission_type: int = MISSION_TYPE_MISSION,
                       timeout_s: float = 30.0) -> None:
        """MISSION_COUNT, then answer MISSION_REQUEST and MISSION_REQUEST_INT with MISSION_ITEM_INT until ACK."""
        items = list(items)
        n = len(items)
        self.log.write("mission_upload", self.clock(), count=n, mission_type=mission_type)
        state = {"last": self.clock(), "sent": set()}

        def send_count():
            self.master.mav.mission_count_send(self.master.target_system, self.master.target_component, n,
                                               mission_type)
            state["last"] = self.clock()

        def check(msgs):
            for m in msgs:
                t = m.get_type()
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
                if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                    if not 0 <= m.seq < n:
                        raise LinkError(f"mission upload: vehicle asked for item {m.seq} of {n}")
                    it = items[m.seq]
                    self.master.mav.mission_item_int_send(
                        self.master.target_system, self.master.target_component, m.seq, it.frame, it.command,
                        it.current, it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                        int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), float(it.alt_m), mission_type)
                    state["sent"].add(m.seq)
                    state["last"] = self.clock()
                elif t == "MISSION_ACK":
                    if m.type == mavlink.MAV_MISSION_ACCEPTED:
                        return True
                    name = mavlink.enums["MAV_MISSION_RESULT"].get(m.type)
                    raise LinkError(f"mission upload refused: {name.name if name else m.type}")
            if self.clock() - state["last"] > 2.0 and not state["sent"]:
                send_count()
            return None

        send_count()
        self._wait(f"mission upload ({n} items)", timeout_s, check)
        self.log.write("mission_uploaded", self.clock(), count=n, mission_type=mission_type)

    def download_mission(self, mission_type: int = MISSION_TYPE_MISSION, timeout_s: float = 30.0) -> list[MissionItem]:
        self.master.mav.mission_request_list_send(self.master.target_system, self.master.target_component,
                                                  mission_type)
        count = self._wait("MISSION_COUNT", timeout_s, lambda ms: next(
            (m.count for m in ms if m.get_type() == "MISSION_COUNT"), None))
        out: list[MissionItem] = []
        for seq in range(count):
            self.master.mav.mission_request_int_send(self.master.target_system, self.master.target_component, seq,
                                                     mission_type)
            m = self._wait(f"MISSION_ITEM_INT {seq}", timeout_s, lambda ms, s=seq: next(
                (m for m in ms if m.get_type() == "MISSION_ITEM_INT" and m.seq == s), None))
            out.append(MissionItem(m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x / 1e7,
                                   m.y / 1e7, m.z, m.current, m.autocontinue))
        self.master.mav.mission_ack_send(self.master.target_system, self.master.target_component,
                                         mavlink.MAV_MISSION_ACCEPTED, mission_type)
        return out

    def set_current_item(self, seq: int) -> None:
        self.master.mav.mission_set_current_send(self.master.target_system, self.master.target_component, seq)

    # ------------------------------------------------------------------ reporting
    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE) -> None:
        """STATUSTEXT to the GCS (through the autopilot's routing); long texts in 50-byte chunks."""
        data = text.encode()
        chunks = [data[i:i + 50] for i in range(0, max(len(data), 1), 50)]
        msg_id = (int(self.clock() * 1000) % 65535) + 1 if len(chunks) > 1 else 0
        for i, c in enumerate(chunks):
            self.master.mav.statustext_send(severity, c, msg_id, i)
        self.log.write("statustext", self.clock(), text=text, severity=severity)

    def report_target(self, lat_deg: float, lon_deg: float, uncertainty_m: float, index: int = 1,
                      all_targets: Sequence[tuple[float, float]] = (), marker: str = "rally") -> None:
        """Tell the GCS: STATUSTEXT with the position and uncertainty, NAMED_VALUE_FLOATs, and a map marker.

        ``marker="rally"`` uploads every located target as a rally point (QGC and Mission Planner draw them;
        note ArduPilot's RTL may use the nearest rally point); ``"none"`` sends no marker."""
        self.statustext(f"WI2SAR target {index}: {lat_deg:.6f},{lon_deg:.6f} +-{uncertainty_m:.0f}m",
                        severity=mavlink.MAV_SEVERITY_ALERT)
        tb = self.telemetry.time_boot_ms
        for name, value in (("tgt_idx", float(index)), ("tgt_lat", lat_deg), ("tgt_lon", lon_deg),
                            ("tgt_unc", uncertainty_m)):
            self.master.mav.named_value_float_send(tb, name.encode(), float(value))
        self.log.write("target", self.clock(), index=index, lat_deg=lat_deg, lon_deg=lon_deg,
                       uncertainty_m=uncertainty_m)
        if marker == "rally":
            pts = list(all_targets) or [(lat_deg, lon_deg)]
            items = [MissionItem(i, FRAME_REL_ALT_INT, 5100, 0, 0, 0, 0, la, lo, 0.0) for i, (la, lo) in enumerate(pts)]
            try:
                self.upload_mission(items, MISSION_TYPE_RALLY, timeout_s=10.0)
            except LinkError as exc:
                self.log.write("error", self.clock(), what="rally marker", error=str(exc))
