"""Survey planner: the area is covered (no point farther than S/2 from a leg), exports round-trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wi2sar.cli.main import main
from wi2sar.flight import coverage, detection
from wi2sar.flight.exports import read_plan, read_polygon
from wi2sar.flight.planner import survey_plan


@pytest.mark.parametrize("sweep", [None, 0.0, 37.0])
def test_rectangle_is_covered(sweep):
    area = np.array([[-150, -200], [-150, 200], [150, 200], [150, -200]], float)
    cov = coverage.lawnmower(area, 60.0, sweep)
    assert cov.spacing_m <= 60.0
    assert coverage.max_gap_m(area, cov.legs_ne_m) <= 30.0 + 1e-6


def test_nonconvex_polygon_is_covered_and_gap_detects_a_missing_leg():
    L = np.array([[0, 0], [0, 300], [100, 300], [100, 100], [250, 100], [250, 0]], float)  # an L, slanted sweep
    cov = coverage.lawnmower(L, 45.0, 20.0)
    assert coverage.max_gap_m(L, cov.legs_ne_m) <= 22.5 + 1e-6
    assert coverage.max_gap_m(L, np.delete(cov.legs_ne_m, 2, axis=0)) > 22.5  # the check can fail


def test_detection_probability_closed_form():
    # r = 40 m, v = 2 m/s: on the leg the dwell is 40 s; an idle phone (36 s) minus 1 s connect -> 1
    p = detection.pass_detection_probability(50.0, 30.0, 60.0, 2.0, 36.0)
    assert p["horizontal_range_m"] == pytest.approx(40.0)
    d = np.linspace(0, 30, 401)
    expect = np.minimum(1, (2 * np.sqrt(40 ** 2 - d ** 2) / 2.0 - 1.0) / 36.0)
    assert p["mean"] == pytest.approx(float(np.mean(expect)), rel=1e-9)
    assert p["worst"] == pytest.approx(float(expect[-1]))
    faster = detection.pass_detection_probability(50.0, 30.0, 60.0, 6.0, 36.0)["mean"]
    assert faster < p["mean"]
    v = detection.max_speed_ms(50.0, 30.0, 60.0, 36.0, 0.8)
    assert detection.pass_detection_probability(50.0, 30.0, 60.0, v, 36.0)["mean"] == pytest.approx(0.8, abs=1e-3)


def test_cli_plan_survey_json_and_files(tmp_path, capsys):
    out = [tmp_path / "s.plan", tmp_path / "s.geojson", tmp_path / "s.kml", tmp_path / "s.png"]
    rc = main(["plan", "survey", "--center", "47.3977,8.5456", "--width-m", "400", "--height-m", "300",
               "--spacing-m", "80", "--alt-m", "30", "--speed-ms", "2", "--json",
               *sum([["--out", str(p)] for p in out], [])])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["legs"] == 4 and res["spacing_m"] == pytest.approx(75.0)
    assert res["length_m"] == pytest.approx(4 * 400 + 3 * 75, rel=1e-3)
    assert res["duration_s"] > res["length_m"] / 2.0
    assert 0 < res["detection_probability_per_pass"]["idle"]["mean"] <= 1
    items = read_plan(out[0])
    assert items[0].lat_deg == 47.3977 and items[1].command == 22 and items[-1].command == 20
    wps = [it for it in items if it.command == 16][1:]
    assert len(wps) == 8 and all(it.alt_m == 30.0 for it in wps)
    assert out[3].read_bytes()[:4] == b"\x89PNG"
    poly_g, poly_k = read_polygon(out[1]), read_polygon(out[2])
    assert len(poly_g) == 4 and np.allclose(poly_g, poly_k, atol=1e-7)
    # replanning from the exported polygon gives the same coverage
    again = survey_plan(47.3977, 8.5456, polygon_lonlat=poly_g, spacing_m=80.0, alt_m=30.0, speed_ms=2.0)
    assert len(again.legs_ne_m) == 4 and coverage.max_gap_m(again.area_ne_m, again.legs_ne_m) <= 40.0


def test_polygon_plan_covers_area_by_sampling(tmp_path):
    gj = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[
        [8.5440, 47.3970], [8.5480, 47.3968], [8.5490, 47.3990], [8.5460, 47.4000], [8.5445, 47.3990],
        [8.5440, 47.3970]]]}}
    f = tmp_path / "area.geojson"
    f.write_text(json.dumps(gj))
    plan = survey_plan(47.3980, 8.5460, polygon_lonlat=read_polygon(f), spacing_m=50.0, alt_m=25.0, speed_ms=3.0)
    assert coverage.max_gap_m(plan.area_ne_m, plan.legs_ne_m) <= 25.0 + 1e-6
    assert math.isclose(plan.waypoints_lla[0, 2], 25.0)


@pytest.mark.parametrize("argv,needle", [
    (["--center", "91,8", "--width-m", "10", "--height-m", "10", "--spacing-m", "5"], "--center"),
    (["--center", "47,8", "--width-m", "10", "--spacing-m", "5"], "--width-m"),
    (["--center", "47,8", "--width-m", "10", "--height-m", "10", "--spacing-m", "-5"], "--spacing-m"),
    (["--center", "47,8", "--width-m", "10", "--height-m", "10", "--spacing-m", "5", "--out", "x.txt"], "--out"),
])
def test_cli_plan_user_errors(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["plan", "survey", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


@settings(max_examples=12, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-300, 300), st.floats(-300, 300)), min_size=3, max_size=9),
       spacing=st.floats(15.0, 120.0), sweep=st.one_of(st.none(), st.floats(0.0, 180.0)))
def test_any_convex_area_is_covered(pts, spacing, sweep):
    from shapely.geometry import MultiPoint

    hull = MultiPoint(pts).convex_hull
    assume(hull.geom_type == "Polygon" and hull.area > 100.0)
    area = np.asarray(hull.exterior.coords)[:-1]
    cov = coverage.lawnmower(area, spacing, sweep)
    assert coverage.max_gap_m(area, cov.legs_ne_m, n_samples=600) <= spacing / 2 + 1e-6


def test_cli_plan_with_kml_polygon(tmp_path, capsys):
    kml = tmp_path / "area.kml"
    kml.write_text('<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><Polygon>'
                   "<outerBoundaryIs><LinearRing><coordinates>8.5440,47.3970,0 8.5480,47.3968,0 8.5490,47.3990,0 "
                   "8.5445,47.3990,0 8.5440,47.3970,0</coordinates></LinearRing></outerBoundaryIs></Polygon>"
                   "</Placemark></kml>")
    out = tmp_path / "p.geojson"
    assert main(["plan", "survey", "--center", "47.398,8.546", "--polygon", str(kml), "--spacing-m", "40",
                 "--alt-m", "25", "--speed-ms", "4", "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    g = json.loads(out.read_text())
    track = g["features"][1]["geometry"]["coordinates"]
    assert res["waypoints"] == len(track) == 2 * res["legs"] and res["area_m2"] > 50_000
