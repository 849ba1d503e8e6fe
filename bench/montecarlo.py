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
- TRUTH: the bench's coupled plant (:func:`bench.plant.simulator.advance`: orbit with J2,
  rigid tether in inertial axes with gravity-gradient and ED torque, OML current from
  :mod:`bench.plant.oml`, IGRF order 10 from :mod:`bench.plant.igrf`) integrated by RK4 at
  ``truth_step_s``;
- TAMs at 1 Hz: field at the spacecraft (r - C_M u) in orbital axes (spacecraft TAM) and in
  tether axes (tether TAM), plus white Gaussian noise of 50 nT (1 sigma) per axis; the ammeter
  reads the cathode current of the plant;
- the ESTIMATOR: the flight software's compiled EKF (:func:`firmware_sim.ekf.predict`,
  :func:`firmware_sim.ekf.update`) driven exactly as :class:`firmware_sim.cycle.FlightSoftware`
  drives it (tested sample by sample in test_montecarlo.py), from x0 = 0, (P0-)^-1 = 1e-8 I.

Statistics (:func:`statistics`): estimation errors e_k = x_hat_k - x_k (the updated estimate at
sample k against the truth at t_k; angle errors wrapped to +-180 deg), pooled over runs; the
headline pool takes each run from max(``skip_s``, its own convergence time), a second pool
(``all_after_skip``) every run from ``skip_s`` (default 100 s); ``mean_error`` and
``sigma_error`` are the pooled mean and standard deviation.  Runs are independent: run i uses
``numpy.random.SeedSequence(seed).spawn(runs)[i]``, so results do not depend on how runs are
split into chunks (locally or on a Dask cluster).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime

import numba
import numpy as np
from numba import njit, prange

from bench.errors import BenchError
from bench.plots import save_figure
from bench.plant import constants as C
from bench.plant.kernels import advance, sensor_field_nt
from bench.plant.libration import angles_from_state
from bench.plant.libration import v_tilde as v_tilde_truth
from bench.plant.parameters import P_CM, Environment, InitialState, SystemParams
from firmware_sim import ekf, model
from firmware_sim.config import FSWConfig

STATES = ("alpha", "beta", "alpha_rate", "beta_rate")
PAPER_TABLE1 = {  # deg, deg/s (paper Table 1)
    "alpha": {"mean_error": 2.17e-4, "sigma_error": 2.71e-2},
    "beta": {"mean_error": 3.10e-4, "sigma_error": 4.72e-2},
    "alpha_rate": {"mean_error": 3.44e-5, "sigma_error": 8.49e-3},
    "beta_rate": {"mean_error": 3.19e-5, "sigma_error": 6.54e-3},
}
# converged: |angle error| < 0.3 deg and |rate error| < 0.01 deg/s from then on (about 6-10
# and 30 times the steady 1-sigma errors, so noise alone practically never leaves the band)
CONV_ANGLE_RAD = math.radians(0.3)
CONV_RATE_RAD_S = math.radians(0.01)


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


