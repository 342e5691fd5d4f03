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


def test_one_point_and_arrays_convert_alike():
    """A single point takes pyproj's scalar path, arrays the vectorized one: the same numbers either way."""
    fr = LocalFrame(-35.3633, 149.1652, 584.0)
    n, e, d = np.array([12.5, -300.0]), np.array([-40.0, 250.0]), np.array([-30.0, 2.0])
    lat, lon, alt = fr.from_ned(n, e, d)
    for k in range(2):
        one = fr.from_ned(float(n[k]), np.float64(e[k]), d[k])
        assert all(isinstance(x, float) for x in one)
        np.testing.assert_allclose(one, (lat[k], lon[k], alt[k]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(fr.to_ned(*one), (n[k], e[k], d[k]), rtol=0, atol=1e-6)


def test_attitude_buffer_interpolates_between_samples_like_scipy_slerp():
    """Between an ATTITUDE (Euler) and an ATTITUDE_QUATERNION sample 100 ms apart, the interpolated attitude is
    scipy's slerp of the two (nlerp and slerp agree to ~1e-4 rad for a 14-degree step)."""
    from scipy.spatial.transform import Rotation, Slerp

    r0, r1 = (0.05, -0.10, 0.30), (0.12, 0.02, 0.52)
    q1 = Rotation.from_euler("ZYX", r1[::-1]).as_quat()  # x, y, z, w
    buf = AttitudeBuffer()
    buf.add_euler(1000, *r0)
    buf.add_quaternion(1100, [q1[3], q1[0], q1[1], q1[2]])
    ref = Slerp([1000, 1100], Rotation.from_euler("ZYX", [r0[::-1], r1[::-1]]))
    for t in (1000, 1025, 1050, 1090, 1100):
        got = Rotation.from_matrix(buf.interpolated(t))
        assert (got.inv() * ref([t])[0]).magnitude() < 2e-4, t
    assert buf.interpolated(1700) is None  # beyond the last sample by more than max_gap_ms
