"""Pattern figures (matplotlib, Agg): polar E/H cuts and gain against angle. Inputs are ``summary`` dicts."""

from __future__ import annotations

from pathlib import Path


def _figure_module():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
    from wi2sar.errors import UserError

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches="tight")
    except OSError as exc:
        raise UserError(f"{path}: cannot write plot ({exc.strerror})") from None
    return path


def polar_plot(summary: dict, path: str | Path, title: str = "", floor_db: float = -30.0) -> Path:
    """Polar plot of the E and H cuts (mirrored to +-180 deg), dB relative to the focal gain."""
    import numpy as np

    plt = _figure_module()
    th = np.radians(np.asarray(summary["theta_deg"]))
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(projection="polar")
    peak = max(max(summary["gain_e_db"]), max(summary["gain_h_db"]))
    for key, label in (("gain_e_db", "E plane"), ("gain_h_db", "H plane")):
        g = np.maximum(np.asarray(summary[key]) - peak, floor_db)
        ax.plot(np.concatenate([-th[::-1], th]), np.concatenate([g[::-1], g]), label=label)
    ax.set_theta_zero_location("N")
    ax.set_ylim(floor_db, 0)
    ax.set_title(title or f"focal gain {summary['focal_gain_db']:.1f} dB, HPBW E/H "
                 f"{summary['hpbw_e_deg']:.1f}/{summary['hpbw_h_deg']:.1f} deg", fontsize=9)
    ax.legend(loc="lower left", fontsize=8)
    out = _save(fig, path)
    plt.close(fig)
    return out


def gain_plot(curves: dict[str, tuple], path: str | Path, title: str = "") -> Path:
    """Gain (dB) against angle from focus: curves = {label: (theta_deg, gain_db[, style])}."""
    plt = _figure_module()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, curve in curves.items():
        style = curve[2] if len(curve) > 2 else "-"
        ax.plot(curve[0], curve[1], style, label=label, ms=3)
    ax.set_xlabel("angle from focal direction (deg)")
    ax.set_ylabel("gain (dB)")
    ax.set_xlim(0, 180)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    out = _save(fig, path)
    plt.close(fig)
    return out
