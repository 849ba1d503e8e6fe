"""edt-bench run's bus for its own edt-fsw asks the plant for batches (docs/icd.md 2.2); any
other flight software gets one frame per datagram unless the user says --bus-kwargs batch=1."""
from __future__ import annotations

import json
import shutil

import pytest

from bench.loop import fsw_command, scenario
from bench.loop.run_setup import prepare


def _bus(tmp_path, fsw_text, bus_kwargs):
    cfg = scenario.resolve(None, {"run.duration_s": 10.0}, environ={})
    fsw = fsw_command.parse(fsw_text)
    args = {"interface": "udp_host", "channel": "239.255.7.7", "bus_kwargs": bus_kwargs}
    prepared = prepare(cfg, args, tmp_path / "run", fsw, "off", lambda env, bus: None)
    if prepared.key_dir is not None:
        shutil.rmtree(prepared.key_dir, ignore_errors=True)
    written = json.loads((tmp_path / "run" / "config.json").read_text())["_bus"]["config"]
    assert written == prepared.bus_cfg             # what every child opens
    return prepared.bus_cfg


@pytest.mark.parametrize("fsw_text, bus_kwargs, batch", [
    ("edt-fsw", {"port": 45001}, 1),
    ("edt-fsw", {"port": 45001, "batch": 0}, 0),          # the user's word stands
    ("true --a {channel}", {"port": 45001}, None),         # another flight software: no batch
    ("true --a {channel}", {"port": 45001, "batch": 1}, 1),
])
def test_batch_is_asked_for_edt_fsw_only(tmp_path, fsw_text, bus_kwargs, batch):
    assert _bus(tmp_path, fsw_text, bus_kwargs).get("batch") == batch


def test_batch_in_a_paced_run_is_refused_and_not_asked_for(tmp_path):
    from bench.errors import BenchError

    cfg = scenario.resolve(None, {"run.duration_s": 10.0, "run.speed": 10}, environ={})
    args = {"interface": "udp_host", "channel": "239.255.7.8", "bus_kwargs": {"port": 45002}}
    prepared = prepare(cfg, args, tmp_path / "a", fsw_command.parse("edt-fsw"), "off",
                       lambda env, bus: None)
    shutil.rmtree(prepared.key_dir, ignore_errors=True)
    assert "batch" not in prepared.bus_cfg
    args["bus_kwargs"]["batch"] = 1
    with pytest.raises(BenchError, match="lock-step"):
        prepare(cfg, args, tmp_path / "b", fsw_command.parse("edt-fsw"), "off",
                lambda env, bus: None)


def test_the_flight_software_is_told_whether_to_batch():
    fsw = fsw_command.parse("true {batch}")
    on = fsw.values({"interface": "udp_host", "channel": "239.255.7.9", "batch": 1}, "k", "r")
    off = fsw.values({"interface": "udp_host", "channel": "239.255.7.9"}, "k", "r")
    assert fsw.argv(on) == ["true", "1"] and fsw.environment(off)["EDT_BUS_BATCH"] == "0"
