"""Real flights: the DirectionFinder (chamber template, default cone) on the shared flight subset."""

import csv

import numpy as np
import pytest

from wi2sar.array import load_layout
from wi2sar.doa import DirectionFinder
from wi2sar.frames import great_circle_rad, world_dir_from_bearing
from wi2sar.template.chamber import template_from_chamber


@pytest.fixture(scope="module")
def rows_2024(ae):
    f = ae / "data" / "fig11_direction_finding"
    layout = load_layout(f / "fig11_antenna_layout.csv")
    rows = [r for r in csv.DictReader(open(f / "fig11_dev_subset.csv")) if r["score"]]
    rows = [r for r in rows if set(r["rssi_header_raw"].split("\t")[2:]) == set(layout.tags)]
    order = rows[0]["rssi_header_raw"].split("\t")[2:]
    assert all(r["rssi_header_raw"].split("\t")[2:] == order for r in rows)
    return layout.reordered(order), rows


def _pr(rows, az, el):
    yaw = np.array([float(r["yaw"]) for r in rows])
    est = world_dir_from_bearing(np.radians(np.mod(yaw - az, 360)), np.radians(el))
    tru = world_dir_from_bearing(np.radians([float(r["phone_rel_azimuth"]) for r in rows]),
                                 np.radians([float(r["phone_rel_elevation"]) for r in rows]))
    return np.cos(great_circle_rad(est, tru))


def test_single_packet_on_real_2024_flights(ae, rows_2024):
    layout, rows = rows_2024
    y = np.array([[float(r[f"rssi_{i}"]) for i in range(1, 11)] for r in rows])
    coll = np.array([r["collection_id"] for r in rows])
    floor = np.where([("20240829" in c) and not np.any(y[coll == c] <= -127) for c in coll], -92.0, -127.0)
    df = DirectionFinder(template_from_chamber(ae / "algorithm/data/case5-3d/sheet.tsv"), layout)
    az = np.zeros(len(rows))
    el = np.zeros(len(rows))
    for f in np.unique(floor):
        s = floor == f
        az[s], el[s], _ = df.estimate(y[s], floor_dbm=float(f) if f > -127 else None)
    pr = _pr(rows, az, el)
    assert len(rows) > 500
    # the log's own online estimate (five-sample smoothing) on these rows is ~0.94 median PR, ~4 % ambiguous
    assert np.median(pr) > 0.9
    assert np.mean(pr <= 0) < 0.08
