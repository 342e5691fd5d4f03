"""Chamber import: spherical mapping of the sweep, the fit and its residual, the authors' naive map."""

import numpy as np
import pytest

from wi2sar.template.chamber import chamber_samples, fit_chamber, load_chamber, naive_torus_map, template_from_chamber
from wi2sar.template.format import load_template, save_template


@pytest.fixture(scope="module")
def sheet(ae):
    return ae / "algorithm" / "data" / "case5-3d" / "sheet.tsv"


def test_load_and_map_samples(sheet):
    sw = load_chamber(sheet)
    assert sw.rss_dbm.shape == (130, 19) and len(sw.tags) == 19
    assert sorted(sw.look_el_deg.tolist()) == list(range(-90, 91, 10))
    assert np.all(np.isnan(sw.rss_dbm[sw.raw_dbm <= -92]))
    s = chamber_samples(sw)
    assert s.rss_dbm.size == int(np.sum(sw.raw_dbm > -92)) == 722
    # every antenna has an antipodal (az + 180, -el) reading at theta = 180 (the horizon one twice:
    # the dedicated row and its own azimuth sweep at az 180)
    assert s.back.sum() == 20 and sorted(set(s.column[s.back].tolist())) == list(range(19))
    # the horizon antenna at incident az 0 is on its axis
    j = sw.tags.index("BP60_2")
    on_axis = (s.column == j) & (s.theta_rad < 1e-6)
    assert on_axis.sum() >= 1 and np.all(s.rss_dbm[on_axis] == -49)
    # antennas looking at el +-e see horizon incidence at theta >= |e| (spherical, not naive differences)
    assert np.all(np.degrees(s.theta_rad) >= np.abs(sw.look_el_deg[s.column]) - 1e-6)


def test_fit_residual_and_calibration_choice(sheet):
    sw = load_chamber(sheet)
    joint = fit_chamber(sw, harmonics=0, calibration="joint")
    back = fit_chamber(sw, harmonics=0, calibration="back")
    harm = fit_chamber(sw, harmonics=2, calibration="joint")
    assert joint.rms_db < back.rms_db  # fitted chain offsets explain the data better than the back reading
    assert harm.rms_db < joint.rms_db
    assert 2.0 < harm.rms_db < 5.0  # the chamber readings scatter by a few dB (1-dB steps, nulls, multipath)
    assert abs(np.sum(joint.offsets_db)) < 0.5


def test_template_from_chamber_roundtrip(sheet, tmp_path):
    tpl = template_from_chamber(sheet, harmonics=0)
    assert tpl.axisymmetric and tpl.gain_db.max() == pytest.approx(0.0)
    assert tpl.gain_db[0, 0] == pytest.approx(0.0, abs=0.5)  # peak on axis
    assert tpl.gain_db[0, 45] < -10.0  # 45 deg off axis well down
    assert tpl.meta["source"] == "measured" and tpl.meta["provenance"]["residual_rms_db"] > 0
    back = load_template(save_template(tmp_path / "m.npz", tpl))
    np.testing.assert_array_equal(back.gain_db, tpl.gain_db)
    general = template_from_chamber(sheet, harmonics=2)
    assert general.gain_db.shape == (72, 181)


def test_naive_torus_map(sheet):
    m = naive_torus_map(sheet)
    assert m.shape == (360, 181) and np.all(np.isfinite(m))
    # calibrated by each antenna's antipodal reading (0 dB there); the main lobe sits near the origin cell
    i, j = np.unravel_index(np.argmax(m), m.shape)
    assert min(i, 360 - i) <= 15 and abs(j - 90) <= 15 and m.max() > 10.0
    assert m[0, 90] > 5.0 and m[180, 90] < m[0, 90]
