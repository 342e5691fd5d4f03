"""Authors-compatible mode: their test vector, their FFT identity, their five-sample smoothing."""

import numpy as np
import pytest

from wi2sar.array import load_layout
from wi2sar.doa.authors import authors_model, estimate_authors, score_map, smooth_sequence, sparse_map, torus


@pytest.fixture(scope="module")
def sheet(ae):
    return ae / "algorithm" / "data" / "case5-3d" / "sheet.tsv"


def _test_vector(ae):
    lines = (ae / "algorithm" / "tests" / "test_case5_3d.tsv").read_text().splitlines()
    head, row = lines[0].split("\t"), lines[1].split("\t")
    layout = load_layout(ae / "data" / "fig11_direction_finding" / "fig11_antenna_layout.csv").reordered(head[2:])
    return layout, np.array([float(v) for v in row[2:]]), (int(row[0]), int(row[1]))


@pytest.mark.parametrize("normalization", ["z-score", "z-score-nonzero"])
def test_their_test_vector_gives_180_30(ae, sheet, normalization):
    layout, y, truth = _test_vector(ae)
    model = authors_model(sheet, normalization)
    az, el, peak = estimate_authors(model, layout.az_deg, layout.el_deg, y)
    assert (az, el) == truth == (180, 30)
    assert peak > 0


def test_two_fft_passes_equal_autocorrelation_pass(ae, sheet):
    layout, y, _ = _test_vector(ae)
    model = authors_model(sheet)
    m = sparse_map(layout.az_deg, layout.el_deg, y, model.normalization)
    a, b = score_map(model, m, True), score_map(model, m, False)
    np.testing.assert_allclose(a, b, atol=1e-8 * np.abs(a).max())


def test_torus_continues_over_the_pole():
    bp = np.random.default_rng(0).normal(size=(360, 181))
    t = torus(bp)
    assert t.shape == (360, 360)
    # column 181 is el 89 seen over the pole: az + 180
    np.testing.assert_array_equal(t[10, 181], bp[190, 179])
    np.testing.assert_array_equal(t[:, :181], bp)


def test_smoothing_is_mean_of_previous_nonmissing_excluding_current():
    y = np.array([[-50.0, -127], [-60, -70], [-127, -80], [-40, -127], [-90, -90], [-30, -30], [-20, -20]])
    s = smooth_sequence(y)
    np.testing.assert_array_equal(s[0], y[0])  # first snapshot unchanged
    assert s[1, 0] == pytest.approx(-50.0) and s[1, 1] == -127  # previous of antenna 1 was missing
    assert s[2, 0] == pytest.approx(-55.0) and s[2, 1] == pytest.approx(-70.0)
    assert s[6, 0] == pytest.approx(np.mean([-60, -40, -90, -30]))  # window 5 = rows 1..5, row 2 missing
    assert s[6, 1] == pytest.approx(np.mean([-70, -80, -90, -30]))
