"""The frame convention reproduces the artifact logs' earth_azimuth = (yaw - az) mod 360."""

import numpy as np

from wi2sar import frames


def test_level_vehicle_matches_artifact_rule():
    rng = np.random.default_rng(0)
    az = rng.uniform(0, 2 * np.pi, 200)
    el = rng.uniform(0, np.pi / 2 * 0.99, 200)
    yaw = rng.uniform(-np.pi, np.pi, 200)
    rot = frames.rotation_from_euler(np.zeros(200), np.zeros(200), yaw)
    bearing, wel = frames.body_to_world(az, el, rot)
    expect = np.mod(yaw - az, 2 * np.pi)
    diff = np.angle(np.exp(1j * (bearing - expect)))
    assert np.max(np.abs(diff)) < 1e-9
    assert np.allclose(wel, el)


def test_quaternion_equals_euler():
    rng = np.random.default_rng(1)
    r, p, y = rng.uniform(-0.5, 0.5, 3)
    cr, sr, cp, sp, cy, sy = np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2), np.cos(y / 2), np.sin(y / 2)
    q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
    assert np.allclose(frames.rotation_from_quaternion(q), frames.rotation_from_euler(r, p, y), atol=1e-12)


def test_azel_roundtrip():
    az, el = np.array([0.1, 3.0, 6.0]), np.array([0.0, 0.7, -1.2])
    a2, e2 = frames.azel_from_dir(frames.dir_from_azel(az, el))
    assert np.allclose(a2, az) and np.allclose(e2, el)
