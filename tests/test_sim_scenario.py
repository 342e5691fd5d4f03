"""Scenario files: the shipped paper scenarios load; bad input is one UserError naming the key."""

import tomllib

import pytest

from wi2sar.errors import UserError
from wi2sar.sim.scenario import load_scenario, parse_scenario


@pytest.mark.parametrize("name,n_victims,width", [("paper-large-area", 5, 400.0), ("paper-forest-trial", 1, 200.0)])
def test_shipped_scenarios_load(root, name, n_victims, width):
    sc = load_scenario(root / "design" / "scenarios" / f"{name}.toml")
    assert len(sc.victims) == n_victims
    assert sc.area.width_m == sc.area.height_m == width
    assert sc.drone.speed_ms == 2.0
    assert sc.resolve(sc.drone.layout).is_file()
    (net,) = {n.passphrase for n in sc.networks}  # no passphrase in the file: one stand-in, 8-63 chars
    assert 8 <= len(net) <= 63 and net not in (root / "design" / "scenarios" / f"{name}.toml").read_text()
    assert net not in str(sc.redacted())  # passphrases are redacted from reports


def test_stand_in_passphrase_is_fixed_by_the_names_and_a_given_one_wins(root):
    d = _base(root)
    a, b = parse_scenario(d, "s.toml"), parse_scenario(_base(root), "t.toml")
    assert a.networks[0].passphrase == b.networks[0].passphrase  # reproducible: the same handshakes every run
    d["network"][0]["ssid"] = "OtherNet"
    assert parse_scenario(d, "s.toml").networks[0].passphrase != a.networks[0].passphrase
    d["network"][0]["passphrase"] = "given-by-the-family"
    assert parse_scenario(d, "s.toml").networks[0].passphrase == "given-by-the-family"


def _base(root):
    return tomllib.loads((root / "design" / "scenarios" / "paper-forest-trial.toml").read_text())


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["drone"].update(speed_ms="fast"), "[drone] speed_ms"),
    (lambda d: d["drone"].update(wings=2), "unknown key 'wings'"),
    (lambda d: d["victim"][0].update(power_mode="sleepy"), "power_mode"),
    (lambda d: d["victim"][0].update(network="nope"), "network"),
    (lambda d: d["victim"][0].update(east_m=5000.0), "inside the area"),
    (lambda d: d["network"][0].update(passphrase="short"), "passphrase"),
    (lambda d: d.update(weather={}), "unknown table [weather]"),
    (lambda d: d["search"].update(stop_elevation_deg=95.0), "stop_elevation_deg"),
])
def test_bad_fields_name_the_key(root, mutate, needle):
    d = _base(root)
    mutate(d)
    with pytest.raises(UserError) as e:
        parse_scenario(d, "s.toml")
    assert needle in str(e.value) and str(e.value).startswith("s.toml")
    assert "\n" not in str(e.value)


def test_bystander_cannot_share_a_known_ssid(root):
    d = _base(root)
    d["bystander"] = [{"name": "b", "ssid": d["network"][0]["ssid"]}]
    with pytest.raises(UserError, match="bystander"):
        parse_scenario(d, "s.toml")


def test_missing_file_is_user_error(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_scenario(tmp_path / "none.toml")
