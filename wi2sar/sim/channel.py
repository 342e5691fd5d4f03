"""Radio channel from a phone to the drone's lens antennas: per-packet, per-antenna RSS and per-NIC decoding.

    rss_i = P_tx - PL(d) - L_foliage + G_lens + (B_i(u) - B_peak) + S(drone xy) + F_i

- PL: log-distance path loss ``pl_1m_db + 10 n log10(d)`` (+ 20 log10(f / f_ref)); parameters fitted to the
  artifact's RSS-vs-distance table and working ranges (:mod:`wi2sar.sim.channel_fit`).
- L_foliage: Weissberger's modified exponential-decay model (as ITU-R P.833 quotes it) over the length of
  the path inside the canopy layer above the phone.
- G_lens + B_i(u): the measured lens gain at focus plus the beam template of antenna i at the true incident
  direction u in the lens frame (the vehicle's attitude applied), through ``wi2sar.template.lookup`` when a
  template is given, else an analytic Gaussian beam.
- S: spatially correlated log-normal shadowing over the drone's horizontal position (a Gaussian-kernel
  random field, per transmitter); F_i: per-antenna Rician fading, independent per packet.
- Receiver: chains below the noise floor read -128 (missing); values quantized to ``quant_db``; each NIC
  decodes a frame with a logistic probability in the margin of its best chain over the sensitivity.

Everything here is vectorized NumPy: the world evaluates the large-scale link of every transmitter once per
step (:func:`link_budget_dbm`) and the receivers' outcome of a block of packets per transmitter in one call
(:func:`receive`); JIT-sized batches would not pay for their dispatch at tens of packets per step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

F_REF_HZ = 5.745e9
MISSING_DBM = -128


class ChannelParams(NamedTuple):
    """Fitted to ../shared/data/wi2sar-ae/data/fig10_ll_effectiveness (see design/channel_fit.py)."""

    pl_1m_db: float = 52.08  # path loss at 1 m, 5.745 GHz (ground test, includes the test rig's cables)
    exponent: float = 1.745  # ground-test log-distance exponent
    lens_gain_db: float = 8.95  # RSS gain of the lens at focus over the bare FPC antenna
    air_exponent: float = 3.330  # air-to-ground exponent that reproduces the aerial working ranges
    air_pl_1m_db: float = 28.06  # air-to-ground 1 m intercept (with the phone's real radiated power)
    per_width_db: float = 1.0  # logistic width of frame decoding around the sensitivity
    hpbw_deg: float = 60.0  # analytic beam (no template): half-power beam width
    back_level_db: float = -25.0  # analytic beam: level at 180 deg off the focus


DEFAULT_PARAMS = ChannelParams()


def weissberger_db(freq_hz, depth_m):
    """Foliage excess loss (dB), Weissberger's model; f in GHz inside, depth of foliage in metres (<= 400)."""
    f = np.asarray(freq_hz, float) / 1e9
    d = np.clip(np.asarray(depth_m, float), 0.0, 400.0)
    short = 0.45 * f**0.284 * d
    long = 1.33 * f**0.284 * np.maximum(d, 1e-9) ** 0.588
    return np.where(d < 14.0, short, long)


def weissberger_depth_m(freq_hz, loss_db):
    """Inverse of :func:`weissberger_db`: the foliage depth that gives ``loss_db`` (dB)."""
    f = np.asarray(freq_hz, float) / 1e9
    loss = np.asarray(loss_db, float)
    at14 = 0.45 * f**0.284 * 14.0
    return np.where(loss < at14, loss / (0.45 * f**0.284), (loss / (1.33 * f**0.284)) ** (1 / 0.588))


