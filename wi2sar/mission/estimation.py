"""The mission's estimation part: snapshots -> the flight estimator -> each target's causal ground-plane fusion.

Every snapshot is turned into evidence with the attitude *at its own capture time* and fused from the drone's
position at that time (``pose_at(t_s)``: the vehicle link's attitude and position buffers, interpolated on the
autopilot's clock), never with the tick's latest attitude. The estimator and the fusion are
:class:`wi2sar.doa.DirectionFinder` and its :class:`~wi2sar.doa.finder.Track`: the same code as ``wi2sar replay``.
A target's :class:`wi2sar.flight.guidance.Belief` is what guidance decides from.

The beam is the scenario's ``[drone] template`` (default: the shipped measured template, the one the noise model
was fitted with); ``template = "analytic"`` takes the analytic beam of :mod:`wi2sar.sim.channel`, written as an
axisymmetric :class:`~wi2sar.template.Template` (the mission log says which one was used).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from wi2sar.doa.consistency import Dispersion, misfit, predicted_body_dirs
from wi2sar.flight.guidance import Belief
from wi2sar.frames import dir_from_azel
from wi2sar.sim.channel import DEFAULT_PARAMS, ChannelParams, analytic_gains_db
from wi2sar.template.format import Template, load_template

# padded estimator batch sizes (the jitted search is traced and compiled once per size, at startup): a decision's
# snapshots are estimated together, and a batch of 32 costs about what one of 8 does
BATCHES = (8, 32)
BATCH = BATCHES[-1]
# The misfit a well-specified packet shows on average: above it, the reported radius widens with sqrt(misfit / E0)
# (wi2sar.doa.consistency). Chosen on the forest trial's training seeds 100..119 (design/mission_study.py choose:
# the largest E0 whose radius90 holds the truth for >= 85 % of the located runs); the unseen seeds chose nothing.
MISFIT_E0 = 0.5


def analytic_template(params: ChannelParams = DEFAULT_PARAMS) -> Template:
    """The analytic Gaussian beam as an axisymmetric template (theta 0..180 deg, 1 deg steps)."""
    theta = np.arange(0.0, 181.0)
    u = dir_from_azel(np.zeros_like(theta), np.radians(90.0 - theta))  # angle theta from +z
    g = analytic_gains_db(np.array([[0.0, 0.0, 1.0]]), u, params)[:, 0]
    return Template(theta, np.array([0.0]), g[None, :],
                    {"source": "model", "provenance": {"kind": "wi2sar.sim analytic beam",
                                                       "hpbw_deg": params.hpbw_deg}})


def load_beam(path) -> tuple[Template, str]:
    """The scenario's beam template file, or the analytic beam for ``"analytic"``: (template, description)."""
    if str(path) == "analytic":
        return analytic_template(), "analytic beam"
    from pathlib import Path

    from wi2sar.errors import UserError

    if not Path(path).is_file():
        raise UserError(f"[drone] template: {path} not found (expected a beam template .npz, or \"analytic\")")
    return load_template(path), str(path)


class Evidence(NamedTuple):
    """One estimated snapshot: its capture time, the target, the single-packet world direction (3,) and quality,
    the attitude (3, 3) and position (3,) it was heard with, its readings (n_antennas,) dBm (NaN: not heard),
    how many antennas heard it (0: nothing to fuse) and which antennas were read as "below the floor" (n_antennas,)
    bool: listening, yet their NIC did not decode the frame)."""

    t_s: float
    target: bytes
    u_world: np.ndarray
    quality: float
    rotation: np.ndarray
    pos_ned: np.ndarray
    rss_dbm: np.ndarray
    heard: int
    censored: np.ndarray


PoseAt = Callable[[float], "tuple[np.ndarray, np.ndarray] | None"]  # t_s -> (rotation (3, 3), pos_ned (3,))


