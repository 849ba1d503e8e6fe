"""The C flight algorithms (firmware_sim/c/, through firmware_sim.c_core) against the Python
flight software and against closed forms.

Cross-check: the input sequences of hil_tests/data/fsw_c_inputs.csv (two closed-loop runs of
the bench's plant with 50 nT TAM noise -- a cold start at 10/15 deg that converges and
switches, edited with a silent TAM, a saturated TAM, a lost current, a biased tether TAM
that diverges and resets the filter, ground overrides, mode and threshold changes, a repeated
and a backwards clock, a 700 s gap; a cold start from a large libration, 50/-35 deg; one
where two hypotheses compete;
made by hil_tests/data/make_fsw_c_inputs.py) go through firmware_sim.cycle.FlightSoftware
(the numba step edt-fsw runs) and through the C core, in four configurations.  The C code
does the same floating-point operations in the same order with the same libm, so the
estimates agree to rounding (measured: bit for bit, 0.0 rad); the test asserts 1e-6 rad,
1e-6 w0 rad/s, and identical commands, reasons and flags.  The sequences are checked to
really exercise what they claim (diverged, resets, WATCHDOG, GROUND, the law opening ...).

Closed forms of the C model: the small-oscillation periods 2 pi / (sqrt(3) w0) in plane and
2 pi / (2 w0) out of plane, Vtilde conserved without current, dVtilde/dt = 2 M_ED.omega /
(J w0^2) with current, the Jacobian against finite differences; the law's whole truth table
against control.law; the configuration's defaults, parser and checks; no heap function
linked in.  About 15 s (numba cache warm; the C core builds in ~2 s).
"""
from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware_sim import control, ekf, model
from firmware_sim import c_core
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware

DATA = Path(__file__).with_name("data") / "fsw_c_inputs.csv"
W0 = FSWConfig().omega0_resolved_rad_s
ANGLE_TOL_RAD = 1e-6
RATE_TOL_RAD_S = 1e-6 * W0
FLAGS = ("switch_closed", "reason", "converged", "diverged", "resets", "tam_sc_missing",
         "tam_tet_missing", "updated", "healthy")


@pytest.fixture(scope="module")
def lib():
    try:
        return c_core.load()
    except c_core.CCoreUnavailable as exc:
        pytest.skip(f"the C core cannot be built here: {exc}")


def _rows(run: str) -> list[dict]:
    with open(DATA, newline="") as fh:
        return [r for r in csv.DictReader(fh) if r["run"] == run]


def _vec(r, prefix):
    return [float(r[f"{prefix}_{a}_nt"]) for a in "xyz"] if int(r[f"{prefix}_present"]) else None


def bank(fsw) -> tuple:
    """The hypothesis bank's bookkeeping after a cycle: phase, selection, live slots, their
    update counts, branch checks, time faults (Python record or C struct alike)."""
    s = fsw.state[0] if isinstance(fsw, FlightSoftware) else fsw.state
    return (int(s["phase"] if isinstance(fsw, FlightSoftware) else s.phase),
            *(int(getattr(s, n) if not isinstance(fsw, FlightSoftware) else s[n])
              for n in ("best", "branch_checks", "time_faults")),
            tuple(int(v) for v in (s["halive"] if isinstance(fsw, FlightSoftware)
                                   else s.halive)),
            tuple(int(v) for v in (s["hupdates"] if isinstance(fsw, FlightSoftware)
                                   else s.hupdates)))