def path_loss_db(dist_m, freq_hz, params: ChannelParams = DEFAULT_PARAMS, air: bool = True):
    """Log-distance path loss (dB) at ``dist_m`` (>= 1 m): the air-to-ground fit, or the ground fit."""
    d = np.maximum(np.asarray(dist_m, float), 1.0)
    pl0, n = (params.air_pl_1m_db, params.air_exponent) if air else (params.pl_1m_db, params.exponent)
    return pl0 + 10 * n * np.log10(d) + 20 * np.log10(np.asarray(freq_hz, float) / F_REF_HZ)


def foliage_depth_m(rel_ned, canopy_m):
    """Length (m) of the straight path inside a canopy layer of thickness ``canopy_m`` right above the phone.

    rel_ned: (..., 3) phone position minus drone position (NED; +z down, so the phone is below for z > 0).
    """
    rel = np.asarray(rel_ned, float)
    dist = np.linalg.norm(rel, axis=-1)
    sin_el = np.clip(rel[..., 2] / np.maximum(dist, 1e-9), 1e-3, 1.0)
    return np.minimum(np.asarray(canopy_m, float) / sin_el, dist)


def analytic_gains_db(look_dirs, u, params: ChannelParams = DEFAULT_PARAMS):
    """Analytic lens beam relative to its peak (dB): look_dirs (N, 3), u (..., 3) -> (..., N), <= 0.

    Gaussian main lobe (-3 dB at hpbw/2, -12 dB at theta = hpbw), then a linear fall to ``back_level_db``
    at 180 deg: strictly decreasing, so no two directions far off the beam look alike (a flat floor would).
    """
    cosang = np.clip(np.einsum("...k,nk->...n", u, look_dirs), -1, 1)
    theta = np.degrees(np.arccos(cosang))
    h = params.hpbw_deg
    main = -3.0 * (2 * theta / h) ** 2
    tail = -12.0 + (params.back_level_db + 12.0) * (theta - h) / (180.0 - h)
    return np.where(theta <= h, main, tail)


class Beam:
    """The lens beam: a template (tabulated once through ``wi2sar.template.lookup.gains_db``) or analytic.

    With a template, gains relative to its peak are tabulated on a 1-degree (az, el) grid over the whole
    sphere of lens-frame directions and looked up bilinearly (one JAX call at start, NumPy per packet).
    """

    def __init__(self, look_dirs: np.ndarray, template=None, params: ChannelParams = DEFAULT_PARAMS,
                 step_deg: float = 1.0, offsets_db=None, error_db: float = 0.0, error_corr_deg: float = 30.0,
                 error_seed: int = 0):
        self.look_dirs = np.asarray(look_dirs, float)
        self.template = template
        self.params = params
        self.table = None
        if template is not None:
            self.step = np.radians(step_deg)
            self.table = _cached_table(template, self.look_dirs, step_deg,
                                       lambda: _beam_table(template, self.look_dirs, self.step))  # (A, E, N)
            if error_db > 0:  # this world's lens: the template plus a smooth per-antenna error (wi2sar.sim.lens)
                self.table = self.table + _error_table(self.table.shape, self.step, error_db, error_corr_deg,
                                                       error_seed)
            if offsets_db is not None:
                self.table = self.table + np.asarray(offsets_db, float)

    def gains_db(self, u_lens: np.ndarray) -> np.ndarray:
        """(..., 3) unit incident directions in the lens frame -> (..., N) gain relative to the peak (dB)."""
        if self.table is None:
            return analytic_gains_db(self.look_dirs, u_lens, self.params)
        u = np.asarray(u_lens, float)
        u = u / np.sqrt(np.sum(u * u, axis=-1, keepdims=True))
        az = np.arctan2(-u[..., 1], u[..., 0]) % (2 * np.pi)  # wi2sar.frames.azel_from_dir, inlined (per step)
        el = np.arcsin(np.minimum(np.maximum(u[..., 2], -1.0), 1.0))
        x = np.minimum(np.maximum(az / self.step, 0.0), self.table.shape[0] - 1.0001)
        y = np.minimum(np.maximum((el + np.pi / 2) / self.step, 0.0), self.table.shape[1] - 1.0001)
        i, j = x.astype(int), y.astype(int)  # floor: x, y >= 0
        fx, fy = (x - i)[..., None], (y - j)[..., None]
        t = self.table
        return (t[i, j] * (1 - fx) * (1 - fy) + t[i + 1, j] * fx * (1 - fy)
                + t[i, j + 1] * (1 - fx) * fy + t[i + 1, j + 1] * fx * fy)


