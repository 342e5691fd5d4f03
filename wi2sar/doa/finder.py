"""``DirectionFinder``: the public, file-level face of the estimator (design loop, replay and onboard).

    df = DirectionFinder.from_files("templates/wifi-5g-15cm-measured.npz", "lenses/layouts/paper-2024.json")
    az_deg, el_deg, quality = df.estimate(rss_dbm)        # rss_dbm (..., N) in the layout's antenna order

az/el are body-frame degrees (docs/conventions.md: az CCW from the nose, el depression); quality is the
peak correlation (NaN where fewer than 3 antennas were usable). :meth:`estimate_full` returns every field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wi2sar.errors import UserError


class DirectionFinder:
    """Template + layout + grid table, with one jitted search behind :meth:`estimate`.

    mount_rotation: (3, 3) lens->body rotation (default identity); floor_dbm: receiver floor, readings
    at or below it are censored (masked); grid: "fibonacci" (equal-area) or "azel"; spacing_deg: grid
    step (refinement makes the answer sub-grid); levels: refinement levels; score: grid score function;
    offsets_db: (N,) per-antenna gain offsets (e.g. from :mod:`wi2sar.doa.calibrate`), subtracted from
    the readings before the search; cone_deg: search only within this angle of the valid antennas'
    power-weighted look direction (None: the whole hemisphere, the paper's search). Default 45: lossless
    for monotone beams (that centroid is within 41 deg of the truth for the paper layouts), and on the
    real flights it removes the front/back ambiguity the chamber template's back lobe causes (shared
    subset, chamber template: ambiguous 16.2 % -> 3.5 %, p80 error 74 -> 39 deg, median PR 0.921 -> 0.934).
    """

    def __init__(self, template, layout, mount_rotation=None, floor_dbm: float | None = None,
                 grid: str = "fibonacci", spacing_deg: float = 3.0, levels: int = 3, score=None, dtype=None,
                 offsets_db=None, cone_deg: float | None = 45.0):
        import jax.numpy as jnp

        from wi2sar.doa.estimator import build_table, correlation_score
        from wi2sar.doa.grid import make_grid
        from wi2sar.template.lookup import template_arrays

        self.template = template
        self.layout = layout
        self.floor_dbm = floor_dbm
        self.levels = int(levels)
        self.offsets_db = None if offsets_db is None else np.asarray(offsets_db, float).reshape(layout.n)
        self._packed = None
        self.cone_deg = cone_deg
        self.score = score or correlation_score
        self.table = build_table(template_arrays(template), layout.look_dirs(), make_grid(grid, spacing_deg),
                                 spacing_deg, mount_rotation, dtype or jnp.float32)

    @classmethod
    def from_files(cls, template_path: str | Path, layout_path: str | Path, **kwargs) -> DirectionFinder:
        """Load a template (.npz, wi2sar-template/1) and a layout (ours .json or the authors' .csv/.yaml)."""
        from wi2sar.array.layout import load_layout
        from wi2sar.template.format import load_template

        return cls(load_template(template_path), load_layout(layout_path), **kwargs)

    @property
    def tags(self) -> tuple[str, ...]:
        return self.layout.tags

    def estimate_full(self, rss_dbm, floor_dbm: float | None = None):
        """:class:`wi2sar.doa.estimator.Estimate` (jax arrays) for rss_dbm (..., N) dBm."""
        import jax.numpy as jnp

        from wi2sar.doa.estimator import estimate, valid_mask

        y = jnp.asarray(np.asarray(rss_dbm, dtype=np.float64), self.table.gains.dtype)
        if y.shape[-1:] != (self.layout.n,):
            raise UserError(f"rss_dbm: expected last dimension {self.layout.n} (antennas {', '.join(self.tags)}), "
                            f"got shape {tuple(y.shape)}")
        floor = self.floor_dbm if floor_dbm is None else floor_dbm
        mask = valid_mask(y, floor)
        if self.offsets_db is not None:
            y = y - jnp.asarray(self.offsets_db, y.dtype)
        return estimate(self.table, y, mask, score=self.score, levels=self.levels, cone_deg=self.cone_deg)

    def _packed_fn(self):
        if self._packed is None:  # one jitted function per finder, the table closed over (least dispatch)
            import jax
            import jax.numpy as jnp

            from wi2sar.doa.estimator import packed

            table = self.table
            off = None if self.offsets_db is None else jnp.asarray(self.offsets_db, table.gains.dtype)
            score, levels, cone = self.score, self.levels, self.cone_deg
            # only (az, el, peak) leave the call: the margin is not computed for one snapshot, n_valid is DCE'd
            self._packed = jax.jit(lambda y, floor: packed(table, y, floor, off, score, levels, cone_deg=cone,
                                                           margin=False)[..., :3])
        return self._packed

    def estimate(self, rss_dbm, floor_dbm: float | None = None):
        """(az_deg, el_deg, quality) as numpy arrays of shape (...); quality = peak correlation (NaN where
        fewer than 3 antennas were usable; with 1-2 the direction is their power-weighted look direction).

        One snapshot (N,) is the flight loop's call: one jitted call (the fused one-snapshot search), numpy in
        and out; see :func:`low_latency_dispatch` for the onboard process.
        """
        y = np.asarray(rss_dbm, dtype=np.float32)
        if y.shape[-1:] != (self.layout.n,):
            raise UserError(f"rss_dbm: expected last dimension {self.layout.n} (antennas {', '.join(self.tags)}), "
                            f"got shape {tuple(y.shape)}")
        floor = self.floor_dbm if floor_dbm is None else floor_dbm
        out = np.asarray(self._packed_fn()(y, np.float32(-np.inf if floor is None else floor)), float)
        deg = np.degrees(out[..., :2])
        return deg[..., 0], deg[..., 1], out[..., 2]


def low_latency_dispatch() -> bool:
    """Run jitted CPU calls inline in the calling thread (JAX's ``jax_cpu_enable_async_dispatch=False``), for the
    onboard process, whose loop waits for every estimate anyway. Process-wide and read when JAX creates its CPU
    client, so call it before the first JAX computation; returns whether it is in effect. Opt-in, a trade-off
    measured with ``wi2sar bench estimator`` (2-core VM, load 12-18): the one-snapshot call no longer hands off
    to JAX's dispatch thread and waits for it (p50 37 us vs 73-92 us), but large batched calls lose throughput
    (median run 29-38k vs 45-82k snapshots/s; best runs similar), so use it in a process that estimates one
    snapshot per call.
    """
    import jax

    try:
        from jax._src import xla_bridge

        started = bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # private API moved: trust the flag
        started = False
    if not started:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    return not jax.config.values.get("jax_cpu_enable_async_dispatch", True)
