"""Fit of the model to the real chamber sweep, and the shipped templates' provenance."""

from pathlib import Path

import numpy as np
import pytest

from wi2sar.template.format import load_template

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_templates_load_with_provenance():
    model = load_template(ROOT / "templates" / "wifi-5g-15cm-model.npz")
    measured = load_template(ROOT / "templates" / "wifi-5g-15cm-measured.npz")
    from wi2sar.spec import load_lens

    spec = load_lens(ROOT / "lenses" / "wifi-5g-15cm.toml")
    assert model.meta["source"] == "model" and model.meta["lens_hash"] == spec.hash()
    assert measured.meta["source"] == "measured" and "model_fit" in measured.meta["provenance"]
    assert model.meta["freq_hz"] == measured.meta["freq_hz"] == spec.freq_hz
    # the model template is its own 1-deg pattern: focal peak, HPBW as recorded
    g = model.gain_db[0]
    assert np.argmax(g) == 0 and np.isclose(g[0], model.meta["peak_db"])
    below = np.nonzero(g < g[0] - 3)[0][0]
    assert 2 * model.theta_deg[below - 1] <= model.meta["hpbw_deg"] <= 2 * model.theta_deg[below]


@pytest.mark.slow
def test_fit_to_the_chamber_sweep_reduces_the_main_lobe_residual(ae):
    from wi2sar.optics.fit import fit_to_chamber
    from wi2sar.spec import load_lens

    sheet = ae / "algorithm" / "data" / "case5-3d" / "sheet.tsv"
    fit = fit_to_chamber(load_lens(ROOT / "lenses" / "wifi-5g-15cm.toml"), sheet, max_iter=30)
    assert fit.n_samples > 500
    assert fit.rms_main_lobe_db < fit.initial_rms_main_lobe_db - 1.0
    assert fit.rms_main_lobe_db < 6.0
    assert 10 < fit.hpbw_deg < 90
