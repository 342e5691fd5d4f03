"""The flight estimator: one packet's RSS (N antennas) -> a posterior over directions, its mean and quality.

Model of one packet (dBm): ``r_i = c + g_i(u) + b_i + e_i``: an unknown common level c (transmit power, range,
the phone's antenna), the template gain g_i(u) of antenna i toward the incident direction u (body frame, the
lens mount applied), a per-antenna gain offset b_i (NIC/cable; :mod:`wi2sar.doa.noise`) and Gaussian noise of
scale sigma_i. c is profiled out (its weighted least-squares value for every u), so the score of u is

    ll(u) = -1/2 sum_i w_i (r_i - g_i(u) - b_i - c(u))^2  -  1/2 sum_{censored j} relu(-z_j(u))^2,

w_i = 1/sigma_i^2 over the observed antennas; a reading at or below the receiver floor is censored ("weaker than
the floor"): z_j = (floor - c(u) - g_j(u) - b_j) / sigma_j, and the penalty is the Gaussian tail of the Tobit
term log Phi(z) (on the flights: the same answers as the exact Tobit and Student-t likelihood, 0.965 vs 0.965
median PR, design/replay_study.md). A missing antenna adds nothing. The Gaussian part is three matrix products
against precomputed gain tables, so a batch costs a few BLAS calls.

Priors: the world-frame depression of u (a histogram fitted on training flights, :mod:`wi2sar.doa.noise`; below
``min_el_deg`` ruled out), and a look prior: a mixture of von Mises-Fisher caps ``kappa (l_i . u)`` around the
look directions l_i of the observed antennas, weighted exp((r_i - max r) / spread_db) (:func:`look_logprior`;
a mixture, not a cap around the mean look direction: on the real flights fused p80 13.8 deg and no ambiguous row
against 14.8 deg and 2 rows, and two opposite antennas heard alike through the lens's back lobe no longer point
the estimate straight down between them). The single-packet posterior takes the whole look prior; the evidence
handed to the fusion (:class:`Packet`) takes ``look_weight`` of it (the fusion's
:attr:`~wi2sar.doa.fusion.FusionParams.look_weight`): a prior repeated in every packet pulls the fused position
toward the antennas' boresights. The
estimate is the tempered posterior mean over a Fibonacci grid of body directions (softmax of ``temper`` x score);
quality is the mean resultant length of that posterior (1 = concentrated).

The same per-packet ``ll`` and ``m`` feed the causal ground-plane fusion (:mod:`wi2sar.doa.fusion`), so the
single-packet and the fused estimates share one likelihood. Batched over any number of packets in one jitted
call (:func:`estimate_batch`); a one-packet call (:func:`estimate_one`) is the flight loop's. The per-direction
work is written so XLA fuses it into a few loops (the look and attitude dot products as broadcasts, the depression
through :func:`wi2sar.doa.grid.asin`, the posterior mean normalised after its sum): ``wi2sar bench estimator``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wi2sar.doa.grid import Neighbours, asin, fibonacci, fibonacci_size, neighbour_table
from wi2sar.doa.programs import cached_jit, on_device, register_outputs
from wi2sar.doa.xla_options import jit_small_kernels
from wi2sar.template.lookup import TemplateArrays, antenna_frames, gains_db, interp, template_arrays

MISSING_DBM = -127.0  # the logs' "no reading" (-127, -128); anything <= this is missing
KZ = 4096  # z = cos(theta) samples of the fast axisymmetric lookup (max |error| ~1e-3 dB on smooth beams)
BODY_MIN_EL_DEG = -40.0  # the body grid reaches 40 deg above the body horizon (30 deg of tilt + the world cut)


class Params(NamedTuple):
    """temper: posterior temperature (successive packets share multipath: a packet is worth less than its
    likelihood says); spread_db / kappa: the look prior; min_el_deg: world depression below which nothing is
    searched. Defaults: chosen by design/replay_study.py's inner cross-validation on the authors' whole flight subset
    (candidates temper 0.2 / 0.3 / 0.5, kappa 5 / 15 / 30; design/replay_study.md)."""

    temper: float = 0.5
    spread_db: float = 1.0
    kappa: float = 15.0
    min_el_deg: float = -10.0


DEFAULT_PARAMS = Params()


class Beam(NamedTuple):
    """Per-antenna template gains in the body frame. frames: (N, 3, 3) antenna frames (rows e1, e2, d) rotated
    into the body frame; tpl: the lookup; zcoef: (KZ, 4) Catmull-Rom coefficients of an axisymmetric template
    in z = cos(theta) (one row gather + Horner a lookup), () for a general template; dz: () its step."""

    frames: jax.Array
    tpl: TemplateArrays
    zcoef: jax.Array
    dz: jax.Array


class Table(NamedTuple):
    """Everything the jitted estimator needs, as a pytree (a new table is not a recompile).

    dirs: (G, 3) body grid; gains: (G, N) dB (template + offsets b); gains_r: (N, G) g^T, which turns weights w
    (B, N) into sum w g and w r into sum w r g; gains_hsq: (N, G) (g^2)^T / 2, which turns w into sum w g^2 / 2;
    look: (N, 3) body look directions; inv_var: (N,) 1/sigma^2; inv_sigma: (N,);
    prior_logp: (B,) log prior of the world depression at prior_el0_deg + k * prior_step_deg (piecewise linear);
    neigh: the grid's interpolation table (fusion); beam: continuous gains at any direction."""

    dirs: jax.Array
    gains: jax.Array
    gains_r: jax.Array
    gains_hsq: jax.Array
    look: jax.Array
    inv_var: jax.Array
    inv_sigma: jax.Array
    prior_logp: jax.Array
    prior_el0_deg: jax.Array
    prior_step_deg: jax.Array
    neigh: Neighbours
    beam: Beam


