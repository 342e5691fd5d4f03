"""Real-flight replay on the shared subset: yardsticks, world conversion, acceptance, the CLI."""

import csv
import json

import numpy as np
import pytest

from wi2sar.cli.main import main
from wi2sar.doa import metrics
from wi2sar.doa.flightlog import read_flightlog
from wi2sar.doa.replay import replay, split_collections, truth_ne

SUBSET = "data/fig11_direction_finding/fig11_dev_subset.csv"
ONLINE = {"median_pr": 0.944, "median_error_deg": 19.3, "p80_error_deg": 39.7, "ambiguous_fraction": 0.040}
AUTHORS_PER_PACKET_NOTES = {"median_pr": 0.927, "p80_error_deg": 70.0, "ambiguous_fraction": 0.106}


@pytest.fixture(scope="module")
def log(ae):
    return read_flightlog(ae / SUBSET)


def test_online_estimate_yardsticks(log):
    ev = log.evaluated()
    s = metrics.summary(log.log_score[ev])
    assert s["rows"] == 1627
    for k, v in ONLINE.items():
        assert s[k] == pytest.approx(v, abs=0.0006 if k != "median_error_deg" and k != "p80_error_deg" else 0.06)
    # the logs' own conversion (yaw only) reproduces their score column
    b, e = metrics.world_from_body_yaw(log.log_az_deg, log.log_el_deg, log.euler_deg[:, 2])
    np.testing.assert_allclose(metrics.pr(b, e, log.truth_az_deg, log.truth_el_deg)[ev], log.log_score[ev],
                               atol=1e-9)
    # the full attitude moves the answers by a few degrees (roll/pitch), and quaternion == Euler
    bq, eq = metrics.world_from_body(log.log_az_deg, log.log_el_deg, quat=log.quat)
    be, ee = metrics.world_from_body(log.log_az_deg, log.log_el_deg, euler_deg=log.euler_deg)
    ok = ev & np.isfinite(log.log_az_deg)
    d_qe = metrics.error_deg(metrics.pr(bq, eq, be, ee)[ok])
    d_qy = metrics.error_deg(metrics.pr(bq, eq, b, e)[ok])
    assert np.percentile(d_qe, 99) < 0.1 and 0.5 < np.median(d_qy) < 10


def test_split_holds_out_whole_collections_with_both_layouts(log):
    f = split_collections(log)
    fold = np.array([f[c] for c in log.collection_id])
    for j in (0, 1):
        assert set(log.layout_id[fold == j]) == {0, 1}
        assert not set(log.collection_id[fold == j]) & set(log.collection_id[fold != j])


@pytest.fixture(scope="module")
def authors(log):
    """The authors' algorithm replayed per packet (authors-compatible mode, no smoothing), computed here."""
    return replay(log, "authors")


def _fold_summaries(log, pr, fold):
    ev = log.evaluated()
    return {"all": metrics.summary(pr[ev]), **{f"fold{j}": metrics.summary(pr[ev & (fold == j)]) for j in (0, 1)}}


def test_single_packet_beats_authors_per_packet(log, authors):
    res = replay(log, "single")
    ours, theirs = _fold_summaries(log, res.pr, res.fold), _fold_summaries(log, authors.pr, res.fold)
    assert metrics.beats(ours["all"], theirs["all"]), (ours, theirs)
    assert metrics.beats(ours["all"], AUTHORS_PER_PACKET_NOTES)
    assert ours["fold0"]["rows"] + ours["fold1"]["rows"] == log.evaluated().sum()


def test_fused_beats_the_online_estimate_overall_and_on_both_folds(log):
    res = replay(log, "fused")
    ours, online = _fold_summaries(log, res.pr, res.fold), _fold_summaries(log, log.log_score, res.fold)
    for split in ("all", "fold0", "fold1"):
        assert metrics.beats(ours[split], online[split]), (split, ours, online)
    assert online["all"]["median_pr"] == pytest.approx(ONLINE["median_pr"], abs=6e-4)


