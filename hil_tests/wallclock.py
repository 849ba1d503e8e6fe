"""Wall-clock budgets of the bus tests: the host's bound times this stage's measured slowdown.

A bus test's time bounds (a start-up budget, a latency p50, lock-step throughput) are written
for the host. In the vcan stage's User-Mode Linux guest compute runs at the host's speed but
every syscall is trapped by the guest kernel, so start-up and bus round trips take several
times longer, by an amount that depends on the machine and its load. So the stage measures
it: ``tools/vcan_vm/calibrate.py`` probes the host just before the boot and the guest at the
start of its stage (compute, interpreter start-up, one frame's round trip between two
processes) and ``EDT_WALL_CALIBRATION`` names the file with the ratios guest/host (each at
least 1). Without that variable (the host stages, a native vcan0) every scale is 1.
"""
from __future__ import annotations

import functools
import json
import os

#: What a bound can scale with (calibrate.py's figures).
KINDS = ("compute", "startup", "roundtrip")


@functools.lru_cache(maxsize=None)
def _scales() -> dict:
    path = os.environ.get("EDT_WALL_CALIBRATION")
    if not path:
        return {k: 1.0 for k in KINDS}
    with open(path, encoding="utf-8") as fh:
        scale = json.load(fh)["scale"]
    missing = [k for k in KINDS if k not in scale]
    if missing:
        raise ValueError(f"EDT_WALL_CALIBRATION={path}: no scale for {', '.join(missing)}")
    return {k: float(scale[k]) for k in KINDS}


def scale(kind: str) -> float:
    """This stage's slowdown against the host for ``kind`` (one of :data:`KINDS`), >= 1."""
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: use one of {', '.join(KINDS)}")
    return _scales()[kind]


def calibrated() -> bool:
    """True when the budgets come from a calibration (the UML guest), not the host as is."""
    return bool(os.environ.get("EDT_WALL_CALIBRATION"))


def budget_s(host_s: float, kind: str = "startup") -> float:
    """The host's bound ``host_s`` [s] widened by this stage's ``kind`` slowdown [s]."""
    return host_s * scale(kind)


def paced(host_speed: float) -> float:
    """A paced run's speed [x real time] for a test written for ``host_speed`` on the host:
    divided by this stage's round-trip slowdown (each step is a few frames' round trips, and
    a loop asked to run faster than its round trips allow misses every deadline), at least 1."""
    return max(1.0, host_speed / scale("roundtrip"))
