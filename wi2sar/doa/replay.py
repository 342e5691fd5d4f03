"""Replay real flights through the flight estimator, convert to the world frame, score against GPS truth.

Modes: ``single`` (each packet alone: :meth:`wi2sar.doa.DirectionFinder.estimate_batch`, with the packet's own
attitude), ``fused`` (each target's packets in time order through the causal ground-plane fusion,
:class:`wi2sar.doa.finder.Track`, from the drone's logged position), ``authors`` (the authors' released algorithm
per packet, without their five-sample smoothing: the named baseline). Both of ours take their beam from the
template given (default: the shipped measured template). Noise models are fitted on held-out collections
(``noise="cv"``): the log's collections are split in two halves, stratified by layout, and each half is estimated
with the noise model fitted on the other half against the same template.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from wi2sar import resources
from wi2sar.doa import estimator as est
from wi2sar.doa import fusion, metrics
from wi2sar.doa.flightlog import FlightLog
from wi2sar.doa.noise import NoiseModel, fit_noise, truth_body_dirs
from wi2sar.errors import UserError
from wi2sar.frames import azel_from_dir, bearing_from_world_dir, rotation_from_quaternion

MODES = ("single", "fused", "authors")


@dataclass(frozen=True)
class ReplayResult:
    """Per-row estimates (R,) degrees: body az/el, world bearing/depression, PR (NaN without truth); fold (R,) the
    cross-validation half (0 with a given noise model); models: the noise models used; located: (R, 2) the fused
    ground position north/east of takeoff (NaN in the other modes) and radius90_m (R,)."""

    az_deg: np.ndarray
    el_deg: np.ndarray
    world_az_deg: np.ndarray
    world_el_deg: np.ndarray
    pr: np.ndarray
    fold: np.ndarray
    models: tuple
    located_ne: np.ndarray | None = None
    radius90_m: np.ndarray | None = None


def split_collections(log: FlightLog) -> dict:
    """collection_id -> fold 0/1: per layout, collections by decreasing rows, alternately (stratified halves)."""
    fold = {}
    for k in range(len(log.layouts)):
        cids = log.collection_id[log.layout_id == k]
        u, n = np.unique(cids, return_counts=True)
        order = sorted(zip(u.tolist(), n.tolist(), strict=True), key=lambda x: (-x[1], x[0]))
        for j, (c, _) in enumerate(order):
            fold.setdefault(c, (j + k) % 2)
    return fold


def cross_validates(log: FlightLog) -> bool:
    """Does ``log`` hold collections for both halves of noise "cv" (:func:`split_collections`)?"""
    f = split_collections(log)
    return len({f[c] for c in log.collection_id.tolist()}) >= 2


def default_template():
    from wi2sar.template.format import load_template

    return load_template(resources.template_path("wifi-5g-15cm-measured"))


def truth_gains(log: FlightLog, template, mount_rotation=None) -> np.ndarray:
    """(R, N) template gains of each row's antennas toward the true direction (body frame; NaN without truth)."""
    import jax.numpy as jnp

    u = truth_body_dirs(log)
    out = np.full((log.rows, log.rss_dbm.shape[1]), np.nan)
    for k, lay in enumerate(log.layouts):
        sel = (log.layout_id == k) & np.all(np.isfinite(u), axis=1)
        if sel.any():
            beam = est.make_beam(template, lay.look_dirs(), mount_rotation, jnp.float64 if _x64() else jnp.float32)
            out[sel] = np.asarray(est.beam_gains(beam, jnp.asarray(u[sel], beam.frames.dtype)), float)
    return out


def _x64() -> bool:
    import jax

    return bool(jax.config.jax_enable_x64)


def finders(log: FlightLog, template, noise: NoiseModel, params: est.Params = est.DEFAULT_PARAMS,
            fusion_params: fusion.FusionParams = fusion.DEFAULT_FUSION, mount_rotation=None) -> list:
    """One :class:`wi2sar.doa.DirectionFinder` per layout of the log."""
    from wi2sar.doa.finder import DirectionFinder

    return [DirectionFinder(template, lay, mount_rotation, noise, params=params, fusion_params=fusion_params)
            for lay in log.layouts]


