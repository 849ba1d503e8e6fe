"""The demo's story (bench/scenarios/demo.toml: libration, environment, active law, edt-fsw
killed and restarted) shortened, for the runs that tell it in less time: the golden logs'
ground run (hil_tests/data/make_replay_goldens.py) and test_no_silence."""
from __future__ import annotations

import re
from pathlib import Path

DEMO = Path(__file__).resolve().parents[1] / "bench" / "scenarios" / "demo.toml"


def short_demo(crash_restart: str, duration_s: float, speed: float) -> str:
    """demo.toml's text with edt-fsw killed and restarted at ``crash_restart`` ("T:GAP", s of
    simulation time) and a run of ``duration_s`` at ``speed`` x real time."""
    text = DEMO.read_text(encoding="utf-8")
    for key, value in (("fsw_crash_restart", f'"{crash_restart}"'),
                       ("duration_s", repr(float(duration_s))), ("speed", f"{speed:g}")):
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
        assert n == 1, f"{DEMO}: one {key} expected, found {n}"
    return text
