"""Scenario loading, validation messages and the CLI > env > TOML > defaults precedence."""
import pytest

from bench.errors import BenchError
from bench.loop import scenario as sc


def test_builtin_scenarios_load():
    names = sorted(p.stem for p in sc.SCENARIO_DIR.glob("*.toml"))
    assert "default" in names
    for name in names:
        cfg = sc.resolve(sc.SCENARIO_DIR / f"{name}.toml", environ={})
        assert set(sc.SCHEMA) <= set(cfg)


def test_default_is_the_paper_650_km_configuration():
    cfg = sc.resolve(None, environ={})
    # Paper Secs. II, IV, V: 650 km, 65 deg, F10.7 = 150, 50 nT TAMs, V~ threshold 0.1.
    assert cfg["orbit"]["altitude_km"] == 650.0 and cfg["orbit"]["inclination_deg"] == 65.0
    assert cfg["environment"]["f107"] == 150.0 and cfg["sensors"]["tam_noise_nt"] == 50.0
    assert cfg["control"]["v_tilde_threshold"] == 0.1
    assert cfg["system"]["configuration"] == "optimized" and cfg["system"]["strands"] == 2


def test_range_error_names_file_line_and_range(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("# comment\n[orbit]\naltitude_km = 650\n\n[environment]\nf107 = -5\n")
    with pytest.raises(BenchError) as e:
        sc.load_file(p)
    assert str(e.value) == f"{p} line 6: environment.f107 must be in 60..300 (got -5)"


def test_unknown_key_suggests(tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text("[environment]\nf10_7 = 150\n")
    with pytest.raises(BenchError, match=r"line 2: unknown key environment.f10_7; did you mean 'f107'"):
        sc.load_file(p)
    p.write_text("[enviroment]\nf107 = 150\n")
    with pytest.raises(BenchError, match=r"line 1: unknown table \[enviroment\]; did you mean \[environment\]"):
        sc.load_file(p)


def test_type_choice_and_syntax_errors(tmp_path):
    p = tmp_path / "t.toml"
    for body, msg in [
        ('[control]\nmode = "agressive"\n', "control.mode must be one of"),
        ('[run]\nspeed = "fast"\n', "--speed must be"),
        ('[sensors]\nseed = 1.5\n', "sensors.seed must be an integer"),
        ('[switch]\ndefault_closed = 1\n', "switch.default_closed must be true or false"),
        ('[orbit]\nepoch = "yesterday"\n', "orbit.epoch must be ISO 8601"),
        ('[orbit\n', "not valid TOML"),
    ]:
        p.write_text(body)
        with pytest.raises(BenchError, match=msg):
            sc.load_file(p)
    with pytest.raises(BenchError, match="not found .*built-in scenarios: .*default"):
        sc.load_file(tmp_path / "missing.toml")


def test_precedence_cli_over_env_over_file_over_default(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[run]\nspeed = 5\nduration_s = 100\n[control]\nmode = "active"\n')
    cfg = sc.resolve(p, environ={})
    assert cfg["run"]["speed"] == "5" and cfg["_meta"]["sources"]["run.speed"] == "scenario"
    assert cfg["sensors"]["seed"] == 1 and cfg["_meta"]["sources"]["sensors.seed"] == "default"
    cfg = sc.resolve(p, environ={"EDT_SPEED": "lockstep", "EDT_DURATION_S": "50"})
    assert cfg["run"]["speed"] == "lockstep" and cfg["run"]["duration_s"] == 50.0
    assert cfg["_meta"]["sources"]["run.duration_s"] == "env"
    cfg = sc.resolve(p, cli={"run.speed": "20", "run.duration_s": None},
                     environ={"EDT_SPEED": "lockstep", "EDT_DURATION_S": "50"})
    assert cfg["run"]["speed"] == "20" and cfg["_meta"]["sources"]["run.speed"] == "cli"
    assert cfg["run"]["duration_s"] == 50.0  # None = flag not given
    assert cfg["control"]["mode"] == "active"
    with pytest.raises(BenchError, match="environment EDT_DURATION_S"):
        sc.resolve(p, environ={"EDT_DURATION_S": "soon"})


def test_resolved_round_trip(tmp_path):
    cfg = sc.resolve(sc.SCENARIO_DIR / "watchdog.toml", environ={})
    sc.dump_json(cfg, tmp_path / "config.json")
    back = sc.load_resolved(tmp_path / "config.json")
    assert back == cfg


def test_cross_checks(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("[run]\nduration_s = 100\n[faults]\ntam_stuck = 150\n")
    with pytest.raises(BenchError, match=r"line 4: faults.tam_stuck starts at 150 s, at or after "
                       r"the end of the run \(run.duration_s = 100 s\)"):
        sc.resolve(p, environ={})
