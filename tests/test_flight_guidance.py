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


# proximity from the link: the mission's parameters (wi2sar.mission.guide) for a -92 dBm sensitivity
LINK = GuidanceParams(final_alt_m=25.0, stop_depression_deg=80.0, stop_count=3, stop_window=5, near_rss_dbm=-77.0,
                      near_below_peak_db=6.0, descend_rss_dbm=-80.0, min_quality=0.6)


def test_far_target_with_noisy_high_depression_and_a_weak_link_never_stops():
    """60 m out the fused estimates read 80-88 deg (scattered bearings averaged toward straight down) while the
    link is at -86 dBm: no stop, no descent; the same readings with an overhead-strong link do stop."""
    rng = np.random.default_rng(5)
    vs = VehicleState(0.0, (0.0, 0.0, -25.0))
    st = GuidanceState.initial()
    for k in range(60):
        est = Estimate(rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(80.0, 88.0)), 0.9, k * 1.0,
                       -86.0 + rng.normal(0, 1.5))
        st, cmd = guidance_step(st, est, vs._replace(t_s=k * 1.0), LINK)
        assert cmd.kind != "located"
    st = GuidanceState.initial()
    for k in range(60):
        est = Estimate(rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(80.0, 88.0)), 0.9, k * 1.0,
                       -70.0 + rng.normal(0, 1.5))
        st, cmd = guidance_step(st, est, vs._replace(t_s=k * 1.0), LINK)
        if cmd.kind == "located":
            break
    assert cmd.kind == "located" and k == 2  # three high readings with a near link
    assert cmd.uncertainty_m == pytest.approx(25.0 / math.tan(math.radians(80.0)))


def test_link_below_the_approach_peak_vetoes_the_stop():
    """Passed over the phone (-68 dBm) and drifted off (-80 dBm): high readings there do not stop."""
    vs = VehicleState(0.0, (0.0, 0.0, -25.0))
    st, _ = guidance_step(GuidanceState.initial(), Estimate(0.0, math.radians(60), 0.9, 0.0, -68.0), vs, LINK)
    for k in range(1, 10):
        st, cmd = guidance_step(st, Estimate(0.0, math.radians(85), 0.9, k, -76.5), vs._replace(t_s=k), LINK)
        assert cmd.kind != "located"
    assert st.rss_peak_dbm == -68.0


def test_stop_on_three_of_the_last_five_and_report_from_the_high_readings():
    vs = VehicleState(0.0, (10.0, 0.0, -25.0))
    st = GuidanceState.initial()
    deps = [82, 70, 83, 72, 81]  # never three in a row
    for k, dep in enumerate(deps):
        st, cmd = guidance_step(st, Estimate(math.pi, math.radians(dep), 0.9, k, -70.0), vs._replace(t_s=k), LINK)
    assert cmd.kind == "located"
    off = np.mean([25.0 / math.tan(math.radians(d)) for d in (82, 83, 81)])  # the high readings' ground points
    assert cmd.target_ned_m == pytest.approx((10.0 - off, 0.0), abs=1e-6)
    consecutive = LINK._replace(stop_window=0)
    st = GuidanceState.initial()
    for k, dep in enumerate(deps):
        st, cmd = guidance_step(st, Estimate(math.pi, math.radians(dep), 0.9, k, -70.0), vs._replace(t_s=k),
                                consecutive)
    assert cmd.kind != "located"


def test_descent_waits_for_a_strong_link():
    vs = VehicleState(0.0, (0.0, 0.0, -40.0))
    _, weak = guidance_step(GuidanceState.initial(), Estimate(0.0, math.radians(60), 0.9, 0.0, -85.0), vs, LINK)
    _, strong = guidance_step(GuidanceState.initial(), Estimate(0.0, math.radians(60), 0.9, 0.0, -75.0), vs, LINK)
    assert weak.kind == strong.kind == "velocity"
    assert weak.vel_ned_ms[2] == 0.0 and weak.vel_ned_ms[0] > 0  # keeps its height, flies on
    assert strong.vel_ned_ms[2] > 0  # descends for the final approach


def test_silent_spell_far_away_coasts_along_the_last_bearing_and_climbs_back():
    p = LINK._replace(hold_after_s=8.0, lost_after_s=60.0, coast_speed_ms=1.0, coast_alt_m=40.0)
    vs = VehicleState(0.0, (0.0, 0.0, -25.0))
    st, cmd = guidance_step(GuidanceState.initial(), Estimate(math.pi / 2, math.radians(40), 0.9, 0.0, -85.0), vs, p)
    st, cmd = guidance_step(st, None, vs._replace(t_s=10.0), p)
    assert cmd.kind == "hold" and cmd.reason.startswith("coast")
    assert cmd.vel_ned_ms[1] == pytest.approx(1.0) and abs(cmd.vel_ned_ms[0]) < 1e-9  # east, the last bearing
    assert cmd.vel_ned_ms[2] == pytest.approx(-1.0)  # climbing back toward the survey height
    st, cmd = guidance_step(st, None, vs._replace(t_s=61.0), p)
    assert cmd.kind == "lost"
    # a limited coast: after coast_s on the bearing, hover (climbing if still low)
    st, _ = guidance_step(GuidanceState.initial(), Estimate(math.pi / 2, math.radians(40), 0.9, 0.0, -85.0), vs,
                          p._replace(coast_s=20.0))
    _, cmd = guidance_step(st, None, vs._replace(t_s=27.0), p._replace(coast_s=20.0))
    assert cmd.kind == "hold" and cmd.vel_ned_ms[1] == pytest.approx(1.0)
    _, cmd = guidance_step(st, None, vs._replace(t_s=29.0), p._replace(coast_s=20.0))
    assert cmd.kind == "hold" and cmd.vel_ned_ms[:2] == (0.0, 0.0) and cmd.vel_ned_ms[2] < 0


