"""Monte Carlo summary statistics, the NLoS constant of the loop, and (slow) channel fidelity on real flights."""

import pytest

from wi2sar.sim.montecarlo import summarize


def _run(seed, proven, located=None, err=None, lat=None):
    return {"seed": seed, "sim_seconds": 100.0, "speedup": 50.0, "located": int(located is not None), "victims": 1,
            "false_targets": 0, "targets": [{"id": "v", "victim": True, "proven": proven is not None,
                                             "proven_s": proven, "located_s": located, "error_m": err,
                                             "discovery_latency_s": lat}]}


def test_summary_counts_and_percentiles():
    runs = [_run(0, 10.0, 50.0, 2.0, 5.0), _run(1, 30.0, 90.0, 6.0, 15.0), _run(2, None)]
    s = summarize(runs)
    assert s["runs"] == 3 and s["victims"] == 3
    assert s["discovery_rate"] == pytest.approx(2 / 3, abs=1e-4)
    assert s["runs_all_discovered"] == 2 and s["runs_all_located"] == 2
    assert s["time_to_first_contact_s"]["median"] == 20.0 and s["time_to_first_contact_s"]["n"] == 2
    assert s["error_m"]["p90"] == pytest.approx(5.6)
    assert s["discovery_latency_s"]["mean"] == 10.0


def test_loop_nlos_excess_is_the_fit(ae):
    from wi2sar.mission.loop import NLOS_EXCESS_DB
    from wi2sar.sim.channel_fit import fit_air, fit_ground

    folder = ae / "data" / "fig10_ll_effectiveness"
    a = fit_air(folder, fit_ground(folder).lens_gain_db, 5.0)
    assert NLOS_EXCESS_DB == pytest.approx(a.nlos_excess_db, abs=0.05)


@pytest.mark.slow
def test_simulated_flights_match_the_real_estimator_pr(ae, root):
    """Fidelity: the artifact flights re-flown in the simulator give the real median PR within 0.02."""
    import json
    import subprocess
    import sys

    from wi2sar.sim.fidelity import simulated_pr
    from wi2sar.template.format import load_template

    flight = ae / "data" / "fig11_direction_finding" / "fig11_dev_subset.csv"
    tpl_path = root / "templates" / "wifi-5g-15cm-measured.npz"
    if not tpl_path.is_file():
        pytest.skip("measured template not built in this checkout")
    real = json.loads(subprocess.run([sys.executable, "-m", "wi2sar", "replay", str(flight), "--mode", "correlation",
                                      "--template", str(tpl_path), "--json"], capture_output=True, text=True,
                                     check=True).stdout)
    sim = simulated_pr(flight, load_template(tpl_path), seed=0)
    assert abs(sim["median_pr"] - real["median_pr"]) <= 0.02
