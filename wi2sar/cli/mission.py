"""``wi2sar mission``: fly a whole search -- simulated radio world and vehicle, a real autopilot, or onboard.

    wi2sar mission --scenario S.toml [--vehicle sim|CONN] [--seed N] [--speed X] --out DIR [--json]
    wi2sar mission --replay DIR [--json]
    wi2sar mission --radio live --config runtime/onboard.toml --scenario PLAN.toml --vehicle CONN --out DIR
                   [--dry-run]   (PLAN.toml: the search area/plan; networks and lens from the onboard config)
    wi2sar mission --scenario S.toml [--vehicle sim|CONN] [--seed N] --radio pcap --from DIR [--nic-map M.toml]
                   --out DIR2 [--json]   (replay per-NIC captures through the live capture path)

Every mission also writes what each NIC heard to DIR/nic/<nic_id>.pcapng (timestamps in mission seconds: frame
time 0 = takeoff done). ``--radio pcap --from DIR/nic`` feeds such files -- or a real flight's per-NIC captures,
named by their interface with ``--nic-map`` -- to the mission loop in place of the radio, paced by the mission
clock, with any vehicle; a simulated mission's recording replays to the same decisions.

The JSON result has ``sim_seconds``, ``wall_seconds`` and ``targets`` [{id, mac, proven, first_heard_s,
located_s, lat, lon, error_m, ...}] and ``flight`` (landed, distance_from_home_m, who had the vehicle, every
command failure, the autopilot parameters set and read back); DIR gets map.png, timeline.png, mission.geojson/.kml
and the logs. With ``--vehicle CONN`` the mission runs on the autopilot's clock (ArduPilot SITL at --speedup 10:
ten times real time). Exit status 0; 1 when a command failed or the vehicle did not land and disarm; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mission", help="run an end-to-end search (simulated, on a real autopilot, or onboard)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", help="scenario TOML (design/scenarios/*.toml)")
    p.add_argument("--vehicle", default="sim",
                   help="'sim' (built-in MAVLink multicopter, lock-step) or a MAVLink connection "
                        "(tcp:127.0.0.1:5760, udpout:..., /dev/ttyACM0,57600); the scenario is placed "
                        "around the area centre")
    p.add_argument("--seed", type=int, help="random seed of the radio world (default: the scenario's)")
    p.add_argument("--speed", type=float, help="pace the simulation at X times real time (default: as fast as "
                                               "possible)")
    p.add_argument("--out", help="output folder (logs, pictures, GeoJSON/KML)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--replay", metavar="DIR", help="re-run the decisions logged in DIR and compare")
    p.add_argument("--radio", choices=("sim", "live", "pcap"), default="sim",
                   help="simulated radio world, the real NICs, or per-NIC captures (--from)")
    p.add_argument("--from", dest="from_dir", metavar="DIR",
                   help="with --radio pcap: folder of per-NIC captures (a mission's DIR/nic) or capture files")
    p.add_argument("--nic-map", help="with --radio pcap: NIC map naming the captures' interfaces (real flights)")
    p.add_argument("--config", help="onboard config for --radio live (runtime/onboard.toml)")
    p.add_argument("--dry-run", action="store_true", help="with --radio live: show the system commands only")
    p.add_argument("--no-pictures", action="store_true", help="skip map.png and timeline.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.radio == "sim" and args.vehicle == "sim" and not args.replay:  # the world's process starts meanwhile
        from wi2sar.sim.world_process import prestart

        prestart()
    from wi2sar.doa.finder import flight_client, low_latency_dispatch
    from wi2sar.errors import UserError

    if not args.replay:  # a flight loop (live, simulated or recorded radios): small batches, each waited for
        low_latency_dispatch()
    flight_client()  # the flight loop's process: JAX's CPU client with one XLA worker (wi2sar bench estimator)

    if args.replay:
        from wi2sar.mission.replay import replay

        res = replay(args.replay)
        _emit(res, args.json, f"replayed {res['decisions']} decisions: {res['matched']} match the log, "
                              f"{res['mismatched']} differ; located {len(res['located'])}")
        return 0 if res["mismatched"] == 0 else 1
    if args.radio == "live":
        from wi2sar.mission.live import run_live

        if not args.config:
            raise UserError("--radio live needs --config onboard.toml (example: runtime/onboard.toml)")
        return run_live(args.config, args.vehicle, args.dry_run, lambda s: print(s, file=sys.stderr),
                        scenario=args.scenario, out=args.out, progress=not args.quiet)
    if not args.scenario:
        raise UserError("--scenario S.toml is required (or --replay DIR, or --radio live --config C)")
    if not args.out:
        raise UserError("--out DIR is required: the mission writes its logs and pictures there")
    if args.speed is not None and not args.speed > 0:
        raise UserError(f"--speed: expected a positive factor, got {args.speed}")
    if (args.from_dir is not None or args.nic_map is not None) and args.radio != "pcap":
        raise UserError("--from/--nic-map go with --radio pcap")
    if args.radio == "pcap" and not args.from_dir:
        raise UserError("--radio pcap needs --from DIR (a mission's DIR/nic, or per-NIC capture files)")
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(args.scenario)
    radio = None
    if args.radio == "pcap":
        from wi2sar.mission.sources import pcap_source_for

        radio = pcap_source_for(sc, args.from_dir, args.nic_map)
    try:
        res = run_mission(sc, args.out, seed=args.seed, vehicle=args.vehicle, speed=args.speed,
                          progress=not args.quiet, write_pictures=not args.no_pictures, radio=radio)
    finally:
        if radio is not None:
            radio.close()
    lines = [f"{t['id']} ({t['mac']}): " + ("not discovered" if not t["proven"] else
             f"proven at {t['proven_s']:.0f} s" + (f", located at {t['located_s']:.0f} s, error "
                                                   f"{t['error_m']:.1f} m" if t["located_s"] is not None else ""))
             for t in res["targets"]]
    _emit(res, args.json, f"{res['scenario']}: {res['sim_seconds']:.0f} s simulated in {res['wall_seconds']:.1f} s; "
                          f"{res['discovered']}/{res['victims']} discovered, {res['located']} located\n  "
          + "\n  ".join(lines) + f"\n  outputs in {res['out']}")
    flight = res.get("flight", {})
    for f in flight.get("command_failures", []):
        print(f"wi2sar: command failed: {f['what']}: {f['error']}", file=sys.stderr)
    if not flight.get("landed", True):
        print(f"wi2sar: the vehicle has not landed and disarmed (mode {flight.get('mode')})", file=sys.stderr)
    return 0 if flight.get("ok", True) else 1  # 1: a command failed or the vehicle did not land (JSON: flight)


def _emit(res: dict, as_json: bool, text: str) -> None:
    if as_json:
        print(json.dumps(res))
    else:
        print(text)