def replay(fsw, rows, banks=None) -> list:
    """Feed the rows to a FlightSoftware-like object as edt-fsw would (module doc); the
    bank's bookkeeping of each cycle goes to ``banks`` if given."""
    out = []
    for r in rows:
        if r["mode"]:
            fsw.set_law_parameter("mode", r["mode"])
        for name in ("v_tilde_threshold", "power_threshold_w"):
            if r[name]:
                fsw.set_law_parameter(name, float(r[name]))
        g = int(r["ground"])
        fsw.ground_closed = None if g < 0 else bool(g)
        cur = float(r["current_ma"]) if r["current_ma"] else None
        out.append(fsw.cycle(float(r["t_s"]), _vec(r, "sc"), _vec(r, "tet"), cur,
                             int(r["sc_status"]), int(r["tet_status"])))
        if banks is not None:
            banks.append(bank(fsw))
    return out


CONFIGS = {
    "default": FSWConfig(),
    "paper_estimator": FSWConfig(estimator="paper"),
    "substep_iterated": FSWConfig(phi="substep", update_iterations=3),
    "safe_open_coarse": FSWConfig(safe_closed=False, step_s=0.1, sigma_tam_sc_nt=60.0),
}


def agreement(py, c) -> dict:
    """Largest differences of the estimates and the cycles whose decisions differ."""
    xp = np.array([r.x_hat for r in py])
    xc = np.array([r.x_hat for r in c])
    d_ang = np.abs(np.vectorize(lambda a: (a + math.pi) % (2 * math.pi) - math.pi)(
        xp[:, :2] - xc[:, :2]))
    nis_p = np.array([r.nis for r in py])
    nis_c = np.array([r.nis for r in c])
    return {"angle_rad": float(d_ang.max()),
            "rate_rad_s": float(np.abs(xp[:, 2:] - xc[:, 2:]).max()),
            "v_tilde": float(max(abs(a.v_tilde - b.v_tilde) for a, b in zip(py, c))),
            "ed_power_rel": float(max(abs(a.ed_power - b.ed_power) / max(abs(a.ed_power), 1e-30)
                                      for a, b in zip(py, c))),
            "nis_rel": float(np.nanmax(np.abs(nis_p - nis_c) / np.maximum(np.abs(nis_p), 1e-30))
                             if np.isfinite(nis_p).any() else 0.0),
            "nis_nan_same": bool(np.array_equal(np.isnan(nis_p), np.isnan(nis_c))),
            "decisions_differ": [k for k, (a, b) in enumerate(zip(py, c))
                                 if any(getattr(a, f) != getattr(b, f) for f in FLAGS)]}


