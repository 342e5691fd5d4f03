"""Guided search: pure step function (synthetic geometry), then closed loop on the vehicle double."""

from __future__ import annotations

import math

import numpy as np
import pytest
from vehicle_double import VehicleDouble, airborne

from wi2sar.flight.guidance import Estimate, GuidanceParams, GuidanceState, TargetQueue, VehicleState, guidance_step


def _true_estimate(pos, target, t, rng, noise_deg=5.0):
    dn, de = target[0] - pos[0], target[1] - pos[1]
    alt = -pos[2]
    b = math.atan2(de, dn) + math.radians(rng.normal(0, noise_deg))
    dep = math.atan2(alt, math.hypot(dn, de)) + math.radians(rng.normal(0, noise_deg / 2))
    return Estimate(b % (2 * math.pi), min(dep, math.pi / 2), 0.9, t)


def test_guidance_converges_on_a_target_and_reports_uncertainty():
    rng = np.random.default_rng(1)
    params = GuidanceParams(final_alt_m=15.0, stop_depression_deg=80.0, stop_count=3)
    target = (120.0, -80.0)
    pos = np.array([0.0, 0.0, -40.0])
    st = GuidanceState.initial()
    dt = 0.5
    for k in range(2000):
        t = k * dt
        est = _true_estimate(pos, target, t, rng)
        st, cmd = guidance_step(st, est, VehicleState(t, tuple(pos)), params)
        if cmd.kind == "located":
            break
        pos = pos + np.array(cmd.vel_ned_ms) * dt
    assert cmd.kind == "located"
    err = math.hypot(cmd.target_ned_m[0] - target[0], cmd.target_ned_m[1] - target[1])
    assert cmd.uncertainty_m == pytest.approx(-pos[2] / math.tan(math.radians(80.0)))
    assert err <= 2 * cmd.uncertainty_m + 1.0
    assert -pos[2] <= 16.0  # descended for the final approach
    # once located it stays located
    st2, cmd2 = guidance_step(st, None, VehicleState(t + 1, tuple(pos)), params)
    assert cmd2.kind == "located" and st2 == st


def test_hold_when_estimates_disagree_then_stop_and_lost():
    p = GuidanceParams(hold_after_s=4.0, lost_after_s=20.0)
    st = GuidanceState.initial()
    vs = VehicleState(0.0, (0.0, 0.0, -30.0))
    for k, b in enumerate([0.0, math.pi, 0.0, math.pi]):
        st, cmd = guidance_step(st, Estimate(b, 0.3, 1.0, k * 0.5), vs._replace(t_s=k * 0.5), p)
    assert cmd.kind == "hold" and "disagree" in cmd.reason
    st, cmd = guidance_step(GuidanceState.initial(), Estimate(1.0, 0.3, 1.0, 0.0), vs, p)
    assert cmd.kind == "velocity" and cmd.vel_ned_ms[0] > 0 and cmd.vel_ned_ms[1] > 0
    st, cmd = guidance_step(st, None, vs._replace(t_s=6.0), p)
    assert cmd.kind == "hold" and cmd.vel_ned_ms == (0.0, 0.0, 0.0)
    st, cmd = guidance_step(st, None, vs._replace(t_s=25.0), p)
    assert cmd.kind == "lost"
    # low-quality estimates are ignored
    st, cmd = guidance_step(GuidanceState.initial(), Estimate(1.0, 0.3, 0.01, 0.0), vs, p)
    assert cmd.kind == "hold"


def test_slows_down_as_elevation_rises():
    vs = VehicleState(0.0, (0.0, 0.0, -30.0))
    speeds, climbs = [], []
    for dep_deg in (10, 55, 75):
        _, cmd = guidance_step(GuidanceState.initial(), Estimate(0.0, math.radians(dep_deg), 1.0, 0.0), vs)
        speeds.append(math.hypot(*cmd.vel_ned_ms[:2]))
        climbs.append(cmd.vel_ned_ms[2])
    assert speeds[0] > speeds[1] > speeds[2] > 0
    assert climbs[0] == 0.0 and climbs[1] > 0 and climbs[2] > 0  # descends (NED +z) as elevation rises


def test_target_queue_then_exploration_resumes():
    q = TargetQueue()
    assert q.exploring and q.active is None
    q.add("a", 10.0)
    q.add("b", 12.0)
    assert q.active == "a" and not q.exploring
    q.done("a", located=True, lat_deg=1.0)
    assert q.active == "b"
    q.done("b", located=False)
    assert q.exploring and q.active is None
    q.add("b", 50.0)  # heard again
    assert q.active == "b"


def test_closed_loop_on_the_double_locates_and_reports_to_gcs():
    d = VehicleDouble()
    try:
        link = airborne(d, 30.0)
        rng = np.random.default_rng(2)
        target = (60.0, 40.0)
        st = GuidanceState.initial()
        params = GuidanceParams(final_alt_m=12.0)
        cmd = None
        for _ in range(1200):
            tr = d.vehicle.truth()
            est = _true_estimate(tr.pos_ned_m, target, tr.t_s, rng)
            pos = link.position_ned()
            st, cmd = guidance_step(st, est, VehicleState(tr.t_s, tuple(pos), tuple(link.telemetry.vel_ned_ms)),
                                    params)
            if cmd.kind == "located":
                break
            if cmd.kind == "velocity":
                assert link.send_velocity_ned(*cmd.vel_ned_ms, yaw_rad=cmd.yaw_rad)
            d.advance(link, 0.25)
        assert cmd.kind == "located"
        err = math.hypot(cmd.target_ned_m[0] - target[0], cmd.target_ned_m[1] - target[1])
        assert err <= 2 * cmd.uncertainty_m + 1.5
        lat, lon, _ = link.frame.from_ned(*cmd.target_ned_m, 0.0)
        link.report_target(lat, lon, cmd.uncertainty_m, 1)
        d.advance(link, 0.5)
        assert any(t.startswith("WI2SAR target 1:") for t in d.server.received_statustexts)
        assert len(d.server.rally) == 1 and d.server.rally[0].lat_deg == pytest.approx(lat, abs=1e-7)
        assert d.server.received.get("NAMED_VALUE_FLOAT", 0) == 4
    finally:
        d.close()
