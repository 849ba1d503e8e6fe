"""`edt-bench deorbit`: one JSON object on stdout, the --out products, actionable errors.

A reduced run (650 → 630 km, constant n_e 10x the paper's) keeps this to a few seconds; the
full 650 → 200 km runs are in bench/perf/deorbit_speed.py and docs/physics_dynamics.md.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main

REDUCED = ["deorbit", "--ionosphere", "constant", "--ne-scale", "10", "--alt-end-km", "630",
           "--no-progress"]


def test_json_is_one_object_with_the_required_keys(capsys, tmp_path):
    rc = main(REDUCED + ["--json", "--out", str(tmp_path / "run")])
    out, err = capsys.readouterr()
    assert rc == 0
    s = json.loads(out)                         # exactly one JSON document on stdout
    for k in ("deorbit_days", "max_abs_alpha_deg", "max_abs_beta_deg", "mean_current_ma",
              "wall_s", "sim_real_ratio", "harmonic_mean_current_ma",
              "eq12_days_with_harmonic_current", "inclination_drift_deg",
              "fraction_em_nonpositive", "config"):
        assert k in s, k
    assert s["reached"] and 0 < s["deorbit_days"] < 2
    assert s["config"]["ne_scale"] == 10 and s["config"]["alt_end_km"] == 630
    run = tmp_path / "run"
    for name in ("fig4_altitude.png", "fig5_libration.png", "series.npz", "series.csv",
                 "config.json", "summary.json"):
        assert (run / name).stat().st_size > 0, name
    z = np.load(run / "series.npz")
    assert z["alt_m"][0] == pytest.approx(650e3, abs=1.0)
    assert np.all(np.diff(z["t_s"]) == pytest.approx(60.0))
    assert json.loads((run / "config.json").read_text())["f107"] == 150


@pytest.mark.parametrize("argv, msg", [
    (["--f107", "20"], "--f107 must be in 50..350"),
    (["--dt-s", "600"], "--dt-s must be in"),
    (["--ne-scale", "-1"], "--ne-scale must be > 0"),
    (["--alt-end-km", "700"], "--alt-end-km"),
    (["--epoch", "yesterday"], "--epoch must be ISO 8601"),
])
def test_bad_input_is_an_actionable_error(capsys, argv, msg):
    rc = main(REDUCED + argv)
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.startswith("error: ") and msg in err


def test_help_teaches_units_defaults_and_an_example(capsys):
    with pytest.raises(SystemExit):
        main(["deorbit", "--help"])
    text = capsys.readouterr().out
    for needle in ("sfu", "default 150", "m^-3", "examples:", "edt-bench deorbit --json"):
        assert needle in text