class PoseHistory:
    """What the autopilot reported, kept so that a snapshot gets the pose at its own capture time: attitudes from
    the link's ATTITUDE(_QUATERNION) buffer on the autopilot's clock (``time_boot_ms``, interpolated), positions
    from the reported positions of the last seconds (linear). ``pose_at(t_s)`` takes mission time (s since the
    mission's start, the vehicle clock minus ``t0_s``)."""

    def __init__(self, link, t0_s: float, keep_s: float = 10.0):
        self.link, self.t0_s, self.keep_s = link, float(t0_s), keep_s
        self._t: list[float] = []
        self._p: list[np.ndarray] = []

    def add(self, t_s: float, pos_ned: np.ndarray) -> None:
        if self._t and t_s <= self._t[-1]:
            return
        self._t.append(float(t_s))
        self._p.append(np.asarray(pos_ned, float))
        while self._t and self._t[0] < t_s - self.keep_s:
            self._t.pop(0)
            self._p.pop(0)

    def position_at(self, t_s: float) -> np.ndarray | None:
        if not self._t:
            return None
        if t_s <= self._t[0]:
            return self._p[0]
        if t_s >= self._t[-1]:
            return self._p[-1]
        import bisect

        i = bisect.bisect_left(self._t, t_s)
        f = (t_s - self._t[i - 1]) / (self._t[i] - self._t[i - 1])
        return (1.0 - f) * self._p[i - 1] + f * self._p[i]

    def attitude_at(self, t_s: float) -> np.ndarray | None:
        ms = self.link.boot_ms_at(self.t0_s + t_s)
        if ms is None:
            return None
        return self.link.telemetry.attitude.interpolated(ms)

    def pose_at(self, t_s: float):
        rot, pos = self.attitude_at(t_s), self.position_at(t_s)
        return None if rot is None or pos is None else (rot, pos)


