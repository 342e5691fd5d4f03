"""Opt-in: fly the same survey against ArduPilot SITL. Skipped unless WI2SAR_SITL names an arducopter binary.

    WI2SAR_SITL=/path/to/arducopter [WI2SAR_SITL_DEFAULTS=copter.parm] [WI2SAR_SITL_SPEEDUP=20] \
        pytest tests/test_sitl.py

Loopback only (SITL's tcp:127.0.0.1:5760 + instance offset), speedup 10-50, bounded in time, stops SITL itself.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from wi2sar.flight.exports import mission_items
from wi2sar.flight.fly import fly_survey
from wi2sar.flight.link import AutopilotLink
from wi2sar.flight.planner import survey_plan
from wi2sar.flight.safety import SafetyLimits
from wi2sar.flight.telemetry_log import TelemetryLog

SITL = os.environ.get("WI2SAR_SITL")
HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot's CMAC test field

pytestmark = pytest.mark.skipif(not SITL or not shutil.which(SITL) and not Path(SITL or "").is_file(),
                                reason="WI2SAR_SITL does not name an arducopter SITL binary")


@pytest.fixture
def sitl(tmp_path):
    speedup = min(50, max(10, int(os.environ.get("WI2SAR_SITL_SPEEDUP", "20"))))
    instance = 7
    cmd = [SITL, "--model", "+", "--speedup", str(speedup), "-I", str(instance),
           "--home", f"{HOME[0]},{HOME[1]},{HOME[2]},0"]
    if os.environ.get("WI2SAR_SITL_DEFAULTS"):
        cmd += ["--defaults", os.environ["WI2SAR_SITL_DEFAULTS"]]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield f"tcp:127.0.0.1:{5760 + 10 * instance}", speedup
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def test_survey_on_sitl(sitl, tmp_path):
    conn, speedup = sitl
    time.sleep(1.0)
    plan = survey_plan(HOME[0], HOME[1], width_m=120.0, height_m=80.0, spacing_m=40.0, alt_m=20.0, speed_ms=6.0)
    log = TelemetryLog(tmp_path / "sitl.jsonl")
    link = AutopilotLink.connect(conn, 60.0, log=log, limits=SafetyLimits(min_alt_m=0.0, max_alt_m=60.0))
    try:
        res = fly_survey(link, mission_items(plan), timeout_s=3600.0 / speedup + 120.0,
                         ready_timeout_s=600.0 / speedup + 60.0)
    finally:
        link.close()
        log.close()
    assert res["flown_m"] >= plan.length_m
    assert res["max_cross_track_m"] is not None and res["max_cross_track_m"] < 10.0
    assert res["landed_distance_from_home_m"] < 5.0
