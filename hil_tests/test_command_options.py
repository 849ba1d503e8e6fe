"""The options several commands share are declared once (bench/options.py, and
firmware_sim/options.py for those edt-fsw shares), so every command's --help says the same
thing in the same words, and no command declares one of them again."""
import argparse
import re
from pathlib import Path

import pytest

from bench.cli import build_parser
from bench import options as opt
from firmware_sim import options as fsw_opt
from firmware_sim.process import build_parser as fsw_parser

ROOT = Path(__file__).resolve().parents[1]

#: flag -> the one help text (a pattern: a command names only what is its own).
SHARED = {
    "--json": r"print .+ as one JSON object on stdout \(progress and logs go to stderr\)",
    "--out": r"write .+ into DIR \(default: .+\)",
    "--plot": r"write .+ as (one PNG file|PNG files into DIR)",
    "--seed": r"seed of .+; the same seed, the same draws \(default .+\)",
    "--f107": r"solar flux F10\.7 in sfu, 50\.\.350 \(default 150; the paper uses 78, 150 "
              r"and 200\)",
    "--epoch": r"UTC start, e\.g\. .+; the ionosphere grid is its day's \(default .+\)",
    "--date": r"UTC day of the ionosphere grid \(default .+, the day of the default run epoch\)",
    "--cathode-drop-v": r"hollow-cathode voltage drop, V \(default 0: an ideal cathode, as the "
                        r"paper's\)",
    "--dt-s": r"RK4 step, s, 0 < S <= \d+ \(default [0-9.]+; .+\)",
    "--key-file": r"the run's key file \(64 hex digits, mode 0600; make one with python -m "
                  r"protocols\.secoc new-key FILE\): .+ \(default (\$EDT_KEY_FILE|none|a fresh key per "
                  r"run)\)",
    "--rerun-recording-id": r"join the run's shared Rerun recording with this id \(edt-bench "
                            r"run passes the same one to each process\)",
    "--scenario": r"scenario file, or the name of a built-in one in bench/scenarios \(.+\); "
                  r"default: default",
    "--speed": r"lockstep \(the plant waits for each step's command\), 1 = real time, N = N x "
               r"real time \(paced\) \(default: the scenario's \[run\] speed, lockstep\)",
    "--duration": r"simulated duration, s \(default: the scenario's \[run\] duration_s, 600\)",
}
#: Where a shared flag means something else on purpose: (parser, flag) -> why.
OWN_MEANING = {
    ("inject", "--duration"): "seconds of wall time to send",
    ("inject", "--speed"): "replay's time factor",
    ("montecarlo", "--duration"): "simulated time per run",
    ("replay", "--duration"): "how much of the log is replayed",
}


def _parsers():
    top = build_parser()          # argv None: every command module is loaded
    subs = top._subparsers._group_actions[0].choices
    return {**subs, "edt-fsw": fsw_parser()}


def _help(action) -> str:
    return " ".join((action.help or "").split())


@pytest.mark.parametrize("name", sorted(_parsers()))
def test_each_shared_option_has_the_one_help_text(name):
    parser = _parsers()[name]
    seen = 0
    for action in parser._actions:
        for flag in action.option_strings:
            if flag in SHARED and (name, flag) not in OWN_MEANING:
                seen += 1
                assert re.fullmatch(SHARED[flag], _help(action)), (name, flag, _help(action))
    assert seen or name in ("view",), f"{name} declares none of the shared options"


def test_the_rerun_option_is_edt_fsws_and_the_plants_alike():
    helps = {n: {a.option_strings[0]: _help(a) for a in p._actions if a.option_strings}
             for n, p in _parsers().items() if n in ("edt-fsw", "plant")}
    for n in helps:
        assert re.fullmatch(r"Rerun telemetry of .+: off, save:FILE\.rrd, connect\[:URL\], spawn, "
                            r"or several joined by commas \(default off\)", helps[n]["--rerun"])


def test_the_options_module_is_the_only_declaration():
    """No command, edt-fsw or bench script spells a shared option out again."""
    sources = [ROOT / "firmware_sim" / "process.py", ROOT / "bench" / "perf" / "rerun_load.py",
               *sorted((ROOT / "bench" / "commands").glob("*.py"))]
    shared = {"--json", "--out", "--plot", "--seed", "--f107", "--epoch", "--date",
              "--cathode-drop-v", "--dt-s", "--key-file", "--rerun-recording-id", "--scenario",
              "--ne-m3", "--ne-constant-m3"}
    found = []
    for path in sources:
        if path.name == "options.py":
            continue
        for m in re.finditer(r"add_argument\(\s*\"(--[a-z0-9-]+)\"", path.read_text()):
            if m.group(1) in shared:
                found.append(f"{path.relative_to(ROOT)}: {m.group(1)}")
    assert found == [], found


def test_a_default_and_a_folder_of_the_shared_options():
    ap = argparse.ArgumentParser()
    opt.add_out_argument(ap, "x.npz", shown="the current folder", default=".")
    opt.add_plot_argument(ap, "Fig. 1", folder=True)
    opt.add_seed_argument(ap, "the noise", default=3)
    fsw_opt.add_key_file_argument(ap, "signs", env=False)
    a = ap.parse_args([])
    assert (a.out, a.plot, a.seed, a.key_file) == (".", None, 3, None)
    text = " ".join(ap.format_help().split())
    assert "--plot DIR" in text and "(default 3)" in text and "(default none)" in text


@pytest.mark.parametrize("check, value, msg", [
    (opt.check_f107, 20.0, "--f107 must be in 50..350 sfu (got 20)"),
    (opt.check_f107, float("nan"), "--f107 must be in 50..350"),
    (opt.check_seed, -1, "--seed must be >= 0 (got -1)"),
    (opt.parse_epoch, "yesterday", "--epoch must be ISO 8601"),
    (opt.parse_day, "2026-02-30", "--date must be YYYY-MM-DD"),
])
def test_the_shared_checks_name_the_flag(check, value, msg):
    from bench.errors import BenchError

    with pytest.raises(BenchError, match=re.escape(msg)):
        check(value)


def test_a_commands_own_options_show_its_configurations_defaults():
    """montecarlo's and ionosphere's options are fields of MonteCarloConfig and
    GridResolution: parsed without flags they give those dataclasses' defaults."""
    import dataclasses

    from bench.commands import ionosphere, montecarlo
    from bench.plant.ionosphere_cache import GridResolution
    from bench.studies.montecarlo import MonteCarloConfig
    from firmware_sim.options import given_fields

    parsers = _parsers()
    res = given_fields(parsers["ionosphere"].parse_args([]), ionosphere.RESOLUTION)
    assert GridResolution(**res) == GridResolution()
    assert set(res) == {f.name for f in dataclasses.fields(GridResolution)}
    mc = montecarlo._config(parsers["montecarlo"].parse_args([]))
    d = MonteCarloConfig()
    for name in ("runs", "duration_s", "skip_s", "amp_max_deg", "sigma_tam_nt", "truth_step_s",
                 "seed", "ne_m3"):
        assert getattr(mc, name) == getattr(d, name), name
    text = " ".join(parsers["ionosphere"].format_help().split())
    assert f"--alt-max-km KM highest altitude; above it n_e is clamped (default " \
           f"{GridResolution().alt_max_km:g})" in text
