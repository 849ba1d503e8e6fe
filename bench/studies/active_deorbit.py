"""The actively controlled deorbit (paper Sec. V, Fig. 11), compiled end to end.

``edt-bench deorbit --control active`` closes the loop offline: plant truth
(:mod:`bench.plant.kernels`), the two TAMs and the ammeter (:mod:`bench.plant.sensors`: the same
error model, noise, 2 nT / 0.05 mA LSB, range clip and STATUS), and the flight software's one
step (:func:`firmware_sim.step.fsw_step`, the code ``edt-fsw`` runs: estimator, health, law)
-- all inside numba chunks of 0.25 day (:func:`bench.studies.active_kernels.active_chunk`),
with a progress callback between chunks like the passive loop.  The estimator sees only the
simulated sensor readings, never the truth.

Seed rule: the sensor noise is ``numpy.random.default_rng(seed).standard_normal((n, 7))``
drawn chunk by chunk, per step in the order spacecraft TAM (3), tether TAM (3), ammeter (1) --
the same stream as ``Plant(seed=seed)``'s ``Sensors`` uses in the Python path, so both engines
see the same noise for the same seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.deorbit import check_run
from bench.plant.deorbit_stats import (ST_STEPS, ST_STOPPED, DeorbitResult, deorbit_summary,
                                       new_series, new_stats, no_clock, report_progress,
                                       series_dict)
from bench.plant.parameters import Environment, InitialState, SystemParams
from bench.plant.sensors import SensorConfig
from bench.studies import active_kernels as K
from bench.wire_format import sensor_config, signal_spec
from firmware_sim import control, step
from firmware_sim.config import ConfigError, FSWConfig

OFFLINE_STEP_S = 0.1        # the EKF's RK4 step offline (docs/estimator.md, section 6)
CHUNK_S = 21600             # steps per compiled chunk (0.25 day at 1 s)


@dataclass
class ActiveDeorbitResult(DeorbitResult):
    """A deorbit result plus the FSW trace of the first steps (``trace_steps``)."""

    trace: np.ndarray = field(default_factory=lambda: np.zeros((0, len(K.TRACE_COLS))),
                              repr=False)


def fsw_config(step_s=OFFLINE_STEP_S, **overrides) -> FSWConfig:
    """The FSW configuration of an offline run (BenchError naming the bad field)."""
    try:
        return FSWConfig(step_s=step_s, **overrides).validate("active control")
    except (ConfigError, TypeError) as exc:
        raise BenchError(f"active control: {exc}") from None


def current_lsb_ma() -> float:
    """EDT_HK.CURRENT's LSB (mA) from the DBC: the resolution the FSW receives."""
    from protocols.codec import Codec

    return signal_spec(Codec(), "EDT_HK", "CURRENT").scale


def sensor_vector(s: SensorConfig) -> np.ndarray:
    """The sensor model as the compiled loop's vector (:data:`active_kernels.S_SIG` ...);
    without a reading format (``s.reading`` None) the LSBs and ranges are 0: not quantised,
    not clipped (:func:`bench.plant.sensors.tam_quantise`)."""
    s.validate()
    f = s.reading
    v = np.zeros(K.N_SENS)
    v[[K.S_SIG, K.S_ISIG]] = s.tam_sigma_nt, s.current_sigma_a
    if f is not None:
        v[[K.S_LSB, K.S_RANGE, K.S_ILSB, K.S_IRANGE]] = (f.tam_lsb_nt, f.tam_range_nt,
                                                         f.current_lsb_a, f.current_range_a)
    v[K.S_ILSB_MA] = current_lsb_ma()
    v[K.S_SC_FAIL] = float(s.tam_sc_selftest_fail)
    v[K.S_TET_FAIL] = float(s.tam_tet_selftest_fail)
    v[K.S_SC_BIAS] = np.asarray(s.tam_sc_bias_nt, float)
    v[K.S_TET_BIAS] = np.asarray(s.tam_tet_bias_nt, float)
    v[K.S_SC_SCALE] = np.asarray(s.tam_sc_scale_err, float)
    v[K.S_TET_SCALE] = np.asarray(s.tam_tet_scale_err, float)
    return v


def _checked(init, config, sensors, seed, alt_end_m, decimate_s, max_days):
    """Validated (FSW configuration, sensor vector, rng) of a run, or a BenchError."""
    cfg = config if config is not None else fsw_config()
    try:
        cfg.validate("active control")
    except ConfigError as exc:
        raise BenchError(str(exc)) from None
    sens = sensor_vector(sensors if sensors is not None else sensor_config())
    check_run("active deorbit", init, alt_end_m, decimate_s=decimate_s, max_days=max_days)
    try:
        rng = np.random.default_rng(int(seed))
    except (TypeError, ValueError):
        raise BenchError(f"active deorbit: seed must be an integer >= 0 (got {seed!r})") from None
    return cfg, sens, rng


def _fsw_summary(cfg: FSWConfig, loop, st) -> dict:
    """The controller's figures of a run (the keys of FswController.summary)."""
    cycles = int(st["cycles"][0])
    reasons = loop[K.L_REASONS:]
    return {
        "switch_open_fraction": loop[K.L_OPEN] / cycles if cycles else 0.0,
        "fsw_cycles": cycles,
        "fsw_reasons": {control.REASON_NAMES[i]: int(n) for i, n in enumerate(reasons) if n},
        "fsw_filter_resets": int(st["resets"][0]),
        "fsw_estimator": cfg.estimator,
        "fsw_step_s": cfg.step_s,
        "fsw_mode": cfg.mode,
        "fsw_v_tilde_threshold": cfg.v_tilde_threshold,
        "fsw_power_threshold_w": cfg.power_threshold_w,
    }


