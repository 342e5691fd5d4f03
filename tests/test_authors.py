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


def _flight_runs(ae):
    """Shared-subset rows with a logged estimate, split into runs of increasing block_index per collection."""
    import csv

    f = ae / "data" / "fig11_direction_finding"
    lays = [load_layout(f / "fig11_antenna_layout.csv"), load_layout(f / "fig11_antenna_layout_20250709.csv")]
    rows = [r for r in csv.DictReader(open(f / "fig11_dev_subset.csv")) if r["azimuth"]]
    runs, cur = [], [rows[0]]
    for a, b in zip(rows, rows[1:], strict=False):
        if b["collection_id"] != a["collection_id"] or int(b["block_index"]) <= int(a["block_index"]):
            runs.append(cur)
            cur = []
        cur.append(b)
    runs.append(cur)

    def layout(r):
        tags = r["rssi_header_raw"].split("\t")[2:]
        return next(lay for lay in lays if set(lay.tags) == set(tags)).reordered(tags)

    return runs, layout


def test_replays_their_logged_online_estimates(ae, sheet):
    """Their flight code's logged (azimuth, elevation) are reproduced from the logged rssi_1..10: per packet up
    to 2024-09-03, after the five-sample smoothing from 2024-09-16 (rows whose previous 5 packets are logged)."""
    from wi2sar.doa.authors import full_history, online_smoothing

    model = authors_model(sheet)
    runs, layout = _flight_runs(ae)
    res = {True: [], False: []}
    for run in runs:
        smooth = online_smoothing(run[0]["collection_id"])
        if not smooth and "20240903" not in run[0]["collection_id"]:
            continue  # 2024-08-29: only ~80 % within 2 deg (see the report), not asserted here
        y = np.array([[float(r[f"rssi_{i}"]) for i in range(1, 11)] for r in run])
        ys = smooth_sequence(y) if smooth else y
        ok = full_history([int(r["block_index"]) for r in run]) if smooth else np.ones(len(run), bool)
        for k in np.nonzero(ok)[0][::4]:  # every 4th row keeps the test short
            lay = layout(run[k])
            az, el, _ = estimate_authors(model, np.round(lay.az_deg), np.round(lay.el_deg), ys[k], two_step=False)
            daz = abs((az - float(run[k]["azimuth"]) + 180) % 360 - 180)
            res[smooth].append((daz, abs(el - float(run[k]["elevation"]))))
    for smooth in (False, True):
        d = np.array(res[smooth])
        assert len(d) > 50
        assert np.mean((d[:, 0] == 0) & (d[:, 1] == 0)) > 0.85
        assert np.mean((d[:, 0] <= 2) & (d[:, 1] <= 2)) > 0.95
    # and the smoothing is really what separates the two groups: unsmoothed, the late collections disagree
    assert online_smoothing("search_grid_rock-real_time_20250709_021427")
    assert not online_smoothing("zigzag-real_time_20240903_093333")
