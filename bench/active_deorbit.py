"""The actively controlled deorbit (paper Sec. V, Fig. 11), compiled end to end.

``edt-bench deorbit --control active`` closes the loop offline: plant truth
(:mod:`bench.plant.simulator`), the two TAMs and the ammeter (:mod:`bench.plant.sensors`: the
same error model, noise, 2 nT / 0.05 mA LSB and range clip), the flight software's EKF
(:func:`firmware_sim.ekf.predict`) and its decision logic (:func:`firmware_sim.cycle.update_step`,
:func:`firmware_sim.cycle.decide` -> :func:`firmware_sim.control.law`: the very functions
``FlightSoftware.cycle`` and so ``edt-fsw`` call) -- all inside numba chunks of 0.25 day, with
a progress callback between chunks like the passive loop.  The estimator sees only the
simulated sensor readings, never the truth.

Per 1 s step, at plant time t (the order of ``run_deorbit(..., controller=FswController)``,
tested sample by sample in hil_tests/test_active_deorbit.py):

1. sensors: the field at the spacecraft (r - C_M u) in orbital and tether axes, TAM error model
   ``(1 + s) b + bias + sigma z``, quantised, clipped; ammeter on the cathode current held
   since the last decision;
2. the FSW cycle: predict over 1 s (from the second cycle on), update + NIS health, decide;
3. a changed decision re-evaluates the held current (switch open: none flows);
4. statistics (as the passive loop, libration tracked every step), decimated series;
5. one RK4 step of 1 s.  With ``field_per_stage=False`` (default) the field B from step 1's
   evaluation at the centre of mass is held over the four RK4 stages (one IGRF evaluation
   for the dynamics per step instead of four): over 1 s the spacecraft moves 7.5 km, B changes
   by ~3 * 7.5 / 6900 ~ 0.3 % in magnitude along the track -- the held field is a first-order
   error of ~0.15 % in the average of the ED force over the step, which alternates in sign
   around the orbit; the measured effect on a 2 h arc is in the test and docs/estimator.md.
   ``field_per_stage=True`` re-evaluates B at each stage exactly as the plant does.

Seed rule: the sensor noise is ``numpy.random.default_rng(seed).standard_normal((n, 7))``
drawn chunk by chunk, per step in the order spacecraft TAM (3), tether TAM (3), ammeter (1) --
the same stream as ``Plant(seed=seed)``'s ``Sensors`` uses in the Python path, so both engines
see the same noise for the same seed.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.deorbit_stats import (ST_STEPS, ST_STOPPED, DeorbitResult, accumulate,
                                       close_block, deorbit_summary, new_series, new_stats,
                                       report_progress, series_dict, store_row,
                                       track_libration)
from bench.plant.kernels import (electrodynamics, rk4_field_held, rk4_held_current,
                                 sensor_field_nt)
from bench.plant.libration import angles_from_state, mean_motion_rad_s, v_tilde
from bench.plant.parameters import P_CM, Environment, InitialState, SystemParams
from bench.plant.sensors import SensorConfig
from bench.wire_format import sensor_config
from firmware_sim import control, cycle, ekf, model
from firmware_sim.config import ConfigError, FSWConfig

OFFLINE_STEP_S = 0.1
EXTRA_COLS = ("v_tilde_est", "reason", "alpha_est_rad", "beta_est_rad")
CHUNK_S = 21600                     # steps per compiled chunk (0.25 day at 1 s)

# indices of the FSW state arrays carried between chunks
I_UPDATES, I_HIGH, I_DIVERGED, I_RESETS, I_CLOSED, I_CYCLES, I_OPEN, I_HAS_PREV = range(8)
F_IM, F_IM_POWER = range(2)
# FSW configuration arrays
C_STEP, C_NIS, C_RATE_SIG, C_VTH, C_PTH, C_P0INV, C_IM_RATIO = range(7)
K_NITER, K_DIVERGE, K_RESET, K_WARMUP, K_MODE, K_SAFE, K_PHI = range(7)
# sensor configuration array
S_SIG, S_LSB, S_RANGE, S_ISIG, S_ILSB, S_IRANGE = range(6)       # then 4 x 3 bias/scale


@numba.njit(cache=True)
def _tam(b_nt, z, sigma, lsb, rng_nt, bias, scale):
    """One TAM reading (sensors.tam_reading without the status): nT."""
    out = np.empty(3)
    for k in range(3):
        x = (1.0 + scale[k]) * b_nt[k] + bias[k] + sigma * z[k]
        q = np.rint(x / lsb) * lsb              # half to even, like Python's round()
        out[k] = min(max(q, -rng_nt), rng_nt)
    return out


@numba.njit(cache=True)
def _active_chunk(t, y, n_steps, dec_every, alt_end_m, field_per_stage, pp, g, h, nmax, gmst0,
                  ut0_h, ion, noise, sens, x, Y, fp, b_hold, fst, ist, reasons, q_diag, r_sc,
                  r_tet, innov, fcfg, icfg, acc, out, out_x, n_out):
    """Up to ``n_steps`` one-second steps of the closed loop; ``acc`` as in
    ``bench.plant.deorbit_stats`` (``ST_*``); the FSW state (x, Y, b_hold, fst, ist, reasons)
    is updated in place.  Returns (t, y, n_out)."""
    c_m = pp[P_CM]
    for k in range(n_steps):
        closed_prev = ist[I_CLOSED] == 1
        el, b0 = electrodynamics(t, y, closed_prev, pp, g, h, nmax, gmst0, ut0_h, ion)
        r = y[0:3]
        v = y[3:6]
        u = y[6:9]
        a_, b_, ad_, bd_ = angles_from_state(r, v, u, y[9:12])
        # 1. sensors (kernels.sensor_field_nt + sensors.py)
        b_orb, b_tet = sensor_field_nt(t, y, a_, b_, c_m, g, h, nmax, gmst0)
        z = noise[k]
        sc_nt = _tam(b_orb, z[0:3], sens[S_SIG], sens[S_LSB], sens[S_RANGE], sens[6:9],
                     sens[12:15])
        tet_nt = _tam(b_tet, z[3:6], sens[S_SIG], sens[S_LSB], sens[S_RANGE], sens[9:12],
                      sens[15:18])
        cur = el[2] + sens[S_ISIG] * z[6]
        cur = min(max(np.rint(cur / sens[S_ILSB]) * sens[S_ILSB], 0.0), sens[S_IRANGE])
        # 2. the FSW cycle (firmware_sim.cycle.FlightSoftware.cycle, all readings present)
        ist[I_CYCLES] += 1
        if ist[I_HAS_PREV] == 1:
            fp[model.P_IM] = fst[F_IM]
            xp, Yp = ekf.predict(x, Y, fp, b_hold, 1.0, fcfg[C_STEP], q_diag, icfg[K_PHI])
            x[:] = xp
            Y[:, :] = Yp
        ist[I_HAS_PREV] = 1
        b_sc_t = sc_nt * 1e-9
        b_tet_t = tet_nt * 1e-9
        xn, Yn, nis, updated, high, diverged, do_reset = cycle.update_step(
            x, Y, b_tet_t, b_sc_t, r_sc, r_tet, innov, icfg[K_NITER], ist[I_HIGH],
            fcfg[C_NIS], icfg[K_DIVERGE], icfg[K_RESET])
        ist[I_HIGH] = high
        if updated:
            x[:] = xn
            Y[:, :] = Yn
            ist[I_UPDATES] += 1
            ist[I_DIVERGED] = 1 if diverged else 0
        if do_reset:
            ist[I_RESETS] += 1
            x[:] = 0.0
            Y[:, :] = np.eye(4) * fcfg[C_P0INV]
            ist[I_UPDATES] = 0
            ist[I_HIGH] = 0
            ist[I_DIVERGED] = 0
        b_hold[:] = b_sc_t
        fst[F_IM] = max(cur, 0.0) * fcfg[C_IM_RATIO]
        if fst[F_IM] > 1e-6:
            fst[F_IM_POWER] = fst[F_IM]
        closed, reason, vt_est, _power, _healthy = cycle.decide(
            x, Y, fp, b_hold, fst[F_IM_POWER], ist[I_UPDATES], ist[I_DIVERGED] == 1, False,
            False, icfg[K_WARMUP], fcfg[C_RATE_SIG], icfg[K_MODE], fcfg[C_VTH], fcfg[C_PTH],
            icfg[K_SAFE] == 1, control.GROUND_NONE)
        reasons[reason] += 1
        if not closed:
            ist[I_OPEN] += 1
        # 3. the switch acts from this step on
        if closed != closed_prev:
            ist[I_CLOSED] = 1 if closed else 0
            el, b0 = electrodynamics(t, y, closed, pp, g, h, nmax, gmst0, ut0_h, ion)
        # 4. statistics
        rn = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        alt = rn - C.R_EARTH_M
        accumulate(acc, t, 1.0, alt, el, alt_end_m)
        vt = v_tilde(a_, b_, ad_, bd_, mean_motion_rad_s(r))
        track_libration(acc, t, a_, b_, vt)
        if int(acc[ST_STEPS]) % dec_every == 0 and n_out < out.shape[0]:
            store_row(out[n_out], t, alt, a_, b_, ad_, bd_, vt, el, closed)
            ox = out_x[n_out]
            ox[0] = vt_est
            ox[1] = reason
            ox[2] = x[0]
            ox[3] = x[1]
            n_out += 1
        # 5. the plant over the next second
        if field_per_stage:
            y = rk4_held_current(t, y, 1.0, el[3], el[4] - c_m, pp, g, h, nmax, gmst0, b0)
        else:
            y = rk4_field_held(y, 1.0, el[3], el[4] - c_m, pp, b0)
        t += 1.0
        acc[ST_STEPS] += 1.0
        if close_block(acc, t, alt_end_m):
            break
    return t, y, n_out


def _no_clock():
    return 0.0


def fsw_config(step_s=OFFLINE_STEP_S, **overrides) -> FSWConfig:
    """The FSW configuration of an offline run (BenchError naming the bad field)."""
    try:
        return FSWConfig(step_s=step_s, **overrides).validate("active control")
    except (ConfigError, TypeError) as exc:
        raise BenchError(f"active control: {exc}") from None


def _sensor_vector(s: SensorConfig) -> np.ndarray:
    s.validate()
    if s.tam_sc_selftest_fail or s.tam_tet_selftest_fail or s.cathode_fault:
        raise BenchError("active deorbit (compiled): injected sensor faults are not modelled "
                         "here; use --active-engine python (the FSW ignores the status)")
    f = s.reading
    if f is None:
        raise BenchError("active deorbit (compiled): the sensors need the bus's reading format "
                         "(bench.wire_format.sensor_config)")
    return np.concatenate([[s.tam_sigma_nt, f.tam_lsb_nt, f.tam_range_nt, s.current_sigma_a,
                            f.current_lsb_a, f.current_range_a],
                           np.asarray(s.tam_sc_bias_nt, float), np.asarray(s.tam_tet_bias_nt, float),
                           np.asarray(s.tam_sc_scale_err, float),
                           np.asarray(s.tam_tet_scale_err, float)])


def run_active_deorbit(system=None, environment=None, initial=None, config=None,
                       sensors=None, seed=0, alt_end_m=C.ALT_END_M, decimate_s=60.0,
                       max_days=400.0, progress=None, clock=None, field_per_stage=False):
    """The closed-loop deorbit with the FSW's EKF and switch law on simulated sensors.

    Parameters
    ----------
    system, environment, initial
        As :func:`bench.plant.simulator.run_deorbit`.
    config : firmware_sim.config.FSWConfig or None
        The flight software's configuration (None -> :func:`fsw_config`: EKF step 0.1 s, the
        paper's thresholds, mode ``active``; ``mode="passive"`` keeps the circuit closed).
    sensors : SensorConfig or None
        Sensor error model with the bus's reading format (None -> ``sensor_config()``: 50 nT
        TAMs, the DBC's 2 nT / 0.05 mA LSBs and ranges).
    seed : int
        Sensor noise seed (module doc: the same stream as the Python path's).
    alt_end_m, decimate_s, max_days, progress, clock
        As :func:`bench.plant.simulator.run_deorbit` (progress after each 0.25 day chunk).
    field_per_stage : bool
        Re-evaluate B at each RK4 stage (the plant's own rule) instead of once per 1 s step.

    Returns
    -------
    DeorbitResult
        The passive run's summary keys plus ``switch_open_fraction``, ``fsw_cycles``,
        ``fsw_reasons`` (counts by reason name), ``fsw_filter_resets``, ``fsw_step_s``,
        ``fsw_mode``, the thresholds, ``engine`` and ``field_per_stage``; the series has
        :data:`bench.plant.simulator.OUT_COLS` plus :data:`EXTRA_COLS`.
    """
    clock = clock if clock is not None else _no_clock
    sysp = SystemParams.from_system(system)
    env = environment if environment is not None else Environment.build()
    init = initial if initial is not None else InitialState()
    cfg = config if config is not None else fsw_config()
    try:
        cfg.validate("active control")
    except ConfigError as exc:
        raise BenchError(str(exc)) from None
    sens = _sensor_vector(sensors if sensors is not None else sensor_config())
    for name, val in (("decimate_s", decimate_s), ("max_days", max_days)):
        if not (math.isfinite(val) and val > 0):
            raise BenchError(f"active deorbit: {name} must be a finite value > 0 (got {val!r})")
    if not (0.0 < alt_end_m < init.alt_m):
        raise BenchError(f"active deorbit: the end altitude must be between 0 and the start "
                         f"altitude {init.alt_m / 1e3:g} km (got {alt_end_m / 1e3:g} km)")
    try:
        seed = int(seed)
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise BenchError(f"active deorbit: seed must be an integer >= 0 (got {seed!r})") from None
    pp = sysp.vector()
    kargs = env.kernel_args()
    y = init.vector()
    t = 0.0
    # FSW state and configuration (FlightSoftware.__init__)
    x = np.zeros(4)
    Y = np.eye(4) * cfg.p0_inv
    fp = model.make_params(cfg.omega0, cfg.inertia_kg_m2, cfg.d_ed_m, cfg.conductive_length_m)
    b_hold = np.zeros(3)
    fst = np.array([0.0, cfg.current_ref_a * cfg.im_over_icathode])
    ist = np.zeros(8, dtype=np.int64)
    ist[I_CLOSED] = 1                              # the switch starts closed
    reasons = np.zeros(len(control.REASON_NAMES), dtype=np.int64)
    q_diag = np.full(4, cfg.q)
    r_sc = np.full(3, (cfg.sigma_tam_sc_nt * 1e-9) ** 2)
    r_tet = np.full(3, (cfg.sigma_tam_tet_nt * 1e-9) ** 2)
    innov = np.zeros(3)
    fcfg = np.array([cfg.step_s, cfg.nis_bound, cfg.rate_sigma_max_rad_s, cfg.v_tilde_threshold,
                     cfg.power_threshold_w, cfg.p0_inv, cfg.im_over_icathode])
    icfg = np.array([cfg.update_iterations, cfg.diverge_cycles, cfg.reset_cycles,
                     cfg.warmup_cycles, control.MODE_CODES[cfg.mode], int(cfg.safe_closed),
                     ekf.PHI_PAPER if cfg.phi == "paper" else ekf.PHI_SUBSTEP], dtype=np.int64)
    # run statistics (as run_deorbit)
    dec_every = max(1, int(round(decimate_s)))
    n_max = int(math.ceil(max_days * 86400.0 - 1e-9))
    out = new_series(n_max, dec_every)
    out_x = np.zeros((out.shape[0], len(EXTRA_COLS)))
    r0 = float(np.linalg.norm(y[0:3]))
    acc = new_stats(r0)
    a_start, a_end = r0, C.R_EARTH_M + alt_end_m
    n_out = 0
    steps = 0
    wall0 = clock()
    while steps < n_max and acc[ST_STOPPED] == 0.0:
        n = min(CHUNK_S, n_max - steps)
        noise = rng.standard_normal((n, 7))
        t, y, n_out = _active_chunk(t, y, n, dec_every, alt_end_m, bool(field_per_stage), pp,
                                    *kargs, noise, sens, x, Y, fp, b_hold, fst, ist, reasons,
                                    q_diag, r_sc, r_tet, innov, fcfg, icfg, acc, out, out_x,
                                    n_out)
        steps = int(acc[ST_STEPS])
        if not np.all(np.isfinite(y)):
            raise BenchError(f"active deorbit: the plant state became non-finite at day "
                             f"{t / 86400:.2f}")
        if progress is not None:
            report_progress(progress, acc, init, a_start, a_end, t, clock() - wall0)
    wall = clock() - wall0
    series = series_dict(out, n_out)
    series.update(series_dict(out_x, n_out, EXTRA_COLS))
    summary = deorbit_summary(sysp, init, alt_end_m, t, y, acc, wall, 1.0, steps)
    cycles = int(ist[I_CYCLES])
    summary.update({
        "switch_open_fraction": ist[I_OPEN] / cycles if cycles else 0.0,
        "fsw_cycles": cycles,
        "fsw_reasons": {control.REASON_NAMES[i]: int(n) for i, n in enumerate(reasons) if n},
        "fsw_filter_resets": int(ist[I_RESETS]),
        "fsw_step_s": cfg.step_s,
        "fsw_mode": cfg.mode,
        "fsw_v_tilde_threshold": cfg.v_tilde_threshold,
        "fsw_power_threshold_w": cfg.power_threshold_w,
        "engine": "compiled",
        "field_per_stage": bool(field_per_stage),
        "sensor_seed": seed,
    })
    return DeorbitResult(summary, series)