class Packet(NamedTuple):
    """One packet's evidence for the fusion (leading shape ...): ll (..., G) over the table's grid, the
    log-likelihood plus ``look_weight`` x the look prior (:func:`packets`); n_heard (...,) observed antennas."""

    ll: jax.Array
    n_heard: jax.Array


class Estimate(NamedTuple):
    """Per packet (leading shape ...): u_body / u_world (..., 3) unit vectors (body FRD, world NED); quality (...,)
    posterior mean resultant length in [0, 1]; n_heard (...,). NaN where no antenna was heard."""

    u_body: jax.Array
    u_world: jax.Array
    quality: jax.Array
    n_heard: jax.Array


def make_beam(template, look_dirs_lens: np.ndarray, mount_rotation: np.ndarray | None = None,
              dtype=jnp.float32) -> Beam:
    """The gains of antennas looking along ``look_dirs_lens`` (N, 3, lens frame) through ``template``, in the body
    frame: the lens frame is turned into the body frame by ``mount_rotation`` (3, 3) lens -> body (default
    identity)."""
    rot = np.eye(3) if mount_rotation is None else np.asarray(mount_rotation, float)
    # one jitted program each (eager jnp would compile one small program per operation at every startup)
    frames_lens = np.asarray(cached_jit(antenna_frames)(np.asarray(look_dirs_lens, float)))
    frames = np.einsum("nij,kj->nik", frames_lens, rot)  # each frame row rotated into the body frame
    ta = template_arrays(template) if not isinstance(template, TemplateArrays) else template
    ta = TemplateArrays(on_device(ta.gain_db, dtype), on_device(ta.dtheta_rad, dtype))
    if ta.axisymmetric:
        z = np.linspace(-1.0, 1.0, KZ + 1)
        v = np.asarray(cached_jit(interp)(ta, np.arccos(z).astype(dtype), np.zeros(z.size, dtype)), float)
        zg = np.concatenate([[2 * v[0] - v[1]], v, [2 * v[-1] - v[-2], 3 * v[-1] - 2 * v[-2]]])
        p0, p1, p2, p3 = zg[:-3], zg[1:-2], zg[2:-1], zg[3:]
        zc = np.stack([p1, 0.5 * (p2 - p0), 0.5 * (2 * p0 - 5 * p1 + 4 * p2 - p3), 0.5 * (3 * (p1 - p2) + p3 - p0)],
                      axis=1)
    else:
        zc = np.zeros(())
    return Beam(on_device(frames, dtype), ta, on_device(zc, dtype), on_device(2.0 / KZ, dtype))