def _beam_table(template, look_dirs: np.ndarray, step_rad: float) -> np.ndarray:
    """Gains relative to the template's peak on the (az, el) grid of ``step_rad``: (A, E, N), one JAX call."""
    import jax.numpy as jnp

    from wi2sar.frames import dir_from_azel
    from wi2sar.template import lookup

    az = np.arange(0.0, 2 * np.pi + 1e-9, step_rad)
    el = np.arange(-np.pi / 2, np.pi / 2 + 1e-9, step_rad)
    aa, ee = np.meshgrid(az, el, indexing="ij")
    u = dir_from_azel(aa, ee)
    arrs = lookup.template_arrays(template)
    g = np.asarray(lookup.gains_db(arrs, jnp.asarray(look_dirs), jnp.asarray(u)))
    return g - float(np.max(template.gain_db))


def _error_table(shape: tuple, step_rad: float, std_db: float, corr_deg: float, seed: int,
                 coarse_deg: float = 3.0) -> np.ndarray:
    """(A, E, N) static beam errors on the table's (az, el) grid: :func:`wi2sar.sim.lens.error_field` on a
    ``coarse_deg`` grid (the field is smooth over tens of degrees), interpolated bilinearly to the table's."""
    from wi2sar.frames import dir_from_azel
    from wi2sar.sim.lens import error_field

    c = np.radians(coarse_deg)
    az = np.arange(0.0, 2 * np.pi + c, c)
    el = np.arange(-np.pi / 2, np.pi / 2 + 1e-9, c)
    aa, ee = np.meshgrid(az, el, indexing="ij")
    coarse = error_field(dir_from_azel(aa, ee), shape[2], std_db, corr_deg, seed, features=2048)
    fine_az = np.arange(shape[0]) * step_rad
    fine_el = np.minimum(-np.pi / 2 + np.arange(shape[1]) * step_rad, el[-1])
    return grid_bilinear(coarse, az, el, fine_az, fine_el)