def test_link_dropping_off_its_peak_turns_the_drone_back_to_where_it_was_strongest():
    """The fused bearing keeps pointing north (lagging after an overflight) while the link falls 10 dB: the
    drone flies back south to the peak point instead of further north; coasting in a silent spell goes there too."""
    p = LINK._replace(return_drop_db=8.0, return_dist_m=15.0, coast_speed_ms=1.0, coast_alt_m=40.0, hold_after_s=8.0,
                      lost_after_s=60.0)
    st, cmd = guidance_step(GuidanceState.initial(), Estimate(0.0, math.radians(50), 0.9, 0.0, -66.0),
                            VehicleState(0.0, (0.0, 0.0, -25.0)), p)
    assert cmd.vel_ned_ms[0] > 0  # north, along the estimate
    st, cmd = guidance_step(st, Estimate(0.0, math.radians(50), 0.9, 10.0, -71.0), VehicleState(10, (10, 0, -25)), p)
    assert cmd.vel_ned_ms[0] > 0  # 5 dB down, 10 m on: still the estimate's way
    st, cmd = guidance_step(st, Estimate(0.0, math.radians(50), 0.9, 20.0, -76.0), VehicleState(20, (20, 0, -25)), p)
    assert cmd.kind == "velocity" and cmd.vel_ned_ms[0] == pytest.approx(-LINK.cruise_speed_ms)  # back south
    assert st.peak_ned_m == (0.0, 0.0)
    st, cmd = guidance_step(st, None, VehicleState(30.0, (20.0, 0.0, -25.0)), p)
    assert cmd.kind == "hold" and cmd.vel_ned_ms[0] == pytest.approx(-1.0)  # coasting back to the peak point


def test_circling_the_phone_with_steep_but_not_vertical_readings_stops_at_the_centroid():
    """The estimator reads ~75 deg overhead and the bearing lags, so the drone circles the phone 5 m out without
    three readings >= 80 deg: the dwell rule stops at the centroid of the circle (the phone), within its bound;
    the same readings with a weak link (far away) never stop."""
    p = LINK._replace(dwell_count=20, dwell_depression_deg=70.0, dwell_window_s=60.0)
    phone = (30.0, -20.0)
    for rss, expect in ((-66.0, True), (-86.0, False)):
        st, cmd = GuidanceState.initial(), None
        for k in range(80):
            a = 0.3 * k
            pos = (phone[0] + 5.0 * math.cos(a), phone[1] + 5.0 * math.sin(a), -25.0)
            est = Estimate((a + math.pi + 1.0) % (2 * math.pi), math.radians(74.0 + (k % 3)), 0.95, float(k), rss)
            st, cmd = guidance_step(st, est, VehicleState(float(k), pos), p)
            if cmd.kind == "located":
                break
        assert (cmd.kind == "located") == expect
        if expect:
            assert k == 19 and cmd.reason.startswith("dwell")
            err = math.hypot(cmd.target_ned_m[0] - phone[0], cmd.target_ned_m[1] - phone[1])
            assert err < 2.0 and cmd.uncertainty_m == pytest.approx(25.0 / math.tan(math.radians(70.0)))


def test_a_far_phone_gone_quiet_is_given_up_sooner_than_a_near_one():
    """lost_far_after_s: the link never reached the descent level (a far phone) -> 'lost' after 25 s of silence,
    so the survey resumes; one heard at the descent level keeps the full lost_after_s (coasting back)."""
    p = LINK._replace(hold_after_s=8.0, lost_after_s=60.0, coast_speed_ms=1.0, coast_alt_m=40.0, coast_s=10.0,
                      lost_far_after_s=25.0)
    vs = VehicleState(0.0, (0.0, 0.0, -40.0))
    far = Estimate(math.pi / 2, math.radians(30), 0.9, 0.0, p.descend_rss_dbm - 5.0)
    st, _ = guidance_step(GuidanceState.initial(), far, vs, p)
    _, cmd = guidance_step(st, None, vs._replace(t_s=24.0), p)
    assert cmd.kind == "hold"
    _, cmd = guidance_step(st, None, vs._replace(t_s=26.0), p)
    assert cmd.kind == "lost" and cmd.reason == "no estimate for 26 s"
    near = far._replace(rss_dbm=p.descend_rss_dbm + 1.0)
    st, _ = guidance_step(GuidanceState.initial(), near, vs, p)
    _, cmd = guidance_step(st, None, vs._replace(t_s=26.0), p)
    assert cmd.kind == "hold"
    _, cmd = guidance_step(st, None, vs._replace(t_s=61.0), p)
    assert cmd.kind == "lost"
    # default params: off (no early loss without a link threshold)
    st, _ = guidance_step(GuidanceState.initial(), far, vs, GuidanceParams(lost_after_s=60.0))
    assert guidance_step(st, None, vs._replace(t_s=26.0), GuidanceParams(lost_after_s=60.0))[1].kind == "hold"