def estimate_single(log: FlightLog, dfs: list, rows: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, list]:
    """(len(rows), 3) NED estimate of each packet alone, and the packets' evidence per row (for fusion)."""
    world = np.full((len(rows), 3), np.nan)
    rot = rotation_from_quaternion(log.quat[rows])
    evidence: list = [None] * len(rows)
    for k, df in enumerate(dfs):
        sel = np.where(log.layout_id[rows] == k)[0]
        for s in range(0, len(sel), chunk):
            idx = sel[s:s + chunk]
            r = rows[idx]
            e, pk = df.estimate_batch(log.rss_dbm[r], rot[idx], log.floor_dbm[r])
            world[idx] = np.asarray(e.u_world, float)
            ll, nh = (np.asarray(x) for x in pk)
            for j, i in enumerate(idx):
                evidence[i] = est.Packet(ll[j:j + 1], nh[j:j + 1])
    return world, evidence


def track_keys(log: FlightLog) -> np.ndarray:
    """(R,) id of each row's target: one per (collection, transmitter)."""
    keys: dict = {}
    return np.array([keys.setdefault((log.collection_id[r], log.mac[r]), len(keys)) for r in range(log.rows)])


def estimate_fused(log: FlightLog, dfs: list, rows: np.ndarray, progress: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows in time order through each target's causal fusion: (len(rows), 3) NED directions from the drone,
    (len(rows), 2) ground positions north/east, (len(rows),) radius90_m. No row sees a later one."""
    if not np.isfinite(log.pos_ned[rows]).all():
        raise UserError(f"{log.path}: fused mode needs the drone position of every row (columns lat_m_diff, "
                        "lon_m_diff, alt_m_diff)")
    _, evidence = estimate_single(log, dfs, rows)
    rot = rotation_from_quaternion(log.quat[rows])
    key = track_keys(log)[rows]
    order = np.argsort(log.t_s[rows], kind="stable")
    tracks: dict = {}
    world = np.full((len(rows), 3), np.nan)
    located = np.full((len(rows), 2), np.nan)
    r90 = np.full(len(rows), np.nan)
    for i in tqdm(order, desc="fusion", unit="pkt", file=sys.stderr, disable=not progress or None):
        r = rows[i]
        tr = tracks.get(key[i])
        if tr is None:
            tr = tracks[key[i]] = dfs[log.layout_id[r]].track(0.0)
        out = tr.add_packets(evidence[i], rot[i][None], log.pos_ned[r][None], float(log.t_s[r]))
        if out is not None:
            world[i], located[i], r90[i] = out.u_world, out.mean_ne, tr.radius_m(0.9)
    return world, located, r90


def _authors(log: FlightLog, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body (az, el) degrees per packet from the authors' released algorithm (chamber-sheet torus template),
    without their smoothing."""
    from wi2sar.doa.authors import authors_model, estimate_authors

    az, el = np.full(len(rows), np.nan), np.full(len(rows), np.nan)
    rss_all = np.where(np.isfinite(log.rss_dbm[rows]), log.rss_dbm[rows], -127.0)
    model = authors_model(resources.chamber_sheet())
    for i, r in enumerate(tqdm(rows, desc="authors", unit="pkt", file=sys.stderr, disable=None)):
        lay = log.layouts[log.layout_id[r]]
        az[i], el[i], _ = estimate_authors(model, np.round(lay.az_deg), np.round(lay.el_deg), rss_all[i])
    return az, el


def noise_folds(log: FlightLog, noise: NoiseModel | str, template, mount_rotation=None) -> list:
    """[(noise model, rows it estimates (bool (R,)))]: noise "cv" fits each half on the other half."""
    if not isinstance(noise, str):
        return [(noise, np.ones(log.rows, bool))]
    if noise != "cv":
        raise UserError(f"noise {noise!r}: expected 'cv' or a NoiseModel")
    if not cross_validates(log):
        raise UserError(f"{log.path}: cross-validated noise needs at least two collections; give --noise")
    f = split_collections(log)
    fold = np.array([f[c] for c in log.collection_id])
    g = truth_gains(log, template, mount_rotation)
    return [(fit_noise(log, fold != j, g), fold == j) for j in (0, 1)]


def replay(log: FlightLog, mode: str = "fused", noise: NoiseModel | str = "cv", template=None,
           params: est.Params = est.DEFAULT_PARAMS, fusion_params: fusion.FusionParams = fusion.DEFAULT_FUSION,
           mount_rotation=None, progress: bool = True) -> ReplayResult:
    """Estimate every row of ``log`` in ``mode``; template None: the shipped measured one; noise: a NoiseModel
    or "cv" (see the module doc)."""
    if mode not in MODES:
        raise UserError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    fold = np.zeros(log.rows, dtype=int)
    models: tuple = ()
    located = r90 = None
    if mode == "authors":
        az, el = _authors(log, np.arange(log.rows))
        wb, we = metrics.world_from_body(az, el, quat=log.quat)
    else:
        template = default_template() if template is None else template
        pairs = noise_folds(log, noise, template, mount_rotation)
        if len(pairs) > 1:
            fold = np.where(pairs[1][1], 1, 0)
        models = tuple(m for m, _ in pairs)
        world = np.full((log.rows, 3), np.nan)
        if mode == "fused":
            located, r90 = np.full((log.rows, 2), np.nan), np.full(log.rows, np.nan)
        for model, test in pairs:
            rows = np.where(test)[0]
            dfs = finders(log, template, model, params, fusion_params, mount_rotation)
            if mode == "single":
                world[rows] = estimate_single(log, dfs, rows)[0]
            else:
                world[rows], located[rows], r90[rows] = estimate_fused(log, dfs, rows, progress)
        b, e = bearing_from_world_dir(world)
        wb, we = np.degrees(b), np.degrees(e)
        u = np.einsum("rji,rj->ri", rotation_from_quaternion(log.quat), world)
        a, e2 = azel_from_dir(u)
        az, el = np.degrees(a), np.degrees(e2)
    p = metrics.pr(wb, we, log.truth_az_deg, log.truth_el_deg)
    return ReplayResult(az, el, wb, we, p, fold, models, located, r90)


def truth_ne(log: FlightLog) -> np.ndarray:
    """(R, 2) the phone's ground position north/east of takeoff from the drone position and the truth direction
    (NaN where either is missing): the GPS truth the logs' phone_rel_* columns were computed from."""
    from wi2sar.frames import world_dir_from_bearing

    v = world_dir_from_bearing(np.radians(log.truth_az_deg), np.radians(log.truth_el_deg))
    h = -log.pos_ned[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = h / v[:, 2]
    return log.pos_ned[:, :2] + s[:, None] * v[:, :2]


def summarize(log: FlightLog, res: ReplayResult) -> dict:
    """The replay JSON: estimator and baseline (the log's online estimate, its score column) on the scored rows;
    with the fused mode also the located error and how often the truth lies inside radius90_m."""
    ev = log.evaluated()
    out = {"rows": log.rows, **{k: v for k, v in metrics.summary(res.pr[ev]).items() if k != "rows"},
           "scored_rows": int(np.isfinite(res.pr[ev]).sum())}
    base = metrics.summary(log.log_score[ev], "baseline_")
    out.update(base)
    out["layout_rows"] = log.layout_rows()
    out["floors_dbm"] = {k: v for k, v in log.floors.items()}
    if res.located_ne is not None:
        err = np.linalg.norm(res.located_ne - truth_ne(log), axis=1)
        ok = ev & np.isfinite(err)
        if ok.any():
            out["located_error_m"] = {"median": float(np.median(err[ok])), "p90": float(np.percentile(err[ok], 90))}
            out["radius90_coverage"] = float(np.mean(err[ok] <= res.radius90_m[ok]))
    if len(set(res.fold.tolist())) > 1:
        for j in (0, 1):
            m = ev & (res.fold == j)
            out[f"fold{j}"] = {**metrics.summary(res.pr[m]), **metrics.summary(log.log_score[m], "baseline_"),
                               "collections": sorted(set(log.collection_id[res.fold == j].tolist()))}
    return out


def write_rows(path, log: FlightLog, res: ReplayResult) -> None:
    """One CSV row per input row, in input order: collection, block, MAC, layout, body az/el, world az/el, PR."""
    import csv

    try:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["collection_id", "block_index", "mac", "layout", "az_deg", "el_deg", "world_az_deg",
                        "world_el_deg", "pr"])
            for r in range(log.rows):
                vals = (res.az_deg[r], res.el_deg[r], res.world_az_deg[r], res.world_el_deg[r], res.pr[r])
                w.writerow([log.collection_id[r], int(log.block_index[r]), log.mac[r],
                            log.layouts[log.layout_id[r]].name, *(f"{v:.4f}" if np.isfinite(v) else "" for v in vals)])
    except OSError as exc:
        raise UserError(f"--out {path}: cannot write per-row CSV ({exc.strerror})") from None
