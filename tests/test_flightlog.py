"""Flight-log reader on the real artifact logs: layouts per row, floors, attitude conventions, bad input."""

import csv

import numpy as np
import pytest

from wi2sar.doa.flightlog import read_flightlog, segments
from wi2sar.errors import UserError
from wi2sar.frames import rotation_from_euler, rotation_from_quaternion

SUBSET = "data/fig11_direction_finding/fig11_dev_subset.csv"


@pytest.fixture(scope="module")
def log(ae):
    return read_flightlog(ae / SUBSET)


def test_rows_layouts_and_reordering(log, ae):
    assert log.rows == 1702
    assert log.layout_rows() == {"paper-2024": 765, "paper-2025-07-09": 937}
    assert all(c.split("_")[-2].startswith("2025") == (k == 1)
               for c, k in zip(log.collection_id, log.layout_id, strict=True))
    # rssi_j is the reading of the j-th tag of rssi_header_raw: check it landed at that tag's layout position
    with open(ae / SUBSET, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in (0, 800, 1701):
        tags = [t for t in rows[r]["rssi_header_raw"].split("\t") if t not in ("A", "E")]
        lay = log.layouts[log.layout_id[r]]
        for j, t in enumerate(tags):
            v = float(rows[r][f"rssi_{j + 1}"])
            got = log.rss_dbm[r, lay.tags.index(t)]
            assert (np.isnan(got) and v <= -127) or got == v


def test_floors_per_collection(log):
    for cid, floor in log.floors.items():
        assert floor == (-92.0 if "_20240829_" in cid else -127.0), cid
    m = np.array(["_20250709_" in c for c in log.collection_id])
    assert np.nanmin(log.rss_dbm[m]) < -95  # later collections hold real readings below -92 ...
    assert not log.censored[m].any()  # ... which are not censored
    m29 = np.array(["_20240829_" in c for c in log.collection_id])
    assert log.censored[m29].sum() > 500 and np.all(log.rss_dbm[log.censored] <= -92)
    # -127 is "not captured": both chains of a NIC vanish together while others read strong values
    miss = np.isnan(log.rss_dbm)
    assert miss.sum() > 1000 and not miss[m29].any()
    for k, lay in enumerate(log.layouts):
        rows = log.layout_id == k
        for i, nic in enumerate(lay.nics):
            partner = [j for j, n in enumerate(lay.nics) if n == nic and j != i][0]
            assert np.array_equal(miss[rows, i], miss[rows, partner])


def test_quaternion_and_euler_agree(log):
    e = np.radians(log.euler_deg)
    d = np.abs(rotation_from_quaternion(log.quat) - rotation_from_euler(e[:, 0], e[:, 1], e[:, 2])).max(axis=(1, 2))
    assert np.percentile(d, 99) < 1e-3  # the logs' quaternion is body->NED w,x,y,z, Euler ZYX, same attitude


def test_segments_are_per_target_and_causal(log):
    seg = segments(log, 60.0)
    for s in np.unique(seg)[:50]:
        m = seg == s
        assert len(set(log.collection_id[m])) == 1 and len(set(log.mac[m])) == 1
        assert np.all(np.diff(log.t_s[m]) <= 60.0)


def test_fig12_logs_without_collection_columns(ae):
    lg = read_flightlog(ae / "data/fig12_trajectory/fig12b_large_area_search.csv")
    assert lg.rows == 336 and set(lg.collection_id) == {"fig12b_large_area_search"}
    assert lg.evaluated().sum() == 336 and not lg.has_scene_column


def _copy(ae, tmp_path, edit):
    with open(ae / SUBSET, newline="") as fh:
        rows = list(csv.reader(fh))[:4]
    edit(rows)
    p = tmp_path / "bad.csv"
    with open(p, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return p


def test_bad_files_name_file_row_column(ae, tmp_path):
    def bad_number(rows):
        rows[2][rows[0].index("rssi_3")] = "abc"

    with pytest.raises(UserError, match=r"bad.csv: row 2: column rssi_3"):
        read_flightlog(_copy(ae, tmp_path, bad_number))

    def no_yaw(rows):
        j = rows[0].index("yaw")
        for r in rows:
            del r[j]

    with pytest.raises(UserError, match=r"missing column\(s\) yaw"):
        read_flightlog(_copy(ae, tmp_path, no_yaw))

    def bad_tags(rows):
        j = rows[0].index("rssi_header_raw")
        rows[3][j] = rows[3][j].replace("TR4c_1", "TRzz_1")

    with pytest.raises(UserError, match=r"row 3: column rssi_header_raw"):
        read_flightlog(_copy(ae, tmp_path, bad_tags))
    with pytest.raises(UserError, match="not found"):
        read_flightlog(tmp_path / "nope.csv")
