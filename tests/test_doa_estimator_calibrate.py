"""Template + antenna-offset fit from snapshots with known directions: recovers a synthetic truth."""

import numpy as np

from wi2sar.doa.calibrate import fit_template_from_snapshots
from wi2sar.frames import dir_from_azel


def test_recovers_template_and_offsets():
    rng = np.random.default_rng(0)
    look = dir_from_azel(np.radians([210.0, 0, 240, 300, 120, 180, 330, 90, 0, 60]),
                         np.radians([60.0, 90, 30, 30, 30, 30, 60, 60, 30, 30]))
    r = 600
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, r), np.arcsin(rng.uniform(0.05, 0.95, r)))
    theta = np.arccos(np.clip(u @ look.T, -1, 1))
    true_b = -16 * (1 - np.cos(theta)) + 3 * np.sin(theta) ** 2
    offs = rng.normal(0, 3, 10)
    offs -= offs.mean()
    y = true_b + offs + rng.uniform(-80, -50, (r, 1)) + rng.normal(0, 1.0, (r, 10))
    mask = rng.random((r, 10)) > 0.2
    y[~mask] = -127.0
    fit = fit_template_from_snapshots(y, mask, look, u)
    np.testing.assert_allclose(fit.offsets_db, offs, atol=0.3)
    assert 0.8 < fit.rms_db < 1.1  # the 1-dB noise, nothing more
    th = np.radians(fit.template.theta_deg)
    want = -16 * (1 - np.cos(th)) + 3 * np.sin(th) ** 2
    want -= want.max()
    covered = fit.template.theta_deg <= 150  # lower-hemisphere sources see these antennas up to ~150 deg
    assert np.max(np.abs(fit.template.gain_db[0][covered] - want[covered])) < 0.6
