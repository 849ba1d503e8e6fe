"""The offline studies: the paper's Monte Carlo (Table 1, Figs. 7-10) and the deorbit runs.

- :mod:`bench.studies.deorbit` -- ``run_deorbit(engine=...)``, the one entry to the passive and
  closed-loop deorbits (Figs. 4, 5, 11);
- :mod:`bench.studies.active_deorbit`, :mod:`bench.studies.active_kernels` -- the compiled
  closed loop with the flight software's step;
- :mod:`bench.studies.fsw_adapter` -- the flight software as the Python-hook controller;
- :mod:`bench.studies.montecarlo` (campaign), :mod:`~bench.studies.mc_kernels` (compiled runs,
  Cramer-Rao reference), :mod:`~bench.studies.mc_stats` (pools and convergence),
  :mod:`~bench.studies.mc_dask`, :mod:`~bench.studies.mc_plots` -- Table 1;
- :mod:`bench.studies.sensitivity` -- the rate-sigma sensitivity table.
"""