# ----------------------------------------------------------------------------- compiled kernel
@njit(cache=True, nogil=True)
def _one_run(y0, n_samples, truth_nsub, pp, g, h, nmax, gmst0, ut0_h, ion,
             fp, step_s, q_diag, r_sc, r_tet, phi_mode, n_iter, p0_inv, nis_bound,
             reset_cycles, im_ratio, noise_sc_nt, noise_tet_nt, out_truth, out_est, out_nis, out_meas):
    """One run: plant truth + TAMs + the FSW EKF, as FlightSoftware.cycle drives it."""
    y = y0.copy()
    t = 0.0
    x = np.zeros(4)
    Y = np.eye(4) * p0_inv
    innov = np.zeros(3)
    b_hold = np.zeros(3)
    i_m_hold = 0.0
    high = 0
    c_m = pp[P_CM]
    current_a = 0.0
    for k in range(n_samples):
        r = y[0:3]
        v = y[3:6]
        u = y[6:9]
        w = y[9:12]
        a, b, ad, bd = angles_from_state(r, v, u, w)
        out_truth[k, 0] = a
        out_truth[k, 1] = b
        out_truth[k, 2] = ad
        out_truth[k, 3] = bd
        b_orb_nt, b_tet_nt = sensor_field_nt(t, y, a, b, c_m, g, h, nmax, gmst0)
        sc = (b_orb_nt + noise_sc_nt[k]) * 1e-9
        tet = (b_tet_nt + noise_tet_nt[k]) * 1e-9
        out_meas[k, 0:3] = sc * 1e9
        out_meas[k, 3:6] = tet * 1e9
        out_meas[k, 6] = current_a
        # --- the FSW cycle (firmware_sim.cycle.FlightSoftware.cycle, without faults)
        if k > 0:
            fp[model.P_IM] = i_m_hold
            x, Y = ekf.predict(x, Y, fp, b_hold, 1.0, step_s, q_diag, phi_mode)
        xn, Yn, nis = ekf.update(x, Y, tet, sc, r_sc, r_tet, innov, n_iter)
        if np.all(np.isfinite(xn)) and np.all(np.isfinite(Yn)):
            x = xn
            Y = Yn
            high = high + 1 if nis > nis_bound else 0
            if high >= reset_cycles:
                x = np.zeros(4)
                Y = np.eye(4) * p0_inv
                high = 0
        else:
            x = np.zeros(4)
            Y = np.eye(4) * p0_inv
            high = 0
        b_hold = sc
        i_m_hold = max(current_a, 0.0) * im_ratio
        out_est[k, :] = x
        out_nis[k] = nis
        # --- the plant over the next second
        if k + 1 < n_samples:
            t, y, el = advance(t, y, 1.0, truth_nsub, True, pp, g, h, nmax, gmst0, ut0_h, ion)
            current_a = el[2]


@njit(cache=True, parallel=True)
def _runs_parallel(y0s, n_samples, truth_nsub, pp, g, h, nmax, gmst0, ut0_h, ion, fp,
                   step_s, q_diag, r_sc, r_tet, phi_mode, n_iter, p0_inv, nis_bound,
                   reset_cycles, im_ratio, noise, out_truth, out_est, out_nis, out_meas):
    for i in prange(y0s.shape[0]):
        _one_run(y0s[i], n_samples, truth_nsub, pp, g, h, nmax, gmst0, ut0_h, ion, fp.copy(),
                 step_s, q_diag, r_sc, r_tet, phi_mode, n_iter, p0_inv, nis_bound,
                 reset_cycles, im_ratio, noise[i, 0], noise[i, 1], out_truth[i], out_est[i],
                 out_nis[i], out_meas[i])


@njit(cache=True, nogil=True)
def _runs_serial(y0s, n_samples, truth_nsub, pp, g, h, nmax, gmst0, ut0_h, ion, fp,
                 step_s, q_diag, r_sc, r_tet, phi_mode, n_iter, p0_inv, nis_bound,
                 reset_cycles, im_ratio, noise, out_truth, out_est, out_nis, out_meas):
    for i in range(y0s.shape[0]):
        _one_run(y0s[i], n_samples, truth_nsub, pp, g, h, nmax, gmst0, ut0_h, ion, fp.copy(),
                 step_s, q_diag, r_sc, r_tet, phi_mode, n_iter, p0_inv, nis_bound,
                 reset_cycles, im_ratio, noise[i, 0], noise[i, 1], out_truth[i], out_est[i],
                 out_nis[i], out_meas[i])


# ----------------------------------------------------------------------------- Python side
class _Setup:
    """Plant and FSW parameters shared by every run of a campaign (cheap to rebuild)."""

    def __init__(self, cfg: MonteCarloConfig):
        epoch = datetime.fromisoformat(cfg.epoch_iso)
        self.env = Environment.build(epoch=epoch, ionosphere="constant", ne_m3=cfg.ne_m3,
                                     nmax=10, progress=False)
        self.sysp = SystemParams.from_system(None)
        self.pp = self.sysp.vector()
        f = cfg.fsw
        self.fp = model.make_params(f.omega0, f.inertia_kg_m2, f.d_ed_m, f.conductive_length_m)
        self.q = np.full(4, f.q)
        nt2 = 1e-18
        self.r_sc = np.full(3, f.sigma_tam_sc_nt ** 2 * nt2)
        self.r_tet = np.full(3, f.sigma_tam_tet_nt ** 2 * nt2)
        self.phi = ekf.PHI_PAPER if f.phi == "paper" else ekf.PHI_SUBSTEP
        self.truth_nsub = int(round(1.0 / cfg.truth_step_s))


