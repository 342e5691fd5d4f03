"""Geodesy and attitude pairing: WGS-84 <-> local NED/ENU (pyproj topocentric), lens -> body -> world.

The local frame is PROJ's topocentric frame around a reference point (last known position or home):
ENU/NED axes tangent to the WGS-84 ellipsoid at the reference, metres, no hand-written formulas.
Attitude samples (ATTITUDE_QUATERNION or ATTITUDE) are kept by ``time_boot_ms`` so each direction
estimate is rotated with the attitude nearest in vehicle time (docs/conventions.md).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pyproj.enums import TransformDirection

from wi2sar import frames


@dataclass(frozen=True)
class LocalFrame:
    """Local tangent frame around (lat_deg, lon_deg, alt_m) (alt: metres above the WGS-84 ellipsoid or AMSL,
    consistently with the altitudes you pass). ``to_ned``/``from_ned`` broadcast over arrays."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    _fwd: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        from pyproj import Transformer

        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 360.0):
            raise ValueError(f"LocalFrame: lat/lon out of range: {self.lat_deg}, {self.lon_deg}")
        pipeline = (
            "+proj=pipeline +step +proj=axisswap +order=2,1 +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.lat_deg!r} +lon_0={self.lon_deg!r} "
            f"+h_0={self.alt_m!r}"
        )
        object.__setattr__(self, "_fwd", Transformer.from_pipeline(pipeline))

    # ENU --------------------------------------------------------------------------------------------
    def to_enu(self, lat_deg, lon_deg, alt_m):
        """Geodetic (deg, deg, m) -> local (east_m, north_m, up_m)."""
        if _scalars(lat_deg, lon_deg, alt_m):  # one point: pyproj's scalar path is ~10x faster than arrays
            e, n, u = self._fwd.transform(float(lat_deg), float(lon_deg), float(alt_m))
            return float(e), float(n), float(u)
        e, n, u = self._fwd.transform(*np.broadcast_arrays(np.asarray(lat_deg, float), np.asarray(lon_deg, float),
                                                           np.asarray(alt_m, float)))
        return _out(e), _out(n), _out(u)

    def from_enu(self, east_m, north_m, up_m):
        """Local (east_m, north_m, up_m) -> geodetic (lat_deg, lon_deg, alt_m)."""
        if _scalars(east_m, north_m, up_m):
            lat, lon, alt = self._fwd.transform(float(east_m), float(north_m), float(up_m),
                                                direction=TransformDirection.INVERSE)
            return float(lat), float(lon), float(alt)
        x, y, z = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float), np.asarray(up_m, float))
        lat, lon, alt = self._fwd.transform(x, y, z, direction=TransformDirection.INVERSE)
        return _out(lat), _out(lon), _out(alt)

    # NED --------------------------------------------------------------------------------------------
    def to_ned(self, lat_deg, lon_deg, alt_m):
        """Geodetic (deg, deg, m) -> local (north_m, east_m, down_m)."""
        e, n, u = self.to_enu(lat_deg, lon_deg, alt_m)
        return n, e, -u

    def from_ned(self, north_m, east_m, down_m):
        """Local (north_m, east_m, down_m) -> geodetic (lat_deg, lon_deg, alt_m)."""
        return self.from_enu(east_m, north_m, -down_m if _scalars(down_m) else -np.asarray(down_m, float))


def _scalars(*xs) -> bool:
    return all(isinstance(x, (float, int, np.floating, np.integer)) or (isinstance(x, np.ndarray) and x.ndim == 0)
               for x in xs)


def _out(x):
    a = np.asarray(x, float)
    return float(a) if a.ndim == 0 else a


