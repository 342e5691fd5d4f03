"""Lens-spec loader: every shipped lens loads; bad input is refused with one line naming the key."""

import math
from pathlib import Path

import pytest

from wi2sar.errors import UserError
from wi2sar.spec import load_lens

LENSES = sorted((Path(__file__).resolve().parents[1] / "lenses").glob("*.toml"))
BASE = LENSES[0].read_text() if LENSES else ""


def test_every_shipped_lens_loads():
    assert len(LENSES) >= 3
    for path in LENSES:
        spec = load_lens(path)
        assert spec.radius_m > 0 and spec.freq_hz > 1e9 and 1 <= spec.profile.floor <= 2
        assert spec.layout_path() is not None and spec.layout_path().is_file()
        assert len(spec.hash()) == 16
    paper = load_lens(LENSES[[p.stem for p in LENSES].index("wifi-5g-15cm")])
    assert (paper.freq_hz, paper.radius_m, paper.profile.floor) == (5.745e9, 0.075, 1.25)
    assert (paper.fabrication.cell_m, paper.fabrication.skin_m) == (0.010, 0.0005)
    assert math.isclose(paper.diameter_wavelengths, 2.874, abs_tol=1e-3)


def _write(tmp_path, text):
    path = tmp_path / "lens.toml"
    path.write_text(text)
    (tmp_path / "layouts").mkdir(exist_ok=True)
    layout = LENSES[0].parent / "layouts" / "paper-2024.json"
    (tmp_path / "layouts" / "paper-2024.json").write_text(layout.read_text())
    return path


@pytest.mark.parametrize("old,new,key", [
    ("floor = 1.25", "floor = 1.25\nfloro = 1.0", "floro"),                   # unknown key
    ("radius_m = 0.150", "radius_m = -0.15", "radius_m"),                      # negative radius
    ("floor = 1.25", "floor = 2.5", "floor"),                                  # floor > 2
    ("floor = 1.25", "floor = nan", "floor"),                                  # NaN
    ("freq_hz = 2.437e9", "freq_hz = inf", "freq_hz"),
    ("exponent = 1.0", 'exponent = "one"', "exponent"),
    ("mixing_rule = \"hs-upper\"", 'mixing_rule = "maxwell"', "mixing_rule"),
    ("[mount]", "[mounting]", "mounting"),                                     # unknown table
])
def test_bad_specs_are_refused_with_one_line_naming_the_key(tmp_path, old, new, key):
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(UserError) as exc:
        load_lens(path)
    msg = str(exc.value)
    assert "\n" not in msg and key in msg and str(path) in msg and "expected" in msg


def test_cli_refuses_bad_spec_without_traceback(tmp_path):
    import subprocess
    import sys

    path = _write(tmp_path, BASE.replace("radius_m = 0.150", "radius_m = -0.15"))
    r = subprocess.run([sys.executable, "-m", "wi2sar", "lens", "pattern", str(path), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().count("\n") == 0 and "radius_m" in r.stderr and "Traceback" not in r.stderr
