"""Serve a :class:`~wi2sar.sim.vehicle.SimVehicle` over MAVLink 2 on loopback, the way ArduCopter does.

``VehicleServer(vehicle, "tcp:127.0.0.1:0", speedup=50.0).start()`` runs the virtual clock in a thread at
``speedup`` x real time; ``speedup=None`` is lock-step: nothing moves until the caller runs
``server.advance(dt_s)`` (the mission loop owns the clock; pass ``pump=server.pump`` to
:class:`~wi2sar.flight.link.AutopilotLink`). In both modes pass ``clock=server.clock`` so the link's
timeouts and time_boot_ms pairing run on vehicle time. Clients connect with
``tcp:127.0.0.1:PORT`` (TCP) or ``udpout:127.0.0.1:PORT`` (UDP: the server answers the last sender).

ArduPilot rules modelled here (``../shared/notes/mavlink.md``): nothing but HEARTBEAT streams until
MAV_CMD_SET_MESSAGE_INTERVAL asks (intervals in vehicle time); MISSION_COUNT is answered with
MISSION_REQUEST (not only _INT) item by item with retries; MAV_CMD_DO_SET_MISSION_CURRENT is acked (as
ArduCopter 4.6); PARAM_SET of a known parameter is echoed by PARAM_VALUE, an unknown one is not answered;
a malformed SET_POSITION_TARGET_* (partial or all-ignore type_mask, force bit, accelerations, NaN, bad frame)
makes the vehicle stop.
Faults: :meth:`drop_link` (both directions silent for a while), ``vehicle.pilot_set_mode``, battery.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink2  # noqa: E402 -- the link's dialect (mavutil's): imported once

from wi2sar.sim.vehicle import (  # noqa: E402
    MODE_NAMES,
    MODES,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    RESULT_UNSUPPORTED,
    MissionCmd,
    SimVehicle,
)

# type_mask groups (MAVLink POSITION_TARGET_TYPEMASK)
POS_BITS, VEL_BITS, ACC_BITS, FORCE_BIT, YAW_BIT, YAW_RATE_BIT = 0x7, 0x38, 0x1C0, 0x200, 0x400, 0x800
GLOBAL_FRAMES = {0: "amsl", 3: "rel", 5: "amsl", 6: "rel", 10: "rel", 11: "rel"}
LOCAL_FRAMES = {1, 7, 8, 9}

STREAMABLE = {
    "SYS_STATUS": 1, "SYSTEM_TIME": 2, "GPS_RAW_INT": 24, "ATTITUDE": 30, "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33, "MISSION_CURRENT": 42, "VFR_HUD": 74, "BATTERY_STATUS": 147,
    "EKF_STATUS_REPORT": 193, "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245,
}


# The parameters the mission sets (ArduCopter names and defaults). PARAM_SET is echoed by PARAM_VALUE, an unknown
# name gets no answer (as ArduPilot); the failsafe ones drive the simulated vehicle (``_apply_param``), the fence
# ones are stored only (the built-in vehicle has no fence).
PARAMS_DEFAULT = {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "FS_OPTIONS": 16.0, "BATT_FS_LOW_ACT": 0.0,
                  "BATT_LOW_MAH": 0.0, "BATT_CAPACITY": 3300.0, "FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0,
                  "FENCE_ACTION": 1.0, "FENCE_RADIUS": 150.0, "FENCE_ALT_MAX": 100.0, "GUID_TIMEOUT": 3.0}


@dataclass
class _Upload:
    mission_type: int
    count: int
    items: list
    next_seq: int = 0
    last_req_s: float = -1e9
    retries: int = 0
    src: tuple[int, int] = (255, 0)


class VehicleServer:
    """MAVLink endpoint of a simulated vehicle; see the module docstring."""

    def __init__(self, vehicle: SimVehicle, conn: str = "tcp:127.0.0.1:0", speedup: float | None = 50.0,
                 physics_hz: float = 25.0, sysid: int = 1, compid: int = 1, request_int_every: int = 2):
        self.vehicle = vehicle
        self.speedup = speedup
        self.dt_s = 1.0 / physics_hz
        self.sysid, self.compid = sysid, compid
        self.request_int_every = request_int_every  # every n-th item requested with MISSION_REQUEST_INT
        self.lock = threading.RLock()
        self.mav = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.intervals_s: dict[int, float] = {}
        self.next_due_s: dict[int, float] = {}
        self.next_heartbeat_s = 0.0
        self.uploads: dict[int, _Upload] = {}
        self.download: list | None = None
        self.rally: list[MissionCmd] = []
        self.fence: list[MissionCmd] = []
        self.received_statustexts: list[str] = []
        self.params: dict[str, float] = dict(PARAMS_DEFAULT)
        self.received: dict[str, int] = {}
        self.rejected_setpoints: list[str] = []
        self.sent: dict[str, int] = {}
        self._batch: list[bytes] | None = None  # a lock-step advance's TCP writes, sent as one (see advance)
        self.bad_packets = 0
        self.dropped_out = 0
        self.link_down_until_s = -1.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client: socket.socket | None = None
        self._udp_peer: tuple[str, int] | None = None
        self._next_accept_s = 0.0
        kind, _, rest = conn.partition(":")
        host, _, port = rest.rpartition(":")
        self.kind = kind
        if kind == "tcp":
            self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind((host or "127.0.0.1", int(port or 0)))
            self._listen.listen(1)
            self._listen.setblocking(False)
            self.address = self._listen.getsockname()
            self.conn_str = f"tcp:{self.address[0]}:{self.address[1]}"
        elif kind in ("udp", "udpin"):
            self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._listen.bind((host or "127.0.0.1", int(port or 0)))
            self._listen.setblocking(False)
            self.address = self._listen.getsockname()
            self.conn_str = f"udpout:{self.address[0]}:{self.address[1]}"
        else:
            raise ValueError(f"VehicleServer: connection {conn!r}: expected tcp:HOST:PORT or udp:HOST:PORT")

    # ---------------------------------------------------------------- clock
    def clock(self) -> float:
        """The virtual time in seconds (use as the link's clock in lock-step)."""
        return self.vehicle.t_s

    def advance(self, dt_s: float) -> None:
        """Lock-step: run the vehicle dt_s of virtual time (physics steps + MAVLink in/out).

        Streamed messages fall due on the physics steps but go out at the last step of the call: the caller
        owns the clock and reads telemetry only between calls, so a stream sample from inside the window
        would be superseded unread (at most one message per stream per call; one step per call is the
        autopilot's own cadence, as when the link waits on :meth:`pump`). Over TCP the call's messages go out as
        one send at its end (the same bytes in the same order; one system call, not one per message)."""
        with self.lock:
            end = self.vehicle.t_s + dt_s - 1e-9
            self._batch = [] if self.kind == "tcp" else None
            try:
                self._poll()
                while self.vehicle.t_s < end:
                    step = min(self.dt_s, end - self.vehicle.t_s + 1e-9)
                    self._tick(step, streams=self.vehicle.t_s + step >= end)
            finally:
                batch, self._batch = self._batch, None
                if batch:
                    self._send(b"".join(batch), len(batch))

    def pump(self) -> None:
        """One physics step (the link calls this while it waits, in lock-step)."""
        self.advance(self.dt_s)

    def truth(self):
        with self.lock:
            return self.vehicle.truth()

    def start(self) -> VehicleServer:
        if self.speedup is None:
            return self
        self._thread = threading.Thread(target=self._run, name="sim-vehicle", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for s in (self._client, self._listen):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass

    def __enter__(self) -> VehicleServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        wall0 = time.perf_counter()
        t0 = self.vehicle.t_s
        while not self._stop.is_set():
            target = t0 + (time.perf_counter() - wall0) * float(self.speedup)
            with self.lock:
                self._poll()
                n = 0
                while self.vehicle.t_s + self.dt_s <= target and n < 200:
                    self._tick(self.dt_s)
                    n += 1
            if n < 200:
                time.sleep(0.0005)

    # ---------------------------------------------------------------- faults
    def drop_link(self, duration_s: float) -> None:
        """Both directions silent for duration_s of vehicle time (radio out of range)."""
        self.link_down_until_s = self.vehicle.t_s + duration_s

    def inject_garbage(self, n_bytes: int = 512, seed: int = 0) -> None:
        """Send n_bytes of random bytes (with MAVLink start markers sprinkled in) to the client."""
        rng = np.random.default_rng(seed)
        data = bytearray(rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes())
        for i in range(0, n_bytes, 37):
            data[i] = 0xFD
        self.write(bytes(data))

    @property
    def link_up(self) -> bool:
        return self.vehicle.t_s >= self.link_down_until_s

    # ---------------------------------------------------------------- transport
    def write(self, data: bytes) -> None:  # pymavlink calls this from mav.send
        if not self.link_up:
            return
        if self._batch is not None:
            self._batch.append(data)
            return
        self._send(data, 1)

    def _send(self, data: bytes, messages: int) -> None:
        try:
            if self.kind == "tcp":
                if self._client is not None:
                    self._client.send(data)
            elif self._udp_peer is not None:
                self._listen.sendto(data, self._udp_peer)
        except (BlockingIOError, InterruptedError):
            self.dropped_out += messages
        except OSError:
            self._drop_client()

    def _drop_client(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            except OSError:
                pass
        self._client = None

    def _poll(self) -> None:
        chunks: list[bytes] = []
        if self.kind == "tcp" and (self._client is None or self.vehicle.t_s >= self._next_accept_s):
            self._next_accept_s = self.vehicle.t_s + 1.0
            try:
                c, _ = self._listen.accept()
                c.setblocking(False)
                c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._drop_client()
                self._client = c
            except (BlockingIOError, InterruptedError):
                pass
        if self.kind == "tcp":
            while self._client is not None:
                try:
                    data = self._client.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop_client()
                    break
                if not data:
                    self._drop_client()
                    break
                chunks.append(data)
        else:
            while True:
                try:
                    data, peer = self._listen.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                self._udp_peer = peer
                chunks.append(data)
        if not self.link_up:
            return
        for data in chunks:
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 -- a malformed frame never stops the vehicle
                self.bad_packets += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad_packets += 1
                    continue
                try:
                    self._handle(m)
                except Exception:  # noqa: BLE001
                    self.bad_packets += 1

    def send(self, msg) -> None:
        t = msg.get_type()
        self.sent[t] = self.sent.get(t, 0) + 1
        self.mav.send(msg)

    # ---------------------------------------------------------------- outbound
    def _tick(self, dt_s: float, streams: bool = True) -> None:
        v = self.vehicle
        v.step(dt_s)
        t = v.t_s
        while v.statustexts:
            sev, text = v.statustexts.pop(0)
            self.send(self.mav.statustext_encode(sev, text.encode()[:50]))
        if t >= self.next_heartbeat_s:
            self.next_heartbeat_s = t + 1.0
            self.send(self._heartbeat())
        for mid, iv in self.intervals_s.items() if streams else ():
            if t >= self.next_due_s.get(mid, 0.0) - 1e-6:  # due (within float error of the summed steps)
                self.next_due_s[mid] = max(self.next_due_s.get(mid, 0.0) + iv, t)
                m = self._message(mid)
                if m is not None:
                    self.send(m)
        for up in list(self.uploads.values()):
            if t - up.last_req_s > 1.0:
                if up.retries >= 5:
                    self.send(self.mav.mission_ack_encode(up.src[0], up.src[1],
                                                          mavlink2.MAV_MISSION_OPERATION_CANCELLED,
                                                          up.mission_type))
                    del self.uploads[up.mission_type]
                else:
                    up.retries += 1
                    self._request_item(up)

    def _heartbeat(self):
        v = self.vehicle
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if v.mode in ("GUIDED", "AUTO", "RTL", "LAND"):
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if v.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_ACTIVE if v.armed else mavlink2.MAV_STATE_STANDBY
        if v.failsafe:
            status = mavlink2.MAV_STATE_CRITICAL
        return self.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         MODES[v.mode], status)

    def _message(self, mid: int):  # noqa: C901 -- one branch per message, flat on purpose
        v = self.vehicle
        tb = v.time_boot_ms
        m = self.mav
        if mid == 33:  # reported = truth + the vehicle's error processes (the same in every message)
            lat, lon, alt = v.reported_lla()
            hdg = int(round(math.degrees(v.reported_euler()[2]) * 100)) % 36000
            return m.global_position_int_encode(tb, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                int(round(alt * 1000)), int(round(-v.reported_pos()[2] * 1000)),
                                                *(int(round(x * 100)) for x in v.vel), hdg)
        if mid == 30:
            r, p, y = v.reported_euler()
            return m.attitude_encode(tb, r, p, _wrap_pi(y), *map(float, v.rates))
        if mid == 31:
            q = v.reported_quaternion()
            return m.attitude_quaternion_encode(tb, *map(float, q), *map(float, v.rates), [0.0] * 4)
        if mid == 32:
            return m.local_position_ned_encode(tb, *map(float, v.reported_pos()), *map(float, v.vel))
        if mid == 24:
            lat, lon, alt = v.reported_lla()
            return m.gps_raw_int_encode(int(v.t_s * 1e6), v.gps_fix_type, int(round(lat * 1e7)),
                                        int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                        int(np.linalg.norm(v.vel[:2]) * 100), 0, 12 if v.gps_fix_type >= 3 else 3)
        if mid == 1:
            present = mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            health = 0
            if v.gps_fix_type >= 3:
                health |= mavlink2.MAV_SYS_STATUS_SENSOR_GPS
            if not v.prearm_failures():
                health |= mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            volt = int((12.6 - 2.0 * (1 - v.battery_pct / 100)) * 1000)
            return m.sys_status_encode(present, present, health, 200, volt, 1500 if v.armed else 50,
                                       int(v.battery_pct), 0, 0, 0, 0, 0, 0)
        if mid == 147:
            volt = int((12.6 - 2.0 * (1 - v.battery_pct / 100)) * 1000)
            return m.battery_status_encode(0, 0, 0, 2500, [volt] + [65535] * 9, 1500 if v.armed else 50, -1, -1,
                                           int(v.battery_pct))
        if mid == 193:
            flags = 1 | 2 | 4 | 32
            flags |= (8 | 16 | 256 | 512) if v.ekf_ok else 128
            return m.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        if mid == 242:
            return self._home() if v.home_set else None
        if mid == 245:
            if v.landed:
                ls = mavlink2.MAV_LANDED_STATE_ON_GROUND
            elif v.mode == "LAND" or (v.mode == "RTL" and v.rtl_phase == "land"):
                ls = mavlink2.MAV_LANDED_STATE_LANDING
            elif v.takeoff_alt_m is not None:
                ls = mavlink2.MAV_LANDED_STATE_TAKEOFF
            else:
                ls = mavlink2.MAV_LANDED_STATE_IN_AIR
            return m.extended_sys_state_encode(0, ls)
        if mid == 42:
            return m.mission_current_encode(max(v.mission_seq, 0))
        if mid == 2:
            return m.system_time_encode(0, tb)
        if mid == 74:
            return m.vfr_hud_encode(float(np.linalg.norm(v.vel[:2])), float(np.linalg.norm(v.vel[:2])),
                                    int(math.degrees(v.reported_euler()[2])) % 360, 50 if v.armed else 0,
                                    float(-v.reported_pos()[2]),
                                    float(-v.vel[2]))
        return None

    def _home(self):
        v = self.vehicle
        return self.mav.home_position_encode(int(round(v.home_lat_deg * 1e7)), int(round(v.home_lon_deg * 1e7)),
                                             int(round(v.home_alt_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                             0.0, 0.0, 0.0, int(v.t_s * 1e6))

    # ---------------------------------------------------------------- inbound
    def _handle(self, msg) -> None:  # noqa: C901
        t = msg.get_type()
        self.received[t] = self.received.get(t, 0) + 1
        tgt = getattr(msg, "target_system", None)
        if tgt not in (None, 0, self.sysid):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        v = self.vehicle
        if t == "HEARTBEAT":
            if msg.type != mavlink2.MAV_TYPE_GCS and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                return  # another vehicle
            v.gcs_heartbeat()
        elif t == "COMMAND_LONG":
            result = self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                                 msg.param6, msg.param7])
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, src[0], src[1]))
        elif t == "COMMAND_INT":
            result = self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7,
                                                 msg.y / 1e7, msg.z])
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, src[0], src[1]))
        elif t == "SET_MODE":
            name = MODE_NAMES.get(int(msg.custom_mode))
            if name is not None:
                v.set_mode(name)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self._setpoint(msg, global_frame=True)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg, global_frame=False)
        elif t == "MISSION_COUNT":
            mt = getattr(msg, "mission_type", 0)
            if msg.count == 0:
                self._store(mt, [])
                self.send(self.mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_ACCEPTED, mt))
                return
            up = _Upload(mt, int(msg.count), [None] * int(msg.count), src=src)
            self.uploads[mt] = up
            self._request_item(up)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._mission_item(msg, t == "MISSION_ITEM_INT", src)
        elif t == "MISSION_CLEAR_ALL":
            mt = getattr(msg, "mission_type", 0)
            self._store(mt, [])
            self.send(self.mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_ACCEPTED, mt))
        elif t == "MISSION_REQUEST_LIST":
            mt = getattr(msg, "mission_type", 0)
            items = {0: v.mission, 1: self.fence, 2: self.rally}.get(mt, [])
            self.download = items
            self.send(self.mav.mission_count_encode(src[0], src[1], len(items), mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.download or []
            if 0 <= msg.seq < len(items):
                c = items[msg.seq]
                self.send(self.mav.mission_item_int_encode(
                    src[0], src[1], c.seq, c.frame, c.command, int(c.seq == v.mission_seq), 1, *c.params,
                    int(round(c.lat_deg * 1e7)), int(round(c.lon_deg * 1e7)), c.alt_m,
                    getattr(msg, "mission_type", 0)))
        elif t == "MISSION_SET_CURRENT":  # deprecated (ArduPilot 4.6 still obeys it, unconfirmed)
            v.set_current(int(msg.seq))
        elif t == "PARAM_SET":
            name = str(msg.param_id).rstrip("\x00")
            if name in self.params:
                self.params[name] = float(msg.param_value)
                self._apply_param()
                self._param_value(name)
        elif t == "PARAM_REQUEST_READ":
            name = str(msg.param_id).rstrip("\x00")
            if name in self.params:
                self._param_value(name)
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.received_statustexts.append(text.rstrip("\x00"))

    def _command(self, cmd: int, p: list[float]) -> int:  # noqa: C901
        v = self.vehicle
        if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196) < 0.5
            return v.arm(force=force) if p[0] > 0.5 else v.disarm(force=force)
        if cmd == mavlink2.MAV_CMD_NAV_TAKEOFF:
            return v.takeoff(float(p[6]))
        if cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return RESULT_UNSUPPORTED
            name = MODE_NAMES.get(int(p[1]))
            return RESULT_UNSUPPORTED if name is None else v.set_mode(name)
        if cmd == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.set_mode("RTL")
        if cmd == mavlink2.MAV_CMD_NAV_LAND:
            return v.set_mode("LAND")
        if cmd == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(p[0]), float(p[1])
            if mid not in STREAMABLE.values() and mid != 0:
                return RESULT_DENIED
            if us < 0:
                self.intervals_s.pop(mid, None)
            else:
                self.intervals_s[mid] = max(us, 1000.0) / 1e6 if us > 0 else 0.25
                self.next_due_s[mid] = v.t_s
            return RESULT_ACCEPTED
        if cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            m = self._message(mid)
            if m is None:
                return RESULT_FAILED
            self.send(m)
            return RESULT_ACCEPTED
        if cmd == mavlink2.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                v.speed_ms = min(float(p[1]), v.params.max_speed_ms)
                return RESULT_ACCEPTED
            return RESULT_DENIED
        if cmd == mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT:  # ArduPilot 4.6: ACCEPTED, or FAILED for a bad item
            if p[1] > 0.5:  # reset the mission as well: not modelled
                return RESULT_UNSUPPORTED
            return RESULT_ACCEPTED if v.set_current(int(p[0])) else RESULT_FAILED
        if cmd == mavlink2.MAV_CMD_MISSION_START:
            if v.mode != "AUTO":
                return RESULT_FAILED
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self.send(self.mav.param_value_encode(name.encode(), self.params[name], mavlink2.MAV_PARAM_TYPE_REAL32,
                                              len(names), names.index(name)))

    def _apply_param(self) -> None:
        """The failsafe parameters as the simulated vehicle's behaviour (GCS failsafe, battery failsafe)."""
        import dataclasses

        p = self.params
        gcs = "none" if p["FS_GCS_ENABLE"] < 0.5 else ("rtl_unless_auto" if int(p["FS_OPTIONS"]) & 2 else "rtl")
        low = None
        if p["BATT_FS_LOW_ACT"] > 0.5 and p["BATT_LOW_MAH"] > 0 and p["BATT_CAPACITY"] > 0:
            low = 100.0 * p["BATT_LOW_MAH"] / p["BATT_CAPACITY"]
        v = self.vehicle
        v.params = dataclasses.replace(v.params, gcs_failsafe=gcs, gcs_timeout_s=float(p["FS_GCS_TIMEOUT"]),
                                       batt_low_pct=low if low is not None else v.params.batt_low_pct,
                                       guided_timeout_s=float(p["GUID_TIMEOUT"]))

    def _setpoint(self, msg, global_frame: bool) -> None:
        v = self.vehicle
        if v.mode != "GUIDED":
            return  # ArduCopter ignores setpoints outside GUIDED
        mask = int(msg.type_mask)
        why = _mask_problem(mask)
        frame = int(msg.coordinate_frame)
        if why is None:
            if global_frame and frame not in GLOBAL_FRAMES:
                why = f"frame {frame} not a global frame"
            if not global_frame and frame not in LOCAL_FRAMES:
                why = f"frame {frame} not a local frame"
        use_pos = (mask & POS_BITS) == 0
        use_vel = (mask & VEL_BITS) == 0
        use_yaw = (mask & YAW_BIT) == 0
        if why is None:
            vals = [msg.vx, msg.vy, msg.vz] if use_vel else []
            if use_pos:
                vals += [msg.alt] if global_frame else [msg.x, msg.y, msg.z]
            if use_yaw:
                vals.append(msg.yaw)
            if not all(math.isfinite(x) for x in vals):
                why = "non-finite setpoint"
            elif global_frame and use_pos and msg.lat_int == 0 and msg.lon_int == 0:
                why = "lat/lon 0"
        if why is not None:
            self.rejected_setpoints.append(why)
            v.stop(why)
            return
        yaw = float(msg.yaw) if use_yaw else None
        if use_pos:
            if global_frame:
                n, e, _ = v.frame.to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, v.home_alt_m)
                alt = float(msg.alt) - (v.home_alt_m if GLOBAL_FRAMES[frame] == "amsl" else 0.0)
                pos = np.array([n, e, -alt])
            else:
                pos = self._local(frame, np.array([msg.x, msg.y, msg.z], float))
            v.set_guided_position(pos, yaw)
        else:
            vel = np.array([msg.vx, msg.vy, msg.vz], float)
            if not global_frame and frame in (8, 9):
                vel = _yaw_rot(v.yaw) @ vel
            v.set_guided_velocity(vel, yaw)

    def _local(self, frame: int, xyz: np.ndarray) -> np.ndarray:
        v = self.vehicle
        if frame == 1:
            return xyz
        if frame == 7:
            return v.pos + xyz
        rot = _yaw_rot(v.yaw) @ xyz
        return v.pos + rot if frame == 9 else rot

    def _request_item(self, up: _Upload) -> None:
        up.last_req_s = self.vehicle.t_s
        use_int = self.request_int_every > 0 and up.next_seq % self.request_int_every == 1
        enc = self.mav.mission_request_int_encode if use_int else self.mav.mission_request_encode
        self.send(enc(up.src[0], up.src[1], up.next_seq, up.mission_type))

    def _mission_item(self, msg, is_int: bool, src: tuple[int, int]) -> None:
        mt = getattr(msg, "mission_type", 0)
        up = self.uploads.get(mt)
        if up is None:
            return
        if msg.seq != up.next_seq:
            self._request_item(up)  # out of sequence: ask again for the one we need
            return
        lat = msg.x / 1e7 if is_int else float(msg.x)
        lon = msg.y / 1e7 if is_int else float(msg.y)
        up.items[msg.seq] = MissionCmd(int(msg.seq), int(msg.command), int(msg.frame),
                                       (float(msg.param1), float(msg.param2), float(msg.param3),
                                        float(msg.param4)), lat, lon, float(msg.z))
        up.next_seq += 1
        up.retries = 0
        if up.next_seq >= up.count:
            del self.uploads[mt]
            self._store(mt, up.items)
            self.send(self.mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_ACCEPTED, mt))
        else:
            self._request_item(up)

    def _store(self, mission_type: int, items: list) -> None:
        if mission_type == 0:
            self.vehicle.set_mission(items)
        elif mission_type == 1:
            self.fence = items
        elif mission_type == 2:
            self.rally = items


def _mask_problem(mask: int) -> str | None:
    for bits, name in ((POS_BITS, "position"), (VEL_BITS, "velocity"), (ACC_BITS, "acceleration")):
        if mask & bits not in (0, bits):
            return f"type_mask {mask}: partial {name} bits"
    if mask & FORCE_BIT:
        return f"type_mask {mask}: force bit"
    if (mask & ACC_BITS) != ACC_BITS:
        return f"type_mask {mask}: acceleration targets not supported"
    if (mask & POS_BITS) and (mask & VEL_BITS):
        return f"type_mask {mask}: neither position nor velocity"
    return None


def _yaw_rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
