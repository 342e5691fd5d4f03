"""Direction estimates for the mission: the estimator (``wi2sar.doa.DirectionFinder``) on batches of snapshots,
turned into world directions with the reported attitude and fused causally per target (``wi2sar.doa.fusion``).

When the scenario names no template file (or the file is not built in this checkout) the analytic beam of
:mod:`wi2sar.sim.channel` is written as an axisymmetric :class:`~wi2sar.template.Template`, so the world and
the estimator still share one beam description (the mission log says which one was used).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from wi2sar.frames import bearing_from_world_dir, dir_from_azel
from wi2sar.sim.channel import DEFAULT_PARAMS, ChannelParams, analytic_gains_db
from wi2sar.template.format import Template, load_template

BATCHES = (2, 8, 32)  # padded estimator batch sizes (the jitted search compiles once per size)
BATCH = BATCHES[-1]
# A snapshot heard on only 1-2 chains gets no score from the estimator (it needs >= 3), only the power-weighted
# look direction of the heard antennas (NaN quality); it enters the fusion as a weak estimate of this quality
# (kappa = 12 * q^2), so a phone heard that way far out under canopy still builds a fused bearing.
WEAK_QUALITY = 0.2


def analytic_template(params: ChannelParams = DEFAULT_PARAMS) -> Template:
    """The analytic Gaussian beam as an axisymmetric template (theta 0..180 deg, 1 deg steps)."""
    theta = np.arange(0.0, 181.0)
    u = dir_from_azel(np.zeros_like(theta), np.radians(90.0 - theta))  # angle theta from +z
    g = analytic_gains_db(np.array([[0.0, 0.0, 1.0]]), u, params)[:, 0]
    return Template(theta, np.array([0.0]), g[None, :],
                    {"source": "model", "provenance": {"kind": "wi2sar.sim analytic beam",
                                                       "hpbw_deg": params.hpbw_deg}})


def load_beam(scenario) -> tuple[Template, str]:
    """The scenario's template, or the analytic beam when none is given/present: (template, description)."""
    name = scenario.drone.template
    if name:
        path = scenario.resolve(name)
        if path.is_file():
            return load_template(path), str(path)
        return analytic_template(), f"analytic beam ({name} not found)"
    return analytic_template(), "analytic beam"


class WorldEstimate(NamedTuple):
    t_s: float
    bearing_rad: float
    el_rad: float  # depression
    quality: float
    v_ned: np.ndarray  # (3,)
    k: int = -1  # row of the batch it came from
    rss_dbm: float = float("nan")  # snapshot: best-chain RSS; fused: median best-chain RSS of the window
    consistency: float = float("nan")  # fused: mean resultant length of the window's snapshot directions
    steep_rad: float = float("nan")  # fused: depression of the window's vector mean (straight down = pi/2)


