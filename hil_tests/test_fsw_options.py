"""The flight software's options, declared once (firmware_sim/options.py) for edt-fsw and
every command that builds a flight software."""
import argparse
import dataclasses
import re
from pathlib import Path

import pytest

from firmware_sim.config import FSWConfig
from firmware_sim.options import OPTIONS, add_fsw_arguments, fsw_overrides

ROOT = Path(__file__).resolve().parents[1]


def _parser(**kw):
    ap = argparse.ArgumentParser()
    add_fsw_arguments(ap, **kw)
    return ap


def test_every_option_sets_a_field_of_the_configuration():
    names = {f.name for f in dataclasses.fields(FSWConfig)}
    assert {o.field for o in OPTIONS} <= names
    assert len({o.flag for o in OPTIONS}) == len(OPTIONS)


def test_not_given_is_absent_and_given_values_become_fields():
    assert fsw_overrides(_parser().parse_args([])) == {}
    got = fsw_overrides(_parser().parse_args(["--safe-state", "open", "--q", "1e-11",
                                              "--mode", "passive", "--nvm", "x.bin"]))
    assert got == {"safe_closed": False, "q": 1e-11, "mode": "passive", "nvm_file": "x.bin"}
    cfg = FSWConfig(**got)
    assert cfg.safe_closed is False and cfg.q == 1e-11


def test_help_shows_the_flight_softwares_own_defaults():
    text = " ".join(_parser().format_help().split())
    d = FSWConfig()
    for value in (d.v_tilde_threshold, d.step_s, d.mode, d.estimator, d.phi):
        assert f"(default {value}" in text or f"default {value})" in text, value
    assert "default closed" in text          # safe_closed=True shown as the flag's word


def test_a_command_default_flag_and_prefix():
    ap = _parser(fields=["step_s", "estimator"], defaults={"step_s": 0.1},
                 flags={"step_s": "--fsw-step-s"}, help_prefix="with X: ")
    assert ap.parse_args([]).step_s == 0.1
    assert fsw_overrides(ap.parse_args(["--fsw-step-s", "0.2"])) == {"step_s": 0.2}
    text = " ".join(ap.format_help().split())
    assert "--fsw-step-s" in text and "with X: the EKF's RK4" in text and "default 0.1" in text
    with pytest.raises(SystemExit):
        ap.parse_args(["--mode", "active"])   # not declared by this command


def test_unknown_fields_are_refused():
    with pytest.raises(ValueError, match="no flight-software option"):
        _parser(fields=["no_such_field"])
    with pytest.raises(ValueError, match="no flight-software option"):
        _parser(fields=["q"], defaults={"step_s": 0.1})


def test_no_command_declares_a_flight_software_option_again():
    """edt-fsw and the bench's commands use add_fsw_arguments, never their own copy."""
    flags = {o.flag for o in OPTIONS}
    sources = [ROOT / "firmware_sim" / "process.py", *sorted((ROOT / "bench").rglob("*.py"))]
    found = []
    for path in sources:
        for m in re.finditer(r"add_argument\(\s*\"(--[a-z0-9-]+)\"", path.read_text()):
            if m.group(1) in flags and path.name != "options.py":
                found.append(f"{path.relative_to(ROOT)}: {m.group(1)}")
    # the switch mode of a closed-loop run is the scenario's [control] (edt-bench run --control)
    assert found == [], found


def test_deorbit_and_montecarlo_use_the_same_options():
    from bench.commands import deorbit, montecarlo
    from bench.studies.active_deorbit import OFFLINE_STEP_S

    assert deorbit.ACTIVE_FSW_STEP_S == OFFLINE_STEP_S
    ap = argparse.ArgumentParser()
    deorbit.add_arguments(ap)
    args = ap.parse_args(["--control", "active", "--estimator", "paper"])
    assert args.step_s == OFFLINE_STEP_S and args.estimator == "paper"
    ap = argparse.ArgumentParser()
    montecarlo.add_arguments(ap)
    cfg = montecarlo._config(ap.parse_args(["--q", "2e-12", "--runs", "3"]))
    d = FSWConfig()
    assert cfg.fsw.q == 2e-12 and cfg.fsw.step_s == d.step_s and cfg.fsw.phi == d.phi
