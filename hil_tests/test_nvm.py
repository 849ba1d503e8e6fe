"""The flight software's checkpoint (firmware_sim.nvm) and warm restart (firmware_sim.restart).

Every way a checkpoint can be unusable has a defined fallback -- the cold start -- with its
reason; a good one is carried over the gap (propagated, covariance inflated by the closed form
of the module doc) and must pass the NIS gate before CONVERGED; a checkpoint of another
attitude (beta mirrored, the restart failure seen on main) is rejected by that gate.  The
hammer test kills a writer (SIGKILL) at random instants: the file is always a whole checkpoint.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_sim import ekf, model, nvm, restart
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware
from firmware_sim.records import WARM_VALIDATED

ROOT = Path(__file__).resolve().parents[1]
CFG = FSWConfig()
W0 = CFG.omega0_resolved_rad_s
N_SAMPLES = 260


def _field_orb_t(t_s):
    u = 0.7 + W0 * t_s
    i = math.radians(65)
    return 2.5e-5 * np.array([-2 * math.sin(i) * math.sin(u), math.sin(i) * math.cos(u),
                              -math.cos(i)])


@pytest.fixture(scope="module")
def case():
    """Truth (n, 4) of the flight model from alpha 2 deg, beta 5 deg and its TAM readings
    (nT, 50 nT noise) in a rotating field: (truth, sc, tet)."""
    p = model.make_params(W0, CFG.inertia_kg_m2, CFG.d_ed_m, 1000.0, 0.0)
    x = np.array([math.radians(2), math.radians(5), 0.0, 0.0])
    rng = np.random.default_rng(3)
    truth, sc, tet = np.zeros((N_SAMPLES, 4)), np.zeros((N_SAMPLES, 3)), np.zeros((N_SAMPLES, 3))
    for k in range(N_SAMPLES):
        b = _field_orb_t(k)
        truth[k] = x
        sc[k] = b * 1e9 + rng.normal(0, 50, 3)
        tet[k] = ekf.rts(x[0], x[1]) @ b * 1e9 + rng.normal(0, 50, 3)
        x = model.rk4_propagate(x, p, b, 0.005, 200)
    return truth, sc, tet


def _run(fsw, case, k0, k1):
    """Cycles k0..k1-1; the first sample index at which CONVERGED was set (or None)."""
    _, sc, tet = case
    first = None
    for k in range(k0, k1):
        r = fsw.cycle(float(k), sc[k], tet[k], 0.0)
        if r.converged and first is None:
            first = k
    return first


@pytest.fixture(scope="module")
def converged_at_120(case):
    """The state after the cycle at t = 120 s of an uninterrupted FSW (converged by then)."""
    fsw = FlightSoftware(CFG)
    assert _run(fsw, case, 0, 121) is not None and fsw.converged
    return fsw.state.copy()


def _same(a, b) -> bool:
    """Field by field, bit for bit (the aligned record's padding bytes are not state)."""
    return all(a[f].tobytes() == b[f].tobytes() for f in a.dtype.names)


def _blob(state, cfg=None, t_s=120.0):
    fsw = FlightSoftware(cfg or CFG)
    return nvm.encode(state, nvm.fingerprint(fsw.cfg), t_s, int(t_s), 7)


def test_round_trip_is_bit_exact(converged_at_120):
    fp = nvm.fingerprint(FlightSoftware(CFG).cfg)
    state, header = nvm.decode(_blob(converged_at_120), fp)
    assert _same(state, converged_at_120)
    assert header["seq"] == 7 and header["t_s"] == 120.0 and header["fingerprint"] == fp


@pytest.mark.parametrize("damage, reason", [
    (lambda b: b[:-1], "corrupt: truncated or padded"),
    (lambda b: b[: len(b) // 2], "corrupt: truncated or padded"),
    (lambda b: b + b"\0", "corrupt: truncated or padded"),
    (lambda b: b"", "corrupt: not a checkpoint (magic or length)"),
    (lambda b: b"X" + b[1:], "corrupt: not a checkpoint (magic or length)"),
    (lambda b: b[:200] + bytes([b[200] ^ 1]) + b[201:], "corrupt: checksum mismatch"),
    (lambda b: b[:-1] + bytes([b[-1] ^ 0x80]), "corrupt: checksum mismatch"),
])
def test_damaged_files_fall_back_cold_with_their_reason(tmp_path, converged_at_120, damage,
                                                        reason):
    path = tmp_path / "nvm.bin"
    path.write_bytes(damage(_blob(converged_at_120)))
    fsw = FlightSoftware(CFG)
    ck = nvm.Checkpointer(str(path), fsw, fsync=False)
    ck.before_cycle(130.0)
    rep = ck.report()
    assert rep["kind"] == "cold" and rep["reason"] == reason and rep["age_s"] is None
    assert fsw.cycles == 0 and fsw.state["phase"][0] == 0        # the power-on state


def test_missing_file_and_another_configuration(tmp_path, converged_at_120):
    fsw = FlightSoftware(CFG)
    ck = nvm.Checkpointer(str(tmp_path / "none.bin"), fsw, fsync=False)
    ck.before_cycle(5.0)
    assert (ck.report()["kind"], ck.report()["reason"]) == ("cold", "no_checkpoint")
    other = FSWConfig(sigma_tam_sc_nt=60.0)
    path = tmp_path / "nvm.bin"
    path.write_bytes(_blob(converged_at_120, other))
    ck = nvm.Checkpointer(str(path), fsw, fsync=False)
    ck.before_cycle(130.0)
    assert ck.report()["kind"] == "cold"
    assert ck.report()["reason"].startswith("config_mismatch")


@pytest.mark.parametrize("t_first, reason", [
    (120.0 + CFG.warm_max_age_s + 1, "stale"), (120.0, "clock_behind"), (50.0, "clock_behind"),
    (float("nan"), "clock_behind")])
def test_too_old_or_behind_falls_back_cold(converged_at_120, t_first, reason):
    fsw = FlightSoftware(CFG)
    st, info = restart.decide(converged_at_120, "", fsw.cfg, CFG, t_first)
    assert st is None and info.kind == "cold" and info.reason.startswith(reason)


def test_inflation_adds_the_constant_acceleration_closed_form():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 4))
    P = a @ a.T + 4 * np.eye(4)
    g, sig = 37.0, 3e-6
    P2 = np.linalg.inv(restart.inflate(np.linalg.inv(P), g, sig))
    q = sig ** 2 * np.array([[g ** 4 / 4, g ** 3 / 2], [g ** 3 / 2, g ** 2]])
    want = P.copy()
    for a_, r_ in ((0, 2), (1, 3)):
        want[np.ix_([a_, r_], [a_, r_])] += q
    np.testing.assert_allclose(P2, want, rtol=1e-9, atol=1e-12)


def test_warm_restart_is_validated_then_converged_and_tracks(case, converged_at_120):
    truth = case[0]
    fsw = FlightSoftware(CFG)
    st, info = restart.decide(converged_at_120, "", fsw.cfg, CFG, 130.0)
    assert info.kind == "warm" and info.age_s == 10.0
    P_before = np.linalg.inv(converged_at_120["hY"][0, converged_at_120["best"][0]])
    P_after = np.linalg.inv(st["hY"][0, st["best"][0]])
    assert np.all(np.diag(P_after) > np.diag(P_before))          # propagated and inflated
    fsw.state[:] = st
    first = None
    for k in range(130, 160):
        r = fsw.cycle(float(k), case[1][k], case[2][k], 0.0)
        info.follow(fsw.state)
        if k < 130 + CFG.warm_nis_updates - 1:
            assert not r.converged                               # the gate is still open
        if r.converged and first is None:
            first = k
    assert info.kind == "warm" and info.reason == "validated"
    assert info.validated_at_s == 130.0 + CFG.warm_nis_updates - 1
    assert fsw.state["warm"][0] == WARM_VALIDATED and fsw.resets == 0
    assert first is not None and first - 130 <= 10
    err = np.degrees(np.abs(fsw.x[:2] - truth[159, :2]))
    assert np.all(err < 0.3), err


def test_a_mirrored_checkpoint_is_rejected_by_the_nis_gate(case, converged_at_120):
    """beta-hat = -beta (what a restarted FSW stayed on, on main): the gate must catch it and
    the robust cold start take over."""
    bad = converged_at_120.copy()
    s = bad[0]
    s["hx"][s["best"], 1] *= -1
    s["hx"][s["best"], 3] *= -1
    fsw = FlightSoftware(CFG)
    st, info = restart.decide(bad, "", fsw.cfg, CFG, 130.0)
    assert info.kind == "warm"
    fsw.state[:] = st
    for k in range(130, 130 + CFG.warm_nis_updates):
        r = fsw.cycle(float(k), case[1][k], case[2][k], 0.0)
        info.follow(fsw.state)
        assert not r.converged
    assert info.kind == "cold" and info.reason.startswith("nis_gate_failed")
    assert info.rejected_at_s is not None and fsw.resets == converged_at_120["resets"][0] + 1
    _run(fsw, case, 130 + CFG.warm_nis_updates, N_SAMPLES)
    assert fsw.converged
    err = np.degrees(np.abs(fsw.x[:2] - case[0][N_SAMPLES - 1, :2]))
    assert np.all(err < 0.3), err


def test_checkpointer_writes_every_cycle_counts_errors_and_clears_leftovers(tmp_path, case):
    path = tmp_path / "nvm.bin"
    (tmp_path / "nvm.bin.tmp.12345").write_bytes(b"half a write")
    fsw = FlightSoftware(CFG)
    ck = nvm.Checkpointer(str(path), fsw, fsync=False)
    assert not (tmp_path / "nvm.bin.tmp.12345").exists()
    for k in range(3):
        ck.before_cycle(float(k))
        fsw.cycle(float(k), case[1][k], case[2][k], 0.0)
        ck.after_cycle(float(k), k)
    state, header = nvm.decode(path.read_bytes(), ck.fp)
    assert header["seq"] == 3 and header["step"] == 2 and _same(state, fsw.state)
    bad = nvm.Checkpointer(str(tmp_path / "no" / "dir" / "nvm.bin"), fsw, fsync=False)
    bad.before_cycle(3.0)
    bad.after_cycle(3.0, 3)
    rep = bad.report()
    assert rep["writes"] == 0 and rep["write_errors"] == 1 and rep["last_write_error"]


_WRITER = """
import sys
import numpy as np
from firmware_sim import nvm
from firmware_sim.records import STATE_DTYPE
path = sys.argv[1]
st = np.zeros(1, STATE_DTYPE)
try:
    _, h = nvm.decode(open(path, "rb").read(), "fp")
    seq = h["seq"]
except (OSError, nvm.CheckpointError):
    seq = 0
print(seq, flush=True)
while True:
    seq += 1
    st["cycles"] = seq
    st["hY"] = np.random.default_rng(seq).normal(size=st["hY"].shape)   # bytes change
    nvm.save(path, nvm.encode(st, "fp", float(seq), seq, seq))
"""


def test_kill_9_while_writing_leaves_the_old_or_the_new_checkpoint(tmp_path):
    """A writer (nvm.save with fsync, as edt-fsw) SIGKILLed at random instants, 12 times:
    each time the file decodes (checksum) and its sequence number never goes back."""
    path = tmp_path / "nvm.bin"
    rng = np.random.default_rng(0)
    last_seq = 0
    for _ in range(12):
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], cwd=ROOT,
                             stdout=subprocess.PIPE, text=True)
        start_seq = int(p.stdout.readline())
        assert start_seq == last_seq
        time.sleep(rng.uniform(0.02, 0.25))
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        p.stdout.close()
        state, header = nvm.decode(path.read_bytes(), "fp")       # raises if torn
        assert header["seq"] >= last_seq and int(state["cycles"][0]) == header["seq"]
        last_seq = header["seq"]
    assert last_seq > 12                       # it did write between the kills