def _run_chunks(y, n_max, run, plant, fsw, sensors, outputs, report):
    """The compiled chunks until the end altitude or ``n_max`` steps: (t, y, n_out, steps).

    run = (decimate_every, alt_end_m, field_per_stage); sensors = (sensor vector, rng): each
    chunk draws its own standard normals (module doc, seed rule); ``report(t)`` after each."""
    stats = outputs[0]
    sens, rng = sensors
    t, n_out, steps = 0.0, 0, 0
    while steps < n_max and stats[ST_STOPPED] == 0.0:
        n = min(CHUNK_S, n_max - steps)
        t, y, n_out = K.active_chunk(t, y, n_out, (n, *run), plant, fsw,
                                     (sens, rng.standard_normal((n, 7))), outputs)
        steps = int(stats[ST_STEPS])
        if not np.all(np.isfinite(y)):
            raise BenchError(f"active deorbit: the plant state became non-finite at day "
                             f"{t / 86400:.2f}")
        report(t)
    return t, y, n_out, steps


# 13 parameters: run_deorbit's (system .. clock) plus the engine's three options.
def run_active_deorbit(system=None, environment=None, initial=None, config=None,
                       sensors=None, seed=0, alt_end_m=C.ALT_END_M, decimate_s=60.0,
                       max_days=400.0, progress=None, clock=None, field_per_stage=False,
                       trace_steps=0):
    """The closed-loop deorbit with the FSW's step on simulated sensors.

    Parameters
    ----------
    system, environment, initial
        As :func:`bench.plant.deorbit.run_deorbit`.
    config : firmware_sim.config.FSWConfig or None
        The flight software's configuration (None -> :func:`fsw_config`: EKF step 0.1 s, the
        paper's thresholds, mode ``active``; ``mode="passive"`` keeps the circuit closed).
    sensors : SensorConfig or None
        Sensor error model with the bus's reading format (None ->
        ``bench.wire_format.sensor_config()``: 50 nT TAMs, the DBC's LSBs and ranges).
    seed : int
        Sensor noise seed (module doc: the same stream as the Python path's).
    alt_end_m, decimate_s, max_days, progress, clock
        As :func:`bench.plant.deorbit.run_deorbit` (progress after each 0.25 day chunk).
    field_per_stage : bool
        Re-evaluate B at each RK4 stage (the plant's own rule) instead of once per 1 s step.
    trace_steps : int
        Record the FSW's inputs and outputs of the first N steps (``result.trace``,
        :data:`bench.studies.active_kernels.TRACE_COLS`).

    Returns
    -------
    ActiveDeorbitResult
        The passive run's summary keys plus the controller's (``switch_open_fraction``,
        ``fsw_cycles``, ``fsw_reasons`` by name, ``fsw_filter_resets``, ...), ``engine`` and
        ``field_per_stage``; the series has the plant's columns plus
        :data:`bench.studies.active_kernels.EXTRA_COLS`.
    """
    clock = clock if clock is not None else no_clock
    sysp = SystemParams.from_system(system)
    env = environment if environment is not None else Environment.build()
    init = initial if initial is not None else InitialState()
    cfg, sens, rng = _checked(init, config, sensors, seed, alt_end_m, decimate_s, max_days)
    fsw_cfg, st, loop = _fsw_start(cfg)
    dec_every = max(1, int(round(decimate_s)))
    n_max = int(math.ceil(max_days * 86400.0 - 1e-9))
    y = init.vector()
    r0 = float(np.linalg.norm(y[0:3]))
    outputs = _outputs(r0, n_max, dec_every, trace_steps)
    stats = outputs[0]
    wall0 = clock()

    def report(t_s):
        if progress is not None:
            report_progress(progress, stats, init, r0, C.R_EARTH_M + alt_end_m, t_s,
                            clock() - wall0)
    t, y, n_out, steps = _run_chunks(
        y, n_max, (dec_every, float(alt_end_m), bool(field_per_stage)),
        (sysp.vector(), env.kernel_args()), (st, fsw_cfg, loop), (sens, rng), outputs, report)
    summary = deorbit_summary(sysp, init, alt_end_m, t, y, stats, clock() - wall0, 1.0, steps)
    summary.update(_fsw_summary(cfg, loop, st))
    summary.update({"engine": "compiled", "field_per_stage": bool(field_per_stage),
                    "sensor_seed": int(seed)})
    return _result(summary, outputs, n_out, steps)


def _fsw_start(cfg: FSWConfig):
    """The compiled flight software's configuration record, its power-on state and the loop's
    bookkeeping (the switch starts closed)."""
    fsw_cfg = step.make_config(cfg)
    loop = np.zeros(K.N_LOOP, dtype=np.int64)
    loop[K.L_CLOSED] = 1
    return fsw_cfg, step.new_state(fsw_cfg), loop


def _outputs(r0: float, n_max: int, dec_every: int, trace_steps: int) -> tuple:
    """(stats, the plant's series, the controller's series, the trace) to fill."""
    out = new_series(n_max, dec_every)
    return (new_stats(r0), out, np.zeros((out.shape[0], len(K.EXTRA_COLS))),
            np.zeros((max(0, int(trace_steps)), len(K.TRACE_COLS))))


def _result(summary, outputs, n_out: int, steps: int) -> ActiveDeorbitResult:
    """The result of :func:`run_active_deorbit`: the series (the plant's and the
    controller's columns) and the trace of the first steps."""
    stats, out, extra, trace = outputs
    series = series_dict(out, n_out)
    series.update(series_dict(extra, n_out, K.EXTRA_COLS))
    return ActiveDeorbitResult(summary, series, trace[:min(steps, trace.shape[0])])
