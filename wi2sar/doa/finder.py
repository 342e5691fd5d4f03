"""``DirectionFinder``: the flight estimator, file-level (design loop, replay, mission loop and onboard service).

    df = DirectionFinder.from_files("templates/wifi-5g-15cm-measured.npz", "lenses/layouts/paper-2024.json",
                                    mount_rotation=R)
    az_deg, el_deg, quality = df.estimate(rss_dbm)          # rss_dbm (..., N) in the layout's antenna order
    track = df.track()                                       # one target's causal ground-plane fusion
    fused = track.add(rss_dbm, rotation, drone_ned, t_s)     # -> TrackEstimate (direction, position, radius)

az/el are body-frame degrees (docs/conventions.md: az CCW from the nose, el depression); quality is the posterior
mean resultant length (NaN where no antenna was heard). The per-packet model is :mod:`wi2sar.doa.estimator`,
the fusion :mod:`wi2sar.doa.fusion`; both read one noise model (:mod:`wi2sar.doa.noise`) and the template given.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wi2sar.doa import estimator as est
from wi2sar.doa import fusion
from wi2sar.errors import UserError


class TrackEstimate(NamedTuple):
    """A target's fused estimate after a packet: t_s; u_world (3,) NED direction from the drone; bearing_rad /
    el_rad (clockwise from north / depression); quality (mean resultant length); mean_ne (2,) m and cov_ne (2, 2)
    m^2 of the ground position (around the local NED origin); packets so far. The 90 % radius is
    :meth:`Track.radius_m` (computed when asked)."""

    t_s: float
    u_world: np.ndarray
    bearing_rad: float
    el_rad: float
    quality: float
    mean_ne: np.ndarray
    cov_ne: np.ndarray
    packets: int


class DirectionFinder:
    """Template + layout (+ mount, noise model, parameters) -> the jitted flight estimator and its fusion.

    mount_rotation: (3, 3) lens -> body rotation (default identity); noise: a :class:`wi2sar.doa.noise.NoiseModel`
    (default: the shipped flight fit) -- its per-antenna scales and offsets apply to tags it knows; floor_dbm: the
    receivers' floor (readings at or below it are censored), None: none; params / fusion_params: the estimator's and
    the fusion's tuned constants; spacing_deg: the search grid's spacing."""

    def __init__(self, template, layout, mount_rotation=None, noise=None, floor_dbm: float | None = None,
                 params: est.Params = est.DEFAULT_PARAMS, fusion_params: fusion.FusionParams = fusion.DEFAULT_FUSION,
                 spacing_deg: float = 6.0, dtype=None):
        import jax.numpy as jnp

        from wi2sar.doa.noise import load_noise

        self.template = template
        self.layout = layout
        self.noise = load_noise() if noise is None else noise
        self.floor_dbm = floor_dbm
        self.params = params
        self.fusion_params = fusion_params
        self.mount_rotation = np.eye(3) if mount_rotation is None else np.asarray(mount_rotation, float)
        m = self.mount_rotation
        if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6):
            raise UserError("mount_rotation: expected a 3 x 3 rotation matrix (lens -> body)")
        self.dtype = dtype or jnp.float32
        self.np_dtype = np.dtype(self.dtype)  # inputs are converted in numpy: a jnp conversion is a dispatch each
        self.table = est.cached_table(template, layout.look_dirs(), self.mount_rotation,
                                      self.noise.sigma_for(layout.tags), self.noise.bias_for(layout.tags),
                                      self.noise.prior_bins_deg, self.noise.prior_logp, spacing_deg, self.dtype)

    @classmethod
    def from_files(cls, template_path: str | Path, layout_path: str | Path, **kwargs) -> DirectionFinder:
        """Load a template (.npz, wi2sar-template/1) and a layout (ours .json or the authors' .csv/.yaml)."""
        from wi2sar.array.layout import load_layout
        from wi2sar.template.format import load_template

        return cls(load_template(template_path), load_layout(layout_path), **kwargs)

    @property
    def tags(self) -> tuple[str, ...]:
        return self.layout.tags

    def _check(self, rss_dbm) -> np.ndarray:
        y = np.asarray(rss_dbm, dtype=np.float64)
        if y.shape[-1:] != (self.layout.n,):
            raise UserError(f"rss_dbm: expected last dimension {self.layout.n} (antennas {', '.join(self.tags)}), "
                            f"got shape {tuple(y.shape)}")
        return y

    def _floor(self, floor_dbm, shape) -> np.ndarray:
        f = self.floor_dbm if floor_dbm is None else floor_dbm
        f = -np.inf if f is None else f
        return np.broadcast_to(np.asarray(f, float), shape)

    def estimate_batch(self, rss_dbm, rotation=None, floor_dbm=None) -> tuple[est.Estimate, est.Packet]:
        """Packets (B, N) dBm with attitudes (B, 3, 3) body -> NED (default level, north-facing): the estimates and
        the packets' evidence for this finder's fusion (:class:`wi2sar.doa.estimator.Estimate`,
        :class:`~wi2sar.doa.estimator.Packet`)."""
        y = self._check(rss_dbm).reshape(-1, self.layout.n)
        b = y.shape[0]
        rot = (np.broadcast_to(np.eye(3), (b, 3, 3)) if rotation is None
               else np.asarray(rotation, float).reshape(b, 3, 3))
        dt = self.np_dtype
        return est.estimate_batch(self.table, np.asarray(y, dt), np.asarray(self._floor(floor_dbm, (b,)), dt),
                                  np.asarray(rot, dt), self.params, self.fusion_params.look_weight)

    def estimate(self, rss_dbm, rotation=None, floor_dbm=None):
        """(az_deg, el_deg, quality) body frame, numpy arrays of shape (...) for rss_dbm (..., N); rotation
        (..., 3, 3) body -> NED places the depression prior (default: level). One packet (N,) is the flight
        loop's call: one jitted call, numpy in and out."""
        from wi2sar.frames import azel_from_dir

        y = self._check(rss_dbm)
        if y.ndim == 1:
            out = self.estimate_one(y, rotation, floor_dbm)
            a, e = azel_from_dir(out[:3])
            return np.degrees(a), np.degrees(e), out[6]
        lead = y.shape[:-1]
        e_, _ = self.estimate_batch(y, None if rotation is None else np.asarray(rotation).reshape(-1, 3, 3), floor_dbm)
        u = np.asarray(e_.u_body, float)
        a, e = azel_from_dir(u)
        return np.degrees(a).reshape(lead), np.degrees(e).reshape(lead), np.asarray(e_.quality, float).reshape(lead)

    def estimate_one(self, rss_dbm, rotation=None, floor_dbm=None) -> np.ndarray:
        """One packet (N,) -> (8,) numpy [u_body (3), u_world (3), quality, n_heard] (one jitted call)."""
        dt = self.np_dtype
        rot = np.eye(3) if rotation is None else rotation
        f = self.floor_dbm if floor_dbm is None else floor_dbm
        return np.asarray(est.estimate_one(self.table, np.asarray(rss_dbm, dt), dt.type(-np.inf if f is None else f),
                                           np.asarray(rot, dt), self.params), float)

    def track(self, ground_down_m: float = 0.0) -> Track:
        """A new target's causal fusion (ground at ``ground_down_m``, NED down)."""
        return Track(self, ground_down_m)


class Track:
    """One target's ground-plane fusion (:mod:`wi2sar.doa.fusion`), packets added in time order."""

    PAD = (1, 2, 8, 32)  # packets per update, padded: one trace per size at startup (~0.3 s each); 1 and 2 are the
    # explore phase's (an 8-row step costs 3x a 2-row one); 3..8 padded to 8 give their own size's answer bit for bit
    # (tests/test_fusion.py)

    def __init__(self, finder: DirectionFinder, ground_down_m: float = 0.0):
        self.df = finder
        self.ground_down_m = float(ground_down_m)
        self.state: fusion.FusionState | None = None
        self.latest: TrackEstimate | None = None
        self.last_drone_ned: np.ndarray | None = None
        self._t_s = -math.inf  # the state's last packet time (s), kept here: reading it off the state is a sync

    def add_packets(self, pk: est.Packet, rotation, drone_ned, t_s: float) -> TrackEstimate | None:
        """Fuse packets (their evidence ``pk``, leading shape (K,)) heard from drone_ned (K, 3) with attitudes
        rotation (K, 3, 3), the last at t_s; packets with no antenna heard are skipped. Written for the one-packet
        step of a flight loop: every numpy call here costs more than its work (``wi2sar bench estimator``). Several
        targets' packets: :func:`fuse_tracks` (their steps dispatched before any is waited for)."""
        return self._collect(self._dispatch(pk, rotation, drone_ned, t_s))

    def _dispatch(self, pk: est.Packet, rotation, drone_ned, t_s: float):
        """:meth:`add_packets`' device half: the steps dispatched, not waited for; (the packed summary, t_s), or None
        when no packet was heard (the state unchanged)."""
        df, p = self.df, self.df.fusion_params
        n_heard = np.asarray(pk.n_heard)
        k = n_heard.shape[0]
        if k == 1:
            if not n_heard[0] > 0:
                return None
            first = last = 0
        else:
            heard = np.flatnonzero(n_heard > 0)
            if heard.size == 0:
                return None
            first, last = int(heard[0]), int(heard[-1])
        pos = np.asarray(drone_ned, float).reshape(k, 3)
        if self.state is not None and t_s - self._t_s > p.max_gap_s:
            self.state = None
        if self.state is None:  # the state in the finder's dtype, as the packet rows are (a float64 position would
            # make it float64 under x64, as the CLI runs, and every step float64: 2x the time, and XLA's scalar trig)
            at = pos[first].astype(df.np_dtype)
            self.state = fusion.init(at[:2], at, self.ground_down_m, t_s, df.noise.prior_bins_deg,
                                     df.noise.prior_logp, p.cell_m, p.size)
        rows = fusion.packet_rows(np.asarray(pk.ll), rotation, pos, n_heard, t_s, df.np_dtype)
        neigh, most = df.table.neigh, self.PAD[-1]
        for s in range(0, k, most):
            m = min(most, k - s)
            size = next(b for b in self.PAD if b >= m)
            r = rows[s:s + m] if size == m else np.concatenate([rows[s:s + m], np.zeros((size - m, rows.shape[1]),
                                                                                          rows.dtype)])
            self.state, packed = fusion.step(self.state, neigh, r, p)  # padded rows: heard 0, add nothing
        self._t_s = float(t_s)
        self.last_drone_ned = pos[last]
        return packed, float(t_s)

    def _collect(self, pending) -> TrackEstimate | None:
        """:meth:`add_packets`' host half: the latest estimate from :meth:`_dispatch`'s summary (one transfer)."""
        if pending is None:
            return self.latest
        packed, t_s = pending
        fz, n = fusion.unpack(packed)
        ux, uy, uz = fz.u_world.tolist()
        self.latest = TrackEstimate(t_s, fz.u_world, math.atan2(uy, ux) % (2 * math.pi),
                                    math.asin(max(-1.0, min(1.0, uz))), fz.quality, fz.mean_ne, fz.cov_ne, n)
        return self.latest

    def _floor_sigma(self) -> float:
        return fusion.floor_sigma_m(self.state, self.latest.mean_ne, self.last_drone_ned,
                                    self.df.fusion_params.floor_deg)

    def radius_m(self, mass: float = 0.9) -> float:
        """Radius (m) around the latest mean holding ``mass`` of the ground posterior, with the fusion's direction
        error floor (:class:`wi2sar.doa.fusion.FusionParams`) seen from the latest position (NaN before any
        packet)."""
        return radii_m([self], mass)[0]

    def covariance(self) -> np.ndarray | None:
        """(2, 2) m^2 of the ground position: the posterior's, plus the direction error floor (None before any
        packet)."""
        if self.latest is None:
            return None
        return np.asarray(self.latest.cov_ne, float) + np.eye(2) * self._floor_sigma() ** 2

    def add(self, rss_dbm, rotation, drone_ned, t_s: float, floor_dbm=None) -> TrackEstimate | None:
        """Estimate and fuse packets rss_dbm (K, N) (or one (N,)) in one go; see :meth:`add_packets`."""
        y = np.atleast_2d(np.asarray(rss_dbm, float))
        rot = np.asarray(rotation, float).reshape(-1, 3, 3)
        _, pk = self.df.estimate_batch(y, rot, floor_dbm)
        return self.add_packets(pk, rot, drone_ned, t_s)


def fuse_tracks(updates: list) -> list[TrackEstimate | None]:
    """:meth:`Track.add_packets` for several targets, ``updates`` = [(track, packets, rotation, drone_ned, t_s)]: every
    step is dispatched before the first is waited for, so under JAX's async dispatch XLA computes one target's while
    the host prepares the next (the same programs and answers as one target at a time)."""
    packed = [tr._dispatch(pk, rot, pos, t) for tr, pk, rot, pos, t in updates]
    return [u[0]._collect(p) for u, p in zip(updates, packed, strict=True)]


def radii_m(tracks: list[Track], mass: float = 0.9) -> list[float]:
    """:meth:`Track.radius_m` of several tracks, their device halves dispatched before any is read."""
    ready = [tr.state is not None and tr.latest is not None for tr in tracks]
    dist = [fusion.distances(tr.state, tr.latest.mean_ne) if ok else None for tr, ok in zip(tracks, ready, strict=True)]
    return [fusion.radius_from(d, mass, floor_sigma=tr._floor_sigma()) if ok else float("nan")
            for tr, ok, d in zip(tracks, ready, dist, strict=True)]


def _jax_started() -> bool:
    """Has JAX created its backends (after which client settings are fixed)?"""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # private API moved: assume not
        return False


def low_latency_dispatch() -> bool:
    """Run jitted CPU calls inline in the calling thread (JAX's ``jax_cpu_enable_async_dispatch=False``), for a
    mission's process (``wi2sar mission``: live, simulated or recorded radios), whose loop waits for every estimate
    anyway: no handoff to XLA's worker thread and back per call. In the simulated 15-minute mission the estimator and
    fusion took 0.87-0.91 of the vehicle's share of the loop with it against 0.94-0.96 without (8 alternating pairs,
    2-vCPU VM), with the same decisions. Process-wide and read when JAX creates its CPU client, so call it before the
    first JAX computation; returns whether it is in effect. Opt-in: large batched calls lose throughput
    (``wi2sar bench estimator``), so design and replay processes keep the default."""
    import jax

    if not _jax_started():
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    return not jax.config.values.get("jax_cpu_enable_async_dispatch", True)


def flight_client() -> bool:
    """Start JAX's CPU client with one XLA worker thread, for a flight loop's process (the onboard service, a
    simulated mission, their benchmarks). XLA sizes its worker pool from the CPUs the process may use when the
    client starts, and splits its larger kernels across that pool: a loop of small programs then waits on a
    second thread for a part of each (the single call's p99 0.41-0.56 ms with two workers against 0.21-0.23 ms
    with one, p50 0.24-0.27 against 0.13-0.14 ms, fresh processes on a 2-vCPU VM; ``wi2sar bench estimator``
    measures both). The client is started with every thread on one CPU (:func:`wi2sar.cpu.pin`), then every
    thread, XLA's worker included, gets its affinity back. Batches lose throughput (the worker is alone), so
    design and replay processes keep the default. Call before the first JAX computation; returns whether the
    client has one worker (False when JAX had already started, on one CPU, or with ``WI2SAR_PIN=0``)."""
    if _jax_started():
        return False
    from wi2sar import cpu

    token = cpu.pin()
    if token is None:
        return False
    try:
        import jax

        jax.devices("cpu")
    finally:
        cpu.unpin(token)
    return True


def flight_gc(threshold0: int = 20_000):
    """The flight loop's garbage collector, set once its startup is done: every object made so far (JAX, templates,
    tables) frozen, so the collector stops re-scanning them, and generation 0 collected every ``threshold0``
    allocations at the least (frames and messages are short-lived). Returns the call that restores the collector.
    ``wi2sar mission`` and the onboard service fly with it; ``wi2sar bench estimator`` times their calls under it."""
    import gc

    old = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(old[0], int(threshold0)), *old[1:])

    def restore() -> None:
        gc.unfreeze()
        gc.set_threshold(*old)

    return restore


__all__ = ["DirectionFinder", "Track", "TrackEstimate", "fuse_tracks", "radii_m", "low_latency_dispatch",
           "flight_client", "flight_gc"]