def grid_bilinear(values: np.ndarray, x: np.ndarray, y: np.ndarray, xq: np.ndarray, yq: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``values`` (X, Y, ...) on the ascending grid (x, y) at every pair of ``xq`` (P,)
    and ``yq`` (Q,) inside it: (P, Q, ...). The arithmetic of ``scipy.interpolate.RegularGridInterpolator``'s
    linear method, term for term (the same float64 results), without importing scipy.interpolate (0.4-1 s of a
    mission's startup)."""
    def cell(g: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if np.any(q < g[0]) or np.any(q > g[-1]):
            raise ValueError("grid_bilinear: a query lies outside the grid")
        i = np.clip(np.searchsorted(g, q, side="right") - 1, 0, len(g) - 2)  # g[i] <= q < g[i + 1] (last: closed)
        return i, (q - g[i]) / (g[i + 1] - g[i])

    (i, wx), (j, wy) = cell(np.asarray(x, float), np.asarray(xq, float)), cell(np.asarray(y, float),
                                                                                 np.asarray(yq, float))
    i, j = i[:, None], j[None, :]
    wx, wy = wx[:, None], wy[None, :]
    extra = (None,) * (values.ndim - 2)
    value = 0.0 + values[i, j] * ((1 - wx) * (1 - wy))[(...,) + extra]  # RGI's vertex order and sum order
    value = value + values[i, j + 1] * ((1 - wx) * wy)[(...,) + extra]
    value = value + values[i + 1, j] * (wx * (1 - wy))[(...,) + extra]
    return value + values[i + 1, j + 1] * (wx * wy)[(...,) + extra]


def _cached_table(template, look_dirs: np.ndarray, step_deg: float, compute) -> np.ndarray:
    """``compute()`` once per content (template grids and gains, look directions, grid step), kept in the user's
    cache (:mod:`wi2sar.cache`): a mission's startup should not re-tabulate the same beam every run."""
    from wi2sar.cache import cached_arrays, content_key

    key = content_key(b"beam-table-v2", *(np.asarray(a, float) for a in (
        template.theta_deg, template.phi_deg, template.gain_db, look_dirs, [step_deg])))
    return cached_arrays("beam", key, lambda: (compute(),))[0]


class ShadowField:
    """Spatially correlated shadowing (dB) over the drone's horizontal position, one field per transmitter.

    White Gaussian noise on a grid (cell = corr/4) smoothed by a Gaussian kernel of scale ``corr_m`` and
    renormalized to ``sigma_db``; sampled by bilinear interpolation. Grid covers ``half_extent_m`` around 0.
    """

    def __init__(self, rng: np.random.Generator, sigma_db: float, corr_m: float, half_extent_m: float):
        from scipy.ndimage import gaussian_filter

        self.cell_m = max(corr_m / 4.0, 1.0)
        n = int(np.ceil(2 * half_extent_m / self.cell_m)) + 3
        self.origin_m = -half_extent_m - self.cell_m
        white = rng.standard_normal((n, n))
        smooth = gaussian_filter(white, sigma=corr_m / self.cell_m / 2.0, mode="wrap")
        std = float(np.std(smooth)) or 1.0
        self.grid = smooth / std * sigma_db

    def __call__(self, north_m, east_m):
        return shadow_db(self.grid, self.origin_m, self.cell_m, north_m, east_m)


def shadow_db(grid: np.ndarray, origin_m: float, cell_m: float, north_m, east_m) -> np.ndarray:
    """Bilinear sample of shadowing grids (..., nx, ny) at (north, east): a stack of S fields sampled at one
    point gives (S,); one field at (P,) points gives (P,)."""
    g = grid
    x = (np.asarray(north_m, float) - origin_m) / cell_m
    y = (np.asarray(east_m, float) - origin_m) / cell_m
    if x.ndim == 0 and y.ndim == 0:  # one point (the drone, every step): scalar weights, one 2x2 gather
        x = min(max(float(x), 0.0), g.shape[-2] - 1.001)
        y = min(max(float(y), 0.0), g.shape[-1] - 1.001)
        i, j = int(x), int(y)
        fx, fy = x - i, y - j
        c = g[..., i:i + 2, j:j + 2]
        return (c[..., 0, 0] * ((1 - fx) * (1 - fy)) + c[..., 1, 0] * (fx * (1 - fy))
                + c[..., 0, 1] * ((1 - fx) * fy) + c[..., 1, 1] * (fx * fy))
    x = np.clip(x, 0, g.shape[-2] - 1.001)
    y = np.clip(y, 0, g.shape[-1] - 1.001)
    i, j = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - i, y - j
    return (g[..., i, j] * (1 - fx) * (1 - fy) + g[..., i + 1, j] * fx * (1 - fy)
            + g[..., i, j + 1] * (1 - fx) * fy + g[..., i + 1, j + 1] * fx * fy)


def rician_db(rng: np.random.Generator, k_db, shape) -> np.ndarray:
    """Per-antenna small-scale fading power (dB, mean power 1) with Rician K factor ``k_db`` (a float, or an
    array that broadcasts against ``shape``: one K per transmitter)."""
    k = 10 ** (np.asarray(k_db, float) / 10)
    los = np.sqrt(k / (k + 1))
    sig = np.sqrt(1 / (2 * (k + 1)))
    re, im = rng.standard_normal(shape), rng.standard_normal(shape)  # same draws as a complex Gaussian, no complex math
    return 10 * np.log10(np.maximum((los + sig * re) ** 2 + (sig * im) ** 2, 1e-6))


def quantize_dbm(rss_dbm, noise_floor_dbm: float, quant_db: float = 1.0) -> np.ndarray:
    """Receiver reporting of a chain: the power it measures (signal plus the noise floor, so a chain with no signal
    reads the floor), rounded to ``quant_db``. The artifact flights: every NIC that decoded a packet reported both
    its chains, the weaker down to about -97 dBm, never missing (0 of ~5,000 NIC reports)."""
    s = np.asarray(rss_dbm, float)
    p = np.logaddexp(s * _LN10_10, noise_floor_dbm * _LN10_10) / _LN10_10
    q = np.round(p / quant_db) * quant_db
    return np.clip(q, -127, 0).astype(int)


_LN10_10 = math.log(10.0) / 10.0  # dB -> natural log of power


def decode_prob(best_chain_dbm, sensitivity_dbm: float, width_db: float = 1.0):
    """Probability that a NIC decodes a frame given its best chain's RSS (logistic in the SNR margin)."""
    x = (np.asarray(best_chain_dbm, float) - sensitivity_dbm) / width_db
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60, 60)))