def test_background_checkpointer_writes_the_last_cycle_off_the_cycle(tmp_path, case):
    """edt-fsw's writer thread (issue 23): every cycle's checkpoint is handed over, each one
    either written or replaced by a newer one before its turn, and close() writes the last."""
    path = tmp_path / "nvm.bin"
    fsw = FlightSoftware(CFG)
    ck = nvm.Checkpointer(str(path), fsw, fsync=True, background=True)
    n = 40
    for k in range(n):
        ck.before_cycle(float(k))
        fsw.cycle(float(k), case[1][k % len(case[1])], case[2][k % len(case[2])], 0.0)
        ck.after_cycle(float(k), k)
    ck.close()
    state, header = nvm.decode(path.read_bytes(), ck.fp)
    assert header["seq"] == n and header["step"] == n - 1 and _same(state, fsw.state)
    rep = ck.report()
    assert rep["background"] and rep["writes"] + rep["superseded"] == n, rep
    assert rep["write_errors"] == 0 and rep["write_ms"]["max"] >= rep["write_ms"]["p50"] > 0
    assert not ck._thread.is_alive()


def test_background_checkpointer_writes_at_most_once_per_min_interval(tmp_path, case):
    """In lock-step a cycle takes about a millisecond: the writer thread writes at most once per
    MIN_INTERVAL_S of wall time, the newest cycle handed over each time, and close() the last
    (issue 21: its fsyncs took a core's sixth from the loop)."""
    import time

    path = tmp_path / "nvm.bin"
    fsw = FlightSoftware(CFG)
    ck = nvm.Checkpointer(str(path), fsw, fsync=False, background=True)
    n = 100
    t0 = time.monotonic()
    for k in range(n):
        ck.before_cycle(float(k))
        fsw.cycle(float(k), case[1][k % len(case[1])], case[2][k % len(case[2])], 0.0)
        ck.after_cycle(float(k), k)
        time.sleep(0.001)                      # edt-fsw waits for the next step's frames
    elapsed = time.monotonic() - t0
    ck.close()
    rep = ck.report()
    assert rep["writes"] + rep["superseded"] == n and rep["write_errors"] == 0, rep
    # one write per interval elapsed, the first at once and the last at close() (without the
    # interval: about one per cycle, 100 in ~0.12 s)
    assert nvm.MIN_INTERVAL_S >= 0.005
    assert rep["writes"] <= elapsed / nvm.MIN_INTERVAL_S + 2, (rep, elapsed)
    state, header = nvm.decode(path.read_bytes(), ck.fp)
    assert header["seq"] == n and header["step"] == n - 1 and _same(state, fsw.state)
