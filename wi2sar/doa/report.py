"""Replay report: per-scene and per-placement tables and PR CDF plots, like the paper's Fig. 11.

Writes ``summary.json``, ``tables.md`` and ``pr_cdf.png`` / ``pr_cdf_scene.png`` / ``error_cdf.png`` into a
directory. ``curves``: name -> (R,) PR per row (NaN where not scored); the log's online estimate is always added.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wi2sar.doa import metrics
from wi2sar.errors import UserError


def group_table(log, pr_by_name: dict, key: str) -> list[dict]:
    """Rows of {group, rows, <name>_median_pr, <name>_p80_error_deg, <name>_ambiguous_fraction} by scene/placement."""
    labels = getattr(log, key)
    ev = log.evaluated()
    out = []
    for g in sorted(set(labels[ev].tolist()), key=lambda x: (x == "", x)):
        m = ev & (labels == g)
        row = {key: g or "(none)", "rows": int(m.sum())}
        for name, p in pr_by_name.items():
            s = metrics.summary(p[m])
            for k in ("median_pr", "median_error_deg", "p80_error_deg", "ambiguous_fraction"):
                row[f"{name}_{k}"] = s[k]
        out.append(row)
    return out


def _markdown(table: list[dict], key: str, names) -> str:
    head = f"| {key} | rows | " + " | ".join(f"{n} MedPR / p80 err / ambig." for n in names) + " |"
    lines = [head, "|" + "---|" * (2 + len(names))]
    for r in table:
        cells = [f"{r[f'{n}_median_pr']:.3f} / {r[f'{n}_p80_error_deg']:.1f} / "
                 f"{100 * r[f'{n}_ambiguous_fraction']:.1f} %" if r[f"{n}_median_pr"] is not None else "-"
                 for n in names]
        lines.append(f"| {r[key]} | {r['rows']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out_dir: str | Path, log, curves: dict, summary: dict) -> Path:
    """Write the report into ``out_dir`` (created); returns the directory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out}: cannot create report directory ({exc.strerror})") from None
    curves = {**curves, "online (log)": log.log_score}
    ev = log.evaluated()
    names = list(curves)
    scene = group_table(log, curves, "scene") if log.has_scene_column else []
    place = group_table(log, curves, "placement") if log.has_scene_column else []
    (out / "summary.json").write_text(json.dumps({**summary, "per_scene": scene, "per_placement": place}, indent=1))
    md = [f"# Replay of {log.path}", "", f"Scored rows: {int(ev.sum())} of {log.rows}.", ""]
    if scene:
        md += ["## Per scene", "", _markdown(scene, "scene", names), "", "## Per placement", "",
               _markdown(place, "placement", names), ""]
    (out / "tables.md").write_text("\n".join(md) + "\n")

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for name, p in curves.items():
        v = np.sort(p[ev & np.isfinite(p)])
        if v.size:
            y = np.arange(1, v.size + 1) / v.size
            ax[0].plot(v, y, label=name)
            ax[1].plot(np.sort(metrics.error_deg(v)), y, label=name)
    ax[0].set(xlabel="PR (cos of angular error)", ylabel="CDF", xlim=(-1, 1), title="PR CDF")
    ax[1].set(xlabel="angular error (deg)", ylabel="CDF", xlim=(0, 180), title="error CDF")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "pr_cdf.png", dpi=120)
    plt.close(fig)
    if scene:
        first = names[0]
        fig, ax = plt.subplots(figsize=(5, 4))
        for g in sorted(set(log.scene[ev].tolist())):
            v = np.sort(curves[first][ev & (log.scene == g) & np.isfinite(curves[first])])
            if v.size:
                ax.plot(v, np.arange(1, v.size + 1) / v.size, label=f"{g or '(none)'} ({v.size})")
        ax.set(xlabel="PR", ylabel="CDF", xlim=(-1, 1), title=f"PR CDF per scene: {first}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "pr_cdf_scene.png", dpi=120)
        plt.close(fig)
    return out
