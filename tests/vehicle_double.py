"""Strict ArduCopter-like MAVLink vehicle double for the flight tests (lock-step, loopback only).

Built on the package's own simulated vehicle (``wi2sar.sim.vehicle`` + ``wi2sar.sim.mavlink_server``), with
fast readiness (GPS fix at 1 s, EKF/pre-arm at 3 s of vehicle time) and fault injection: link drop, pilot mode
change, battery level. Everything runs on the test's thread: the link's waits advance the virtual clock.
"""

from __future__ import annotations

from dataclasses import replace

from wi2sar.flight.link import AutopilotLink
from wi2sar.flight.safety import SafetyLimits
from wi2sar.sim.mavlink_server import VehicleServer
from wi2sar.sim.vehicle import SimVehicle, VehicleParams

HOME = (47.3977, 8.5456, 488.0)
FAST = VehicleParams(gps_fix_after_s=1.0, ready_after_s=3.0)


class VehicleDouble:
    def __init__(self, conn: str = "tcp:127.0.0.1:0", home=HOME, **params):
        self.vehicle = SimVehicle(*home, replace(FAST, **params))
        self.server = VehicleServer(self.vehicle, conn, speedup=None)

    def connect(self, limits: SafetyLimits | None = None, **kw) -> AutopilotLink:
        return AutopilotLink.connect(self.server.conn_str, 5.0, clock=self.server.clock, pump=self.server.pump,
                                     limits=limits or SafetyLimits(min_alt_m=0.0), **kw)

    def advance(self, link: AutopilotLink, dt_s: float, every_s: float = 0.1, each=None) -> None:
        """Run the vehicle dt_s, polling the link (and calling ``each()``) every every_s."""
        t_end = self.vehicle.t_s + dt_s
        while self.vehicle.t_s < t_end - 1e-9:
            self.server.advance(min(every_s, t_end - self.vehicle.t_s))
            link.poll()
            if each is not None:
                each()

    # faults
    def drop_link(self, duration_s: float) -> None:
        self.server.drop_link(duration_s)

    def pilot_mode(self, mode: str) -> None:
        self.vehicle.pilot_set_mode(mode)

    def set_battery(self, pct: float) -> None:
        self.vehicle.battery_pct_override = pct

    def close(self) -> None:
        self.server.close()


def airborne(double: VehicleDouble, alt_m: float = 10.0, **kw) -> AutopilotLink:
    """Connected, streams on, ready, GUIDED, armed and at alt_m."""
    link = double.connect(**kw)
    link.request_streams()
    link.wait_ready(30.0)
    link.set_mode("GUIDED")
    link.arm()
    link.takeoff(alt_m)
    link.wait_altitude(alt_m, 60.0, tol_m=0.3)
    return link