class Estimator:
    """Batched snapshot -> body (az, el, quality) -> world direction, with the attitude of each snapshot."""

    def __init__(self, template: Template, layout, floor_dbm: float | None = None,
                 weak_quality: float | None = WEAK_QUALITY):
        from wi2sar.doa import DirectionFinder

        self.df = DirectionFinder(template, layout, floor_dbm=floor_dbm)
        self.n = layout.n
        self.weak_quality = weak_quality  # None: drop the 1-2-chain snapshots

    def body(self, rss_dbm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rss (k, N) dBm (NaN missing) -> az_rad, el_rad, quality (k,) in padded batches of BATCH."""
        rss = np.asarray(rss_dbm, float).reshape(-1, self.n)
        out = [np.empty(0)] * 3
        for s in range(0, len(rss), BATCH):
            chunk = rss[s:s + BATCH]
            size = next(b for b in BATCHES if b >= len(chunk))
            pad = np.full((size, self.n), np.nan)
            pad[: len(chunk)] = chunk
            az, el, q = self.df.estimate(np.nan_to_num(pad, nan=-127.0))
            out = [np.concatenate([o, x[: len(chunk)]]) for o, x in zip(out, (az, el, q), strict=True)]
        return np.radians(out[0]), np.radians(out[1]), out[2]

    def world(self, t_s: np.ndarray, rss_dbm: np.ndarray, rotations: np.ndarray) -> list[WorldEstimate]:
        rss = np.asarray(rss_dbm, float).reshape(-1, self.n)
        az, el, q = self.body(rss)
        res = []
        for k in range(len(az)):
            qk = float(q[k])
            if not np.isfinite(qk) and self.weak_quality is not None:
                qk = self.weak_quality  # 1-2 chains: the heard antennas' look direction, weakly
            if not np.isfinite(az[k]) or not np.isfinite(qk):
                continue
            v = rotations[k] @ dir_from_azel(az[k], el[k])
            b, e = bearing_from_world_dir(v)
            best = float(np.nanmax(rss[k])) if np.isfinite(rss[k]).any() else float("nan")
            res.append(WorldEstimate(float(t_s[k]), float(b), float(e), qk, v, k, best))
        return res


class Fusion:
    """Per-target causal fusion on a world grid (wi2sar.doa.fusion): update with each estimate, read the fused one.

    Each snapshot enters as an outlier-tolerant vMF (``fusion.robust_loglik``) and the fused direction is the
    mean of the posterior cap around its mode, with the cap's mass as quality: far from the phone the single
    estimates scatter in bearing, and a plain vMF product (or posterior mean) of scattered bearings points
    straight down -- a confident "it is below you" 60 m away. Alongside, over the last ``window_s``: the median
    best-chain RSS (how close the phone is) and the mean resultant length and depression of the snapshot
    directions (consistent and steep only when the phone is really below). The motion term of the filter assumes a
    ``range_m`` of 25 m (the guided phase's slant range; 60 m lagged the bearing by ~50 deg 10 m from the phone,
    so the drone circled it)."""

    def __init__(self, n_dirs: int = 400, kappa_per_quality: float = 12.0, max_gap_s: float = 20.0,
                 outlier: float = 0.2, cap_deg: float = 30.0, window_s: float = 8.0, robust: bool = True,
                 range_m: float = 25.0):
        from wi2sar.doa import fusion

        self.f = fusion
        self.grid = fusion.make_grid(n_dirs, min_el_deg=-10.0)
        self.params = fusion.FusionParams(max_gap_s=max_gap_s, range_m=range_m)
        self.kappa = kappa_per_quality
        self.outlier, self.cap_rad, self.window_s, self.robust = outlier, math.radians(cap_deg), window_s, robust
        self._fresh = self.f.FusionState(*(np.asarray(x) for x in fusion.init(self.grid)))  # (built once)
        self.states: dict[bytes, object] = {}
        self.latest: dict[bytes, WorldEstimate] = {}
        self.windows: dict[bytes, list[WorldEstimate]] = {}

    def update(self, target: bytes, ests: list[WorldEstimate], speed_ms: float) -> WorldEstimate:
        """Fuse the estimates of one tick (summed log-likelihoods at the latest time) into ``target``'s state."""
        st = self.states.get(target)
        if st is None:
            st = self._fresh
        kappa = [self.kappa * max(est.quality, 0.05) ** 2 for est in ests]
        last = ests[-1]
        if self.robust:  # one jitted call and one device->host copy per tick (fusion.robust_step)
            dirs, kap = _padded_rows([e.v_ned for e in ests], kappa, np.dtype(self.grid.dirs.dtype))
            out = self.f.robust_step(st, dirs, kap, len(ests), last.t_s, float(speed_ms), self.grid, self.params,
                                     self.cap_rad, outlier=self.outlier)
            st, v, r = self.f.unpack_step(np.asarray(out))
            v = v.astype(float)
        else:
            import jax.numpy as jnp

            ll = 0.0
            for est, k in zip(ests, kappa, strict=True):
                ll = ll + self.f.estimate_loglik(jnp.asarray(est.v_ned, self.grid.dirs.dtype), k, self.grid)
            st, mean = self.f.update(st, ll, last.t_s, float(speed_ms), self.grid, self.params)
            # the posterior's mean resultant length (1 = concentrated); a broad posterior's mean points down
            v = np.asarray(mean, float)
            p = np.exp(np.asarray(st.logp, float) - np.max(np.asarray(st.logp, float)))
            r = float(np.linalg.norm((p / p.sum()) @ np.asarray(self.grid.dirs, float)))
        self.states[target] = st
        b, e = bearing_from_world_dir(v)
        fused = WorldEstimate(last.t_s, float(b), float(e), r, v, -1, *self._window(target, ests, last.t_s))
        self.latest[target] = fused
        return fused

    def _window(self, target: bytes, ests: list[WorldEstimate], t_s: float) -> tuple[float, float, float]:
        """:func:`window_stats` of the target's snapshots of the last ``window_s`` (kept as arrays: up to 8
        snapshots a tick over 8 s is a few hundred rows, re-stacked from objects every tick it cost 0.2 ms)."""
        t_new = np.array([e.t_s for e in ests], float)
        rss_new = np.array([e.rss_dbm for e in ests], float)
        v_new = np.array([np.asarray(e.v_ned, float) for e in ests]).reshape(-1, 3)
        old = self.windows.get(target)
        if old is not None:
            keep = t_s - old[0] <= self.window_s
            t_new = np.concatenate([old[0][keep], t_new])
            rss_new = np.concatenate([old[1][keep], rss_new])
            v_new = np.concatenate([old[2][keep], v_new])
        self.windows[target] = (t_new, rss_new, v_new)
        return _window_stats(rss_new, v_new)

    def reset(self, target: bytes) -> None:
        self.states.pop(target, None)
        self.latest.pop(target, None)
        self.windows.pop(target, None)


def _padded_rows(vs: list, kappa: list[float], dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
    """Directions (M, 3) and concentrations (M,) as ``dtype`` arrays padded to M = max(8, next power of two), so
    the jitted fusion step compiles once per size class (rows past the real ones are zeros, never read)."""
    m = max(8, 1 << (len(vs) - 1).bit_length())
    dirs = np.zeros((m, 3), dtype)
    dirs[: len(vs)] = np.asarray(vs, float)
    kap = np.zeros(m, dtype)
    kap[: len(kappa)] = kappa
    return dirs, kap


def window_stats(ests: list[WorldEstimate]) -> tuple[float, float, float]:
    """(median best-chain RSS dBm, mean resultant length, depression rad of the vector mean) of snapshots."""
    return _window_stats(np.array([e.rss_dbm for e in ests], float),
                         np.stack([np.asarray(e.v_ned, float) for e in ests]))


def _window_stats(rss: np.ndarray, v_ned: np.ndarray) -> tuple[float, float, float]:
    """:func:`window_stats` of best-chain RSS (n,) dBm and NED unit vectors (n, 3)."""
    fin = np.isfinite(rss)
    level = float(np.median(rss[fin])) if fin.any() else float("nan")
    m = np.mean(v_ned, axis=0)
    r = float(np.linalg.norm(m))
    steep = float(math.asin(np.clip(m[2] / r, -1.0, 1.0))) if r > 0 else float("nan")
    return level, r, steep


__all__ = ["analytic_template", "load_beam", "Estimator", "Fusion", "WorldEstimate", "window_stats", "BATCH", "BATCHES"]
