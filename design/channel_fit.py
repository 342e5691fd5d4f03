"""Fit the simulator's channel to the artifact's Fig. 10 data and draw the fit.

    python design/channel_fit.py [--data DIR] [--out design/channel_fit.png]

Left: ground-test RSS against distance (with/without lens, 24 and 1 dBm) and the log-distance fit.
Right: aerial working ranges (LoS/NLoS, with/without lens, 5 GHz) measured against predicted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wi2sar.sim.channel_fit import fit_air, fit_ground  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "wi2sar-ae" / "data" / "fig10_ll_effectiveness"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--out", default=str(ROOT / "design" / "channel_fit.png"))
    args = ap.parse_args()
    g = fit_ground(args.data)
    a5 = fit_air(args.data, g.lens_gain_db, 5.0)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    dd = np.geomspace(2, 500, 100)
    for tx, mk in ((24.0, "o"), (1.0, "s")):
        for lens, col in ((1.0, "C0"), (0.0, "C1")):
            sel = (g.tx_dbm == tx) & (g.lens == lens)
            lab = f"{'lens' if lens else 'bare'}, {tx:g} dBm"
            ax.semilogx(g.distance_m[sel], g.rss_dbm[sel], mk, color=col, label=lab)
            ax.semilogx(dd, tx - g.pl_1m_db - 10 * g.exponent * np.log10(dd) + g.lens_gain_db * lens, "-",
                        color=col, alpha=0.6)
    for d, tx, _lens in g.lost:
        ax.semilogx([d], [-92], "x", color="k", label=f"lost ({d:g} m, {tx:g} dBm, bare)")
    ax.axhline(-92, color="gray", lw=0.8, ls="--")
    ax.set(xlabel="distance (m)", ylabel="RSS (dBm)",
           title=f"ground: n={g.exponent:.2f}, lens +{g.lens_gain_db:.1f} dB, rms {g.rms_db:.1f} dB")
    ax.legend(fontsize=7)
    keys = list(a5.measured)
    x = np.arange(len(keys))
    bx.bar(x - 0.2, [a5.measured[k] for k in keys], 0.4, label="measured (Fig. 10c)")
    bx.bar(x + 0.2, [a5.predicted[k] for k in keys], 0.4, label="fitted model")
    bx.set_xticks(x, [f"{s}\n{lens}" for s, lens in keys], fontsize=8)
    bx.set(ylabel="working range (m)", title=f"air, 5 GHz: n={a5.air_exponent:.2f}, NLoS +{a5.nlos_excess_db:.1f} dB"
           f" (Weissberger {a5.foliage_depth_m:.0f} m)")
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    summary = {"ground": {"pl_1m_db": g.pl_1m_db, "exponent": g.exponent, "lens_gain_db": g.lens_gain_db,
                          "rms_db": g.rms_db},
               "air_5ghz": {"air_pl_1m_db": a5.air_pl_1m_db, "air_exponent": a5.air_exponent,
                            "nlos_excess_db": a5.nlos_excess_db, "foliage_depth_m": a5.foliage_depth_m,
                            "rms_log_ratio": a5.rms_log_ratio}, "figure": args.out}
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
