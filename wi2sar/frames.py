"""Angles, direction vectors and frames: the one convention of wi2sar (see docs/conventions.md).

Body frame: FRD (x forward/nose, y right, z down), as MAVLink/ArduPilot and the artifact logs use it.
Lens frame: the lens's own axes; equal to the body frame unless the lens spec gives a mount rotation.
World frame: local NED (x north, y east, z down) around a reference point.

Angles at the edges (files, CLI, logs) are degrees; inside, radians. A body direction is given as

    az: azimuth, counter-clockwise seen from above, from the nose toward the left (the authors' "azimuth");
    el: elevation as a *depression* angle, 0 = horizon, +90 = straight below the drone.

so that, with the vehicle level, ``world_az = (yaw - az) mod 360`` (clockwise from north) and
``world_el = el`` (positive below the drone) -- exactly the artifact flight logs' convention.
Unit vector in FRD: ``u = (cos el cos az, -cos el sin az, sin el)``.

All functions are pure jnp/numpy-agnostic array code (they work on numpy and jax arrays alike),
broadcasting over leading dimensions: angles (...,) -> vectors (..., 3).
"""

from __future__ import annotations

import math

import numpy as np


def _xp(*arrays):
    """jax.numpy for JAX arrays (JAX is then imported already), else NumPy: this module does not import JAX, so
    NumPy-only users (the simulated radio world's process) do not pay its import (~0.5 s)."""
    for a in arrays:
        if type(a).__module__.startswith("jax"):
            import jax.numpy as jnp

            return jnp
    return np


def dir_from_azel(az_rad, el_rad):
    """Body (FRD) unit vector from (az CCW from nose, el depression), radians. (...,) -> (..., 3)."""
    xp = _xp(az_rad, el_rad)
    ce = xp.cos(el_rad)
    return xp.stack([ce * xp.cos(az_rad), -ce * xp.sin(az_rad), xp.sin(el_rad)], axis=-1)


def azel_from_dir(u):
    """Inverse of :func:`dir_from_azel`: (..., 3) -> (az in [0, 2pi), el in [-pi/2, pi/2]), radians."""
    xp = _xp(u)
    u = u / xp.linalg.norm(u, axis=-1, keepdims=True)
    az = xp.mod(xp.arctan2(-u[..., 1], u[..., 0]), 2 * np.pi)
    el = xp.arcsin(xp.clip(u[..., 2], -1.0, 1.0))
    return az, el


def world_dir_from_bearing(bearing_rad, el_rad):
    """NED unit vector from a bearing (clockwise from north) and depression el, radians."""
    xp = _xp(bearing_rad, el_rad)
    ce = xp.cos(el_rad)
    return xp.stack([ce * xp.cos(bearing_rad), ce * xp.sin(bearing_rad), xp.sin(el_rad)], axis=-1)


def bearing_from_world_dir(v):
    """NED vector (..., 3) -> (bearing clockwise from north in [0, 2pi), depression el), radians."""
    xp = _xp(v)
    v = v / xp.linalg.norm(v, axis=-1, keepdims=True)
    bearing = xp.mod(xp.arctan2(v[..., 1], v[..., 0]), 2 * np.pi)
    el = xp.arcsin(xp.clip(v[..., 2], -1.0, 1.0))
    return bearing, el


def rotation_from_euler(roll_rad, pitch_rad, yaw_rad):
    """Body(FRD)->world(NED) rotation matrices from aerospace ZYX Euler angles. (...,) -> (..., 3, 3)."""
    if all(isinstance(a, (float, int, np.floating)) for a in (roll_rad, pitch_rad, yaw_rad)):  # one attitude: math
        cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], [-sp, cp * sr, cp * cr]])
    xp = _xp(roll_rad, pitch_rad, yaw_rad)
    cr, sr = xp.cos(roll_rad), xp.sin(roll_rad)
    cp, sp = xp.cos(pitch_rad), xp.sin(pitch_rad)
    cy, sy = xp.cos(yaw_rad), xp.sin(yaw_rad)
    row0 = xp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1)
    row1 = xp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1)
    row2 = xp.stack([-sp, cp * sr, cp * cr], axis=-1)
    return xp.stack([row0, row1, row2], axis=-2)


def rotation_from_quaternion(q):
    """Body(FRD)->world(NED) rotation from a unit quaternion (w, x, y, z), as MAVLink sends it.

    (..., 4) -> (..., 3, 3).
    """
    xp = _xp(q)
    if xp is np and np.shape(q) == (4,):  # one attitude: math
        w, x, y, z = (float(v) for v in q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    q = q / xp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    row0 = xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1)
    row1 = xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1)
    row2 = xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return xp.stack([row0, row1, row2], axis=-2)


def quaternion_from_rotation(rotation) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (3, 3) (the inverse of
    :func:`rotation_from_quaternion`; Shepperd's method, stable for every rotation)."""
    m = np.asarray(rotation, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    k = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 1e-12))
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 1e-12))
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], 1e-12))
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], 1e-12))
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q) / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def body_to_world(az_rad, el_rad, rotation):
    """Body (az, el) -> world (bearing clockwise from north, depression el), radians, via (..., 3, 3) R."""
    u = dir_from_azel(az_rad, el_rad)
    xp = _xp(u, rotation)
    v = xp.einsum("...ij,...j->...i", rotation, u)
    return bearing_from_world_dir(v)


def great_circle_rad(u, v):
    """Angle between unit vectors (..., 3), radians, numerically stable near 0 and pi."""
    xp = _xp(u, v)
    cross = xp.linalg.norm(xp.cross(u, v), axis=-1)
    dot = xp.sum(u * v, axis=-1)
    return xp.arctan2(cross, dot)