def lens_to_body_rotation(mount_rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Lens -> body rotation from the lens spec's ``[mount] rotation_deg`` (roll, pitch, yaw; ZYX). (3, 3)."""
    r, p, y = np.radians(np.asarray(mount_rotation_deg, float))
    return np.asarray(frames.rotation_from_euler(r, p, y))


def lens_to_world(az_rad, el_rad, mount_rotation_deg, rotation_body_ned):
    """Lens direction (az CCW from nose, el depression) -> world (bearing CW from north, depression), radians.

    ``rotation_body_ned``: (..., 3, 3) body->NED rotation (from the paired attitude).
    """
    u_lens = frames.dir_from_azel(np.asarray(az_rad, float), np.asarray(el_rad, float))
    u_body = np.einsum("ij,...j->...i", lens_to_body_rotation(mount_rotation_deg), u_lens)
    v = np.einsum("...ij,...j->...i", np.asarray(rotation_body_ned, float), u_body)
    return frames.bearing_from_world_dir(v)


class AttitudeBuffer:
    """Recent attitudes keyed by ``time_boot_ms``; :meth:`nearest` pairs an estimate with the closest one.

    Accepts ATTITUDE_QUATERNION (w, x, y, z) or ATTITUDE (roll, pitch, yaw) samples. Out-of-order samples
    are inserted in order; a reboot (time going back by more than 10 s) clears the buffer.
    """

    def __init__(self, maxlen: int = 512):
        self.maxlen = maxlen
        self._t: deque[int] = deque()
        self._r: deque[tuple] = deque()  # ('q', wxyz) or ('e', (roll, pitch, yaw)); rotation on demand
        self._q: deque[np.ndarray | None] = deque()  # each sample's unit quaternion (w, x, y, z), once interpolated

    def __len__(self) -> int:
        return len(self._t)

    def add_quaternion(self, time_boot_ms: int, q_wxyz) -> None:
        self._add(int(time_boot_ms), ("q", tuple(float(x) for x in q_wxyz)))

    def add_euler(self, time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        self._add(int(time_boot_ms), ("e", (float(roll_rad), float(pitch_rad), float(yaw_rad))))

    def _add(self, t: int, sample: tuple) -> None:
        if self._t and t < self._t[-1] - 10_000:
            self._t.clear()
            self._r.clear()
            self._q.clear()
        if not self._t or t >= self._t[-1]:
            if self._t and t == self._t[-1]:
                if sample[0] == "q" or self._r[-1][0] == "e":  # same instant: prefer the quaternion
                    self._r[-1] = sample
                    self._q[-1] = None
                return
            self._t.append(t)
            self._r.append(sample)
            self._q.append(None)
        else:
            i = bisect.bisect_left(self._t, t)
            self._t.insert(i, t)
            self._r.insert(i, sample)
            self._q.insert(i, None)
        while len(self._t) > self.maxlen:
            self._t.popleft()
            self._r.popleft()
            self._q.popleft()

    @staticmethod
    def _rotation(sample: tuple) -> np.ndarray:
        kind, v = sample
        if kind == "q":
            return np.asarray(frames.rotation_from_quaternion(np.asarray(v, float)))
        return np.asarray(frames.rotation_from_euler(*v))

    def _quaternion(self, i: int) -> np.ndarray:
        """Sample i's quaternion, computed on its first interpolation (not for every ATTITUDE received)."""
        q = self._q[i]
        if q is None:
            q = self._q[i] = np.asarray(frames.quaternion_from_rotation(self._rotation(self._r[i])), float)
        return q

    def nearest(self, time_boot_ms: int) -> tuple[int, np.ndarray] | None:
        """(|dt| in ms, body->NED rotation (3, 3)) of the sample nearest in time, or None when empty."""
        if not self._t:
            return None
        t = int(time_boot_ms)
        i = bisect.bisect_left(self._t, t)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self._t):
                dt = abs(self._t[j] - t)
                if best is None or dt < best[0]:
                    best = (dt, j)
        return best[0], self._rotation(self._r[best[1]])

    def interpolated(self, time_boot_ms: float, max_gap_ms: int = 500) -> np.ndarray | None:
        """Body->NED rotation (3, 3) at ``time_boot_ms``: the two samples around it interpolated (quaternion
        nlerp, shortest arc); the nearest one within ``max_gap_ms`` outside their span; None when too far."""
        if not self._t:
            return None
        t = float(time_boot_ms)
        i = bisect.bisect_left(self._t, t)
        if i == 0 or i == len(self._t):
            j = 0 if i == 0 else len(self._t) - 1
            return self._rotation(self._r[j]) if abs(self._t[j] - t) <= max_gap_ms else None
        t0, t1 = self._t[i - 1], self._t[i]
        if t1 - t0 > 2 * max_gap_ms:
            return None
        q0, q1 = self._quaternion(i - 1), self._quaternion(i)
        f = (t - t0) / max(t1 - t0, 1e-9)
        q = (1.0 - f) * q0 + (f if float(q0 @ q1) >= 0.0 else -f) * q1
        return np.asarray(frames.rotation_from_quaternion(q / math.sqrt(float(q @ q))))


def parse_latlon(text: str, where: str = "LAT,LON") -> tuple[float, float]:
    """(lat, lon) degrees from ``"LAT,LON"`` (negative values welcome); UserError naming ``where`` otherwise."""
    from wi2sar.errors import UserError

    try:
        lat, lon = (float(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"{where}: expected LAT,LON in degrees (e.g. -35.3633,149.1652), got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise UserError(f"{where}: {text!r} is not a latitude,longitude in degrees")
    return lat, lon

