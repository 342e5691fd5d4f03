"""Autopilot link over MAVLink 2 (pymavlink): connect, readiness, modes, arming, setpoints, missions, RTL.

Rules from ``../shared/notes/mavlink.md``: every wait has a timeout (``LinkError`` names what it waited
for); target_component comes from the autopilot's heartbeat (ground-station heartbeats are ignored);
telemetry streams are requested with MAV_CMD_SET_MESSAGE_INTERVAL; missions answer both MISSION_REQUEST
and MISSION_REQUEST_INT with MISSION_ITEM_INT; GUIDED setpoints are SET_POSITION_TARGET_GLOBAL_INT in frame 6
with type_mask 3576 (position) or 3527 (velocity), checked against the safety limits before they leave.

Clock: ``clock()`` gives seconds of the autopilot's own clock (default: :class:`~wi2sar.flight.clock.AutopilotClock`
fed with every ``time_boot_ms`` received, so SITL at ``--speedup 10`` runs the link's timeouts, streams and the
mission ten times faster than the wall clock; on a real vehicle the two are the same); in lock-step simulation pass
the vehicle's virtual clock and ``pump`` (advances the simulation while a wait spins).
Every command is acknowledged (COMMAND_ACK, MISSION_ACK, PARAM_VALUE read back, the mode in HEARTBEAT) or raises
:class:`LinkError`; each failure is also logged (``command_failed``) and kept in :attr:`AutopilotLink.failures`.
Bytes that are not MAVLink are told apart: ArduPilot's boot banner on its console port (SITL's SERIAL0: "Init
ArduCopter V4.6.2", "Init Gyro***", ...) is logged as ``console`` lines, anything else counts as ``bad_messages``.
Safety: a :class:`~wi2sar.flight.safety.SafetyMonitor` runs in every :meth:`poll`; while the link is lost or
the pilot has overridden (mode changed by someone else), no setpoint is sent until :meth:`engage`. A live link
sends the companion's heartbeat from a thread (:meth:`AutopilotLink.start_heartbeats`), so a busy loop does not
trip the autopilot's GCS failsafe while a hung one still does.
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

from wi2sar.flight.clock import AutopilotClock  # noqa: E402
from wi2sar.flight.geodesy import AttitudeBuffer, LocalFrame, lens_to_world  # noqa: E402
from wi2sar.flight.mission_item import MISSION_TYPE_MISSION, MISSION_TYPE_RALLY, MissionItem  # noqa: E402
from wi2sar.flight.safety import SafetyLimits, SafetyMonitor, SetpointRefused, check_setpoint  # noqa: E402
from wi2sar.flight.telemetry_log import TelemetryLog  # noqa: E402

mavlink = mavutil.mavlink
MASK_POSITION = 3576  # use lat/lon/alt only
MASK_VELOCITY = 3527  # use vx/vy/vz only
YAW_IGNORE = 0x400
FRAME_REL_ALT_INT = 6
EKF_POS_HORIZ_ABS, EKF_CONST_POS_MODE, EKF_GPS_GLITCHING = 16, 128, 32768
MISSION_STATE_COMPLETE = 5  # MAV_MISSION_STATE_COMPLETE
HEARTBEAT_WATCHDOG_S = 10.0  # wall seconds without a poll after which the heartbeat thread falls silent
LOGGED_TYPES = {"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "ATTITUDE_QUATERNION", "STATUSTEXT", "COMMAND_ACK",
                "MISSION_ACK", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "SYS_STATUS", "GPS_RAW_INT",
                "EKF_STATUS_REPORT", "HOME_POSITION", "EXTENDED_SYS_STATE", "BATTERY_STATUS", "PARAM_VALUE",
                "SIM_STATE", "SIMSTATE"}
TRUTH_TYPES = ("SIM_STATE", "SIMSTATE")  # the simulator's true state (SITL only): for the simulated world, never
# for decisions
AUTOPILOT_EVENT_WORDS = ("failsafe", "fence", "battery", "glitch", "crash", "breach", "variance", "lost")

DEFAULT_RATES_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 5.0, "ATTITUDE_QUATERNION": 10.0, "ATTITUDE": 1.0, "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 1.0, "EKF_STATUS_REPORT": 1.0, "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5, "MISSION_CURRENT": 1.0,
}


class LinkError(RuntimeError):
    """A wait timed out, a command was refused, or the link failed (message says which and why)."""


def command_name(command: int) -> str:
    """MAV_CMD name of a command number (the number when unknown)."""
    e = mavlink.enums["MAV_CMD"].get(int(command))
    return e.name if e is not None else str(command)


def result_name(result: int) -> str:
    """MAV_RESULT name (MAV_RESULT_ACCEPTED, ...) of a COMMAND_ACK result."""
    e = mavlink.enums["MAV_RESULT"].get(int(result))
    return e.name if e is not None else f"MAV_RESULT {result}"


def mission_result_name(result: int) -> str:
    """MAV_MISSION_RESULT name of a MISSION_ACK type."""
    e = mavlink.enums["MAV_MISSION_RESULT"].get(int(result))
    return e.name if e is not None else f"MAV_MISSION_RESULT {result}"


def _same_param(a: float, b: float) -> bool:
    """Equal as a float32 parameter (ArduPilot stores REAL32; integers come back exact)."""
    return abs(a - b) <= 1e-6 * max(1.0, abs(b)) or float(np.float32(a)) == float(np.float32(b))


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
    last_heartbeat_wall_s: float | None = None  # time.monotonic() at that heartbeat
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
    mission_state: int | None = None  # MISSION_CURRENT.mission_state (MAV_MISSION_STATE; 5 = complete)
    reached: list[int] = field(default_factory=list)
    reached_at: list[tuple[float, int]] = field(default_factory=list)  # (clock s, seq) of MISSION_ITEM_REACHED
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    received: int = 0
    # the simulator's truth (SIM_STATE / SIMSTATE; SITL only), never used for decisions
    sim_lat_deg: float | None = None
    sim_lon_deg: float | None = None
    sim_alt_m: float | None = None  # AMSL (SIM_STATE only)
    sim_euler_rad: tuple[float, float, float] | None = None  # roll, pitch, yaw
    sim_rx_s: float | None = None
    params: dict[str, float] = field(default_factory=dict)  # every PARAM_VALUE seen

    def mission_complete(self, last_seq: int, since_s: float) -> bool:
        """Has the AUTO mission been flown to its end since ``since_s``? ArduPilot 4.6 says so with
        MISSION_ITEM_REACHED of the last item or MISSION_CURRENT's mission_state COMPLETE (no "Mission complete"
        text once the last item is a waypoint); older autopilots with the STATUSTEXT."""
        if any(ts >= since_s and seq >= last_seq for ts, seq in self.reached_at):
            return True
        if self.mode == "AUTO" and self.mission_state == MISSION_STATE_COMPLETE:
            return True
        return any(ts >= since_s and "Mission complete" in t for ts, _, t in self.statustexts[-10:])

    def position_ok(self) -> tuple[bool, str]:
        """Does the EKF report a usable absolute position? (False, why) on no fix, no EKF position or a glitch."""
        if self.ekf_flags is None:
            return False, "no EKF_STATUS_REPORT yet"
        if not self.ekf_flags & EKF_POS_HORIZ_ABS or self.ekf_flags & EKF_CONST_POS_MODE:
            return False, f"EKF has no absolute position (GPS fix {self.gps_fix})"
        if self.ekf_flags & EKF_GPS_GLITCHING:
            return False, "EKF reports a GPS glitch"
        return True, ""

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
        self.autopilot_clock = AutopilotClock() if clock is None else None
        self.clock: Callable[[], float] = clock if clock is not None else self.autopilot_clock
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
        self.monitor_changed_s: float | None = None  # link clock of the last change of safety_action
        self.last_outage: tuple[float, float] | None = None  # (lost, back) link clock of the last link loss
        self.rtl_reason: str | None = None  # why the companion itself sent the vehicle home (low battery)
        self.counters: dict[str, int] = {"sent_setpoints": 0, "refused_setpoints": 0, "suppressed_setpoints": 0,
                                         "bad_messages": 0, "console_lines": 0, "commands": 0,
                                         "commands_accepted": 0, "stale_mission_requests": 0}
        self.failures: list[dict[str, Any]] = []  # every refused or unanswered command: {t_s, what, error}
        self.autopilot_events: list[tuple[float, str]] = []  # the autopilot's warnings (failsafes, fence, GPS...)
        self._console = bytearray()
        self._stream: tuple[tuple[float, float, float], float | None, float] | None = None  # (v, yaw, until)
        self._stream_next_s = -1e9
        self.stream_resend_s = 0.5
        self._boot_off_ms: float | None = None
        self._last_boot_ms = 0
        self._hb_thread = None  # live links: heartbeats from a thread (start_heartbeats)
        self._last_poll_wall = time.monotonic()

    # ------------------------------------------------------------------ connect
    @classmethod
    def connect(cls, conn_str: str, timeout_s: float = 30.0, *, clock: Callable[[], float] | None = None,
                pump: Callable[[], None] | None = None, log: TelemetryLog | None = None,
                limits: SafetyLimits | None = None, source_system: int = 255,
                source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, verbose: bool = False) -> AutopilotLink:
        """Open ``tcp:HOST:PORT``, ``udp:HOST:PORT`` (listen), ``udpout:HOST:PORT`` or a serial device
        (``/dev/ttyACM0`` or ``/dev/ttyACM0,57600``) and wait for the autopilot's heartbeat.

        ``clock=None``: the autopilot's clock (:class:`~wi2sar.flight.clock.AutopilotClock`); ``timeout_s`` of
        the heartbeat wait is in wall seconds (before the first message the clock runs at the wall's rate)."""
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
        if link.autopilot_clock is not None:
            link.start_heartbeats()
        return link

    def start_heartbeats(self) -> None:
        """A live link: the companion's heartbeat from a thread, one per vehicle second (the autopilot's clock,
        read without moving it), while the loop polls at least every ``HEARTBEAT_WATCHDOG_S`` wall seconds. A busy
        loop (an XLA compile, a loaded machine: ten vehicle seconds per wall second on SITL at 10x) does not trip
        the autopilot's GCS failsafe; a hung one, a dead process or a cut link does. Sends are serialised (one lock
        around ``mav.send``)."""
        import threading

        lock = threading.Lock()
        send = self.master.mav.send

        def locked_send(*a, **kw):
            with lock:
                return send(*a, **kw)

        self.master.mav.send = locked_send
        self._hb_stop = threading.Event()
        self._last_poll_wall = time.monotonic()

        clk = self.autopilot_clock
        next_s, sent_wall = [-1e18], [-1e18]

        def beat() -> None:
            while not self._hb_stop.is_set():
                w = time.monotonic()
                idle_s = w - self._last_poll_wall
                if idle_s > 4 * HEARTBEAT_WATCHDOG_S:
                    return  # nobody polls this link any more: end (and never reconnect it on a write)
                now = clk.peek() if clk is not None else w
                rate = clk.rate if clk is not None else 1.0
                due = now >= next_s[0] or w - sent_wall[0] >= 1.0 / max(1.0, rate)  # 1 vehicle s, by either clock
                if due and idle_s < HEARTBEAT_WATCHDOG_S:
                    next_s[0], sent_wall[0] = now + 1.0, w
                    self._send_heartbeat()
                self._hb_stop.wait(0.01)

        self._hb_thread = threading.Thread(target=beat, name="wi2sar-heartbeat", daemon=True)
        self._hb_thread.start()

    def _send_heartbeat(self) -> None:
        try:
            self.master.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                           0, 0, mavlink.MAV_STATE_ACTIVE)
        except OSError:  # the socket is down: the link-loss handling (no heartbeat back) says so
            self.counters["send_errors"] = self.counters.get("send_errors", 0) + 1

    def close(self) -> None:
        """Stop the heartbeat thread and close the connection (a close error is logged, not raised)."""
        if self._hb_thread is not None:
            self._hb_stop.set()
            self._hb_thread.join(timeout=5.0)
            self._hb_thread = None
        try:
            self.master.close()
        except OSError as exc:
            self.log.write("error", self.clock(), what="close", error=str(exc))

    # ------------------------------------------------------------------ receive
    def _idle(self) -> None:
        if self.pump is not None:
            self.pump()
        else:
            time.sleep(0.005)

    def poll(self) -> list[Any]:
        """Drain received messages into :attr:`telemetry`; send the companion heartbeat; run safety."""
        now = self.clock()
        self._last_poll_wall = time.monotonic()
        if now >= self.next_heartbeat_s and self._hb_thread is None:
            self.next_heartbeat_s = now + 1.0
            self._send_heartbeat()
        out = []
        for msg in self._received(now):
            if msg.get_type() == "BAD_DATA":
                self._bad_data(msg, now)
                continue
            if self._accept(msg):
                out.append(msg)
        self._run_safety()
        self._keep_streaming(now)
        return out

    def _received(self, now: float, limit: int = 10000):
        """The messages received since the last poll, in order, each as pymavlink has just posted it (at most
        ``limit``; a failed read ends them: counted and logged). Over TCP every byte waiting is read at once and
        parsed with pymavlink's ``parse_buffer``, each message then posted as ``recv_msg`` posts it: the same
        messages, one read per poll where ``recv_msg`` makes two per message. Other connections (and a TCP one that
        logs, or has not settled its MAVLink version yet) use ``recv_msg``."""
        m, n = self.master, 0
        bulk = (isinstance(m, mavutil.mavtcp) and not m.first_byte and not getattr(m, "logfile", None)
                and not getattr(m, "logfile_raw", None))
        try:
            while n < limit:
                if not bulk:
                    msg = m.recv_msg()
                    if msg is None:
                        return
                    n += 1
                    yield msg
                    continue
                data = m.recv(1 << 16)
                got = m.mav.parse_buffer(data) or ()
                for msg in got:
                    m.post_message(msg)  # before the next is posted: a vehicle's first heartbeat sets its system id
                    n += 1
                    yield msg
                if not data and not got:
                    return
        except Exception as exc:  # noqa: BLE001 -- a malformed frame or a dropped socket never stops the loop
            self.counters["bad_messages"] += 1
            self.log.write("bad_data", now, reason=f"{type(exc).__name__}: {exc}"[:200])

    def _bad_data(self, msg, now: float) -> None:
        """Non-MAVLink bytes: printable text is the autopilot's console (logged by line), the rest is counted."""
        data = bytes(getattr(msg, "data", b"") or b"")
        if data and getattr(msg, "reason", "") == "Bad prefix" and all(32 <= b < 127 or b in (9, 10, 13) for b in data):
            self._console += data
            while b"\n" in self._console:
                line, _, rest = bytes(self._console).partition(b"\n")
                self._console = bytearray(rest)
                self._console_line(line, now)
            if len(self._console) > 200:
                self._console_line(bytes(self._console), now)
                self._console.clear()
            return
        self.counters["bad_messages"] += 1
        self.log.write("bad_data", now, reason=str(getattr(msg, "reason", "")), n_bytes=len(data),
                       head=data[:16].hex())

    def _console_line(self, line: bytes, now: float) -> None:
        text = line.decode("ascii", errors="replace").strip()
        if text:
            self.counters["console_lines"] += 1
            self.log.write("console", now, text=text[:200])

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
        if self.autopilot_clock is not None:
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None and (not self.master.target_component
                                   or msg.get_srcComponent() == self.master.target_component):
                self.autopilot_clock.feed(tb)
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
            tel.last_heartbeat_wall_s = time.monotonic()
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
            tel.mission_state = getattr(msg, "mission_state", None)
        elif t == "MISSION_ITEM_REACHED":
            tel.reached.append(msg.seq)
            tel.reached_at.append((now, msg.seq))
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            tel.statustexts.append((now, msg.severity, text))
            del tel.statustexts[:-200]
            self._say(f"vehicle says: {text}")
            low = text.lower()
            if msg.severity <= mavlink.MAV_SEVERITY_WARNING or any(w in low for w in AUTOPILOT_EVENT_WORDS):
                if not low.startswith(("prearm", "arm:")):
                    self.autopilot_events.append((now, text))
                    del self.autopilot_events[:-100]
        elif t in TRUTH_TYPES:
            self._truth(msg, t, now)
        elif t == "PARAM_VALUE":
            tel.params[str(msg.param_id).rstrip("\x00")] = float(msg.param_value)
        if t in LOGGED_TYPES:
            d = msg.to_dict()
            d.pop("mavpackettype", None)
            self.log.write("rx", now, msg=t, **d)
        return True

    def _truth(self, msg, t: str, now: float) -> None:
        """SIM_STATE (position, AMSL altitude, attitude) or SIMSTATE (no altitude): the simulator's truth."""
        tel = self.telemetry
        if t == "SIM_STATE":
            lat, lon = getattr(msg, "lat_int", 0), getattr(msg, "lon_int", 0)
            if lat or lon:
                tel.sim_lat_deg, tel.sim_lon_deg = lat / 1e7, lon / 1e7
            else:  # ArduPilot before the _int extension: degE7 as a float
                tel.sim_lat_deg, tel.sim_lon_deg = msg.lat / 1e7, msg.lon / 1e7
            tel.sim_alt_m = float(msg.alt)
        else:
            tel.sim_lat_deg, tel.sim_lon_deg = msg.lat / 1e7, msg.lng / 1e7
        tel.sim_euler_rad = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        tel.sim_rx_s = now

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
        """The autopilot's time_boot_ms at link-clock time t_s (e.g. a packet's capture time), or None. On the
        autopilot's own clock that is the clock's inverse; on another clock, the smallest-latency offset seen."""
        if self.autopilot_clock is not None:
            return self.autopilot_clock.boot_ms_at(t_s)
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
            if self.safety_action == "stop" and self.monitor_changed_s is not None and tel.last_heartbeat_s:
                self.last_outage = (self.monitor_changed_s, self.clock())  # heartbeats were missing in between
            self.monitor_changed_s = self.clock()
            self.log.write("safety", self.clock(), action=st.action, reason=st.reason)
            self._say(f"safety: {st.action} {st.reason}")
            self.safety_action, self.safety_reason = st.action, st.reason
        if st.action == "rtl" and not self.monitor.rtl_sent:
            self.monitor.rtl_sent = True
            self.rtl_reason = st.reason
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
                     retries: int = 3, record: bool = True) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT. No answer after ``retries`` tries
        within ``timeout_s`` (link clock): LinkError, recorded in :attr:`failures`. The caller decides what a
        refusal means (:meth:`_refused` records it)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.counters["commands"] += 1
        name = command_name(command)
        for attempt in range(retries):
            self.log.write("cmd", self.clock(), command=command, name=name, params=p, attempt=attempt)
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
                result = self._wait(f"COMMAND_ACK of {name}", timeout_s / retries, check)
            except LinkError:
                continue
            self.log.write("ack", self.clock(), command=command, name=name, result=int(result),
                           result_name=result_name(result))
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self.counters["commands_accepted"] += 1
            return int(result)
        err = f"no COMMAND_ACK for {name} after {retries} tries ({timeout_s:g} s)"
        if record:
            self.record_failure(name, err)
        raise LinkError(err)

    def record_failure(self, what: str, error: str) -> None:
        """Record a refused or unanswered command (log ``command_failed`` and :attr:`failures`)."""
        self.failures.append({"t_s": round(self.clock(), 3), "what": what, "error": error})
        self.log.write("command_failed", self.clock(), what=what, error=error)
        self._say(f"command failed: {what}: {error}")

    def _refused(self, what: str, result: int, since_s: float) -> LinkError:
        """The LinkError for a refused command (with the autopilot's recent STATUSTEXTs), recorded."""
        texts = self._recent_texts(since_s)
        err = f"{what} refused ({result_name(result)}){': ' + '; '.join(texts[-3:]) if texts else ''}"
        self.record_failure(what, err)
        return LinkError(err)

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
            raise self._refused(f"mode {mode}", result, t0)
        try:
            self._wait(f"mode {mode} in HEARTBEAT", timeout_s,
                       lambda _m: True if self.telemetry.mode == mode else None)
        except LinkError as exc:
            self.record_failure(f"mode {mode}", str(exc))
            raise
        self.monitor.engage(mode)
        self.log.write("mode_set", self.clock(), mode=mode)

    def request_streams(self, rates_hz: dict[str, float] | None = None,
                        optional: Iterable[str] = TRUTH_TYPES) -> dict[str, int]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each message (vehicle-time intervals); returns the MAV_RESULTs
        (-1: no answer). A refused or unanswered stream is a recorded failure unless it is ``optional`` (the
        simulator's truth, which a real autopilot does not have)."""
        out = {}
        optional = set(optional)
        for name, hz in (rates_hz or DEFAULT_RATES_HZ).items():
            mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            interval_us = -1 if hz <= 0 else int(1e6 / hz)
            try:
                out[name] = self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mid, interval_us],
                                              record=name not in optional)
            except LinkError as exc:
                self.log.write("error", self.clock(), what=f"stream {name}", error=str(exc))
                out[name] = -1
                continue
            if out[name] != mavlink.MAV_RESULT_ACCEPTED and name not in optional:
                self.record_failure(f"stream {name}", f"SET_MESSAGE_INTERVAL refused ({result_name(out[name])})")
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
            raise self._refused("arming", result, t0)
        self._wait("armed in HEARTBEAT", timeout_s, lambda _m: True if self.telemetry.armed else None)

    def disarm(self, timeout_s: float = 10.0) -> None:
        t0 = self.clock()
        result = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0], timeout_s=min(3.0, timeout_s))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise self._refused("disarming", result, t0)
        self._wait("disarmed in HEARTBEAT", timeout_s, lambda _m: True if not self.telemetry.armed else None)

    def takeoff(self, alt_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to alt_m above home (GUIDED, armed, on the ground -- send it promptly)."""
        check_setpoint(self.limits, (0.0, 0.0, -alt_m)) if alt_m >= self.limits.min_alt_m else None
        t0 = self.clock()
        result = self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, 0, 0, alt_m])
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise self._refused("takeoff", result, t0)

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
        """MISSION_COUNT, then answer MISSION_REQUEST and MISSION_REQUEST_INT with MISSION_ITEM_INT until ACK.

        ArduPilot re-requests an item after 1 s (vehicle time) without an answer: at a high SITL speedup a
        request and its repeat can both be answered, and ArduPilot acks the duplicate with
        MAV_MISSION_INVALID_SEQUENCE while the upload goes on. So a request for an item before the newest one
        asked for is stale (not answered), an INVALID_SEQUENCE ack is logged and the upload waits on; any other
        refusal, or no MAV_MISSION_ACCEPTED within ``timeout_s``, raises LinkError (recorded)."""
        items = list(items)
        n = len(items)
        what = f"mission upload ({n} items, type {mission_type})"
        self.log.write("mission_upload", self.clock(), count=n, mission_type=mission_type)
        state: dict[str, Any] = {"last": self.clock(), "sent": set(), "newest": -1, "dup_acks": 0}

        def send_count():
            self.master.mav.mission_count_send(self.master.target_system, self.master.target_component, n,
                                               mission_type)
            state["last"] = self.clock()

        def send_item(seq: int) -> None:
            it = items[seq]
            self.master.mav.mission_item_int_send(
                self.master.target_system, self.master.target_component, seq, it.frame, it.command,
                it.current, it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), float(it.alt_m), mission_type)
            state["sent"].add(seq)
            state["last"] = self.clock()

        def check(msgs):
            for m in msgs:
                t = m.get_type()
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
                if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                    if not 0 <= m.seq < n:
                        raise LinkError(f"mission upload: vehicle asked for item {m.seq} of {n}")
                    if m.seq < state["newest"]:
                        self.counters["stale_mission_requests"] += 1
                        continue
                    state["newest"] = m.seq
                    send_item(m.seq)
                elif t == "MISSION_ACK":
                    if m.type == mavlink.MAV_MISSION_ACCEPTED:
                        return True
                    name = mission_result_name(m.type)
                    if m.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                        state["dup_acks"] += 1
                        self.log.write("mission_ack_ignored", self.clock(), result=name, mission_type=mission_type,
                                       newest_requested=state["newest"])
                        continue
                    raise LinkError(f"mission upload refused: {name}")
            if self.clock() - state["last"] > 2.0 and not state["sent"]:
                send_count()
            return None

        send_count()
        try:
            self._wait(what, timeout_s, check)
        except LinkError as exc:
            self.record_failure(what, str(exc))
            raise
        self.log.write("mission_uploaded", self.clock(), count=n, mission_type=mission_type,
                       duplicate_acks=state["dup_acks"])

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

    def set_current_item(self, seq: int, timeout_s: float = 5.0) -> None:
        """Make mission item ``seq`` the current one: MAV_CMD_DO_SET_MISSION_CURRENT with its COMMAND_ACK (what
        ArduPilot 4.6 wants; MISSION_SET_CURRENT is deprecated and unconfirmed), then MISSION_CURRENT showing
        ``seq``. Only an autopilot that answers the command UNSUPPORTED gets MISSION_SET_CURRENT, and then the
        MISSION_CURRENT report is the confirmation. LinkError (recorded) when refused or not confirmed."""
        t0 = self.clock()
        what = f"set current mission item {seq}"
        result = self.command_long(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, [float(seq), 0.0])
        if result == mavlink.MAV_RESULT_UNSUPPORTED:
            self.log.write("fallback", t0, what=what, via="MISSION_SET_CURRENT")
            self.master.mav.mission_set_current_send(self.master.target_system, self.master.target_component, seq)
        elif result != mavlink.MAV_RESULT_ACCEPTED:
            raise self._refused(what, result, t0)
        self.master.mav.command_long_send(self.master.target_system, self.master.target_component,
                                          mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
                                          0, 0, 0, 0, 0, 0)
        try:
            self._wait(f"MISSION_CURRENT {seq}", timeout_s,
                       lambda ms: True if any(m.get_type() == "MISSION_CURRENT" and m.seq == seq for m in ms)
                       else None)
        except LinkError as exc:
            self.record_failure(what, str(exc))
            raise
        self.log.write("current_item", self.clock(), seq=seq)

    def set_speed(self, speed_ms: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED (ground speed, m/s) with its ack; LinkError (recorded) when refused."""
        t0 = self.clock()
        result = self.command_long(mavlink.MAV_CMD_DO_CHANGE_SPEED, [1.0, float(speed_ms), -1.0])
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise self._refused(f"speed {speed_ms:g} m/s", result, t0)

    # ------------------------------------------------------------------ parameters
    def param_get(self, name: str, timeout_s: float = 3.0, retries: int = 3) -> float:
        """PARAM_REQUEST_READ ``name`` and return its PARAM_VALUE; LinkError when the autopilot does not answer
        (ArduPilot stays silent for an unknown name)."""
        for _ in range(retries):
            self.master.mav.param_request_read_send(self.master.target_system, self.master.target_component,
                                                    name.encode(), -1)
            try:
                return self._wait(f"PARAM_VALUE {name}", timeout_s / retries, lambda ms: next(
                    (float(m.param_value) for m in ms if m.get_type() == "PARAM_VALUE"
                     and str(m.param_id).rstrip("\x00") == name), None))
            except LinkError:
                continue
        raise LinkError(f"parameter {name}: no PARAM_VALUE after {retries} requests ({timeout_s:g} s)")

    def param_set(self, name: str, value: float, timeout_s: float = 3.0, retries: int = 3) -> float:
        """PARAM_SET ``name`` = ``value`` and wait for the PARAM_VALUE echo holding it; returns the value read
        back. LinkError (recorded) when the echo never comes (unknown name) or holds another value."""
        value = float(value)
        got: float | None = None
        for _ in range(retries):
            self.log.write("param_set", self.clock(), name=name, value=value)
            self.master.mav.param_set_send(self.master.target_system, self.master.target_component, name.encode(),
                                           value, mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                got = self._wait(f"PARAM_VALUE {name}", timeout_s / retries, lambda ms: next(
                    (float(m.param_value) for m in ms if m.get_type() == "PARAM_VALUE"
                     and str(m.param_id).rstrip("\x00") == name), None))
            except LinkError:
                continue
            if _same_param(got, value):
                return got
        err = (f"parameter {name}: set {value:g}, read back {got:g}" if got is not None
               else f"parameter {name}: no PARAM_VALUE after {retries} tries (unknown to the autopilot?)")
        self.record_failure(f"param {name}", err)
        raise LinkError(err)

    def configure(self, params: dict[str, float]) -> dict[str, float]:
        """Set each parameter and read it back (:meth:`param_set`); logs ``params`` with the values read back.
        Raises LinkError naming every parameter that did not take."""
        back: dict[str, float] = {}
        errors = []
        for name, value in params.items():
            try:
                back[name] = self.param_set(name, value)
            except LinkError as exc:
                errors.append(str(exc))
        self.log.write("params", self.clock(), set=dict(params), read_back=back, errors=errors)
        if errors:
            raise LinkError("; ".join(errors))
        return back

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
