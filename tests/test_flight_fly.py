"""`wi2sar fly survey` end to end on the built-in vehicle: upload, takeoff, AUTO survey, RTL, landed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from vehicle_double import HOME, VehicleDouble

from wi2sar.cli.main import main
from wi2sar.flight.exports import mission_items
from wi2sar.flight.fly import fly_survey
from wi2sar.flight.planner import survey_plan
from wi2sar.flight.telemetry_log import read_log


def test_fly_survey_on_the_double_tracks_the_plan(tmp_path):
    plan = survey_plan(HOME[0], HOME[1], width_m=160.0, height_m=120.0, spacing_m=40.0, alt_m=20.0, speed_ms=6.0)
    d = VehicleDouble()
    try:
        from wi2sar.flight.telemetry_log import TelemetryLog

        log = TelemetryLog(tmp_path / "fly.jsonl")
        link = d.connect(log=log)
        res = fly_survey(link, mission_items(plan), timeout_s=1200.0)
        log.close()
    finally:
        d.close()
    assert not d.vehicle.armed and d.vehicle.landed
    assert np.hypot(*d.vehicle.pos[:2]) < 1.0  # RTL brought it home
    assert res["flown_m"] >= plan.length_m  # it flew at least the survey track
    assert res["max_cross_track_m"] is not None and res["max_cross_track_m"] < 5.0
    # every waypoint reached, then the final RTL item flown until landing
    assert d.vehicle.mission_reached[-1] == len(d.vehicle.mission) - 2
    assert d.vehicle.mission_seq == len(d.vehicle.mission) - 1 and d.vehicle.mission[-1].command == 20
    recs = read_log(tmp_path / "fly.jsonl")
    kinds = {r["kind"] for r in recs}
    assert {"cmd", "rx", "mission_upload", "mission_uploaded", "state"} <= kinds
    assert [r["t_s"] for r in recs] == sorted(r["t_s"] for r in recs)  # append-only, in time order


def test_cli_fly_survey_sim(tmp_path, capsys):
    p = tmp_path / "s.plan"
    assert main(["plan", "survey", "--center", "47.3977,8.5456", "--width-m", "100", "--height-m", "60",
                 "--spacing-m", "30", "--alt-m", "15", "--speed-ms", "8", "--out", str(p), "--json"]) == 0
    capsys.readouterr()
    assert main(["fly", "survey", "--vehicle", "sim", "--plan", str(p), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert {"flown_m", "duration_s", "max_cross_track_m"} <= set(res)
    assert res["flown_m"] > 300 and res["duration_s"] > 40 and res["max_cross_track_m"] < 5.0


def test_cli_fly_bad_plan_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.plan"
    bad.write_text("{}")
    assert main(["fly", "survey", "--vehicle", "sim", "--plan", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.plan" in err[0]


@pytest.mark.parametrize("conn", ["tcp:127.0.0.1:1"])
def test_cli_fly_unreachable_vehicle_is_one_line(tmp_path, capsys, conn):
    p = tmp_path / "s.plan"
    main(["plan", "survey", "--center", "47.3977,8.5456", "--width-m", "50", "--height-m", "50", "--spacing-m", "25",
          "--alt-m", "15", "--speed-ms", "5", "--out", str(p)])
    capsys.readouterr()
    assert main(["fly", "survey", "--vehicle", conn, "--plan", str(p), "--connect-timeout-s", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "error" in err[-1] and conn in err[-1]


def test_interrupt_survey_for_guided_search_then_resume_auto():
    plan = survey_plan(HOME[0], HOME[1], width_m=120.0, height_m=80.0, spacing_m=40.0, alt_m=20.0, speed_ms=8.0)
    items = mission_items(plan)
    d = VehicleDouble()
    try:
        link = d.connect()
        link.request_streams()
        link.wait_ready(30.0)
        link.upload_mission(items)
        link.set_mode("GUIDED")
        link.arm()
        link.takeoff(20.0)
        link.wait_altitude(20.0, 60.0)
        link.set_mode("AUTO")
        d.advance(link, 15.0)
        seq = link.telemetry.mission_seq
        assert seq >= 3
        link.set_mode("GUIDED")  # a phone answered: guided search takes over, AUTO stops at the stopping point
        for _ in range(10):
            assert link.send_velocity_ned(0.0, -2.0, 0.0)
            d.advance(link, 0.5)
        assert d.vehicle.mode == "GUIDED" and d.vehicle.mission_seq == seq
        link.set_current_item(seq)  # exploration resumes where it was interrupted
        link.set_mode("AUTO")
        link.wait_landed(600.0)
        assert d.vehicle.mission_seq == len(items) - 1 and not d.vehicle.armed
        assert seq in d.vehicle.mission_reached and len(items) - 2 in d.vehicle.mission_reached
    finally:
        d.close()