def test_fused_positions_match_the_gps_truth(log):
    """The fused ground positions: the truth (from the logs' phone GPS) is where the posterior says, to tens of
    metres at first and a few metres once a target has been heard for a while."""
    res = replay(log, "fused")
    err = np.linalg.norm(res.located_ne - truth_ne(log), axis=1)
    ev = log.evaluated() & np.isfinite(err)
    assert np.median(err[ev]) < 15.0
    keys = {}
    rank = np.array([keys.setdefault((c, m), [0]).__setitem__(0, keys[(c, m)][0] + 1) or keys[(c, m)][0]
                     for c, m in zip(log.collection_id, log.mac, strict=True)])
    late = ev & (rank > 50)
    assert late.sum() > 300 and np.median(err[late]) < 8.0
    assert np.all(np.isfinite(res.radius90_m[ev])) and np.all(res.radius90_m[ev] > 0)


def test_cli_json_and_per_row_csv(ae, tmp_path, capsys):
    flight = ae / "data/fig12_trajectory/fig12b_large_area_search.csv"
    out = tmp_path / "rows.csv"
    rc = main(["replay", str(flight), "--mode", "fused", "--noise", "default", "--out", str(out),
               "--report", str(tmp_path / "rep"), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["template"].endswith("wifi-5g-15cm-measured.npz") and "located_error_m" in d
    for k in ("rows", "median_pr", "median_error_deg", "p80_error_deg", "ambiguous_fraction", "baseline_median_pr",
              "baseline_median_error_deg", "baseline_p80_error_deg", "baseline_ambiguous_fraction"):
        assert k in d
    assert d["rows"] == 336 and d["layout_rows"] == {"paper-2024": 336}
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(flight, newline="") as fh:
        src = list(csv.DictReader(fh))
    assert [r["block_index"] for r in rows] == [r["block_index"] for r in src]  # input order
    pr = np.array([float(r["pr"]) for r in rows])
    assert np.median(pr) == pytest.approx(d["median_pr"], abs=1e-3)
    for r in rows[:20]:
        assert 0 <= float(r["world_az_deg"]) < 360 and -15 < float(r["world_el_deg"]) <= 90
    assert (tmp_path / "rep" / "pr_cdf.png").stat().st_size > 10_000


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["replay", str(bad), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing column" in err[0]


def test_single_mode_takes_its_beam_from_the_template_given(ae, tmp_path, capsys):
    """--template applies to single mode: the model template gives other answers than the measured one, and the
    JSON names the template used."""
    from wi2sar import resources

    flight = ae / "data/fig12_trajectory/fig12c_full_wi2sar_trial.csv"
    outs = {}
    for name in ("measured", "model"):
        tpl = resources.template_path(f"wifi-5g-15cm-{name}")
        rows = tmp_path / f"{name}.csv"
        assert main(["replay", str(flight), "--mode", "single", "--noise", "default", "--template", str(tpl),
                     "--out", str(rows), "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["template"] == str(tpl) and d["mode"] == "single"
        with open(rows, newline="") as fh:
            outs[name] = np.array([float(r["world_az_deg"] or "nan") for r in csv.DictReader(fh)])
    moved = np.abs((outs["measured"] - outs["model"] + 180) % 360 - 180)
    assert np.nanmedian(moved) > 0.5  # another beam, other directions


def test_one_flight_replays_as_the_contract_writes_it(ae, tmp_path, capsys):
    """`wi2sar replay FLIGHT.csv --mode single --out rows.csv --json` with no --noise: a single flight has no two
    halves to cross-validate on, so the shipped noise fit is used and named; asking for cv there is one line."""
    flight = ae / "data/fig12_trajectory/fig12c_full_wi2sar_trial.csv"
    assert main(["replay", str(flight), "--mode", "single", "--out", str(tmp_path / "rows.csv"), "--json"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert d["noise"] == "default" and d["rows"] == 1112 and "--noise default" in cap.err
    assert (tmp_path / "rows.csv").stat().st_size > 0
    assert main(["replay", str(flight), "--mode", "single", "--noise", "cv", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "cross-validated noise needs at least two collections" in err[-1]