@pytest.mark.parametrize("run", ["active", "large", "bank"])
@pytest.mark.parametrize("name", list(CONFIGS))
def test_c_and_python_agree_on_recorded_inputs(lib, run, name):
    rows = _rows(run)
    cfg = CONFIGS[name]
    bank_py, bank_c = [], []
    py = replay(FlightSoftware(cfg), rows, bank_py)
    c = replay(c_core.CFlightSoftware(cfg), rows, bank_c)
    a = agreement(py, c)
    # the bank evolves alike: seeding, pruning, branch checks, resets, time faults
    assert [k for k, (u, v) in enumerate(zip(bank_py, bank_c)) if u != v] == []
    assert bank_c[-1][3] >= (2 if run == "active" else 0)    # the repeated / backwards time
    # measured: 0.0 everywhere (the same operations in the same order, the same libm)
    assert a["angle_rad"] <= ANGLE_TOL_RAD and a["rate_rad_s"] <= RATE_TOL_RAD_S, a
    assert a["v_tilde"] <= 1e-6 and a["ed_power_rel"] <= 1e-6 and a["nis_rel"] <= 1e-6, a
    assert a["nis_nan_same"] and a["decisions_differ"] == [], a
    for k in (0, len(py) // 2, len(py) - 1):
        if py[k].updated:
            np.testing.assert_allclose(c[k].innovation_nt, py[k].innovation_nt, rtol=1e-9,
                                       atol=1e-6)


def test_the_active_sequence_exercises_what_it_claims(lib):
    """The edited run reaches every branch the module doc lists (else agreeing proves less)."""
    res = replay(c_core.CFlightSoftware(FSWConfig()), _rows("active"))
    reasons = [r.reason for r in res]
    k_conv = next(k for k, r in enumerate(res) if r.converged)
    assert 150 < k_conv < 330                     # the cold start converges before the edits
    assert control.REASON_POWER_POSITIVE in reasons[:330]           # the law opened
    assert any(r.tam_sc_missing for r in res[330:338])
    assert reasons[333] == control.REASON_WATCHDOG
    assert any(r.tam_tet_missing for r in res[345:350])
    assert any(r.diverged for r in res[380:395])
    assert res[394].resets > res[379].resets      # the biased TAM reset the filter
    assert all(reasons[k] == control.REASON_GROUND for k in range(420, 440))
    assert not res[425].switch_closed and res[435].switch_closed
    assert reasons[460] == control.REASON_MODE and not res[460].switch_closed   # mode open
    assert reasons[480] == control.REASON_MODE and res[480].switch_closed       # passive
    assert res[590].resets == res[589].resets + 1  # the 700 s gap reinitialised


def test_the_bank_sequence_has_competing_hypotheses(lib):
    """In the ``bank`` run two branches start and the likelihood keeps the tether's."""
    rows = _rows("bank")
    banks = []
    res = replay(c_core.CFlightSoftware(FSWConfig()), rows, banks)
    acquiring = [k for k, b in enumerate(banks) if b[0] == 1]     # PHASE_ACQUIRING
    assert len(acquiring) >= 3 and sum(banks[0][4]) == 2, banks[:3]
    k = acquiring[-1] + 1
    assert abs(res[k].x_hat[1] - float(rows[k]["beta_rad"])) < math.radians(5)


def test_c_estimate_tracks_the_plant_truth(lib):
    """Independent of Python: while CONVERGED before the edits, the C estimate is within the
    band it claims (0.3 deg) of the plant's truth nearly always."""
    rows = _rows("active")[:330]
    res = replay(c_core.CFlightSoftware(FSWConfig()), rows)
    err = [max(abs(r.x_hat[0] - float(w["alpha_rad"])), abs(r.x_hat[1] - float(w["beta_rad"])))
           for r, w in zip(res, rows) if r.converged]
    assert len(err) > 50
    assert np.mean(np.array(err) < math.radians(0.3)) >= 0.95, max(err)


# ---- closed forms of the C model ---------------------------------------------------------
def _p(i_m_a=0.0, cfg=FSWConfig()):
    return model.make_params(cfg.omega0_resolved_rad_s, cfg.inertia_kg_m2, cfg.d_ed_m,
                             cfg.conductive_length_m, i_m_a)


def _propagate(lib, x, p, b, dt_s, n):
    out = np.empty(4)
    lib.fsw_rk4_propagate(np.ascontiguousarray(x, float), p, np.ascontiguousarray(b, float),
                          dt_s, n, out)
    return out


def _period_s(lib, x0, idx, dt_s=2.0):
    """Twice the time between the first two zero crossings of state ``idx``."""
    p, b = _p(), np.zeros(3)
    x, t, crossings = np.array(x0, float), 0.0, []
    while len(crossings) < 2:
        y = _propagate(lib, x, p, b, dt_s, 1)
        if x[idx] * y[idx] < 0:
            crossings.append(t + dt_s * x[idx] / (x[idx] - y[idx]))
        x, t = y, t + dt_s
    return 2.0 * (crossings[1] - crossings[0])


def test_small_oscillation_periods(lib):
    # Eq. 31 linearised: alpha_ddot = -3 w0^2 alpha, beta_ddot = -4 w0^2 beta
    t_in = _period_s(lib, [1e-3, 0, 0, 0], 0)
    t_out = _period_s(lib, [0, 1e-3, 0, 0], 1)
    assert t_in == pytest.approx(2 * math.pi / (math.sqrt(3) * W0), rel=1e-5)
    assert t_out == pytest.approx(2 * math.pi / (2 * W0), rel=1e-5)


def test_v_tilde_conserved_without_current(lib):
    x0 = np.array([0.6, -0.4, 0.5 * W0, -0.3 * W0])
    b = np.array([1e-5, 2e-5, -1.5e-5])
    x1 = _propagate(lib, x0, _p(0.0), b, 0.1, 60000)          # ~1 orbit
    v0, v1 = lib.fsw_v_tilde(x0, W0), lib.fsw_v_tilde(x1, W0)
    assert abs(v1 - v0) < 1e-9 * v0, (v0, v1)
    assert abs(x1[0] - x0[0]) > 0.1                             # it did librate


def test_v_tilde_rate_is_the_ed_power(lib):
    cfg = FSWConfig()
    p = _p(0.5)
    b = np.array([1.2e-5, 2.1e-5, -1.7e-5])
    x = np.array([0.3, 0.2, 0.4 * W0, -0.2 * W0])
    h = 0.5
    vp = lib.fsw_v_tilde(_propagate(lib, x, p, b, h, 1), W0)
    vm = lib.fsw_v_tilde(_propagate(lib, x, p, b, -h, 1), W0)
    rate = (vp - vm) / (2 * h)
    expected = 2 * lib.fsw_ed_power_w(x, p, b) / (cfg.inertia_kg_m2 * W0 ** 2)
    assert rate == pytest.approx(expected, rel=1e-6)


def test_jacobian_against_finite_differences(lib):
    p = _p(0.3)
    b = np.array([1.2e-5, 2.1e-5, -1.7e-5])
    x = np.array([0.3, -0.5, 0.4 * W0, -0.2 * W0])
    F = np.zeros((4, 4))
    lib.fsw_model_jacobian(x, p, b, F)
    for j in range(4):
        h = 1e-6 if j < 2 else 1e-9
        fp, fm, e = np.empty(4), np.empty(4), np.zeros(4)
        e[j] = h
        lib.fsw_model_f(x + e, p, b, fp)
        lib.fsw_model_f(x - e, p, b, fm)
        np.testing.assert_allclose(F[:, j], (fp - fm) / (2 * h), rtol=1e-6, atol=1e-12)


def test_ekf_building_blocks_equal_pythons(lib):
    rng = np.random.default_rng(7)
    cfg = FSWConfig()
    r2 = np.full(3, (50e-9) ** 2)
    for phi, n_iter in itertools.product((ekf.PHI_PAPER, ekf.PHI_SUBSTEP), (1, 3)):
        x = np.array([0.4, -0.3, 3e-4, -2e-4]) + rng.normal(0, 0.05, 4) * [1, 1, 1e-3, 1e-3]
        A = rng.normal(size=(4, 4))
        Y = A @ A.T + 4 * np.eye(4)
        b = np.array([1.2e-5, 2.1e-5, -1.7e-5])
        p = _p(0.05, cfg)
        xp, Yp = ekf.predict(x, Y, p, b, 1.0, 0.005, np.full(4, 1e-12), phi)
        xc, Yc = x.copy(), Y.copy()
        lib.fsw_ekf_predict(xc, Yc, p, b, 1.0, 0.005, np.full(4, 1e-12), phi)
        np.testing.assert_allclose(xc, xp, rtol=1e-13, atol=0)
        np.testing.assert_allclose(Yc, Yp, rtol=1e-10)
        z = ekf.h_meas(xp + [0.01, -0.02, 0, 0], b)
        innov_p, innov_c = np.zeros(3), np.zeros(3)
        xu, Yu, nis = ekf.update(xp, Yp, z, b, r2, r2, innov_p, n_iter)
        nis_c = lib.fsw_ekf_update(xc, Yc, z, b, r2, r2, n_iter, innov_c)
        np.testing.assert_allclose(xc, xu, rtol=1e-12)
        np.testing.assert_allclose(Yc, Yu, rtol=1e-10)
        assert nis_c == pytest.approx(nis, rel=1e-10)
        np.testing.assert_allclose(innov_c, innov_p, rtol=1e-12)


def test_law_truth_table_equals_control_law(lib):
    import ctypes
    reason = ctypes.c_int()
    for mode, health, ground, vt, pw, safe in itertools.product(
            range(3), range(3), (-1, 0, 1), (0.05, 0.2, math.nan), (-1.0, 1.0), (0, 1)):
        closed = lib.fsw_law(mode, vt, pw, health, 0.1, 0.0, safe, ground,
                             ctypes.byref(reason))
        assert (bool(closed), reason.value) == tuple(control.law(
            mode, vt, pw, health, 0.1, 0.0, bool(safe), ground)), (mode, health, ground, vt)


# ---- configuration --------------------------------------------------------------------
def test_config_defaults_are_fswconfigs(lib):
    import ctypes
    c = c_core.Config()
    lib.fsw_config_default(ctypes.byref(c))
    d = FSWConfig()
    codes = {"phi": {"paper": 0, "substep": 1}, "estimator": {"paper": 0, "robust": 1},
             "mode": control.MODE_CODES}
    for f in dataclasses.fields(FSWConfig):
        if f.name == "nvm_file":
            continue
        want = getattr(d, f.name)
        want = codes[f.name][want] if f.name in codes else want
        assert getattr(c, f.name) == want, f.name          # J, d_ED computed alike: equal
    assert c_core.omega0_rad_s(d) == d.omega0_resolved_rad_s
    assert c_core.omega0_rad_s(FSWConfig(orbit_alt_m=400e3)) == \
        FSWConfig(orbit_alt_m=400e3).omega0_resolved_rad_s


@pytest.mark.parametrize("key,value,rc", [
    ("no_such_key", "1", 1), ("step_s", "abc", 2), ("step_s", "", 2), ("safe_closed", "maybe", 2),
    ("mode", "sideways", 2), ("update_iterations", "2.5", 2), ("nvm_file", '"x.bin"', 3),
    ("nvm_file", '""', 0), ("mode", "'open'", 0), ("mode", '"passive"', 0),
    ("safe_closed", "open", 0), ("update_iterations", "3.0", 0), ("orbit_alt_m", " 4e5 ", 0)])
def test_config_set(lib, key, value, rc):
    import ctypes
    c = c_core.Config()
    lib.fsw_config_default(ctypes.byref(c))
    assert lib.fsw_config_set(ctypes.byref(c), key.encode(), value.encode()) == rc


@pytest.mark.parametrize("key,value", [("step_s", "2.0"), ("converged_exit_factor", "0.5"),
                                       ("orbit_alt_m", "50e3"), ("diverge_cycles", "0"),
                                       ("q", "-1"), ("nis_bound", "inf")])
def test_config_check_names_the_bad_field(lib, key, value):
    import ctypes
    c = c_core.Config()
    lib.fsw_config_default(ctypes.byref(c))
    assert lib.fsw_config_set(ctypes.byref(c), key.encode(), value.encode()) == 0
    bad = ctypes.c_char_p()
    assert lib.fsw_config_check(ctypes.byref(c), ctypes.byref(bad)) == 2
    assert bad.value.decode() == key
    with pytest.raises(Exception):                     # and Python refuses it too
        FSWConfig(**{key: float(value) if key != "diverge_cycles" else 0}).validate()


def test_no_heap_functions_linked(lib):
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm (binutils) to list the library's imports")
    out = subprocess.run([nm, "-D", "--undefined-only", str(c_core.LIBRARY)],
                         capture_output=True, text=True, check=True).stdout
    imported = {line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()}
    assert not imported & {"malloc", "calloc", "realloc", "free", "aligned_alloc"}, imported
    assert {"sin", "atan2"} <= imported                # it does import (the listing works)
