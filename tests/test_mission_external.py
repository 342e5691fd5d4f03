"""``--vehicle CONN``: the mission flies an external autopilot (the built-in vehicle served over MAVLink in its
own thread, as SITL would be) whose home is on another continent; the scenario is placed around that home."""

import json
import math

SCENARIO = """
[scenario]
name = "test-external"
duration_s = 20.0

[area]
center_lat_deg = 22.4029
center_lon_deg = 114.2768
width_m = 120.0
height_m = 120.0

[[vegetation]]
name = "trees"
kind = "forest"
rect_m = [0.0, 0.0, 60.0, 60.0]
canopy_height_m = 6.0

[drone]
layout = "{layout}"
alt_m = 20.0
speed_ms = 3.0

[search]
spacing_m = 60.0
max_targets = 1

[[network]]
name = "fam"
ssid = "TestFamilyNet"
passphrase = "test-only-passphrase-77"

[[victim]]
name = "phone"
network = "fam"
east_m = -40.0
north_m = -40.0
power_mode = "active"
"""

HOME = (47.397742, 8.545594)  # ArduPilot SITL's default home (Zurich), far from the scenario's Hong Kong centre


def test_placed_center_puts_the_home_at_its_planned_offset():
    from wi2sar.flight.geodesy import LocalFrame
    from wi2sar.mission.vehicles import placed_center

    for home, ne in ((HOME, (-60.0, -45.0)), ((-33.9, 179.9995), (300.0, 250.0)), ((0.0, 0.0), (0.0, 0.0))):
        lat, lon = placed_center(*home, ne)
        n, e, _ = LocalFrame(lat, lon, 0.0).to_ned(*home, 0.0)
        assert math.hypot(n - ne[0], e - ne[1]) < 1e-3
        assert -180.0 <= lon <= 180.0


def test_mission_with_an_external_vehicle_is_placed_around_its_home(tmp_path, root):
    from wi2sar.flight.geodesy import LocalFrame
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.mavlink_server import VehicleServer
    from wi2sar.sim.scenario import load_scenario
    from wi2sar.sim.vehicle import SimVehicle, VehicleParams

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace("{layout}", str(root / "lenses" / "layouts" / "paper-2024.json")))
    sc = load_scenario(path)
    srv = VehicleServer(SimVehicle(*HOME, 0.0, VehicleParams(endurance_s=3600.0)), "tcp:127.0.0.1:0",
                        speedup=4.0).start()
    try:
        res = run_mission(sc, tmp_path / "out", seed=1, vehicle=srv.conn_str, progress=False, write_pictures=False)
        mission = list(srv.vehicle.mission)
    finally:
        srv.close()

    events = [json.loads(x) for x in (tmp_path / "out" / "mission.jsonl").read_text().splitlines()]
    start = next(e for e in events if e["event"] == "start")
    placed = next(e for e in events if e["event"] == "placed")
    home_ne = start["plan_ned"][0][:2]
    assert (placed["home_lat_deg"], placed["home_lon_deg"]) == HOME
    center = LocalFrame(placed["center_lat_deg"], placed["center_lon_deg"], 0.0)
    n, e, _ = center.to_ned(*HOME, 0.0)
    assert math.hypot(n - home_ne[0], e - home_ne[1]) < 1.0  # the home sits where the plan's home sits
    # the uploaded survey starts at the vehicle's home (the plan's first waypoint), not in Hong Kong
    wp = [m for m in mission[1:] if m.command == 16]
    assert wp, "no survey uploaded"
    hn, he, _ = LocalFrame(*HOME, 0.0).to_ned(wp[0].lat_deg, wp[0].lon_deg, 0.0)
    assert math.hypot(hn, he) < 3.0
    # every survey waypoint lies inside the placed search rectangle
    for m in wp:
        wn, we, _ = center.to_ned(m.lat_deg, m.lon_deg, 0.0)
        assert abs(wn) <= 61.0 and abs(we) <= 61.0
    # the radio world followed the vehicle: frames of the (nearby) phone were captured through the runtime
    assert res["counters"]["frames"] > 0
    assert res["discovered"] == 1 and res["false_targets"] == 0  # the phone 22 m from home proved its handshake
    assert res["vehicle"] == srv.conn_str and res["sim_seconds"] > 0
    saved = json.loads((tmp_path / "out" / "result.json").read_text())
    assert saved["vehicle"] == srv.conn_str and saved["counters"]["frames"] == res["counters"]["frames"]
    assert events[-1]["event"] == "end"