def simulate_runs(cfg: MonteCarloConfig, run_indices, parallel: bool = True,
                  inputs=None) -> dict:
    """Simulate the runs ``run_indices`` of the campaign; arrays indexed like ``run_indices``.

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
    meas = np.zeros((m, n, 7))
    g, h, nmax, gmst0, ut0_h, ion = s.env.kernel_args()
    f = cfg.fsw
    kernel = _runs_parallel if parallel else _runs_serial
    kernel(y0s, n, s.truth_nsub, s.pp, g, h, nmax, gmst0, ut0_h, ion, s.fp, f.step_s, s.q,
           s.r_sc, s.r_tet, s.phi, f.update_iterations, f.p0_inv, f.nis_bound, f.reset_cycles,
           f.im_over_icathode,
           noise, truth, est, nis, meas)
    return {"run_index": np.array(idx), "truth": truth, "est": est, "nis": nis, "meas": meas,
            "y0": y0s}


def _chunk_task(cfg_dict: dict, run_indices: list[int]) -> dict:
    """A Dask task: rebuild the configuration and simulate a chunk serially (nogil)."""
    fsw = FSWConfig(**cfg_dict.pop("fsw"))
    cfg = MonteCarloConfig(**cfg_dict, fsw=fsw)
    out = simulate_runs(cfg, run_indices, parallel=False)
    return {k: out[k] for k in ("run_index", "truth", "est", "nis")}


def angle_errors(truth: np.ndarray, est: np.ndarray) -> np.ndarray:
    """x_hat - x with the angle errors wrapped to (-pi, pi]: alpha and alpha + 2 pi are the
    same tether direction (an estimate that spun round during its transient is not 360 deg
    wrong)."""
    err = est - truth
    err[..., :2] = (err[..., :2] + math.pi) % (2 * math.pi) - math.pi
    return err


def convergence_time_s(err: np.ndarray) -> np.ndarray:
    """Per run: first sample time after which all errors stay within the converged band
    (NaN if the run never settles)."""
    ok = ((np.abs(err[..., 0]) < CONV_ANGLE_RAD) & (np.abs(err[..., 1]) < CONV_ANGLE_RAD)
          & (np.abs(err[..., 2]) < CONV_RATE_RAD_S) & (np.abs(err[..., 3]) < CONV_RATE_RAD_S))
    n = ok.shape[1]
    out = np.full(ok.shape[0], np.nan)
    for i in range(ok.shape[0]):
        bad = np.flatnonzero(~ok[i])
        if bad.size == 0:
            out[i] = 0.0
        elif bad[-1] + 1 < n:
            out[i] = float(bad[-1] + 1)
    return out


def _pool_stats(pooled_rad: np.ndarray) -> dict:
    out = {}
    for j, name in enumerate(STATES):
        e = np.degrees(pooled_rad[:, j])
        if e.size == 0:
            out[name] = {"mean_error": None, "sigma_error": None, "rms_error": None,
                         "max_abs_error": None}
            continue
        out[name] = {"mean_error": float(e.mean()), "sigma_error": float(e.std()),
                     "rms_error": float(np.sqrt(np.mean(e * e))),
                     "max_abs_error": float(np.abs(e).max())}
    return out


def statistics(truth: np.ndarray, est: np.ndarray, nis: np.ndarray, skip_s: float) -> dict:
    """Error statistics (deg, deg/s), two pools:

    - ``converged`` (the headline, comparable with Table 1): of each run, the samples with
      t >= max(skip_s, that run's convergence time); runs that never settle are left out and
      counted in ``convergence.unconverged_runs``;
    - ``all_after_skip``: every run, every sample with t >= skip_s (transients included).
    """
    err = angle_errors(truth, est)
    k0 = int(math.ceil(skip_s))
    conv = convergence_time_s(err)
    parts = [err[i, max(k0, int(conv[i])):, :] for i in range(err.shape[0])
             if np.isfinite(conv[i])]
    pooled_conv = np.concatenate(parts) if parts else np.zeros((0, 4))
    out = {"converged": _pool_stats(pooled_conv),
           "all_after_skip": _pool_stats(err[:, k0:, :].reshape(-1, 4))}
    finite = conv[np.isfinite(conv)]
    out["convergence_s"] = {
        "median": float(np.median(finite)) if finite.size else None,
        "p95": float(np.percentile(finite, 95)) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "runs_converged_by_skip": int(np.sum(conv <= skip_s)),
        "unconverged_runs": int(np.sum(~np.isfinite(conv))),
        "criterion": "errors stay < 0.3 deg and < 0.01 deg/s from then on",
    }
    out["nis_mean"] = float(np.nanmean(nis[:, k0:]))
    out["nis_median"] = float(np.nanmedian(nis[:, k0:]))
    out["samples_converged"] = int(pooled_conv.shape[0])
    out["samples_all_after_skip"] = int(err[:, k0:, :].shape[0] * err[:, k0:, :].shape[1])
    return out


def run_campaign(cfg: MonteCarloConfig, scheduler: str | None = None, workers: int | None = None,
                 chunk_runs: int | None = None, log=None) -> dict:
    """The whole study: simulate every run (locally or on Dask) and return the JSON summary."""
    cfg.validate()
    t0 = time.perf_counter()
    runs = list(range(cfg.runs))
    if scheduler is None and not workers:
        out = simulate_runs(cfg, runs, parallel=True)
        truth, est, nis = out["truth"], out["est"], out["nis"]
        where = f"local, numba prange on {numba.get_num_threads()} threads"
    else:
        truth, est, nis, where = _on_dask(cfg, runs, scheduler, workers, chunk_runs, log)
    wall = time.perf_counter() - t0
    stats = statistics(truth, est, nis, cfg.skip_s)
    conv = stats["convergence_s"]
    result = {"runs": cfg.runs, "duration_s": cfg.duration_s, "seed": cfg.seed,
              **stats["converged"],
              "convergence_s": conv["p95"], "convergence": conv,
              "all_after_skip": stats["all_after_skip"],
              "nis_mean": stats["nis_mean"], "nis_median": stats["nis_median"],
              "wall_s": wall, "executed": where,
              "statistics": (
                  "alpha/beta/alpha_rate/beta_rate: errors x_hat - x (angles wrapped to "
                  "+-180 deg) of the updated estimate at each 1 Hz sample, pooled over the runs, "
                  f"from t = max({cfg.skip_s:g} s, the run's own convergence time) "
                  f"({stats['samples_converged']} samples per state; runs that never converge "
                  "are excluded and counted); mean and 1-sigma of the pool. all_after_skip: "
                  f"every run from t = {cfg.skip_s:g} s ({stats['samples_all_after_skip']} "
                  "samples). convergence_s: 95th percentile of the per-run convergence time."),
              "paper_table1": PAPER_TABLE1,
              "config": {**{k: v for k, v in asdict(cfg).items() if k != "fsw"},
                         "fsw_step_s": cfg.fsw.step_s, "fsw_q": cfg.fsw.q,
                         "fsw_p0_inv": cfg.fsw.p0_inv, "fsw_phi": cfg.fsw.phi,
                         "fsw_update_iterations": cfg.fsw.update_iterations}}
    return result


def _on_dask(cfg, runs, scheduler, workers, chunk_runs, log):
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise BenchError(f"montecarlo: Dask distributed is not installed ({exc})") from None
    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=20)
            except (OSError, TimeoutError) as exc:
                raise BenchError(f"montecarlo: cannot reach the Dask scheduler {scheduler} "
                                 f"({exc}); start one with 'dask scheduler' and workers with "
                                 f"'dask worker {scheduler}', or drop --scheduler") from None
            where = f"dask scheduler {scheduler}"
        else:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                   processes=False, dashboard_address=None)
            client = Client(cluster)
            where = f"dask LocalCluster, {workers} thread workers"
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        chunk = chunk_runs or max(1, math.ceil(len(runs) / (4 * n_workers)))
        d = asdict(cfg)
        d["fsw"] = asdict(cfg.fsw)
        futures = [client.submit(_chunk_task, dict(d, fsw=dict(d["fsw"])), runs[i:i + chunk],
                                 pure=False) for i in range(0, len(runs), chunk)]
        if log:
            log(f"montecarlo: {len(futures)} chunks of <= {chunk} runs on {where}")
        parts = client.gather(futures)
        client.close()
    finally:
        if cluster is not None:
            cluster.close()
    order = np.concatenate([p["run_index"] for p in parts])
    pos = np.argsort(order)
    cat = {k: np.concatenate([p[k] for p in parts])[pos] for k in ("truth", "est", "nis")}
    return cat["truth"], cat["est"], cat["nis"], where


def compare_table(result: dict) -> str:
    """A plain-text comparison with the paper's Table 1."""
    lines = [f"{'state':11s} {'mean err':>11s} {'paper':>10s} {'1-sigma':>11s} {'paper':>10s}"]
    for name in STATES:
        unit = "deg" if "rate" not in name else "deg/s"
        r, p = result[name], PAPER_TABLE1[name]

        def fmt(v):
            return f"{v:11.2e}" if v is not None else f"{'-':>11s}"
        lines.append(f"{name:11s} {fmt(r['mean_error'])} {p['mean_error']:10.2e} "
                     f"{fmt(r['sigma_error'])} {p['sigma_error']:10.2e}  {unit}")
    return "\n".join(lines)


def plot_typical_run(cfg: MonteCarloConfig, out_dir, seed: int = 0) -> list:
    """Figs. 7-10 for the paper's typical run (alpha = 2 deg, beta = 5 deg, rates 0): angles,
    angle errors, rates, rate errors vs time; one PNG each in ``out_dir``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BenchError(f"montecarlo: cannot create the plot folder {out_dir}: {exc}") from None
    one = MonteCarloConfig(**{**asdict(cfg), "runs": 1, "fsw": cfg.fsw})
    out = simulate_runs(one, [0], parallel=False, inputs=[paper_typical_run_inputs(one, seed)])
    t = np.arange(one.n_samples)
    truth, est = np.degrees(out["truth"][0]), np.degrees(out["est"][0])
    err = est - truth
    figs = [
        ("fig07_angles.png", "Fig. 7: libration angles", [0, 1], truth, est, "deg"),
        ("fig08_angle_errors.png", "Fig. 8: angle estimation errors", [0, 1], err, None, "deg"),
        ("fig09_rates.png", "Fig. 9: libration rates", [2, 3], truth, est, "deg/s"),
        ("fig10_rate_errors.png", "Fig. 10: rate estimation errors", [2, 3], err, None, "deg/s"),
    ]
    labels = ["alpha", "beta", "alpha rate", "beta rate"]
    files = []
    for name, title, cols, a, b, unit in figs:
        fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for ax, j in zip(axes, cols):
            if b is None:
                ax.plot(t, a[:, j], lw=0.8)
                lim = 5 * np.std(a[int(one.skip_s):, j]) if one.n_samples > one.skip_s else 1
                ax.set_ylim(-lim, lim)
                ax.set_ylabel(f"{labels[j]} error, {unit}")
            else:
                ax.plot(t, a[:, j], label="truth (plant)", lw=1.2)
                ax.plot(t, b[:, j], "--", label="EKF estimate", lw=1.0)
                ax.set_ylabel(f"{labels[j]}, {unit}")
                ax.legend(loc="best", fontsize=8)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time, s")
        fig.suptitle(f"{title} (alpha0 = 2 deg, beta0 = 5 deg, rates 0; TAMs 50 nT at 1 Hz)",
                     fontsize=9)
        fig.tight_layout()
        path = out_dir / name
        save_figure(fig, path, dpi=110)
        files.append(path)
    return files