def mean_rss_dbm(tx_power_dbm, rel_ned, freq_hz, canopy_m=0.0, params: ChannelParams = DEFAULT_PARAMS):
    """Large-scale RSS at the lens focus (no template loss, shadowing, fading): (...,) dBm."""
    rel = np.asarray(rel_ned, float)
    dist = np.linalg.norm(rel, axis=-1)
    loss = path_loss_db(dist, freq_hz, params) + weissberger_db(freq_hz, foliage_depth_m(rel, canopy_m))
    return np.asarray(tx_power_dbm, float) - loss + params.lens_gain_db


def link_budget_dbm(tx_power_dbm, rel_ned, rotation, freq_hz, canopy_m, shadow_dbm, beam: Beam,
                    gain_error_db, params: ChannelParams = DEFAULT_PARAMS) -> np.ndarray:
    """Per-antenna large-scale RSS (no fading) of S transmitters at the drone, in one call.

    tx_power_dbm, canopy_m, shadow_dbm: (S,); rel_ned: (S, 3) transmitter minus drone (NED); rotation: (3, 3)
    body->NED; gain_error_db: (N,) static per-antenna error. Returns (S, N) dBm.
    """
    rel = np.asarray(rel_ned, float)
    dist = np.sqrt(np.sum(rel * rel, axis=-1))
    u_body = (rel / np.maximum(dist, 1e-6)[:, None]) @ np.asarray(rotation, float)  # R^T u, row-wise
    # mean_rss_dbm with the distance computed once (same formulas: path loss + Weissberger over the canopy path)
    sin_el = np.minimum(np.maximum(rel[:, 2] / np.maximum(dist, 1e-9), 1e-3), 1.0)
    depth = np.minimum(np.asarray(canopy_m, float) / sin_el, dist)
    loss = path_loss_db(dist, freq_hz, params) + weissberger_db(freq_hz, depth)
    rss = np.asarray(tx_power_dbm, float) - loss + params.lens_gain_db + shadow_dbm
    return rss[:, None] + beam.gains_db(u_body) + gain_error_db


class PacketDraws(NamedTuple):
    """Receiver randomness of P packets, drawn in bulk (i.i.d. per packet; G NICs of up to C chains).

    fade_db: (K, P, N) Rician fading for each of K factors; decode_logit: (P, G) logit of the uniform that
    decides whether each NIC decodes; drop: (P, G, C) the chain a single-chain report loses (``[radio]
    chain_drop``) and the padding past each NIC's chain count; t_off_s: (P, G) capture offset after the transmission.
    """

    fade_db: np.ndarray
    decode_logit: np.ndarray
    drop: np.ndarray
    t_off_s: np.ndarray


