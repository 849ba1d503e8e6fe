"""bench.perf.step_profile's reading of a py-spy raw profile (no run, no py-spy needed)."""
from __future__ import annotations

from bench.perf.step_profile import parse_raw, report

PLANT = 'process 10:"python -m bench.commands.plant --config x"'
FSW = 'process 11:"python -m firmware_sim.process --config y"'
SUP = 'process 9:"python -m bench.commands.run --json"'


def _raw() -> list[str]:
    return [
        f"{SUP};{PLANT};main (bench/cli.py:1);PlantLoop.run (bench/loop/plant_node/process.py:151);"
        "select (udp.py:253) 30",
        f"{SUP};{PLANT};main (bench/cli.py:1);PlantLoop.run (bench/loop/plant_node/process.py:151);"
        "encode (codec.py:9) 10",
        f"{SUP};{PLANT};main (bench/cli.py:1);build_plant (bench/plant.py:5) 500",  # start-up
        f"{SUP};{FSW};serve (firmware_sim/shell.py:75);save (firmware_sim/nvm.py:95) 40",
        f"{SUP};Thread.run (threading.py:1);Recorder._run (bench/loop/recorder/node.py:99);"
        "recv (udp.py:253) 7",
        "garbage line without a count",
    ]


def test_roles_loop_only_and_shares():
    prof = parse_raw(_raw())
    assert prof["plant"]["samples"] == 40                  # start-up's 500 left out
    assert prof["plant"]["self"]["select udp.py:253"] == 30
    assert prof["plant"]["incl"]["PlantLoop.run bench/loop/plant_node/process.py"] == 40
    assert prof["edt-fsw"]["samples"] == 40 and prof["recorder"]["samples"] == 7
    lines = report(prof, rate=100, steps=10, top=5)
    # 30 samples at 100/s over 10 steps: 30 ms = 30000 us per step
    row = next(ln for ln in lines if "select udp.py:253" in ln)
    assert "75.0%" in row and "30000.0" in row


def test_bare_function_names_of_newer_py_spy():
    """py-spy 0.4 names a frame by its bare function name (``_run``, not ``Recorder._run``):
    the loop is then told by its file, so the recorder's ``_run`` is not the ground link's."""
    prof = parse_raw([
        f"{SUP};{PLANT};main (bench/cli.py:1);run (bench/loop/plant_node/process.py:147);"
        "send (protocols/udp_host.py:306) 12",
        'process 9:"";_bootstrap (threading.py:1);_run (bench/loop/recorder/node.py:117);'
        "_take (bench/loop/recorder/node.py:153) 5",
        'process 9:"";_bootstrap (threading.py:1);_run (bench/loop/ground/mavlink_link.py:216);'
        "_watch (bench/loop/ground/node.py:207) 3",
        'process 9:"";_bootstrap (threading.py:1);_run (bench/other.py:1);x (y.py:2) 50',
    ])
    assert prof["plant"]["samples"] == 12
    assert prof["recorder"]["samples"] == 5 and prof["ground link"]["samples"] == 3
    assert "supervisor" not in prof
