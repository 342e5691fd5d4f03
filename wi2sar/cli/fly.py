"""``wi2sar fly survey``: upload a survey plan to an autopilot (or the built-in simulator) and fly it.

``--vehicle CONN`` is a MAVLink connection (``tcp:127.0.0.1:5760``, ``udp:0.0.0.0:14550``, ``/dev/ttyACM0,115200``);
``--vehicle sim`` starts the built-in simulated multicopter at the plan's home, in lock-step (as fast as the
CPU allows) or at ``--sim-speedup X``. Returns when the vehicle has landed.
"""

from __future__ import annotations

import argparse
import json
import sys

from wi2sar.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly a survey plan on an autopilot or the built-in simulator", description=__doc__)
    psub = p.add_subparsers(dest="fly_command", metavar="KIND")
    psub.required = True
    s = psub.add_parser("survey", help="upload, take off, fly the survey, RTL, land")
    s.add_argument("--vehicle", required=True, metavar="CONN", help="MAVLink connection string, or 'sim'")
    s.add_argument("--plan", required=True, metavar="FILE", help="QGC .plan (or .waypoints) file")
    s.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    s.add_argument("--log", metavar="FILE", help="append telemetry and commands to this JSON-lines log")
    s.add_argument("--timeout-s", type=float, default=3600.0, help="give up after this long (vehicle clock)")
    s.add_argument("--connect-timeout-s", type=float, default=30.0, help="wait this long for the autopilot")
    s.add_argument("--sim-speedup", type=float, help="with --vehicle sim: run in real time x this (default: "
                   "lock-step, as fast as possible)")
    s.add_argument("--verbose", action="store_true", help="print vehicle messages on stderr")
    s.set_defaults(func=_survey)


def _survey(args: argparse.Namespace) -> int:
    from wi2sar.flight.exports import read_plan
    from wi2sar.flight.link import AutopilotLink, LinkError
    from wi2sar.flight.safety import SafetyLimits
    from wi2sar.flight.telemetry_log import TelemetryLog

    items = read_plan(args.plan)
    if len(items) < 2:
        raise UserError(f"{args.plan}: mission has no items after home")
    home = items[0]
    if home.lat_deg == 0.0 and home.lon_deg == 0.0:
        raise UserError(f"{args.plan}: mission.plannedHomePosition: expected the home lat/lon")
    log = TelemetryLog(args.log) if args.log else None
    alts = [it.alt_m for it in items[1:] if it.lat_deg or it.command == 22]
    limits = SafetyLimits(min_alt_m=0.0, max_alt_m=max(alts + [15.0]) + 20.0, max_radius_m=None)
    server = None
    try:
        if args.vehicle == "sim":
            from wi2sar.sim.mavlink_server import VehicleServer
            from wi2sar.sim.vehicle import SimVehicle

            vehicle = SimVehicle(home.lat_deg, home.lon_deg, home.alt_m)
            server = VehicleServer(vehicle, "tcp:127.0.0.1:0", speedup=args.sim_speedup).start()
            lockstep = args.sim_speedup is None
            link = AutopilotLink.connect(server.conn_str, 30.0, clock=server.clock,
                                         pump=server.pump if lockstep else None, log=log, limits=limits,
                                         verbose=args.verbose)
        else:
            link = AutopilotLink.connect(args.vehicle, args.connect_timeout_s, log=log, limits=limits,
                                         verbose=args.verbose)
        import time

        from wi2sar.flight.fly import fly_survey

        wall0 = time.perf_counter()
        from tqdm import tqdm

        n_items = len(items) - 1
        bar = tqdm(total=n_items, desc="mission items", unit="item", file=sys.stderr, disable=None)

        def progress(lk) -> None:
            seq = min(lk.telemetry.mission_seq, n_items)
            if seq > bar.n:
                bar.update(seq - bar.n)

        try:
            summary = fly_survey(link, items, timeout_s=args.timeout_s, on_tick=progress)
        finally:
            bar.close()
        summary["wall_s"] = round(time.perf_counter() - wall0, 2)
        summary["vehicle"] = args.vehicle
    except LinkError as exc:
        raise UserError(f"--vehicle {args.vehicle}: {exc}") from None
    finally:
        if server is not None:
            server.close()
        if log is not None:
            log.close()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"flown {summary['flown_m']:.0f} m in {summary['duration_s']:.0f} s, max cross-track "
              f"{summary['max_cross_track_m']} m", file=sys.stdout)
    return 0