def draw_packets(rng: np.random.Generator, k_db, n_antennas: int, n_chains, n_packets: int,
                 chain_drop: float = 0.0) -> PacketDraws:
    """Draw :class:`PacketDraws` for ``n_packets`` packets; k_db: (K,) Rician factors, n_chains: (G,) per NIC;
    chain_drop: probability that a NIC's report lacks one of its chains."""
    k_db = np.asarray(k_db, float)
    fade = rician_db(rng, k_db[:, None, None], (len(k_db), n_packets, n_antennas))
    return packet_draws(fade, rng.random((n_packets, len(n_chains), 3)), n_chains, chain_drop)


def packet_draws(fade_db: np.ndarray, uniform: np.ndarray, n_chains, chain_drop: float = 0.0) -> PacketDraws:
    """:class:`PacketDraws` from fading (K, P, N) and uniforms (P, G, 3) in [0, 1): decoding, single-chain
    report (< ``chain_drop``), and the chain it loses / the capture offset."""
    n_chains = np.asarray(n_chains, int)
    d = np.asarray(uniform, float)
    with np.errstate(divide="ignore"):
        logit = np.log(d[..., 0]) - np.log1p(-d[..., 0])  # u < sigmoid(x)  <=>  logit(u) < x
    c = np.arange(int(n_chains.max()))
    drop = ((d[..., 1] < chain_drop)[..., None] & (c == np.floor(d[..., 2] * n_chains).astype(int)[..., None])) \
        | (c >= n_chains[:, None])
    return PacketDraws(fade_db, logit, drop, 0.0001 + 0.0019 * d[..., 2])


def receive(rss_dbm, chain_idx, decode_logit, drop, sensitivity_dbm: float, width_db: float,
            noise_floor_dbm: float, quant_db: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Receivers' view of packets with true per-antenna RSS ``rss_dbm`` (..., N), vectorized over ``...``.

    chain_idx: (G, C) antenna of each NIC's chains (padded with a chain of the same NIC); decode_logit
    (..., G) and drop (..., G, C) from :func:`draw_packets`. A NIC decodes with the logistic probability of
    its best chain's margin (:func:`decode_prob`); chains read as :func:`quantize_dbm`, -128 where dropped.
    Returns decoded (..., G) bool and the reported chains (..., G, C) int (-128 = missing).
    """
    chains = np.asarray(rss_dbm, float)[..., chain_idx]
    x = np.minimum(np.maximum((chains.max(axis=-1) - sensitivity_dbm) / width_db, -60.0), 60.0)
    q = np.where(drop, MISSING_DBM, quantize_dbm(chains, noise_floor_dbm, quant_db))
    return decode_logit < x, q.astype(int)


def working_range_m(tx_power_dbm, sensitivity_dbm, freq_hz=F_REF_HZ, lens: bool = True,
                    params: ChannelParams = DEFAULT_PARAMS, excess_db: float = 0.0) -> float:
    """Slant distance at which the large-scale RSS equals the sensitivity (half the frames decode)."""
    budget = tx_power_dbm - sensitivity_dbm - excess_db + (params.lens_gain_db if lens else 0.0)
    budget -= params.air_pl_1m_db + 20 * np.log10(freq_hz / F_REF_HZ)
    return float(10 ** (budget / (10 * params.air_exponent)))


__all__ = ["ChannelParams", "Beam", "ShadowField", "weissberger_db", "weissberger_depth_m", "path_loss_db",
           "foliage_depth_m", "analytic_gains_db", "rician_db", "quantize_dbm", "decode_prob", "mean_rss_dbm",
           "working_range_m", "link_budget_dbm", "receive", "PacketDraws", "draw_packets", "packet_draws", "shadow_db",
           "DEFAULT_PARAMS", "MISSING_DBM", "F_REF_HZ"]
