"""Geodesy (pyproj) and the lens -> body -> world chain with attitudes paired by time_boot_ms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Geod

from wi2sar import frames
from wi2sar.flight.geodesy import AttitudeBuffer, LocalFrame, lens_to_world


def test_local_frame_round_trip_and_distances_match_geod():
    fr = LocalFrame(47.3977, 8.5456, 488.0)
    n, e, d = fr.to_ned(47.4010, 8.5500, 498.0)
    g = Geod(ellps="WGS84")
    az, _, dist = g.inv(8.5456, 47.3977, 8.5500, 47.4010)
    assert math.hypot(n, e) == pytest.approx(dist, rel=1e-4)  # independent geodesic
    assert math.degrees(math.atan2(e, n)) % 360 == pytest.approx(az % 360, abs=0.01)
    assert d == pytest.approx(-10.0, abs=0.05)
    lat, lon, alt = fr.from_ned(n, e, d)
    assert (lat, lon) == pytest.approx((47.4010, 8.5500), abs=1e-10)
    assert alt == pytest.approx(498.0, abs=1e-6)
    pts = fr.from_ned(np.array([0.0, 100.0]), np.array([0.0, -50.0]), 0.0)
    assert pts[0].shape == (2,)


def test_lens_to_world_level_matches_log_convention():
    # level vehicle, yaw 30 deg: world_az = (yaw - az) mod 360, world_el = el
    R = frames.rotation_from_euler(0.0, 0.0, math.radians(30.0))
    b, el = lens_to_world(math.radians(50.0), math.radians(20.0), (0, 0, 0), R)
    assert math.degrees(b) == pytest.approx((30 - 50) % 360)
    assert math.degrees(el) == pytest.approx(20.0)


def test_mount_rotation_and_pitch_are_applied():
    # lens mounted yawed 90 deg right: its nose direction is the body's right
    b, el = lens_to_world(0.0, 0.0, (0.0, 0.0, 90.0), np.eye(3))
    assert math.degrees(b) == pytest.approx(90.0)
    # nose pitched down 30 deg: straight below in the body is 30 deg ahead of nadir in the world
    R = frames.rotation_from_euler(0.0, math.radians(-30.0), 0.0)
    b, el = lens_to_world(0.0, math.radians(90.0), (0, 0, 0), R)
    assert math.degrees(el) == pytest.approx(60.0)
    assert math.degrees(b) == pytest.approx(180.0, abs=1e-6)  # the lens's nadir now points backward


def test_attitude_buffer_pairs_nearest_time_boot_ms():
    buf = AttitudeBuffer()
    for t, yaw in ((1000, 0.0), (1100, 0.5), (1200, 1.0)):
        buf.add_euler(t, 0.0, 0.0, yaw)
    dt, R = buf.nearest(1140)
    assert dt == 40 and math.atan2(R[1, 0], R[0, 0]) == pytest.approx(0.5)
    buf.add_quaternion(1160, [math.cos(0.4), 0, 0, math.sin(0.4)])  # out of order insert, yaw 0.8
    dt, R = buf.nearest(1155)
    assert dt == 5 and math.atan2(R[1, 0], R[0, 0]) == pytest.approx(0.8)
