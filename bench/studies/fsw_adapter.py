"""The flight software as an in-process controller for the Python-hook deorbit loop.

:func:`bench.plant.deorbit.run_deorbit` with a controller steps the plant at 1 s and calls
``controller.step(t_s, tam_sc_nt, tam_tet_nt, current_a, sc_status, tet_status) -> closed``
with the simulated sensor readings (TAMs with noise, LSB and STATUS, the ammeter);
:class:`FswController` hands them to the same :class:`firmware_sim.cycle.FlightSoftware` that
runs in ``edt-fsw`` -- the current as EDT_HK carries it (whole 0.05 mA LSBs,
:func:`bench.studies.active_kernels.current_reading_ma`) -- and returns its switch command.

The EKF's propagation step: the paper's 0.005 s means 200 RK4 substeps per 1 s cycle, i.e.
~1e9 substeps for a two-month deorbit; offline the default is 0.1 s (10 substeps).  The
libration (periods ~3000 s, rates ~1e-3 rad/s) is integrated by RK4 at 0.1 s with a local
error ~(w dt)^5 ~ 1e-20, so the estimate is the same to rounding (configurable).
"""
from __future__ import annotations

from collections import Counter

from bench.errors import BenchError
from bench.studies.active_deorbit import OFFLINE_STEP_S, current_lsb_ma
from bench.studies.active_kernels import current_reading_ma
from firmware_sim.config import ConfigError, FSWConfig
from firmware_sim.control import REASON_NAMES
from firmware_sim.cycle import FlightSoftware


class FswController:
    """``step(...) -> bool`` around FlightSoftware; counts what it decided."""

    def __init__(self, config: FSWConfig | None = None, step_s: float = OFFLINE_STEP_S,
                 **overrides):
        try:
            base = config or FSWConfig(step_s=step_s, **overrides)
            self.fsw = FlightSoftware(base)
        except (ConfigError, TypeError) as exc:
            raise BenchError(f"active control: {exc}") from None
        self._lsb_ma = current_lsb_ma()
        self.steps = 0
        self.open_steps = 0
        self.reasons: Counter = Counter()

    def step(self, t_s, tam_sc_nt, tam_tet_nt, current_a, sc_status=0, tet_status=0) -> bool:
        """One FSW cycle on the readings of plant time ``t_s``; returns the switch command."""
        cur = None if current_a is None else float(current_reading_ma(float(current_a),
                                                                       self._lsb_ma))
        r = self.fsw.cycle(float(t_s), tam_sc_nt, tam_tet_nt, cur, sc_status, tet_status)
        self.steps += 1
        if not r.switch_closed:
            self.open_steps += 1
        self.reasons[r.reason] += 1
        return bool(r.switch_closed)

    @property
    def open_fraction(self) -> float:
        return self.open_steps / self.steps if self.steps else 0.0

    def summary(self) -> dict:
        """JSON-able figures of the run: open fraction, reasons, filter resets, the config."""
        c = self.fsw.config
        return {
            "switch_open_fraction": self.open_fraction,
            "fsw_cycles": self.steps,
            "fsw_reasons": {REASON_NAMES[k]: v for k, v in sorted(self.reasons.items())},
            "fsw_filter_resets": self.fsw.resets,
            "fsw_estimator": c.estimator,
            "fsw_step_s": c.step_s,
            "fsw_mode": c.mode,
            "fsw_v_tilde_threshold": c.v_tilde_threshold,
            "fsw_power_threshold_w": c.power_threshold_w,
        }
