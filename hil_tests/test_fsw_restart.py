"""edt-fsw killed (SIGKILL) and restarted on the bus: the warm restart from its checkpoint.

The test plays the plant in lock-step (each step's frames, then it waits for that step's
answer): the readings are those of a plant truth run (bench.studies: orbit, IGRF, the plant's
libration dynamics; alpha 10 deg, beta 15 deg at t = 0, the active scenario's start) sent as
TAM_SC / TAM_TETHER / EDT_HK / SIM_TIME frames.  edt-fsw runs with ``--nvm FILE``; at sample
``KILL_S`` (after its answer) it is killed with SIGKILL, and a new edt-fsw with the same file
takes the readings from ``RESTART_S`` on (a 10 s outage, as the fault campaign's
crash-restart).  Judged with the truth: the estimate the new one puts on the bus (FSW_STATE_*)
is inside the band (0.3 deg, 0.01 deg/s) from some sample on, and that sample is within the
flight-software issue's bound of 60 s; its report says ``restart.kind = warm``.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import can
import numpy as np
import pytest

from protocols.codec import Codec
from protocols.receiver import Receiver

import wallclock
from hil_tests.fsw_proc import FswProc, send_secured

ROOT = Path(__file__).resolve().parents[1]
KILL_S, RESTART_S, END_S = 100, 110, 200
BOUND_S = 60.0
BAND_DEG = (0.3, 0.3, 0.01, 0.01)
STARTUP_S, STEP_S = 60.0, 5.0

pytestmark = pytest.mark.bus


@pytest.fixture(scope="module")
def plant_run():
    """(truth (n, 4), readings (n, N_MEAS)) of one plant truth run, 0..END_S s."""
    from bench.plant.parameters import InitialState
    from bench.studies import montecarlo as mc
    cfg = mc.MonteCarloConfig(runs=1, duration_s=float(END_S), seed=1)
    rng = np.random.default_rng(11)
    init = InitialState(cfg.alt_m, math.radians(cfg.inc_deg), rng.uniform(0, 2 * math.pi),
                        rng.uniform(0, 2 * math.pi), math.radians(10), math.radians(15), 0., 0.)
    noise = rng.normal(0.0, cfg.sigma_tam_nt, (2, cfg.n_samples, 3))
    out = mc.simulate_runs(cfg, [0], parallel=False, inputs=[(init, noise)])
    return out["truth"][0], out["meas"][0]


def _step(bus, rx, codec, k, m, seen, first_timeout_s):
    """Send step k's frames, wait for its FSW_HEALTH; file FSW_STATE_* and health by step."""
    for msg in (codec.encode("TAM_SC", BX=m[0], BY=m[1], BZ=m[2], STATUS="VALID"),
                codec.encode("TAM_TETHER", BX=m[3], BY=m[4], BZ=m[5], STATUS="VALID"),
                codec.encode("EDT_HK", CURRENT=float(m[6]), SWITCH_STATE=1, WATCHDOG=0,
                             CATHODE="NOMINAL", DEPLOYED_LEN=2400.0),
                codec.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k)):
        send_secured(bus, codec, msg, k)
    deadline = time.monotonic() + first_timeout_s
    while k not in seen["health"] and time.monotonic() < deadline:
        f = rx.feed(bus.recv(timeout=0.2))
        if f is None:
            continue
        if f.name == "EDT_SWITCH_CMD":
            seen["last"] = f.signals["STEP"]
        elif f.name == "FSW_STATE_ANG":
            seen["ang"][seen["last"]] = (f.signals["ALPHA"], f.signals["BETA"])
        elif f.name == "FSW_STATE_RATE":
            seen["rate"][seen["last"]] = (f.signals["ALPHA_RATE"], f.signals["BETA_RATE"])
        elif f.name == "FSW_HEALTH":
            seen["health"][f.signals["STEP"]] = f.signals
    return k in seen["health"]