def beam_gains(beam: Beam, u: jax.Array) -> jax.Array:
    """Template gains (..., N) dB of the beam's antennas toward body directions u (..., 3)."""
    if beam.zcoef.ndim == 0:
        return gains_db(beam.tpl, beam.frames[:, 2], u, beam.frames)
    t = (u @ beam.frames[:, 2].T + 1.0) / beam.dz
    i = jnp.clip(jnp.floor(t), 0, KZ - 1)
    f = t - i
    c = beam.zcoef[i.astype(jnp.int32)]
    return c[..., 0] + f * (c[..., 1] + f * (c[..., 2] + f * c[..., 3]))


def make_table(beam: Beam, sigma_db: np.ndarray, offsets_db: np.ndarray, prior_bins_deg: np.ndarray,
               prior_logp: np.ndarray, spacing_deg: float = 6.0, dtype=jnp.float32) -> Table:
    """The estimator's table for one beam: a Fibonacci body grid of about ``spacing_deg`` over depression
    >= BODY_MIN_EL_DEG, gains on it plus the antennas' offsets (N,) dB, noise scales (N,) dB and the depression
    prior on regular bins (B,) (log density at bin centres)."""
    n = fibonacci_size(spacing_deg, BODY_MIN_EL_DEG)
    dirs_np = fibonacci(n, BODY_MIN_EL_DEG)
    dirs = on_device(dirs_np, dtype)
    # the gains' sums, products and transposes on the host (exact IEEE operations, the same bits as on the device:
    # eager jnp would compile a program for each)
    g = np.asarray(cached_jit(beam_gains)(beam, dirs)) + np.asarray(offsets_db, float).astype(np.dtype(dtype))
    bins = np.asarray(prior_bins_deg, float)
    step = float(np.mean(np.diff(bins))) if bins.size > 1 else 1.0
    if bins.size > 1 and not np.allclose(np.diff(bins), step):
        raise ValueError("prior bins must be regular")
    sig = np.asarray(sigma_db, float)
    return Table(dirs, on_device(g, dtype), on_device(g.T, dtype), on_device(0.5 * (g * g).T, dtype),
                 on_device(np.asarray(beam.frames)[:, 2], dtype), on_device(1.0 / sig ** 2, dtype),
                 on_device(1.0 / sig, dtype), on_device(np.asarray(prior_logp, float), dtype),
                 on_device(bins[0], dtype), on_device(step, dtype), neighbour_table(dirs_np, dtype=dtype), beam)


def cached_table(template, look_dirs_lens: np.ndarray, mount_rotation: np.ndarray | None, sigma_db: np.ndarray,
                 offsets_db: np.ndarray, prior_bins_deg: np.ndarray, prior_logp: np.ndarray,
                 spacing_deg: float = 6.0, dtype=jnp.float32) -> Table:
    """``make_table(make_beam(template, look_dirs_lens, mount_rotation, dtype), ...)``, computed once per content and
    kept in the user's cache (:mod:`wi2sar.cache`; the key hashes every input, the ``wi2sar`` source and the JAX
    version): a flight process's startup then neither loads nor runs the three programs that build it (~0.1 s).
    The same arrays either way (tests/test_programs.py)."""
    from wi2sar import cache
    from wi2sar.doa.programs import _source_digest

    ta = template if isinstance(template, TemplateArrays) else template_arrays(template)
    rot = np.eye(3) if mount_rotation is None else np.asarray(mount_rotation, float)
    f = np.asarray

    def build() -> tuple:
        table = make_table(make_beam(ta, look_dirs_lens, rot, dtype), sigma_db, offsets_db, prior_bins_deg,
                           prior_logp, spacing_deg, dtype)
        return tuple(np.asarray(x) for x in jax.tree_util.tree_leaves(table))

    tag = f"estimator-table-v1\0{_source_digest()}\0{jax.__version__}\0{np.dtype(dtype).str}\0{spacing_deg!r}"
    key = cache.content_key(tag.encode(), f(ta.gain_db), f(ta.dtheta_rad), f(look_dirs_lens, float), rot,
                            f(sigma_db, float), f(offsets_db, float), f(prior_bins_deg, float), f(prior_logp, float))
    leaves = cache.cached_arrays("tables", key, build)
    return jax.tree_util.tree_unflatten(_TABLE_TREE, [on_device(x, x.dtype) for x in leaves])


