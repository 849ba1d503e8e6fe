"""Synthetic bench logs for the replay tests: what the recorder writes, built with the codec.

:func:`bench_log` writes a ``bus.log`` as a lock-step run's recorder would (per step the
plant's ``TAM_SC``, ``TAM_TETHER``, ``EDT_HK`` and ``SIM_TIME``, each followed by its
``PLANT_AUTH``; then the flight software's ``EDT_SWITCH_CMD`` and its four secured answers,
each followed by its ``FSW_AUTH``), under a key of its own that the replay never has. The
answers are made up (their values follow the step), so that a diff has something to compare.
"""
from __future__ import annotations

from pathlib import Path

from protocols.codec import Codec
from protocols.secoc import new_key

PERIOD_S = 1.0


def answers(codec: Codec, k: int, alpha: float | None = None) -> list:
    """A flight software's messages for step k (made-up values, FSW_AUTH after each secured
    one)."""
    a = 0.01 * (k % 50) if alpha is None else alpha
    out = [codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=1, STEP=k)]
    for name, sig in (("FSW_STATE_ANG", dict(ALPHA=a, BETA=-a / 2)),
                      ("FSW_STATE_RATE", dict(ALPHA_RATE=1e-5, BETA_RATE=-2e-5)),
                      ("FSW_PARAMS", dict(VT_TH=0.1, P_TH=0.0, MODE=0, GND_OVR=-1)),
                      ("FSW_HEALTH", dict(V_TILDE=0.5, NIS=1.0, DIVERGED=0, RESETS=0,
                                          TAM_SC_MISSING=0, TAM_TET_MISSING=0,
                                          CONVERGED=int(k > 5)))):
        msg = codec.encode(name, STEP=k, **sig)
        out += [msg, codec.crypto_pdu(msg, k)]
    return out


def plant(codec: Codec, k: int) -> list:
    """The plant's messages for step k, each followed by its PLANT_AUTH (SIM_TIME last)."""
    out = []
    for name, sig in (("TAM_SC", dict(BX=1000 + 2 * k, BY=-200, BZ=300, STATUS=0)),
                      ("TAM_TETHER", dict(BX=900, BY=-210 - 2 * k, BZ=310, STATUS=0)),
                      ("EDT_HK", dict(CURRENT=10.0, SWITCH_STATE=1, WATCHDOG=0, CATHODE=1,
                                      DEPLOYED_LEN=500.0)),
                      ("SIM_TIME", dict(SIM_TIME_MS=int(k * PERIOD_S * 1000), STEP=k))):
        msg = codec.encode(name, **sig)
        out += [msg, codec.crypto_pdu(msg, k)]
    return out


def line(t: float, msg) -> str:
    return f"({t:.6f}) udp0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}\n"


def bench_log(path: Path, steps: int, silent=(), handshake: int = 0, alpha=None) -> Path:
    """Write a bench log of ``steps`` steps; no answers for the steps in ``silent``; step 0's
    burst repeated ``handshake`` more times before it is answered. ``alpha(k)`` overrides
    FSW_STATE_ANG's ALPHA."""
    codec = Codec(key=new_key())
    text, t = [], 1000.0
    for k in range(steps):
        bursts = [plant(codec, k) for _ in range(1 + (handshake if k == 0 else 0))]
        for burst in bursts:
            for msg in burst:
                text.append(line(t, msg))
                t += 1e-4
        if k not in silent:
            for msg in answers(codec, k, None if alpha is None else alpha(k)):
                text.append(line(t, msg))
                t += 1e-4
        t = 1000.0 + (k + 1) * 0.05
    path.write_text("".join(text))
    return path
