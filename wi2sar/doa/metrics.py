"""Direction-finding scores: PR (cos of the great-circle error), error, and their summaries; body -> world.

PR = cos of the angle between estimate and truth, error = that angle (deg), ambiguous = PR <= 0
(docs/conventions.md). World directions are (bearing clockwise from north, depression), degrees at the edges.
"""

from __future__ import annotations

import numpy as np

from wi2sar.frames import (
    body_to_world,
    great_circle_rad,
    rotation_from_euler,
    rotation_from_quaternion,
    world_dir_from_bearing,
)


def world_from_body(az_deg, el_deg, quat=None, euler_deg=None):
    """Body (az CCW from nose, el depression) -> world (bearing, depression), degrees, (R,) each.

    Attitude: ``quat`` (R, 4) w, x, y, z body->NED (preferred) or ``euler_deg`` (R, 3) roll, pitch, yaw (ZYX).
    The artifact logs' quaternion and Euler angles agree to 2e-4 (rotation-matrix entries) in this convention.
    """
    if quat is not None:
        rot = rotation_from_quaternion(np.asarray(quat, float))
    else:
        e = np.radians(np.asarray(euler_deg, float))
        rot = rotation_from_euler(e[..., 0], e[..., 1], e[..., 2])
    b, el = body_to_world(np.radians(az_deg), np.radians(el_deg), rot)
    return np.degrees(b), np.degrees(el)


def world_from_body_yaw(az_deg, el_deg, yaw_deg):
    """The logs' own conversion, yaw only: bearing = (yaw - az) mod 360, depression = el (degrees)."""
    return np.mod(np.asarray(yaw_deg) - np.asarray(az_deg), 360.0), np.asarray(el_deg, float)


def pr(world_az_deg, world_el_deg, truth_az_deg, truth_el_deg) -> np.ndarray:
    """(R,) PR between world directions (bearing, depression in degrees); NaN where any input is NaN."""
    u = world_dir_from_bearing(np.radians(world_az_deg), np.radians(world_el_deg))
    v = world_dir_from_bearing(np.radians(truth_az_deg), np.radians(truth_el_deg))
    return np.cos(great_circle_rad(u, v))


def error_deg(pr_values) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.asarray(pr_values, float), -1.0, 1.0)))


def summary(pr_values, prefix: str = "") -> dict:
    """Median PR, median / 80th-percentile error (deg) and ambiguous fraction over the finite entries."""
    p = np.asarray(pr_values, float)
    p = p[np.isfinite(p)]
    if p.size == 0:
        return {f"{prefix}rows": 0, f"{prefix}median_pr": None, f"{prefix}median_error_deg": None,
                f"{prefix}p80_error_deg": None, f"{prefix}ambiguous_fraction": None}
    e = error_deg(p)
    return {f"{prefix}rows": int(p.size), f"{prefix}median_pr": float(np.median(p)),
            f"{prefix}median_error_deg": float(np.median(e)), f"{prefix}p80_error_deg": float(np.percentile(e, 80)),
            f"{prefix}ambiguous_fraction": float(np.mean(p <= 0))}


def beats(a: dict, b: dict) -> bool:
    """True if summary ``a`` is better than ``b`` at once on median PR, p80 error and ambiguous fraction."""
    return (a["median_pr"] > b["median_pr"] and a["p80_error_deg"] < b["p80_error_deg"]
            and a["ambiguous_fraction"] < b["ambiguous_fraction"])
