"""The benchmark-only switch back to the reference paths (never a user option).

The hot paths of a lock-step step have faster equivalents of their reference code: the
codec's precompiled per-frame layouts instead of cantools (:mod:`protocols.fastcodec`), keyed
HMAC states copied instead of re-keyed (:mod:`protocols.mac`), edt-fsw's checkpoint written by
a thread (:mod:`firmware_sim.nvm`). Each is tested byte for byte (or file for file) against
its reference. ``EDT_PERF_REFERENCE=1`` in the environment of a run's processes selects the
reference paths again, so that ``bench.perf.lockstep_speed`` can measure both in one run on
the same machine; nothing else sets it.
"""
from __future__ import annotations

import os

ENV = "EDT_PERF_REFERENCE"


def reference() -> bool:
    """True when the environment asks for the reference paths (benchmarks only)."""
    return os.environ.get(ENV, "") == "1"
