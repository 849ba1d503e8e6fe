"""The one flight-software step (firmware_sim.step): single-sample branches, the STATUS rule,
cold start and restart on the plant's truth, and the three paths that run it.

The three paths -- ``edt-fsw`` (FswNode fed CAN frames through the codec), the Monte Carlo
(``mc_kernels.fsw_over_inputs``) and the compiled active deorbit (``active_kernels``) -- are
driven with one input sequence: the readings the active deorbit's own sensors produced, which
it records with ``trace_steps``.  They must give the same estimates and commands to the bit.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from firmware_sim import acquisition, control, ekf, step
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import FlightSoftware


def test_branches_contain_the_truth_and_both_fit_the_sample():
    """Eqs. 19-20 solved in closed form: for exact readings one branch is the tether and both
    reproduce the tether TAM (checked through ekf.rts, the filter's own R^TS)."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        a, b = rng.uniform(-1.5, 1.5, 2)
        b_sat = rng.normal(0.0, 3e4, 3)
        b_tet = ekf.rts(a, b) @ b_sat
        br = acquisition.branches(b_sat, b_tet, 0.0)
        assert np.min(np.abs(br - [a, b]).max(axis=1)) < 1e-7
        for alpha, beta in br:
            # |b| ~ 5e4 nT; 1e-6 nT is rounding of the trigonometry
            np.testing.assert_allclose(ekf.rts(alpha, beta) @ b_sat, b_tet, atol=1e-6)


def test_branches_near_the_meeting_point_are_spread_to_the_noise_limit():
    """Where |b_tet[1]| = rho the two branches meet at alpha = -phi; the pair is then spread to
    +- sqrt(2 sigma_c) so both sides of the unobserved direction are carried."""
    b_sat = np.array([8000.0, 20000.0, 9000.0])
    phi = math.atan2(b_sat[0], b_sat[1])
    b_tet = ekf.rts(-phi, 0.1) @ b_sat                 # exactly at the meeting point
    r2 = np.full(3, (50e-9) ** 2)
    half = acquisition.half_separation_min(b_sat * 1e-9, r2, r2)
    # sigma_c = sqrt(sigma_tet^2 + sigma_sc^2) / rho (numerator and rho both noisy)
    rho = math.hypot(b_sat[0], b_sat[1])
    assert half == pytest.approx(math.sqrt(2 * math.sqrt(2) * 50.0 / rho), rel=1e-12)
    br = acquisition.branches(b_sat, b_tet, half)
    assert sorted(br[:, 0]) == pytest.approx(sorted([-phi - half, -phi + half]), abs=1e-12)


def test_seeds_are_the_plausible_branches_only():
    """Outside the joint's range or above the tumbling energy (potential part of Vtilde >= 3)
    no hypothesis is started."""
    assert acquisition.plausible_seed(0.3, -0.2)
    assert not acquisition.plausible_seed(0.3, 1.7)                  # |beta| > 90 deg
    assert not acquisition.plausible_seed(math.radians(-50), math.radians(-70))   # 3.7 > 3


def _pair(a=0.2, b=-0.1, u=0.3):
    b_sat = 3e4 * np.array([math.cos(u), math.sin(u) * 0.9, 0.4])
    return b_sat, ekf.rts(a, b) @ b_sat


def test_status_not_valid_counts_as_missing_inside_the_step():
    """A SATURATED or SELFTEST_FAIL TAM is not used (predict only) and, after silent_cycles,
    flags the TAM missing and gives WATCHDOG -- in the step, so every path has the rule."""
    cfg = FSWConfig()
    fsw = FlightSoftware(cfg)
    sc, tet = _pair()
    r = fsw.cycle(0.0, sc, tet, 50.0)
    assert r.updated and not r.converged and r.reason == control.REASON_ACQUIRING
    for k in range(1, cfg.silent_cycles + 1):
        r = fsw.cycle(float(k), sc, tet, 50.0, tet_status=1)          # SATURATED
        assert not r.updated and math.isnan(r.nis)
    assert r.tam_tet_missing and not r.tam_sc_missing and r.reason == control.REASON_WATCHDOG
    r = fsw.cycle(10.0, sc, tet, 50.0, sc_status=2)                    # SELFTEST_FAIL
    assert not r.updated


def test_nothing_before_the_first_pair_and_reset_empties_the_bank():
    fsw = FlightSoftware()
    r = fsw.cycle(0.0, None, None, None)
    assert not r.updated and not r.converged and np.array_equal(r.x_hat, np.zeros(4))
    assert r.reason == control.REASON_ACQUIRING and r.switch_closed
    sc, tet = _pair()
    r = fsw.cycle(1.0, sc, tet, 50.0)
    assert r.updated and abs(r.x_hat[0] - 0.2) < 1e-3 and abs(r.x_hat[1] + 0.1) < 1e-3
    r = fsw.cycle(1000.0, sc, tet, 50.0)                 # gap > max_gap_s: reinitialised
    assert fsw.resets == 1 and r.updated                 # ... and seeded again by this sample


# ---------------------------------------------------------------- cold start on the plant
@pytest.fixture(scope="module")
def campaign():
    """16 runs x 400 s of the Table 1 setup (plant truth, 50 nT TAMs) with both estimators,
    and the Cramer-Rao floor of the truth criterion."""
    from bench.studies import mc_stats as S
    from bench.studies import montecarlo as mc
    out = {}
    for est in ("robust", "paper"):
        cfg = mc.MonteCarloConfig(runs=16, duration_s=400.0, seed=7, skip_s=100.0,
                                  fsw=FSWConfig(estimator=est))
        r = mc.simulate_runs(cfg, range(16))
        err = S.angle_errors(r["truth"], r["est"])
        out[est] = (r, err, S.convergence_time_s(err))
    crlb = mc.crlb_sigma_rad(cfg, out["robust"][0]["truth"], out["robust"][0]["meas"])
    out["crlb_2sigma_s"] = S._settle_time_s(np.all(2 * crlb < S.BAND_RAD, axis=-1))
    return out


def test_robust_start_never_locks_wrong_and_converges_at_the_physical_floor(campaign):
    """From the paper's whole initial-state distribution: no run is on a wrong solution after
    60 s (errors < 2 deg), every run converges (truth band) no later than 60 s after the
    Cramer-Rao floor (2-sigma of the optimal estimator inside the band) allows, the FSW
    declares convergence in every run, and never while the truth is outside the band."""
    from bench.studies import mc_stats as S
    r, err, conv = campaign["robust"]
    assert np.all(np.abs(np.degrees(err[:, 60:, :2])) < 2.0)
    floor = np.nan_to_num(campaign["crlb_2sigma_s"], nan=400.0)
    assert np.all(conv <= np.maximum(floor, 0.0) + 60.0), (conv, floor)
    assert np.all(r["converged"][:, -1])
    assert not np.any(r["converged"] & ~S.inside_band(err))
    # until CONVERGED the law holds the safe state (closed) with reason ACQUIRING or WATCHDOG
    early = ~r["converged"]
    assert np.all(r["closed"][early])
    assert set(np.unique(r["reason"][early])) <= {control.REASON_ACQUIRING,
                                                  control.REASON_WATCHDOG}


def test_paper_start_locks_wrong_on_this_campaign_and_robust_does_not(campaign):
    """Seed 7, run 2 (alpha0 = -12 deg, beta0 = +18 deg): the paper's single linearisation at
    x0 = 0 puts it on a wrong solution (measured: 46 deg, 2.9 deg/s off between 100 and
    200 s); the robust start is within 0.34 deg there (a weakly observable geometry: its
    Cramer-Rao floor is 173 s, so it converges only at 105 s)."""
    _, err_p, _ = campaign["paper"]
    _, err_r, _ = campaign["robust"]
    assert np.degrees(np.abs(err_p[2, 100:200, :2])).max() > 10.0
    assert np.degrees(np.abs(err_r[2, 100:200, :2])).max() < 1.0


def test_restart_mid_run_reconverges(campaign):
    """edt-fsw restarted in the middle of a run (a new FlightSoftware at t = 150 s): the
    restarted filter is on the right solution (no error > 2 deg after 60 s) and declares
    convergence within 120 s in every run of the campaign whose Cramer-Rao floor allows it
    (the measured distribution, 300 runs x 3 restart times, is in docs/estimator.md)."""
    from bench.studies import mc_kernels as K
    from bench.studies import mc_stats as S
    r, _, _ = campaign["robust"]
    cfg = step.make_config(FSWConfig())
    t0 = 150
    for i in range(r["truth"].shape[0]):
        n = r["truth"].shape[1] - t0
        est, nis = np.zeros((n, 4)), np.zeros(n)
        flags = np.zeros((n, K.N_FLAGS), dtype=np.int64)
        K.fsw_over_inputs(step.new_state(cfg), cfg, np.ascontiguousarray(r["meas"][i, t0:]),
                          est, nis, flags)
        err = S.angle_errors(r["truth"][i, t0:], est)
        assert np.all(np.abs(np.degrees(err[60:, :2])) < 2.0), i
        conv = flags[:, K.F_CONVERGED].astype(bool)
        assert conv[:120].any(), i


# ---------------------------------------------------------------- the three paths
def _bus_node():
    """FswNode on a recording fake bus: what edt-fsw computes and sends, in-process."""
    from firmware_sim.node import FswNode
    from protocols.codec import Codec

    class Bus:
        def __init__(self):
            self.sent = []

        def send(self, msg):
            self.sent.append(msg)

    codec = Codec(key=bytes(32))   # EDT_SWITCH_CMD is authenticated (protocols/secoc.py)
    return FswNode(FlightSoftware(FSWConfig(step_s=0.1, v_tilde_threshold=0.01)), codec,
                   Bus()), codec


def _frames(codec, row, k):
    t, sc, sc_st, tet, tet_st, cur = row[0], row[1:4], row[4], row[5:8], row[8], row[9]
    return [codec.encode("TAM_SC", BX=sc[0], BY=sc[1], BZ=sc[2], STATUS=int(sc_st)),
            codec.encode("TAM_TETHER", BX=tet[0], BY=tet[1], BZ=tet[2], STATUS=int(tet_st)),
            codec.encode("EDT_HK", CURRENT=cur, SWITCH_STATE=1, WATCHDOG=0, CATHODE=1,
                         DEPLOYED_LEN=2400.0),
            codec.encode("SIM_TIME", SIM_TIME_MS=int(round(t * 1000)), STEP=k % 65536)]


def test_three_paths_one_input_sequence_bit_identical():
    """The active deorbit's own readings (2 h arc that converges and then switches: Vtilde_th
    0.01 on a 10 deg / 5 deg libration) through the edt-fsw node (CAN frames through the
    codec and the receiver) and through the Monte Carlo's FSW loop: the same estimate and the
    same command at every step, to the last bit, and the same frames on the bus."""
    from bench.plant import simulator as S
    from bench.studies import active_kernels as AK
    from bench.studies import mc_kernels as MK
    from bench.studies.active_deorbit import fsw_config, run_active_deorbit
    from protocols.receiver import Receiver

    env = S.Environment.build(ionosphere="constant", ne_m3=5e11, progress=False)
    init = S.InitialState(alpha_rad=math.radians(10.0), beta_rad=math.radians(5.0))
    n = 7200
    res = run_active_deorbit(None, env, init, fsw_config(step_s=0.1, v_tilde_threshold=0.01),
                             seed=5, max_days=n / 86400.0, trace_steps=n)
    tr = res.trace
    col = {c: j for j, c in enumerate(AK.TRACE_COLS)}
    assert tr.shape == (n, len(AK.TRACE_COLS))
    closed = tr[:, col["closed"]]
    assert np.any(tr[:, col["converged"]] == 1) and np.any(closed == 0) and np.any(closed == 1)
    assert np.all(tr[:, col["sc_status"]] == 0) and np.all(tr[:, col["tet_status"]] == 0)
    x_cols = [col[c] for c in ("alpha_est_rad", "beta_est_rad", "alpha_rate_est_rad_s",
                               "beta_rate_est_rad_s")]
    # path 2: edt-fsw's node, fed frames
    node, codec = _bus_node()
    rx = Receiver(codec)
    for k in range(n):
        for m in _frames(codec, tr[k], k):
            node.on_frame(rx.feed(m), time.perf_counter_ns())
        s = node.fsw.state[0]
        np.testing.assert_array_equal(s["x"], tr[k, x_cols], err_msg=f"step {k}")
        assert (s["closed"], s["reason"], s["converged"]) == tuple(tr[k, [col["closed"],
                                                                          col["reason"],
                                                                          col["converged"]]])
    cmds = [codec.decode(m).signals for m in node.bus.sent
            if m.arbitration_id == codec.frame_id("EDT_SWITCH_CMD")]
    assert [c["SWITCH_CMD"] for c in cmds] == closed.astype(int).tolist()
    assert [c["REASON"] for c in cmds] == tr[:, col["reason"]].astype(int).tolist()
    # path 3: the Monte Carlo's FSW loop over the same readings (t = k, all VALID)
    meas = np.zeros((n, MK.N_MEAS))
    meas[:, MK.M_SC] = tr[:, 1:4]
    meas[:, MK.M_TET] = tr[:, 5:8]
    meas[:, MK.M_CURRENT_MA] = tr[:, col["current_ma"]]
    assert np.array_equal(tr[:, col["t_s"]], np.arange(n, dtype=float))
    cfg = step.make_config(fsw_config(step_s=0.1, v_tilde_threshold=0.01))
    est, nis = np.zeros((n, 4)), np.zeros(n)
    flags = np.zeros((n, MK.N_FLAGS), dtype=np.int64)
    MK.fsw_over_inputs(step.new_state(cfg), cfg, meas, est, nis, flags)
    np.testing.assert_array_equal(est, tr[:, x_cols])
    np.testing.assert_array_equal(flags[:, MK.F_CLOSED], closed)
    np.testing.assert_array_equal(flags[:, MK.F_REASON], tr[:, col["reason"]])
    np.testing.assert_array_equal(flags[:, MK.F_CONVERGED], tr[:, col["converged"]])
