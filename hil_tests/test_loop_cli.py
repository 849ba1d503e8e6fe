"""edt-bench run / plant: --help teaches, bad input gives an actionable error (exit 2)."""
import pytest

from bench.commands import plant as plant_cmd
from bench.commands import run as run_cmd
from bench.cli import run_standalone as main


@pytest.mark.parametrize("mod,name", [(run_cmd, "edt-bench run"), (plant_cmd, "edt-bench plant")])
def test_help_teaches(mod, name, capsys):
    with pytest.raises(SystemExit) as e:
        main(mod, name, ["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for needle in ("--speed", "lockstep", "--duration", "--rerun", "examples:", "-i", "-c"):
        assert needle in out, needle


@pytest.mark.parametrize("argv,msg", [
    (["--speed", "fast"], "--speed must be 'lockstep' or a positive factor"),
    (["--speed", "-2"], "--speed must be"),
    (["--scenario", "no_such_scenario"], "scenario file no_such_scenario not found"),
    (["--duration", "0"], "run.duration_s must be in 1..1e+08 (got 0)"),
    (["--mavlink", "14550"], "--mavlink '14550': expected off or ADDR:PORT"),
    (["--mavlink-key", "/no/such/mav.key"], "--mavlink-key: key file /no/such/mav.key"),
])
def test_bad_input_is_an_error_a_person_can_act_on(argv, msg, capsys, tmp_path):
    rc = main(run_cmd, "edt-bench run", [*argv, "--out", str(tmp_path / "r"), "--rerun", "off"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and msg in err, err
    assert "Traceback" not in err


def test_bad_scenario_line_reported(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[run]\nduration_s = 60\n[control]\nmode = \"aggressive\"\n")
    rc = main(run_cmd, "edt-bench run", ["--scenario", str(p), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and f"{p} line 4: control.mode must be one of" in err, err


def test_bad_rerun_mode(capsys, tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[environment]\nionosphere = "constant"\n[run]\nduration_s = 5\n')
    rc = main(run_cmd, "edt-bench run", ["--scenario", str(p), "--rerun", "tv", "--out",
                                         str(tmp_path / "r"), "-i", "virtual", "-c", "x"])
    err = capsys.readouterr().err
    assert rc == 2 and "--rerun must be spawn, serve[:ADDR], save[:FILE.rrd] or off" in err, err


def test_exit_code_of_a_summary():
    """The documented exit codes (docs/operator.md) from a summary, shared by run and demo."""
    from bench.commands.run import exit_code
    done = {"completed": True, "ok": False}
    assert exit_code({"interrupted": True, "ok": True}) == 130
    assert exit_code({"completed": True, "ok": True}) == 0
    assert exit_code({"completed": False, "ok": False}) == 1
    assert exit_code({**done, "faults": [{"passed": False}]}) == 4
    assert exit_code({**done, "not_recorded": ["truth.npz"]}) == 4
    assert exit_code({**done, "faults": [{"passed": True}]}) == 3
