"""Causal fusion of one target's packets: a posterior over the target's position on the ground.

A lost phone lies on the ground and stays (or walks slowly). Each packet, heard from a known drone position
with a known attitude, constrains the direction from the drone to the phone; the posterior over ground
positions collects every packet heard so far, each seen from where the drone was: as the drone moves, the
bearings cross (parallax) and the position firms up. The fused direction is the posterior mean of the unit
vectors from the drone's current position to the ground cells; the target's location is the posterior's mean
and covariance, with ``radius_m(state, 0.9)`` the radius around the mean holding 90 % of it.

State: log-posterior on an S x S grid of ground cells (north, east) around ``center_ne``, cells ``cell_m`` wide,
at ``ground_down_m`` (NED down of the ground). The prior at the first packet is the estimator's: uniform in
solid angle seen from the drone (cell weight h / d^3, h the drone's height above the ground, d the slant range)
times the fitted depression prior, so one packet alone gives the single-packet answer (at ``look_weight`` 1). Each
packet adds ``beta`` x (its log-likelihood, read on the estimator's grid at the cell's body direction,
+ ``look_weight`` x its look prior), optionally as a mixture with a flat floor (``outlier``);
``diffusion_m2_s`` lets a walking target move. The grid zooms and re-centres on the posterior
(:func:`regrid`, driven by the rule in :func:`step`) so a fixed S keeps both the reach (S x 20 m) and the resolution
near the end (down to 1.25 m cells).

API in the optax style: ``state = init(...)``, ``state, fused = update(state, table.neigh, packets, ...)``; every leaf
has a fixed shape, so one compile serves every target. Hand-written because no library offers a jit-friendly
ground-plane Bayes filter with per-packet attitude.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.doa.grid import Neighbours, interpolate
from wi2sar.doa.programs import register_outputs
from wi2sar.doa.xla_options import jit_small_kernels


class FusionParams(NamedTuple):
    """beta: tempering of each packet (successive packets share multipath); look_weight: how much of each packet's
    look prior its evidence carries (:func:`wi2sar.doa.estimator.packets`; the single-packet estimate keeps all of
    it) -- a prior that every packet repeats: at 1 it pulls a shallow, distant phone (outside every antenna's cap)
    toward the boresights, and the guided drone chases a position that moves with it; size: cells per side (static);
    cell_m / min_cell_m / max_cell_m: first, finest and coarsest cell; diffusion_m2_s: random-walk variance of the
    target per second (0: a phone that lies still); max_gap_s: a gap this long starts over (a target silent for
    minutes may have been moved).
    beta, outlier, outlier_many: chosen jointly (27 candidates) by design/replay_study.py's inner cross-validation
    on the whole flight subset (its held-out folds use their own choice, made on their training halves only;
    design/replay_study.md); the simulated missions' constants were chosen with these (design/mission_study.md);
    look_weight: chosen by ``design/mission_study.py choose-look`` on the large-area trial's
    training seeds, with the real flights as a guard (they approach phones from above, where the candidates differ
    little); the look weight and the triple depend on each other, so they were chosen in turn until neither moved
    (design/replay_study.md); the grid sizes are not tuned (10 m cells did as well as 5 m)."""

    beta: float = 0.15
    look_weight: float = 0.5
    size: int = 49
    cell_m: float = 10.0
    min_cell_m: float = 1.25
    max_cell_m: float = 20.0
    diffusion_m2_s: float = 0.0
    max_gap_s: float = 1800.0
    floor_deg: float = 0.0  # reported uncertainty only: a direction error no number of packets removes (0: none)
    outlier: float = 0.4  # each packet may be junk: its evidence is log((1 - outlier) e^(a - max a) + outlier)
    outlier_max_heard: int = 4  # the outlier floor applies to packets heard on at most this many antennas ...
    outlier_many: float = 0.002  # ... and this one to the others (0: no bound on one packet's pull)


DEFAULT_FUSION = FusionParams()


class FusionState(NamedTuple):
    """logp: (S, S) normalised log-posterior, [i, j] at north = center_n + (i - S//2) cell, east likewise;
    center_ne: (2,) m; cell_m: (); ground_down_m: () NED down of the ground; t_s: () time of the last packet;
    n: () packets so far."""

    logp: jax.Array
    center_ne: jax.Array
    cell_m: jax.Array
    ground_down_m: jax.Array
    t_s: jax.Array
    n: jax.Array


class Fused(NamedTuple):
    """The fusion's answer seen from ``drone_ned``: u_world (3,) posterior-mean NED direction to the target;
    quality () its mean resultant length; mean_ne (2,) and cov_ne (2, 2) the ground position (m, m^2); border ()
    posterior mass on the grid's outer ring (the grid is too small); peak () the largest cell mass."""

    u_world: jax.Array
    quality: jax.Array
    mean_ne: jax.Array
    cov_ne: jax.Array
    border: jax.Array
    peak: jax.Array


def cell_offsets(size: int, dtype=jnp.float32) -> np.ndarray:
    """(S, S, 2) offsets of the cells from the centre, in cells: the grid's constant channels k_n, k_e
    (:func:`_cell_channels`; numpy, so they compile to a constant: computed inside jit, XLA evaluates them on every
    call)."""
    return _cell_channels(size, np.dtype(dtype))[..., 1:3]


def cells_ne(state: FusionState) -> jax.Array:
    """(S, S, 2) north/east of the cells (m)."""
    return state.center_ne + state.cell_m * cell_offsets(state.logp.shape[0], state.logp.dtype)


def _vectors(state: FusionState, drone_ned: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unit vectors (S, S, 3) from a drone position (3,) to the cells, and the slant ranges (S, S). Written as
    broadcasts: XLA fuses them into one loop (a concatenate or a small matrix product costs more than the cells)."""
    c = cells_ne(state)
    dn, de = c[..., 0] - drone_ned[0], c[..., 1] - drone_ned[1]
    dd = jnp.broadcast_to(state.ground_down_m - drone_ned[2], dn.shape)
    d = jnp.sqrt(dn * dn + de * de + dd * dd)
    inv = 1.0 / jnp.maximum(d, 1e-6)
    return jnp.stack([dn * inv, de * inv, dd * inv], axis=-1), d


def _prior_el(el_deg, bins_deg, logp):
    return jnp.interp(el_deg, jnp.asarray(bins_deg, el_deg.dtype), jnp.asarray(logp, el_deg.dtype))


@jit_small_kernels(static_argnames=("size",))
def init(center_ne, drone_ned, ground_down_m, t_s, prior_bins_deg, prior_logp, cell_m: float = 10.0,
         size: int = 81) -> FusionState:
    """The state before the first packet, seen from ``drone_ned`` (3,): uniform in solid angle times the
    depression prior (bins (B,) deg, log density (B,))."""
    dt = jnp.asarray(drone_ned).dtype
    st = FusionState(jnp.zeros((size, size), dt), jnp.asarray(center_ne, dt), jnp.asarray(cell_m, dt),
                     jnp.asarray(ground_down_m, dt), jnp.asarray(t_s, dt), jnp.asarray(0, jnp.int32))
    v, d = _vectors(st, jnp.asarray(drone_ned, dt))
    h = jnp.maximum(st.ground_down_m - drone_ned[2], 0.5)
    el = jnp.degrees(jnp.arcsin(jnp.clip(v[..., 2], -1.0, 1.0)))
    lp = jnp.log(h) - 3.0 * jnp.log(jnp.maximum(d, 1e-3)) + 2.0 * jnp.log(st.cell_m) + _prior_el(el, prior_bins_deg,
                                                                                                prior_logp)
    return st._replace(logp=lp - jax.scipy.special.logsumexp(lp))


def _blur(logp, sigma_cells):
    """Gaussian blur of a log-posterior (S, S) by sigma_cells (), separable, 25 taps (the probability, not the log;
    exact to 1 % in variance up to 4 cells)."""
    k = jnp.arange(-12, 13, dtype=logp.dtype)
    w = jnp.exp(-0.5 * (k / jnp.maximum(sigma_cells, 1e-3)) ** 2)
    w = w / jnp.sum(w)
    m = jnp.max(logp)
    p = jnp.exp(logp - m)
    p = jax.vmap(lambda r: jnp.convolve(r, w, mode="same"))(p)
    p = jax.vmap(lambda c: jnp.convolve(c, w, mode="same"), in_axes=1, out_axes=1)(p)
    return jnp.log(jnp.maximum(p, jnp.finfo(p.dtype).tiny)) + m


@functools.cache
def _cell_channels(size: int, dtype) -> np.ndarray:
    """(S, S, 7) constants of the grid, in cells from its centre: [1, k_n, k_e, k_n^2, k_n k_e, k_e^2, outer ring]
    (numpy, so they compile to constants)."""
    k = np.arange(size) - size // 2
    kn, ke = np.meshgrid(k, k, indexing="ij")
    ring = (np.abs(kn) == size // 2) | (np.abs(ke) == size // 2)
    return np.stack([np.ones_like(kn), kn, ke, kn * kn, kn * ke, ke * ke, ring], -1).astype(dtype)


def _moments(state: FusionState, logq: jax.Array, drone_ned: jax.Array) -> tuple[jax.Array, Fused]:
    """(log of its normaliser (), :class:`Fused`) of an unnormalised log-posterior logq (S, S) on ``state``'s grid,
    seen from ``drone_ned`` (3,). Two stacked sums over the cells give the mass, the first and second moments and
    the outer ring's mass (against the grid's constant channels, :func:`_cell_channels`) and the direction sums:
    XLA:CPU turns every reduction over more than 32 cells into two kernels, each costing more than its arithmetic
    (the step went from 41 kernels to 33). The moments are in cells around the grid's centre, where
    float32 keeps E[k k'] - E[k] E[k'] to about 1e-4 of a cell^2 (the grid re-centres before the mean is 13 cells
    out); the largest cell's mass is 1 / the sum, its term being e^0."""
    m = jnp.max(logq)
    q = jnp.exp(logq - m)
    v, _ = _vectors(state, drone_ned)
    s_const = jnp.sum(q[..., None] * _cell_channels(logq.shape[0], logq.dtype), axis=(0, 1))  # (7,)
    tot_and = jnp.concatenate([s_const[:1], jnp.sum(q[..., None] * v, axis=(0, 1)), s_const[1:]])  # (10,)
    e = tot_and[1:] / tot_and[0]
    mv, ek, border = e[0:3], e[3:5], e[8]
    cnn, cne, cee = e[5] - ek[0] * ek[0], e[6] - ek[0] * ek[1], e[7] - ek[1] * ek[1]
    c2 = state.cell_m ** 2
    cov = c2 * jnp.stack([jnp.stack([cnn, cne]), jnp.stack([cne, cee])]) + jnp.eye(2, dtype=q.dtype) * c2 / 12.0
    quality = jnp.linalg.norm(mv)
    fz = Fused(mv / jnp.maximum(quality, 1e-12), quality, state.center_ne + state.cell_m * ek, cov, border,
               1.0 / tot_and[0])
    return m + jnp.log(tot_and[0]), fz


def summary(state: FusionState, drone_ned: jax.Array) -> Fused:
    """:class:`Fused` of a state seen from ``drone_ned`` (3,); its logp is normalised (as every state is)."""
    return _moments(state, state.logp, drone_ned)[1]


def _step(state: FusionState, neigh: Neighbours, ll, rot, drone_ned, t_s, valid, heard, params: FusionParams):
    """Add K packets (ll (K, G), rot (K, 3, 3), drone_ned (K, 3), valid (K,), heard (K,) antennas)
    at time t_s."""
    dt = jnp.maximum(t_s - state.t_s, 0.0)
    logp = state.logp
    if params.diffusion_m2_s > 0:
        sig = jnp.sqrt(params.diffusion_m2_s * dt) / state.cell_m
        logp = jnp.where(sig > 0.05, _blur(logp, sig), logp)

    def one(ll_k, rot_k, pos_k, eps_k):
        v, _ = _vectors(state, pos_k)
        u = v[..., :1] * rot_k[0] + v[..., 1:2] * rot_k[1] + v[..., 2:] * rot_k[2]  # body directions (R^T v)
        a = params.beta * interpolate(neigh, ll_k, u)
        if params.outlier > 0 or params.outlier_many > 0:  # log((1 - eps) e^(a - max a) + eps); at eps 0 it is
            # a - max a exactly (a plain log of the sum underflows to -inf there, and a cell at -inf never recovers)
            a = jnp.logaddexp(jnp.log1p(-eps_k) + (a - jnp.max(a)), jnp.log(eps_k))
        return a

    eps = jnp.where(heard <= params.outlier_max_heard, params.outlier, params.outlier_many).astype(ll.dtype)
    add = jax.vmap(one)(ll, rot, drone_ned, eps)  # (K, S, S)
    add = jnp.sum(jnp.where(valid[:, None, None], add, 0.0), axis=0)
    last = jnp.max(jnp.where(valid, jnp.arange(valid.shape[0]), 0))
    lse, fz = _moments(state, logp + add, drone_ned[last])
    k = jnp.sum(valid, dtype=state.n.dtype)  # the count keeps its dtype (under x64 a plain sum is int64: a retrace)
    return state._replace(logp=logp + add - lse, t_s=jnp.asarray(t_s, state.t_s.dtype), n=state.n + k), fz


@jit_small_kernels(static_argnames=("params",))
def update(state: FusionState, neigh: Neighbours, ll, rot, drone_ned, t_s, valid, heard,
           params: FusionParams = DEFAULT_FUSION) -> tuple[FusionState, Fused]:
    """One causal step with K packets heard by time t_s (s): ll (K, G) their evidence on the estimator's grid
    (:class:`wi2sar.doa.estimator.Packet`), attitudes rot (K, 3, 3) body -> NED at
    each packet's time, drone positions drone_ned (K, 3) NED m, valid (K,) (padding rows False), heard (K,) the
    antennas each was heard on. Returns the new state and :class:`Fused` seen from the last valid packet's
    position."""
    return _step(state, neigh, ll, rot, drone_ned, t_s, valid, heard, params)


def _regrid(state: FusionState, center_ne, cell_m) -> FusionState:
    """The posterior resampled (bilinear in probability) on a grid of the same size around ``center_ne`` (2,) with
    cells ``cell_m`` wide; what the old grid did not cover gets its smallest probability. Both grids are aligned
    north/east, so the bilinear weights are separable: q = H_n p H_e^T, H (S, S) the hat functions
    max(0, 1 - |t - i|) of each new cell's fractional old index t -- two small matrix products, where four
    gathers per cell cost twice as much on XLA:CPU."""
    size = state.logp.shape[0]
    dt = state.logp.dtype
    k = jnp.arange(size, dtype=dt) - (size // 2)
    center_ne, cell_m = jnp.asarray(center_ne, dt), jnp.asarray(cell_m, dt)
    t = (center_ne[:, None] + cell_m * k - state.center_ne[:, None]) / state.cell_m + (size // 2)  # (2, S) old index
    hat = jnp.maximum(1.0 - jnp.abs(t[:, :, None] - jnp.arange(size, dtype=dt)), 0.0)  # (2, S new, S old)
    m = jnp.max(state.logp)
    p = jnp.exp(state.logp - m)
    q = hat[0] @ p @ hat[1].T
    ok = (t >= 0) & (t <= size - 1)
    q = jnp.where(ok[0][:, None] & ok[1][None, :], q, jnp.min(p))
    lp = jnp.log(jnp.maximum(q, jnp.finfo(dt).tiny)) + m
    return state._replace(logp=lp - jax.scipy.special.logsumexp(lp), center_ne=center_ne, cell_m=cell_m)


regrid = jit_small_kernels(_regrid)


def _max_eig(c: jax.Array) -> jax.Array:
    """The larger eigenvalue of a symmetric 2 x 2 matrix, in closed form (XLA:CPU's eigvalsh is a LAPACK call)."""
    half = 0.5 * (c[0, 0] + c[1, 1])
    return half + jnp.sqrt(jnp.maximum(0.25 * (c[0, 0] - c[1, 1]) ** 2 + c[0, 1] ** 2, 0.0))


def _next_grid(state: FusionState, fz: Fused, params: FusionParams):
    """Where the grid should go next, inside jit: (move?, centre (2,), cell ()). Out by 2 when the posterior reaches
    the outer ring; in by 2 when the posterior (4 sigma) fits well inside a grid of half the cell; re-centred when
    the mean drifts a quarter of the grid from the centre."""
    cell = state.cell_m
    half = (params.size // 2) * cell
    spread = jnp.sqrt(_max_eig(fz.cov_ne))
    off = jnp.linalg.norm(fz.mean_ne - state.center_ne)
    out = (fz.border > 0.01) & (cell < params.max_cell_m)
    zin = ~out & (cell > params.min_cell_m) & (4.0 * spread < 0.25 * half)
    move = ~out & ~zin & (off > 0.25 * half)
    new_cell = jnp.where(out, jnp.minimum(2 * cell, params.max_cell_m),
                         jnp.where(zin, jnp.maximum(cell / 2, params.min_cell_m), cell))
    return out | zin | move, fz.mean_ne, new_cell


def _pack(state: FusionState, fz: Fused) -> jax.Array:
    """[u_world (3), quality, mean_ne (2), cov nn, ne, ee, border, peak, cell, n] as one (13,) array."""
    c = fz.cov_ne
    return jnp.concatenate([fz.u_world, fz.quality[None], fz.mean_ne, jnp.stack([c[0, 0], c[0, 1], c[1, 1]]),
                            fz.border[None], fz.peak[None], state.cell_m[None], state.n.astype(fz.peak.dtype)[None]])


def unpack(out) -> tuple[Fused, int]:
    """(:class:`Fused` in numpy and floats, the packets so far) of :func:`step`'s packed summary, read as one list
    (a slice per field costs more)."""
    v = np.asarray(out).tolist()
    return (Fused(np.array(v[0:3]), v[3], np.array(v[4:6]), np.array([[v[6], v[7]], [v[7], v[8]]]), v[9], v[10]),
            int(v[12]))


def packet_rows(ll, rot, drone_ned, heard, t_s: float, dtype) -> np.ndarray:
    """K packets as one host array (K, G + 14) for :func:`step`, so a step makes one transfer in (not six):
    [ll (G), rot (9, body -> NED, row-major), drone_ned (3), heard, t_s] per row; a row with heard 0 adds nothing
    (padding)."""
    k, g = ll.shape
    rows = np.empty((k, g + 14), dtype)
    rows[:, :g] = ll
    rows[:, g:g + 9] = np.reshape(rot, (k, 9))
    rows[:, g + 9:g + 12] = drone_ned
    rows[:, g + 12] = heard
    rows[:, g + 13] = t_s
    return rows


def _split_rows(rows: jax.Array):
    """:func:`packet_rows` inside jit: (ll, rot, drone_ned, t_s, valid, heard)."""
    g = rows.shape[1] - 14
    heard = rows[:, g + 12]
    return (rows[:, :g], rows[:, g:g + 9].reshape(-1, 3, 3), rows[:, g + 9:g + 12], rows[0, g + 13], heard > 0,
            heard)


@jit_small_kernels(static_argnames=("params",))
def step(state: FusionState, neigh: Neighbours, rows, params: FusionParams = DEFAULT_FUSION
         ) -> tuple[FusionState, jax.Array]:
    """:func:`update` of the packets in ``rows`` (:func:`packet_rows`), then the grid moved where :func:`_next_grid`
    puts it (zoom, re-centre), in one call: (state, packed summary (13,) -- read it with :func:`unpack`) so
    the caller makes one transfer each way per step. The summary is the updated posterior's, read before the grid
    moves (resampling it would only smooth it; its cell and packet count are the new state's): a moving step
    (every sixth to ninth of a forest mission's) then costs the resampling alone, not a second summary."""
    ll, rot, drone_ned, t_s, valid, heard = _split_rows(rows)
    new, fz = _step(state, neigh, ll, rot, drone_ned, t_s, valid, heard, params)
    move, centre, cell = _next_grid(new, fz, params)
    new = jax.lax.cond(move, lambda st: _regrid(st, centre, cell), lambda st: st, new)
    return new, _pack(new, fz)  # the summary read before the resampling (the next step reads the new grid)


def floor_sigma_m(state: FusionState, mean_ne, drone_ned, floor_deg: float) -> float:
    """Ground spread (m, per axis) of a direction error ``floor_deg`` seen from ``drone_ned`` (3,) at ``mean_ne``."""
    if floor_deg <= 0:
        return 0.0
    h = max(float(state.ground_down_m) - float(drone_ned[2]), 0.5)
    d = float(np.hypot(np.linalg.norm(np.asarray(mean_ne, float) - np.asarray(drone_ned[:2], float)), h))
    return d * np.radians(floor_deg) / max(h / d, 0.25)


@jit_small_kernels
def _distances(state: FusionState, mean_ne):
    """[distances of the cells from mean_ne (S * S), their probabilities (S * S), the cell size] as one array (one
    transfer)."""
    p = jnp.exp(state.logp - jax.scipy.special.logsumexp(state.logp))
    d = jnp.linalg.norm(cells_ne(state) - mean_ne, axis=-1)
    return jnp.concatenate([d.ravel(), p.ravel(), state.cell_m[None]])


def radius_m(state: FusionState, mean_ne, mass: float = 0.9, floor_sigma: float = 0.0) -> float:
    """Radius (m) of the disc around ``mean_ne`` holding ``mass`` of the posterior (cells sorted by distance, the
    radius interpolated within the cell that crosses ``mass``; plus, in quadrature, the radius holding ``mass`` of
    an isotropic Gaussian with the cell's own spread (cell / sqrt(12) per axis: where in its cell the target is)
    and of one of ``floor_sigma`` per axis). Cells below 1e-9 of the mass are left out of the sort (together at
    most 2.4e-6 of it on a 49 x 49 grid)."""
    return radius_from(distances(state, mean_ne), mass, floor_sigma)


def distances(state: FusionState, mean_ne) -> jax.Array:
    """:func:`radius_m`'s device half, dispatched and not waited for: [the cells' distances from mean_ne (S * S),
    their probabilities (S * S), the cell size] as one array (several targets' are dispatched before any is read)."""
    return _distances(state, np.asarray(mean_ne, state.logp.dtype))


def radius_from(dist, mass: float = 0.9, floor_sigma: float = 0.0) -> float:
    """:func:`radius_m`'s host half, from :func:`distances`' array."""
    out = np.asarray(dist, float)
    n = (out.size - 1) // 2
    d, p, cell = out[:n], out[n:2 * n], float(out[-1])
    keep = p > 1e-9
    d, p = d[keep], p[keep]
    order = np.argsort(d)
    d, cum = d[order], np.cumsum(p[order])
    k = min(int(np.searchsorted(cum, mass)), d.size - 1)
    lo, r0 = (cum[k - 1], d[k - 1]) if k > 0 else (0.0, 0.0)
    r = r0 + (d[k] - r0) * (mass - lo) / max(cum[k] - lo, 1e-300)
    q = np.sqrt(-2.0 * np.log(1.0 - mass))  # the Rayleigh quantile: 2.146 for 90 %
    return float(np.sqrt(r * r + (q * cell) ** 2 / 12.0 + (q * floor_sigma) ** 2))


register_outputs(FusionState, Fused)  # the programs' outputs (wi2sar.doa.programs)


__all__ = ["FusionParams", "FusionState", "Fused", "init", "update", "step", "unpack", "summary", "regrid",
           "radius_m", "distances", "radius_from", "floor_sigma_m", "cells_ne", "DEFAULT_FUSION"]
