"""Model against treams: point-probe E/H cuts of the paper lens (ideal, truncated, contrast x0.8, spec) and
focal gain / HPBW across lens sizes 1.2..6 wavelengths. Writes design/out/optics_vs_treams*.png and .json.

    python design/optics_vs_treams.py [--quick]
"""

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from wi2sar.optics import PatternConfig, cuts_db, hpbw_rad, params_from_spec  # noqa: E402
from wi2sar.optics.mie import n_max_for  # noqa: E402
from wi2sar.optics.params import OpticsParams, as_arrays  # noqa: E402
from wi2sar.optics.plots import gain_plot  # noqa: E402
from wi2sar.optics.treams_ref import treams_cuts_db  # noqa: E402
from wi2sar.spec import load_lens  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "design" / "out"
_cuts = jax.jit(cuts_db, static_argnums=2)


def figures(th, g):
    return [float(g[0][0]), float(np.degrees(hpbw_rad(jnp.asarray(th), g[0]))),
            float(np.degrees(hpbw_rad(jnp.asarray(th), g[1])))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    spec = load_lens(ROOT / "lenses" / "wifi-5g-15cm.toml")
    th = np.deg2rad(np.arange(0.0, 181.0, 2.0 if args.quick else 1.0))
    base = params_from_spec(spec, "ideal")
    cases = {"ideal": base, "truncated": params_from_spec(spec, "truncated"),
             "contrast x0.8": base._replace(contrast_scale=0.8), "spec": params_from_spec(spec, "spec")}
    curves, table = {}, {}
    for name, p in tqdm(cases.items(), desc="profiles", file=sys.stderr):
        cfg = PatternConfig(n_max=n_max_for(p.radius_m, p.freq_hz), probe="point")
        gm = np.asarray(_cuts(as_arrays(p), jnp.asarray(th), cfg))
        gt = treams_cuts_db(p, th)
        curves[f"{name} model (E)"] = (np.degrees(th), gm[0])
        curves[f"{name} treams (E)"] = (np.degrees(th), gt[0], "o")
        table[name] = {"model": figures(th, gm), "treams": figures(th, gt)}
    gain_plot(curves, OUT / "optics_vs_treams_cuts.png", "paper lens, point probe at 1.02 R: model (lines) vs "
              "treams (dots), E plane")
    sizes = [1.2, 2.0, 3.0, 4.0, 6.0] if args.quick else [1.2, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]
    sweep = []
    for wl in tqdm(sizes, desc="sizes", file=sys.stderr):
        p = OpticsParams(radius_m=0.075, freq_hz=wl * 299_792_458.0 / 0.15, floor=1.25)
        cfg = PatternConfig(n_max=max(30, n_max_for(p.radius_m, p.freq_hz)), probe="point")
        tt = np.deg2rad(np.arange(0.0, 91.0, 1.0))
        sweep.append({"wavelengths": wl, "model": figures(tt, np.asarray(_cuts(as_arrays(p), jnp.asarray(tt), cfg))),
                      "treams": figures(tt, treams_cuts_db(p, tt))})
    w = [s["wavelengths"] for s in sweep]
    gain_plot({"model focal gain": (w, [s["model"][0] for s in sweep]),
               "treams focal gain": (w, [s["treams"][0] for s in sweep], "o"),
               "model HPBW E (deg)": (w, [s["model"][1] for s in sweep]),
               "treams HPBW E (deg)": (w, [s["treams"][1] for s in sweep], "s")},
              OUT / "optics_vs_treams_sizes.png", "truncated lens (floor 1.25): x = diameter in wavelengths")
    result = {"profiles": table, "sizes": sweep, "columns": ["focal_gain_db", "hpbw_e_deg", "hpbw_h_deg"]}
    (OUT / "optics_vs_treams.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
