"""Independent reference: the same receive pattern from treams' multilayer-sphere T-matrix (optional).

Only the tests, the design/ plots and ``wi2sar bench pattern`` use this; the package never needs treams
(imported inside the function). The graded core is staircased into ``n_shells`` shells of equal thickness
(eps at each shell's mid radius; treams crashes above ~20 shells, 10/15/20 agree), the solid skin is one
more shell. Plane wave along +z, x-polarised; co-polar = x component of the total field at
r = probe_factor * R, as :mod:`wi2sar.optics.pattern` ``probe='point'``.
"""

from __future__ import annotations

import numpy as np

from wi2sar.optics.mie import C0_M_S, n_max_for
from wi2sar.optics.params import OpticsParams


def treams_cuts_db(p: OpticsParams, theta_rad, n_shells: int = 15, lmax: int | None = None,
                   probe_factor: float = 1.02) -> np.ndarray:
    """(2, T) E- and H-plane point-probe gains (dB re. free space) from treams, for theta_rad (T,)."""
    import warnings

    import treams

    r, f = float(p.radius_m), float(p.freq_hz)
    k0 = 2 * np.pi * f / C0_M_S
    lmax = lmax or n_max_for(r, f, probe_factor)
    r_core = r - float(p.skin_m)
    edges = r_core * np.arange(1, n_shells + 1) / n_shells
    mids = (np.arange(n_shells) + 0.5) / n_shells * r_core / r
    q = 2.0 if p.profile_exponent is None else float(p.profile_exponent)
    er = np.maximum(float(p.floor), 1 + float(p.contrast_scale) * (1 - mids**q))
    alpha = (er - 1) / (float(p.material_eps) - 1)
    eps = er * (1 + 1j * float(p.loss_tangent) * alpha)
    radii, mats = list(edges), [treams.Material(complex(e)) for e in eps]
    if float(p.skin_m) > 0:
        radii.append(r)
        mats.append(treams.Material(complex(float(p.material_eps) * (1 + 1j * float(p.loss_tangent)))))
    mats.append(treams.Material())
    theta = np.asarray(theta_rad, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tm = treams.TMatrix.sphere(lmax, k0, radii, mats, poltype="parity")
        inc = treams.plane_wave([0, 0, k0], [1, 0, 0], k0=k0, material=treams.Material(), poltype="parity")
        sca = tm @ inc.expand(tm.basis)
        out = []
        for phi in (0.0, np.pi / 2):
            pts = probe_factor * r * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                               np.cos(theta)], -1)
            e = np.asarray(sca.efield(pts)) + np.asarray(inc.efield(pts))
            out.append(10 * np.log10(np.abs(e[:, 0]) ** 2))
    return np.stack(out)