def _inside(truth, seen, k) -> bool:
    if k not in seen["ang"] or k not in seen["rate"]:
        return False
    est = np.array([*seen["ang"][k], *seen["rate"][k]])
    err = np.degrees(np.abs(est - truth[k]))
    err[:2] = np.minimum(err[:2], 360 - err[:2])
    return bool(np.all(err < BAND_DEG))


def test_killed_edt_fsw_restarts_warm_and_reconverges_within_60_s(bus_config, tmp_path,
                                                                   key_file, run_key, plant_run):
    truth, meas = plant_run
    nvm_file = tmp_path / "fsw_nvm.bin"
    codec = Codec(key=run_key)
    bus = can.Bus(**bus_config)
    procs = []
    seen = {"ang": {}, "rate": {}, "health": {}, "last": -1}
    answered_at, killed_at = {}, None       # wall time each step was sent, and of the kill
    try:
        for n, (k0, k1) in enumerate(((0, KILL_S + 1), (RESTART_S, END_S + 1))):
            fsw = FswProc(bus_config, key_file, tmp_path / f"stats{n}.json", "--nvm", str(nvm_file))
            procs.append(fsw)
            rx = Receiver(codec)        # a new process: its rolling counters start afresh
            assert fsw.ready.wait(STARTUP_S), "edt-fsw did not start:\n" + "".join(fsw.lines)
            time.sleep(0.3)                      # udp_host: let the group joins settle
            for k in range(k0, k1):
                answered_at[k] = time.monotonic()
                ok = _step(bus, rx, codec, k, meas[k], seen, STARTUP_S if k == k0 else STEP_S)
                assert ok, f"no FSW_HEALTH for step {k}:\n" + "".join(fsw.lines)
            if n == 0:
                killed_at = time.monotonic()
                fsw.p.send_signal(signal.SIGKILL)
                assert fsw.p.wait(10) == -signal.SIGKILL
        procs[1].p.send_signal(signal.SIGTERM)
        assert procs[1].p.wait(20) == 0, "".join(procs[1].lines)
    finally:
        bus.shutdown()
        for fsw in procs:
            if fsw.p.poll() is None:
                fsw.p.kill()
    # the first edt-fsw had converged (the checkpoint holds a converged estimate)
    assert seen["health"][KILL_S]["CONVERGED"] == 1 and _inside(truth, seen, KILL_S)
    rep = json.loads((tmp_path / "stats1.json").read_text())["restart"]
    assert rep["kind"] == "warm" and rep["reason"] == "validated", rep
    # the checkpoint is written by a thread after the cycle's frames (firmware_sim/nvm.py:
    # latest wins): the file lags the kill by the cycles that passed during the write in
    # progress and the one queued behind it (an fsync each: up to ~135 ms measured). The steps
    # go as fast as edt-fsw answers, so that is a wall-time bound, not a step count (a quiet
    # make test at 00:54 UTC had 97 for a kill at 100, the one at 03:36 UTC 73: 27 cycles in
    # one slow fsync beside the other worker's runs)
    ck = int(rep["checkpoint_t_s"])
    assert ck <= KILL_S and killed_at - answered_at[ck] <= wallclock.budget_s(2.0, "compute"), \
        (rep, round(killed_at - answered_at[ck], 3))
    assert rep["age_s"] == RESTART_S - rep["checkpoint_t_s"] and rep["validated_at_s"] >= RESTART_S
    # truth-judged re-convergence: inside the band from k_in on, to the end
    ks = list(range(RESTART_S, END_S + 1))
    inside = [_inside(truth, seen, k) for k in ks]
    k_in = next((k for i, k in enumerate(ks) if all(inside[i:])), None)
    assert k_in is not None and k_in - RESTART_S <= BOUND_S, (k_in, rep)
    # nothing goes out before the gate passed; CONVERGED never while outside the band
    assert all(k not in seen["ang"] for k in ks if k < rep["validated_at_s"])
    assert all(_inside(truth, seen, k) for k in ks if seen["health"][k]["CONVERGED"] == 1)
