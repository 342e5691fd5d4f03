"""Figures of a layout study: look directions and element positions, and bound maps before/after."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _bound_deg(problem, dirs_body, lens, u):
    import jax
    import jax.numpy as jnp

    from wi2sar.array.bound import bound_map
    from wi2sar.array.optimize import lens_gain

    o = problem.objective

    @jax.jit
    def core(d, lens):
        gfn = lens_gain(problem, lens)
        return bound_map(gfn, d, jnp.asarray(u), o.sigma_db, np.radians(o.prior_deg), o.margin_db).bound_rad

    return np.degrees(np.asarray(core(jnp.asarray(dirs_body), lens)))


def plot_layouts(path: str | Path, problem, layouts: dict, lens: dict | None = None, n_dirs: int = 1500) -> Path:
    """One row per layout: (left) look directions and element sites on an az/el map, (right) the bound map.

    layouts: title -> (N, 3) body-frame look directions (or (dirs, lens_params)).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wi2sar.array.bound import hemisphere_grid
    from wi2sar.frames import azel_from_dir

    u = hemisphere_grid(n_dirs)
    uaz, uel = (np.degrees(a) for a in azel_from_dir(u))
    rows = len(layouts)
    fig, axes = plt.subplots(rows, 2, figsize=(11, 3.6 * rows), squeeze=False)
    maps = {}
    for title, val in layouts.items():
        dirs, lp = val if isinstance(val, tuple) else (val, lens)
        maps[title] = (np.asarray(dirs), lp, _bound_deg(problem, dirs, lp, u))
    vmax = max(np.percentile(m[2], 98) for m in maps.values())
    c = problem.constraints
    for r, (title, (dirs, _, b)) in enumerate(maps.items()):
        az, el = (np.degrees(a) for a in azel_from_dir(dirs))
        ax = axes[r, 0]
        ax.axhspan(c.el_max_deg, 90, color="0.85", label="look dirs whose element would sit on the mount")
        ax.axhspan(-90, c.min_el_deg, color="0.93", label="look dirs above the horizon limit")
        ax.axhspan(-90, -c.el_max_deg, fill=False, hatch="//", edgecolor="0.5", lw=0,
                   label="mount keep-out (element sites, top)")
        ax.scatter(az, el, c="C0", s=60, label="look direction d")
        eaz, eel = (np.degrees(a) for a in azel_from_dir(-dirs))
        ax.scatter(eaz, eel, marker="s", facecolors="none", edgecolors="C3", s=50, label="element at -R d")
        ax.set_xlim(0, 360)
        ax.set_ylim(-90, 90)
        ax.set_xlabel("az (deg, CCW from nose)")
        ax.set_ylabel("el (deg, depression: +90 down, -90 up)")
        ax.set_title(f"{title}: {len(dirs)} antennas")
        if r == 0:
            ax.legend(fontsize=7, loc="lower right")
        ax = axes[r, 1]
        sc = ax.scatter(uaz, uel, c=np.minimum(b, vmax), s=9, cmap="viridis", vmin=0, vmax=vmax)
        ax.scatter(az, el, c="w", edgecolors="k", s=40)
        ax.set_xlim(0, 360)
        ax.set_ylim(0, 90)
        ax.set_xlabel("az (deg)")
        ax.set_ylabel("el (deg)")
        ax.set_title(f"bound sqrt(tr J^-1): median {np.median(b):.1f}, p90 {np.percentile(b, 90):.1f} deg")
        fig.colorbar(sc, ax=ax, label="deg")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