# a Table's tree (its leaves in order), for tables read back from the cache
_TABLE_TREE = jax.tree_util.tree_structure(Table(*range(10), Neighbours(*range(4)),
                                                 Beam(0, TemplateArrays(0, 0), 0, 0)))


def usable(rss_dbm: jax.Array, floor_dbm: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(observed, censored) masks (..., N): observed = a real reading above the floor; censored = a reading at or
    below a known floor (floor -inf: none). Missing (NaN, <= -127) is neither."""
    real = jnp.isfinite(rss_dbm) & (rss_dbm > MISSING_DBM)
    fl = jnp.asarray(floor_dbm, rss_dbm.dtype)[..., None]
    return real & (rss_dbm > fl + 1e-6), real & (rss_dbm <= fl + 1e-6)


def profiled_loglik(w: jax.Array, r: jax.Array, gains_t: jax.Array, n_grid: int) -> tuple[jax.Array, jax.Array]:
    """The Gaussian part of the log-likelihood with the common level profiled out, for packets r (B, N) dB
    (centred readings; 0 where unobserved) with weights w (B, N) (1/sigma^2 where observed, 0 else; soft weights
    are fine) against G candidates whose gains are in gains_t (the (2N, 3G) block matrix of :func:`gain_block`):
    (ll (B, G), level c (B, G))."""
    n = w.shape[-1]
    return _profiled(w, r, gains_t[n:, 2 * n_grid:], 0.5 * gains_t[:n, n_grid:2 * n_grid])


def _profiled(w, r, gains_r, gains_hsq):
    """:func:`profiled_loglik` against the tables of :class:`Table` (gains_r (N, G) g^T, gains_hsq (N, G)
    (g^2)^T / 2). Three products, each against its own table, and the quadratic form's halves folded into the
    tables and the (B,) sums: a slice of one product's output, or a constant factor over (B, G), is a (B, G) copy
    on XLA:CPU (its YNNPACK fusions take neither), 30 % of an 8,192-packet batch."""
    wsum = jnp.maximum(jnp.sum(w, axis=-1), 1e-12)
    wr = w * r
    sr, half_srr = jnp.sum(wr, axis=-1), 0.5 * jnp.sum(wr * r, axis=-1)
    sg, half_sgg, srg = w @ gains_r, w @ gains_hsq, wr @ gains_r  # (B, G) each
    c = (sr[:, None] - sg) / wsum[:, None]  # the profiled common level
    # -1/2 (srr - 2 srg + sgg - wsum c^2)
    return srg - half_sgg - half_srr[:, None] + (0.5 * wsum)[:, None] * c * c, c


def gain_block(gains: jax.Array) -> jax.Array:
    """The (2N, 3G) block matrix [[g^T, (g^2)^T, 0], [0, 0, g^T]] of candidate gains (G, N) (see :class:`Table`)."""
    zero = jnp.zeros_like(gains.T)
    return jnp.concatenate([jnp.concatenate([gains.T, (gains * gains).T, zero], axis=1),
                            jnp.concatenate([zero, zero, gains.T], axis=1)], axis=0)


def censored_penalty(c: jax.Array, gains: jax.Array, floor_rel: jax.Array, weight: jax.Array, inv_sigma: jax.Array
                     ) -> jax.Array:
    """(B, G) the Tobit term's Gaussian tail for readings below the floor: -1/2 sum_j weight_j relu(-z_j)^2 with
    z_j = (floor - c - g_j) / sigma_j; c (B, G) levels, gains (G, N), floor_rel (B,) the floor on the readings'
    scale, weight (B, N) 1 where censored (soft weights are fine)."""
    z = (floor_rel[:, None, None] - c[..., None] - gains[None]) * inv_sigma
    return -0.5 * jnp.sum(weight[:, None, :] * jax.nn.relu(-z) ** 2, axis=-1)


def look_logprior(logw: jax.Array, look: jax.Array, dirs: jax.Array, kappa: float) -> jax.Array:
    """(B, G) log look prior of the candidate directions dirs (G, 3): a mixture of von Mises-Fisher caps around each
    heard antenna's look direction look (N, 3), weighted by exp(logw) (B, N) (-inf: not heard), 0 at a cap's centre
    and 0 everywhere when nothing was heard. A mixture, not one cap around the mean look direction: two antennas
    heard alike that look opposite ways (the lens's back lobe is only 12 dB down) point at either, not between.

    Evaluated as log(W @ C^T) - log(sum W), W = exp(logw - max logw) (B, N) and C = exp(kappa (dirs . look - 1))
    (G, N) once per call: one matrix product instead of a (B, G, N) log-sum-exp (40x faster on a batch). Exact: the
    loudest antenna has W = 1 and C >= exp(-2 kappa), so nothing underflows in float32 for kappa <= 40."""
    heard = jnp.isfinite(logw)
    top = jnp.max(jnp.where(heard, logw, -jnp.inf), axis=-1, keepdims=True)
    anyh = jnp.isfinite(top)
    wts = jnp.exp(jnp.where(heard, logw - jnp.where(anyh, top, 0.0), -jnp.inf))  # (B, N), the loudest 1
    caps = jnp.exp(kappa * (_dot3(look, dirs).T - 1.0))  # (G, N), as broadcasts (a 3-long product is no matmul)
    tiny = jnp.finfo(wts.dtype).tiny
    mix = jnp.log(jnp.maximum(wts @ caps.T, tiny)) - jnp.log(jnp.maximum(jnp.sum(wts, axis=-1), tiny))[:, None]
    return jnp.where(anyh, mix, 0.0)


def packets(table: Table, rss_dbm: jax.Array, floor_dbm: jax.Array, spread_db: float, kappa: float,
            look_weight: float = 1.0) -> tuple[Packet, jax.Array]:
    """Evidence of packets rss_dbm (B, N) dBm with floors (B,) (-inf: none): (:class:`Packet` with the
    log-likelihood over the grid plus ``look_weight`` x the look prior (:func:`look_logprior`), the look prior
    (B, G))."""
    obs, cens = usable(rss_dbm, floor_dbm)
    nobs = jnp.sum(obs, axis=-1)
    # readings relative to their mean (the level c absorbs it): the quadratic form then has no large cancellations
    rbar = jnp.sum(jnp.where(obs, rss_dbm, 0.0), axis=-1) / jnp.maximum(nobs, 1)
    r = jnp.where(obs, rss_dbm - rbar[:, None], 0.0)
    w = jnp.where(obs, table.inv_var, 0.0)
    ll, c = _profiled(w, r, table.gains_r, table.gains_hsq)
    fl = jnp.asarray(floor_dbm, ll.dtype) - rbar
    ll = jax.lax.cond(jnp.any(cens), lambda ll: ll + censored_penalty(c, table.gains, fl, cens.astype(ll.dtype),
                                                                      table.inv_sigma), lambda ll: ll, ll)
    rmax = jnp.max(jnp.where(obs, r, -jnp.inf), axis=-1, keepdims=True)
    look = look_logprior(jnp.where(obs, (r - rmax) / spread_db, -jnp.inf), table.look, table.dirs, kappa)
    return Packet(ll + look_weight * look, nobs), look


def log_prior(table: Table, rot: jax.Array, min_el_deg: float, scale: float = 1.0) -> jax.Array:
    """(B, G) log prior of the grid directions for packets with attitudes rot (B, 3, 3) body -> NED: the fitted
    world-depression prior, ruled out below ``min_el_deg``, times ``scale`` (the posterior's temper, applied to the
    prior's (B,) bins rather than to its (B, G) values). The prior's linear interpolation between its bins is
    written as a sum of clipped ramps, p_0 + sum_k (p_(k+1) - p_k) clip(t - k, 0, 1) (t the depression in bins):
    the same values, vectorised, where a table lookup is two gathers per direction (3x slower on a batch)."""
    el = jnp.degrees(asin(jnp.clip(_dot3(rot[:, 2, :], table.dirs), -1.0, 1.0)))
    p = scale * table.prior_logp
    t = (el - table.prior_el0_deg) / table.prior_step_deg
    lp = p[0] + sum((p[k + 1] - p[k]) * jnp.clip(t - k, 0.0, 1.0) for k in range(p.shape[0] - 1))
    return jnp.where(el >= min_el_deg, lp, -1e4 * scale)


def _dot3(a: jax.Array, dirs: jax.Array) -> jax.Array:
    """(B, G) a (B, 3) . dirs (G, 3), as broadcasts (XLA fuses them into the loop that reads them)."""
    return a[:, None, 0] * dirs[:, 0] + a[:, None, 1] * dirs[:, 1] + a[:, None, 2] * dirs[:, 2]


def posterior_logits(table: Table, evidence: jax.Array, rot: jax.Array, params: Params) -> jax.Array:
    """(B, G) tempered log posterior (unnormalised) of the grid directions from the single-packet evidence (B, G)
    (log-likelihood + the whole look prior)."""
    return params.temper * evidence + log_prior(table, rot, params.min_el_deg, params.temper)


def tempered_mean(logits: jax.Array, dirs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Posterior mean direction (B, 3) (unit) and its resultant length (B,) of logits (B, G) over dirs (G, 3)."""
    e = jnp.exp(logits - jnp.max(logits, axis=-1, keepdims=True))
    mean = (e @ dirs) / jnp.sum(e, axis=-1, keepdims=True)  # the softmax's mean, normalised once per packet
    q = jnp.linalg.norm(mean, axis=-1)
    return mean / jnp.maximum(q, 1e-12)[:, None], q


def _estimate(table: Table, rss_dbm, floor_dbm, rot, params: Params, look_weight: float = 1.0
              ) -> tuple[Estimate, Packet]:
    pk, look = packets(table, rss_dbm, floor_dbm, params.spread_db, params.kappa, look_weight)
    single = pk.ll if look_weight == 1.0 else pk.ll + (1.0 - look_weight) * look
    u, q = tempered_mean(posterior_logits(table, single, rot, params), table.dirs)
    none = pk.n_heard == 0
    u = jnp.where(none[:, None], jnp.nan, u)
    uw = jnp.einsum("bij,bj->bi", rot, u)
    return Estimate(u, uw, jnp.where(none, jnp.nan, q), pk.n_heard), pk


@jit_small_kernels(static_argnames=("params", "look_weight"))
def estimate_batch(table: Table, rss_dbm, floor_dbm, rot, params: Params = DEFAULT_PARAMS, look_weight: float = 1.0
                   ) -> tuple[Estimate, Packet]:
    """Packets rss_dbm (B, N) dBm (NaN / <= -127 missing), floors (B,) dBm (-inf: none), attitudes rot (B, 3, 3)
    body -> NED: (:class:`Estimate`, :class:`Packet` with ``look_weight`` of the look prior), each with leading
    shape (B,)."""
    return _estimate(table, rss_dbm, floor_dbm, rot, params, look_weight)


@jit_small_kernels(static_argnames=("params",))
def estimate_one(table: Table, rss_dbm, floor_dbm, rot, params: Params = DEFAULT_PARAMS) -> jax.Array:
    """The flight loop's call: one packet (N,), its floor (), attitude (3, 3) -> one (8,) array [u_body (3),
    u_world (3), quality, n_heard], so the caller converts to numpy once."""
    e, _ = _estimate(table, rss_dbm[None], jnp.asarray(floor_dbm)[None], rot[None], params)
    return jnp.concatenate([e.u_body[0], e.u_world[0], e.quality[:1], e.n_heard[:1].astype(e.quality.dtype)])


register_outputs(Packet, Estimate)  # the programs' outputs (wi2sar.doa.programs)


__all__ = ["Params", "Beam", "Table", "Packet", "Estimate", "make_beam", "beam_gains", "make_table", "cached_table",
           "usable",
           "profiled_loglik", "gain_block", "censored_penalty", "look_logprior", "packets",
           "log_prior",
           "posterior_logits", "tempered_mean", "estimate_batch", "estimate_one", "MISSING_DBM"]
