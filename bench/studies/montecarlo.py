"""Table 1 of the paper: Monte Carlo study of the libration EKF (Sec. V, "EKF Performance").

Each run (paper: 300 runs x 1000 s):

- a random position on the 650 km, 65 deg circular orbit (RAAN and argument of latitude
  uniform in [0, 2 pi));
- initial angles and rates drawn uniformly in the box |alpha|, |beta| <= A, |rates| <=
  w0 sqrt(3) sin A, and kept only if Vtilde <= 3 sin^2 A (A = 30 deg).  Why that bounds the
  amplitudes: Vtilde (Eq. 18'' corrected) is conserved by the gravity-gradient dynamics and
  every term is >= 0, with 3 sin^2 alpha <= Vtilde and 4 sin^2 beta <= Vtilde (the potential
  3 sa^2 + 3 ca^2 sb^2 + sb^2 >= 4 sb^2 because 3 sa^2 >= 3 sa^2 sb^2), so |alpha| <= A and
  |beta| <= asin(sin A / 2 sqrt 3) < A for the whole run (the ED torque changes Vtilde by
  < 1e-4 over 1000 s);
- TRUTH and TAMs: :mod:`bench.studies.mc_kernels` (the bench's plant, 50 nT white noise at
  1 Hz on both TAMs, the plant's cathode current);
- the ESTIMATOR: the flight software's one step (:func:`firmware_sim.step.fsw_step`, the code
  ``edt-fsw`` runs) over those readings, with the configured estimator (default the robust
  cold start, ``--estimator paper`` the paper's x0 = 0 start).

Statistics: :mod:`bench.studies.mc_stats` (the headline pools every run from ``skip_s``).
Runs are independent: run i uses ``numpy.random.SeedSequence(seed).spawn(runs)[i]``, so results
do not depend on how runs are split into chunks (locally or on Dask, :mod:`bench.studies.mc_dask`).
Figs. 7-10: :mod:`bench.studies.mc_plots`.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.libration import v_tilde as v_tilde_truth
from bench.plant.parameters import Environment, InitialState, SystemParams
from bench.studies import mc_kernels as K
from bench.studies.mc_stats import PAPER_TABLE1, STATES, compare_table, statistics
from firmware_sim import step
from firmware_sim.config import FSWConfig

__all__ = ["MonteCarloConfig", "simulate_runs", "run_campaign", "compare_table", "STATES",
           "PAPER_TABLE1", "run_inputs", "paper_typical_run_inputs"]


@dataclass
class MonteCarloConfig:
    """One campaign (SI inside; degrees only in the names that say so)."""

    runs: int = 300
    duration_s: float = 1000.0
    seed: int = 1
    amp_max_deg: float = 30.0
    sigma_tam_nt: float = 50.0
    skip_s: float = 100.0
    truth_step_s: float = 1.0
    alt_m: float = C.ALT_START_M
    inc_deg: float = 65.0
    ne_m3: float = 5e11                   # constant ionosphere (the paper's Sec. II value)
    epoch_iso: str = C.EPOCH_DEFAULT_ISO
    fsw: FSWConfig = field(default_factory=FSWConfig)

    def validate(self) -> "MonteCarloConfig":
        if not (isinstance(self.runs, int) and self.runs >= 1):
            raise BenchError(f"montecarlo: --runs must be an integer >= 1 (got {self.runs!r})")
        if not (math.isfinite(self.duration_s) and 2 <= self.duration_s <= 1e6):
            raise BenchError(f"montecarlo: --duration must be 2..1e6 s (got {self.duration_s!r})")
        if not 0 < self.amp_max_deg <= 60:
            raise BenchError(f"montecarlo: amplitude bound must be in (0, 60] deg "
                             f"(got {self.amp_max_deg!r})")
        if not self.sigma_tam_nt > 0:
            raise BenchError(f"montecarlo: TAM sigma must be > 0 nT (got {self.sigma_tam_nt!r})")
        if not 0 <= self.skip_s < self.duration_s:
            raise BenchError(f"montecarlo: --skip must be in [0, duration) s (got {self.skip_s!r})")
        if not 0 < self.truth_step_s <= 1.0 or abs(1.0 / self.truth_step_s
                                                     - round(1.0 / self.truth_step_s)) > 1e-9:
            raise BenchError("montecarlo: truth step must divide 1 s, e.g. 0.5, 0.1, 0.005 "
                             f"(got {self.truth_step_s!r})")
        self.fsw.validate("montecarlo FSW configuration")
        return self

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s)) + 1     # samples at t = 0, 1, ..., duration


# ----------------------------------------------------------------------------- inputs per run
def run_inputs(cfg: MonteCarloConfig, child: np.random.SeedSequence, w0_rad_s: float):
    """Initial plant state and TAM noise of one run from its own seed sequence."""
    rng = np.random.default_rng(child)
    raan = rng.uniform(0, 2 * math.pi)
    arg_lat = rng.uniform(0, 2 * math.pi)
    a_max = math.radians(cfg.amp_max_deg)
    v_max = 3 * math.sin(a_max) ** 2
    rate_max = w0_rad_s * math.sqrt(v_max)
    for _ in range(10000):
        x0 = np.concatenate([rng.uniform(-a_max, a_max, 2), rng.uniform(-rate_max, rate_max, 2)])
        if v_tilde_truth(x0[0], x0[1], x0[2], x0[3], w0_rad_s) <= v_max:
            break
    else:  # pragma: no cover - acceptance is ~30 %, 10000 failures do not happen
        raise BenchError("montecarlo: could not draw an initial state within the amplitude bound")
    n = cfg.n_samples
    noise = rng.normal(0.0, cfg.sigma_tam_nt, (2, n, 3))
    init = InitialState(cfg.alt_m, math.radians(cfg.inc_deg), raan, arg_lat, *x0)
    return init, noise


def paper_typical_run_inputs(cfg: MonteCarloConfig, seed: int = 0):
    """The run of Figs. 7-10: alpha = 2 deg, beta = 5 deg, rates 0 (position from ``seed``)."""
    rng = np.random.default_rng(seed)
    init = InitialState(cfg.alt_m, math.radians(cfg.inc_deg), rng.uniform(0, 2 * math.pi),
                        rng.uniform(0, 2 * math.pi), math.radians(2), math.radians(5), 0.0, 0.0)
    return init, rng.normal(0.0, cfg.sigma_tam_nt, (2, cfg.n_samples, 3))


# ----------------------------------------------------------------------------- campaign
class _Setup:
    """Plant and FSW parameters shared by every run of a campaign (cheap to rebuild)."""

    def __init__(self, cfg: MonteCarloConfig):
        epoch = datetime.fromisoformat(cfg.epoch_iso)
        self.env = Environment.build(epoch=epoch, ionosphere="constant", ne_m3=cfg.ne_m3,
                                     nmax=10, progress=False)
        self.plant_p = SystemParams.from_system(None).vector()
        self.fsw_cfg = step.make_config(cfg.fsw)
        self.fsw_state = step.new_state(self.fsw_cfg)
        self.truth_nsub = int(round(1.0 / cfg.truth_step_s))


def simulate_runs(cfg: MonteCarloConfig, run_indices, parallel: bool = True,
                  inputs=None) -> dict:
    """Simulate the runs ``run_indices`` of the campaign; arrays indexed like ``run_indices``.

    Returns truth and est (runs, samples, 4), nis, meas (readings as the FSW gets them:
    :data:`bench.studies.mc_kernels.M_SC` ...), converged / closed / reason per sample, y0.
    ``inputs`` (a list of (InitialState, noise)) replaces the seeded draws (for Figs. 7-10).
    """
    cfg.validate()
    s = _Setup(cfg)
    idx = list(run_indices)
    if inputs is None:
        children = np.random.SeedSequence(cfg.seed).spawn(cfg.runs)
        w0 = math.sqrt(C.MU_EARTH_M3_S2 / (C.R_EARTH_M + cfg.alt_m) ** 3)
        inputs = [run_inputs(cfg, children[i], w0) for i in idx]
    n = cfg.n_samples
    m = len(inputs)
    y0s = np.array([init.vector() for init, _ in inputs]).reshape(m, 12)
    noise = np.ascontiguousarray(np.array([nz for _, nz in inputs]).reshape(m, 2, n, 3))
    truth = np.zeros((m, n, 4))
    est = np.zeros((m, n, 4))
    nis = np.zeros((m, n))
    meas = np.zeros((m, n, K.N_MEAS))
    flags = np.zeros((m, n, K.N_FLAGS), dtype=np.int64)
    kernel = K.runs_parallel if parallel else K.runs_serial
    kernel(y0s, n, s.truth_nsub, s.plant_p, *s.env.kernel_args(), s.fsw_cfg, s.fsw_state, noise,
           truth, est, nis, meas, flags)
    return {"run_index": np.array(idx), "truth": truth, "est": est, "nis": nis, "meas": meas,
            "converged": flags[..., K.F_CONVERGED].astype(bool),
            "closed": flags[..., K.F_CLOSED].astype(bool), "reason": flags[..., K.F_REASON],
            "y0": y0s}


def crlb_sigma_rad(cfg: MonteCarloConfig, truth: np.ndarray, meas: np.ndarray) -> np.ndarray:
    """Cramer-Rao 1-sigma of every state at every sample (:func:`mc_kernels.crlb_sigma`)."""
    out = np.zeros_like(truth)
    K.crlb_sigma(truth, meas, step.make_config(cfg.fsw), out)
    return out


def _statistics_text(cfg, stats) -> str:
    return ("alpha/beta/alpha_rate/beta_rate (headline, = all_after_skip): errors x_hat - x "
            "(angles wrapped to +-180 deg) of the updated estimate at each 1 Hz sample, every "
            f"run from t = {cfg.skip_s:g} s ({stats['samples_all_after_skip']} samples per "
            "state, transients included, nothing selected with the truth); mean and 1-sigma "
            "of the pool. converged_subset (SELECTED WITH THE TRUTH, secondary): each run from "
            f"max({cfg.skip_s:g} s, the time its errors entered the band for good) "
            f"({stats['samples_converged_subset']} samples). convergence: truth-judged, "
            "convergence_s = its 95th percentile; declared_convergence: the FSW's own "
            "CONVERGED flag; crlb_reference: the Cramer-Rao floor of the same criterion.")


#: The arrays a chunk of runs returns (and the whole study gathers), besides ``run_index``.
CHUNK_ARRAYS = ("truth", "est", "nis", "meas", "converged", "closed", "reason")


def simulate_chunk(cfg_dict: dict, run_indices: list[int]) -> dict:
    """A Dask task: rebuild the configuration from its dict and simulate a chunk serially
    (nogil)."""
    fsw = FSWConfig(**cfg_dict.pop("fsw"))
    out = simulate_runs(MonteCarloConfig(**cfg_dict, fsw=fsw), run_indices, parallel=False)
    return {k: out[k] for k in ("run_index",) + CHUNK_ARRAYS}


def run_campaign(cfg: MonteCarloConfig, scheduler: str | None = None, workers: int | None = None,
                 chunk_runs: int | None = None, log=None) -> dict:
    """The whole study: simulate every run (locally or on Dask) and return the JSON summary."""
    cfg.validate()
    t0 = time.perf_counter()
    runs = list(range(cfg.runs))
    if scheduler is None and not workers:
        out = simulate_runs(cfg, runs, parallel=True)
        where = f"local, numba prange on {numba.get_num_threads()} threads"
    else:
        from bench.studies.mc_dask import simulate_on_dask
        out, where = simulate_on_dask(simulate_chunk, cfg, runs, scheduler, workers,
                                      chunk_runs, log)
    wall = time.perf_counter() - t0
    stats = statistics(out["truth"], out["est"], out["nis"], cfg.skip_s, out["converged"],
                       crlb_sigma_rad(cfg, out["truth"], out["meas"]))
    conv = stats["convergence"]
    return {"runs": cfg.runs, "duration_s": cfg.duration_s, "seed": cfg.seed,
            "estimator": cfg.fsw.estimator,
            **stats["all_after_skip"],
            "all_after_skip": stats["all_after_skip"],
            "converged_subset": stats["converged_subset"],
            "convergence_s": conv["p95"], "convergence": conv,
            "declared_convergence": stats["declared_convergence"],
            "crlb_reference": stats["crlb_reference"],
            "per_run_sigma_mean": stats["per_run_sigma_mean"],
            "nis_mean": stats["nis_mean"], "nis_median": stats["nis_median"],
            "wall_s": wall, "executed": where,
            "statistics": _statistics_text(cfg, stats),
            "paper_table1": PAPER_TABLE1,
            "config": {**{k: v for k, v in asdict(cfg).items() if k != "fsw"},
                       "fsw": cfg.fsw.as_dict()}}
