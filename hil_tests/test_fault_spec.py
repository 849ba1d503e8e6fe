"""Asking for faults: --fault NAME[@T_S][:DURATION_S], the scenario [faults] table, and the
input errors of issue 9 (a non-UTF-8 scenario, a speed that never advances): every bad input an
``error: ...`` naming the place, exit 2."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.errors import BenchError
from bench.faults.catalogue import CATALOGUE
from bench.faults.spec import make, parse_cli
from bench.loop import scenario as sc

ROOT = Path(__file__).resolve().parents[1]


def test_cli_spelling_and_defaults():
    inj = parse_cli("tam_stuck@120:30")
    assert (inj.name, inj.at_s, inj.duration_s, inj.params) == \
        ("tam_stuck", 120.0, 30.0, {"tam": "TAM_SC"})
    d = parse_cli("fsw_crash_restart")
    spec = CATALOGUE["fsw_crash_restart"]
    assert (d.at_s, d.duration_s) == (spec.at_s, spec.duration_s)
    assert parse_cli("tam_sc_silent:7").duration_s == 7.0     # default start, own duration
    assert parse_cli("bit_flip@200").params == {"frame": "TAM_SC", "count": 5, "seed": 3}


@pytest.mark.parametrize("text, msg", [
    ("tam_stuk@1", r"unknown fault; did you mean 'tam_stuck'\?"),
    ("tam_stuck@x", r"the start time must be a number of seconds \(got 'x'\)"),
    ("tam_stuck@-5", r"must be a finite number >= 0"),
    ("tam_stuck@5:0", r"the duration \(stuck for, s \(sim\)\) must be in 1\.\.3600 s"),
    ("bit_flip@5:3", r"takes no duration"),
    ("tam_stuck@@5", r"expected NAME\[@T_S\]\[:DURATION_S\]"),
    ("frame_delay@5:1", r"must be in 2\.\.60 s"),
])
def test_cli_errors(text, msg):
    with pytest.raises(BenchError, match=msg):
        parse_cli(text)


def test_scenario_table_forms_and_cli_faults_add_up(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text('[run]\nduration_s = 600\n[faults]\ntam_tether_silent = "100:30"\n'
                 'bit_flip = { at_s = 200, count = 2, frame = "TAM_TETHER" }\n'
                 'fsw_hang = [30, "@250:4"]\n')
    cfg = sc.resolve(p, environ={}, faults=["tam_stuck@400:20"])
    got = [(f["name"], f["at_s"], f["duration_s"]) for f in cfg["faults"]]
    assert got == [("tam_tether_silent", 100.0, 30.0), ("bit_flip", 200.0, 0.0),
                   ("fsw_hang", 30.0, 5.0), ("fsw_hang", 250.0, 4.0),
                   ("tam_stuck", 400.0, 20.0)]
    assert cfg["faults"][1]["params"] == {"frame": "TAM_TETHER", "count": 2, "seed": 3}
    assert cfg["faults"][0]["source"] == f"{p} line 4"
    assert cfg["_meta"]["sources"]["faults"] == "scenario+cli"
    # the resolved configuration (config.json) carries them and reads back the same
    sc.dump_json(cfg, tmp_path / "config.json")
    assert sc.load_resolved(tmp_path / "config.json")["faults"] == cfg["faults"]


@pytest.mark.parametrize("body, msg", [
    ('tam_stuk = 10\n', r"line 3: faults.tam_stuk: unknown fault; did you mean 'tam_stuck'"),
    ('bit_flip = { at_s = 5, cuont = 2 }\n', r"line 3: faults.bit_flip: unknown parameter "
                                              r"'cuont'; did you mean 'count'"),
    ('bit_flip = { frame = "FOO" }\n', r"line 3: faults.bit_flip.frame must be one of"),
    ('tam_bias_step = { bias_nt = "big" }\n', r"line 3: faults.tam_bias_step.bias_nt must be "
                                              r"a number"),
    ('tam_stuck = "ten"\n', r"line 3: faults.tam_stuck: the start time must be a number"),
    ('tam_stuck = true\n', r"line 3: faults.tam_stuck: expected a start time"),
    ('tam_stuck = []\n', r"line 3: faults.tam_stuck: an empty list"),
    ('kill_fsw_at_s = 20\n', r"line 3: faults.kill_fsw_at_s was replaced by the fault "
                             r"catalogue: write fsw_crash = T"),
])
def test_scenario_errors_name_the_line(tmp_path, body, msg):
    p = tmp_path / "bad.toml"
    p.write_text("# a scenario\n[faults]\n" + body)
    with pytest.raises(BenchError, match=msg):
        sc.resolve(p, environ={})


def test_every_shipped_scenario_uses_catalogue_names():
    for path in sorted(sc.SCENARIO_DIR.glob("*.toml")):
        for f in sc.resolve(path, environ={})["faults"]:
            assert f["name"] in CATALOGUE, (path, f)
    names = [f["name"] for f in sc.resolve("sensor_faults", environ={})["faults"]]
    assert names == ["tam_tether_silent", "bit_flip"]
    assert [f["name"] for f in sc.resolve("watchdog", environ={})["faults"]] == ["fsw_crash"]


def test_non_utf8_scenario_is_an_error_with_the_line(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'[run]\nduration_s = 60\n# d\xe9j\xe0 vu\n')
    with pytest.raises(BenchError, match=r"latin1.toml line 3: not UTF-8 text \(byte 0xe9 at "
                                         r"offset 25\)"):
        sc.load_file(p)


@pytest.mark.parametrize("speed", ["1e-9", "0.001", "5000"])
def test_speed_out_of_range(speed):
    with pytest.raises(BenchError, match=r"--speed must be in 0\.01\.\.1000"):
        sc.resolve(None, cli={"run.speed": speed}, environ={})


def _edt_bench(*args):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def test_run_rejects_bad_input_with_exit_2(tmp_path):
    """edt-bench run: each bad input an error: line and exit 2, before anything starts."""
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'[run]\n# \xff\n')
    for args, msg in ((["--scenario", str(p)], "not UTF-8 text"),
                      (["--speed", "1e-9"], "--speed must be in 0.01..1000"),
                      (["--fault", "tam_stuk"], "did you mean 'tam_stuck'"),
                      (["--fault", "tam_stuck@9999"], "at or after the end of the run")):
        res = _edt_bench("run", "--out", str(tmp_path / "never"), "--rerun", "off", *args)
        assert res.returncode == 2, (args, res.stderr)
        assert res.stderr.startswith("error: ") and msg in res.stderr, res.stderr
        assert "Traceback" not in res.stderr
    assert not (tmp_path / "never").exists()


def test_faults_command_lists_the_catalogue():
    res = _edt_bench("faults", "--json")
    assert res.returncode == 0, res.stderr
    cat = json.loads(res.stdout)
    assert list(cat) == list(CATALOGUE)
    assert cat["tam_stuck"]["params"]["tam"]["choices"] == ["TAM_SC", "TAM_TETHER"]
    res = _edt_bench("faults", "bus_down")
    assert res.returncode == 0 and res.stdout.startswith("bus_down  [link]")
    res = _edt_bench("faults", "bsu_down")
    assert res.returncode == 2 and "did you mean 'bus_down'" in res.stderr


def test_make_checks_params_against_the_catalogue():
    inj = make("tam_noise_burst", 10, 5, {"sigma_nt": 200, "tam": "TAM_TETHER"})
    assert inj.params == {"tam": "TAM_TETHER", "sigma_nt": 200.0, "seed": 7}
    with pytest.raises(BenchError, match="sigma_nt must be in 1..60000"):
        make("tam_noise_burst", 10, 5, {"sigma_nt": 0.0})


def test_docs_table_is_the_catalogue():
    """docs/faults.md's table is generated from the registry; a stale one fails here."""
    from bench.faults import docgen
    assert docgen.main(["--check"]) == 0, "run python -m bench.faults.docgen"


def test_every_entry_names_a_test_that_exists_and_a_bound_check():
    """The catalogue's 'test' column points at a real HIL test, and the verdict has a check
    for every fault (else its entry would fail as 'no bound check')."""
    import ast

    from bench.faults.bounds import CHECKS

    for spec in CATALOGUE.values():
        path, _, name = spec.test.partition("::")
        tree = ast.parse((ROOT / path).read_text())
        names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        assert name in names, f"{spec.name}: {spec.test} does not exist"
        assert spec.name in CHECKS, f"{spec.name}: no bound check in bench/faults/bounds.py"
        spec.reaction_text()                        # every {field} has its bound number


def test_catalogue_has_the_names_of_issue_9():
    required = ("tam_sc_silent tam_tether_silent tam_stuck tam_saturated tam_bias_step "
                "tam_noise_burst bit_flip counter_fault frame_delay frame_reorder "
                "frame_duplicate babble fsw_crash_restart fsw_hang plant_stall bus_down "
                "cathode_fault ammeter_fail hk_lost sim_time_jump disk_full spoof replay").split()
    missing = [n for n in required if n not in CATALOGUE]
    assert not missing, missing