class Estimation:
    """Per-target beliefs from snapshots. ``update(snapshots, pose_at)`` estimates them in one batched call and
    fuses each target's in time order; ``belief(target)`` is the latest (None before its first packet).

    ``floor_dbm``: the receivers' decoding sensitivity. A NIC that was listening (it delivers its own AP's beacons)
    but did not decode a frame heard that frame below it on every chain: those antennas enter the estimator as
    censored readings (the Tobit term of :mod:`wi2sar.doa.estimator`), as the artifact flights log them (their
    floor), not as missing. None: unheard antennas are missing."""

    def __init__(self, finder, ground_down_m: float = 0.0, floor_dbm: float | None = None):
        self.df = finder
        self.ground_down_m = float(ground_down_m)
        self.floor_dbm = None if floor_dbm is None else float(floor_dbm)
        self.tracks: dict[bytes, object] = {}
        self.beliefs: dict[bytes, Belief] = {}
        self.dispersion: dict[bytes, Dispersion] = {}
        self._dirs = np.asarray(finder.table.dirs, float)

    def warm_up(self) -> None:
        """Compile the batched estimator, the fusion step (each padded size) and the radius90 before the clock
        runs."""
        from wi2sar.doa.estimator import Packet
        from wi2sar.doa.finder import Track

        rss = np.linspace(-85.0, -60.0, self.df.layout.n)
        for b in BATCHES:
            _, pk = self.df.estimate_batch(np.tile(rss, (b, 1)))
        ll, nh = (np.asarray(x) for x in pk)
        tr = self.df.track(self.ground_down_m)
        for k in Track.PAD:
            tr.add_packets(Packet(np.resize(ll, (k, ll.shape[1])), np.resize(nh, k)),
                           np.broadcast_to(np.eye(3), (k, 3, 3)), np.tile([0.0, 0.0, -30.0], (k, 1)), float(k))
        tr.radius_m(0.9)  # its device half, otherwise compiled at the first belief, inside the loop

    def update(self, snapshots: list, pose_at: PoseAt, listening: np.ndarray | None = None) -> list[Evidence]:
        """Estimate and fuse ``snapshots`` (objects with ``t_s``, ``ta``, ``rss_dbm``; or (snapshot, listening)
        pairs, each with the antennas listening when it was taken); a snapshot with no pose at its time (before the
        first attitude) is skipped. ``listening`` (n_antennas,) bool: the antennas whose NIC is delivering frames
        (None: all), for the snapshots that come without their own. Returns the evidence of each estimated snapshot
        (in the order estimated: by capture time), also of those no antenna heard (fused as nothing)."""
        n = self.df.layout.n
        lis = np.ones(n, bool) if listening is None else np.asarray(listening, bool)
        rows = []
        for s in snapshots:
            s, own = s if isinstance(s, tuple) else (s, None)
            pose = pose_at(float(s.t_s))
            if pose is not None:
                heard = np.isfinite(np.asarray(s.rss_dbm, float))
                rows.append((s, pose[0], pose[1], (lis if own is None else np.asarray(own, bool)) & ~heard))
        return self.update_posed(rows)

    def update_posed(self, rows: list) -> list[Evidence]:
        """:meth:`update` for snapshots that come with their pose and censoring: ``rows`` = [(snapshot, rotation
        (3, 3), pos_ned (3,), censored (n_antennas,) bool)] (``wi2sar mission --replay`` feeds the logged ones)."""
        if not rows:
            return []
        rows.sort(key=lambda x: float(x[0].t_s))
        rss = np.stack([np.asarray(s.rss_dbm, float) for s, _, _, _ in rows])
        rot = np.stack([r for _, r, _, _ in rows])
        pos = np.stack([p for _, _, p, _ in rows])
        cens = np.stack([np.asarray(c, bool) for _, _, _, c in rows])
        if self.floor_dbm is None:
            cens[:] = False
        y = np.where(cens, self.floor_dbm if self.floor_dbm is not None else np.nan, rss)
        e, pk = self._estimate(y, rot)
        ll, nh = (np.asarray(x) for x in pk)
        u = np.asarray(e.u_world, float)
        q = np.asarray(e.quality, float)
        out = []
        by_target: dict[bytes, list[int]] = {}
        for k, (s, r, p, _) in enumerate(rows):
            out.append(Evidence(float(s.t_s), s.ta, u[k], float(q[k]), r, p, rss[k], int(nh[k]), cens[k]))
            if nh[k] > 0:
                by_target.setdefault(s.ta, []).append(k)
        from wi2sar.doa.estimator import Packet
        from wi2sar.doa.finder import fuse_tracks, radii_m

        updates = []
        for ta, ks in by_target.items():
            tr = self.tracks.get(ta)
            if tr is None:
                tr = self.tracks[ta] = self.df.track(self.ground_down_m)
                self.dispersion[ta] = Dispersion()
            idx = np.array(ks)
            if tr.latest is not None:  # prequential: the belief before these packets, in their own evidence
                u = predicted_body_dirs(tr.latest.mean_ne, self.ground_down_m, rot[idx], pos[idx])
                self.dispersion[ta].add(misfit(ll[idx], self._dirs, u))
            updates.append((tr, Packet(ll[idx], nh[idx]), rot[idx], pos[idx], float(rows[ks[-1]][0].t_s)))
        # every target's step dispatched before any is read, then every radius (wi2sar.doa.finder.fuse_tracks)
        fused = fuse_tracks(updates)
        radii = radii_m([u[0] for u in updates], 0.9)
        for (ta, ks), fz, r90 in zip(by_target.items(), fused, radii, strict=True):
            if fz is not None:
                best = float(np.nanmax(rss[ks[-1]]))
                widen = math.sqrt(self.dispersion[ta].factor(MISFIT_E0))
                self.beliefs[ta] = Belief(fz.t_s, fz.bearing_rad, fz.el_rad, fz.quality,
                                          (float(fz.mean_ne[0]), float(fz.mean_ne[1])), widen * r90,
                                          fz.packets, best, self.dispersion[ta].mean)
        return out

    def _estimate(self, rss: np.ndarray, rot: np.ndarray):
        """The batched estimator in padded sizes (one compile per size)."""
        n = len(rss)
        outs = []
        for s in range(0, n, BATCH):
            m = min(BATCH, n - s)
            size = next(b for b in BATCHES if b >= m)
            y = np.full((size, rss.shape[1]), np.nan)
            y[:m] = rss[s:s + m]
            r = np.broadcast_to(np.eye(3), (size, 3, 3)).copy()
            r[:m] = rot[s:s + m]
            e, pk = self.df.estimate_batch(y, r, self.floor_dbm)
            outs.append(([np.asarray(x)[:m] for x in e], [np.asarray(x)[:m] for x in pk]))
        from wi2sar.doa.estimator import Estimate, Packet

        e = Estimate(*(np.concatenate([o[0][i] for o in outs]) for i in range(4)))
        pk = Packet(*(np.concatenate([o[1][i] for o in outs]) for i in range(2)))
        return e, pk

    def forget(self, target: bytes) -> None:
        """Drop the target's fused posterior, belief and misfit: its next packet starts a fresh track (the
        evidence so far contradicted the position it had settled on)."""
        for d in (self.tracks, self.beliefs, self.dispersion):
            d.pop(target, None)

    def belief(self, target: bytes) -> Belief | None:
        return self.beliefs.get(target)

    def misfit(self, target: bytes) -> float:
        """The target's recent mean prequential misfit (:mod:`wi2sar.doa.consistency`; NaN before two updates)."""
        d = self.dispersion.get(target)
        return math.nan if d is None else d.mean

    def covariance(self, target: bytes) -> np.ndarray | None:
        """(2, 2) m^2 of the target's ground position, None before its first packet."""
        tr = self.tracks.get(target)
        if tr is None:
            return None
        cov = tr.covariance()
        return None if cov is None else cov * self.dispersion[target].factor(MISFIT_E0)


__all__ = ["analytic_template", "load_beam", "Estimation", "Evidence", "PoseHistory", "BATCH", "BATCHES", "MISFIT_E0"]
