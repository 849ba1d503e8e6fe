"""The coupled plant's public face: orbit + libration + field + ionosphere + bare-tether current.

One import for the plant's users (the loop, the commands, the offline studies, the tests);
each concern lives in its own module:

- :mod:`bench.plant.parameters` — ``SystemParams``, ``Environment``, ``InitialState`` and the
  parameter-vector indices ``P_*`` of the kernels;
- :mod:`bench.plant.kernels` — the njit model: state ``y = [r, v, u, w]``, the
  electrodynamic record ``EL_*``, the RK4 step, the derived truth, the TAMs' field;
- :mod:`bench.plant.plant` — ``Plant``, stepped once per control cycle (the closed loop);
- :mod:`bench.plant.deorbit_stats` — the run statistics ``ST_*``, the decimated series
  (``OUT_COLS``) and the summary, shared by every deorbit loop;
- :mod:`bench.plant.deorbit` — ``run_deorbit``, the passive deorbit in compiled chunks;
- :mod:`bench.plant.deorbit_hook` — the deorbit with a Python controller stepping ``Plant``.
"""
from bench.plant.deorbit import check_run, run_deorbit
from bench.plant.deorbit_stats import N_OUT, OUT_COLS, DeorbitResult, no_clock
from bench.plant.kernels import N_EL, advance, sensor_field_nt
from bench.plant.parameters import N_P, P_CM, Environment, InitialState, SystemParams
from bench.plant.plant import Plant

__all__ = ["N_EL", "N_OUT", "N_P", "OUT_COLS", "P_CM", "DeorbitResult", "Environment",
           "InitialState", "Plant", "SystemParams", "advance", "check_run", "no_clock",
           "run_deorbit", "sensor_field_nt"]
