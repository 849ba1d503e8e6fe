"""The convergence floor of the Table 1 campaign, computed a second, independent way.

``mc_kernels.crlb_sigma`` (the first way) linearises the *flight* model along the truth: H from
``ekf.jacobian_h`` (Eqs. 19-25), Phi as the product of ``I + F * 1 s`` (Eq. 33) of
``firmware_sim.model``.  Here nothing of the flight software is used:

- **Sensitivities by finite differences of the plant.** For each run the plant's own truth
  propagation and sensor model (``mc_kernels.truth_run``: ``bench.plant.kernels.advance`` with
  J2, ED torque and IGRF, ``sensor_field_nt``), noise-free, is run at the initial state and at
  +- delta in each of alpha0, beta0, alpha_rate0, beta_rate0 (central differences, delta =
  :data:`DELTA`).  That gives dx_k/dx0 (Phi_k) and the readings' derivatives.
- **Fisher information with the field as a nuisance.** The FSW has no field model: every sample
  brings an unknown field b_k, seen by the spacecraft TAM (noise sigma_sc) and, rotated by
  T_k = R^TS(alpha_k, beta_k) of the plant, by the tether TAM (sigma_tet).  Per sample the
  information of (x0, b_k) from m_k = [b_k; T_k(x0) b_k] is formed from
  A_k = d b_tet/dx0 - T_k d b_sc/dx0 (the rotation's sensitivity at fixed b) and T_k, and
  b_k is marginalised out (Schur complement) -- no assumption that the two noises add.
- **The floor.** J_k = sum_{i<=k} of that; the 1-sigma of the state at sample k for any
  unbiased estimator using samples 0..k is sqrt(diag(Phi_k J_k^-1 Phi_k^T)).  Variants: with
  the paper's initial-state distribution as a Gaussian prior on x0 (its covariance, from the
  campaign's own rejection sampler), and with the field known (a perfect on-board field model:
  the tether TAM alone, b_sc exact).

The criterion compared is the one of ``mc_stats.crlb_reference``: the first time from which
all four 1-sigma stay inside the band (0.3 deg, 0.01 deg/s).  Truth-based: a reference, not
FSW input.

    .venv/bin/python -m bench.studies.floors [--runs 300] [--json]
"""
from __future__ import annotations

import json
import math

import numpy as np

from bench.plant import constants as C
from bench.plant.libration import r_ts
from bench.plant.libration import v_tilde as v_tilde_truth
from bench.studies import mc_kernels as K
from bench.studies import mc_stats as S
from bench.studies import montecarlo as mc
from bench.studies.study_cli import progress, study_parser

#: Central-difference steps of alpha0, beta0 (rad) and their rates (rad/s).
DELTA = np.array([1e-6, 1e-6, 1e-9, 1e-9])
CHECK_TIMES_S = (20, 60, 200)


def initial_states(cfg: mc.MonteCarloConfig, runs) -> list:
    """The campaign's InitialState of each run in ``runs`` (the same draws as the campaign)."""
    children = np.random.SeedSequence(cfg.seed).spawn(cfg.runs)
    w0 = math.sqrt(C.MU_EARTH_M3_S2 / (C.R_EARTH_M + cfg.alt_m) ** 3)
    return [mc.run_inputs(cfg, children[i], w0)[0] for i in runs]


def _perturbed(init, j: int, sign: float):
    from dataclasses import replace
    name = ("alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s")[j]
    return replace(init, **{name: getattr(init, name) + sign * DELTA[j]})


def perturbed_truths(cfg: mc.MonteCarloConfig, inits) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free truth (m, 9, n, 4) and readings (m, 9, n, N_MEAS) of each run: index 0 the
    nominal start, 1 + 2j / 2 + 2j the start +delta_j / -delta_j."""
    s = mc._Setup(cfg)
    starts = []
    for init in inits:
        starts.append(init.vector())
        for j in range(4):
            starts += [_perturbed(init, j, +1).vector(), _perturbed(init, j, -1).vector()]
    y0s = np.array(starts)
    m, n = len(inits), cfg.n_samples
    truth = np.zeros((9 * m, n, 4))
    meas = np.zeros((9 * m, n, K.N_MEAS))
    K.truths_parallel(y0s, n, s.truth_nsub, s.plant_p, *s.env.kernel_args(),
                      np.zeros((9 * m, 2, n, 3)), truth, meas)
    return truth.reshape(m, 9, n, 4), meas.reshape(m, 9, n, K.N_MEAS)


def _central(a: np.ndarray) -> np.ndarray:
    """d a / d x0 (..., n, k) -> (..., n, k, 4) from the 9 trajectories on axis 1."""
    cols = [(a[:, 1 + 2 * j] - a[:, 2 + 2 * j]) / (2 * DELTA[j]) for j in range(4)]
    return np.stack(cols, axis=-1)


def plant_information(truth, meas, sigma_sc_nt: float, sigma_tet_nt: float):
    """Phi_k (m, n, 4, 4), and the cumulative information J_k of x0 (m, n, 4, 4) with the field
    as a nuisance (module doc) and with the field known."""
    phi = _central(truth)
    d_sc = _central(meas[..., K.M_SC])               # nT per unit of x0
    d_tet = _central(meas[..., K.M_TET])
    nominal = truth[:, 0]
    m, n = nominal.shape[:2]
    T = np.empty((m, n, 3, 3))
    for i in range(m):
        for k in range(n):
            T[i, k] = r_ts(nominal[i, k, 0], nominal[i, k, 1])
    A = d_tet - T @ d_sc                             # rotation's sensitivity at fixed b
    w_sc, w_tet = sigma_sc_nt ** -2, sigma_tet_nt ** -2
    Tt = np.swapaxes(T, -1, -2)
    j_xx = w_tet * np.swapaxes(A, -1, -2) @ A
    j_xb = w_tet * np.swapaxes(A, -1, -2) @ T
    j_bb = w_sc * np.eye(3) + w_tet * Tt @ T
    j_nuis = j_xx - j_xb @ np.linalg.solve(j_bb, np.swapaxes(j_xb, -1, -2))
    j_known = (w_tet * np.swapaxes(d_tet, -1, -2) @ d_tet
               + w_sc * np.swapaxes(d_sc, -1, -2) @ d_sc)
    return phi, np.cumsum(j_nuis, axis=1), np.cumsum(j_known, axis=1)


def covariance(phi, J, omega0, prior_info=None):
    """Phi J^-1 Phi^T per run and sample (rad, rad/s) and where J is invertible (checked on
    the information scaled to angles and rates in units of omega0)."""
    scale = np.array([1.0, 1.0, omega0, omega0])
    Js = J * np.outer(scale, scale)
    if prior_info is not None:
        Js = Js + prior_info * np.outer(scale, scale)
    Js = 0.5 * (Js + np.swapaxes(Js, -1, -2))
    w, v = np.linalg.eigh(Js)
    ok = w[..., 0] > 1e-12 * w[..., -1]
    w = np.where(ok[..., None], w, 1.0)
    P0 = ((v / w[..., None, :]) @ np.swapaxes(v, -1, -2)) * np.outer(scale, scale)
    return phi @ P0 @ np.swapaxes(phi, -1, -2), ok


def sigma_from_information(phi, J, omega0, prior_info=None) -> np.ndarray:
    """sqrt(diag(Phi J^-1 Phi^T)) per run and sample (rad, rad/s); inf where J is singular."""
    P, ok = covariance(phi, J, omega0, prior_info)
    sig = np.sqrt(np.clip(np.diagonal(P, axis1=-2, axis2=-1), 0.0, None))
    sig[~ok] = np.inf
    return sig


def prior_information(cfg: mc.MonteCarloConfig, draws: int = 200_000, seed: int = 12345):
    """Inverse covariance of the paper's initial-state distribution (the campaign's box with
    the Vtilde acceptance), from ``draws`` draws of the same sampler."""
    rng = np.random.default_rng(seed)
    w0 = math.sqrt(C.MU_EARTH_M3_S2 / (C.R_EARTH_M + cfg.alt_m) ** 3)
    a_max = math.radians(cfg.amp_max_deg)
    v_max = 3 * math.sin(a_max) ** 2
    r_max = w0 * math.sqrt(v_max)
    x = np.column_stack([rng.uniform(-a_max, a_max, (draws, 2)),
                         rng.uniform(-r_max, r_max, (draws, 2))])
    keep = np.array([v_tilde_truth(*row, w0) <= v_max for row in x])
    return np.linalg.inv(np.cov(x[keep].T)), x[keep]


def compare(cfg: mc.MonteCarloConfig, runs, log=None, chunk: int = 40) -> dict:
    """Both floors (and the variants) on the runs ``runs`` of the campaign ``cfg``; the plant's
    perturbed trajectories in chunks of ``chunk`` runs (memory)."""
    log = log or (lambda m: None)
    runs = list(runs)
    out = mc.simulate_runs(cfg, runs)
    flight = mc.crlb_sigma_rad(cfg, out["truth"], out["meas"])
    log(f"floors: flight-model CRLB of {len(runs)} runs done; plant finite differences ...")
    w0 = cfg.fsw.omega0_resolved_rad_s
    prior, _ = prior_information(cfg)
    keys = ("plant", "plant_prior", "plant_known_field")
    sig = {k: np.zeros_like(flight) for k in keys}
    cov60 = np.zeros((len(runs), 4, 4))
    nominal_diff = 0.0
    k60 = min(60, cfg.n_samples - 1)
    for a in range(0, len(runs), chunk):
        part = runs[a:a + chunk]
        truth, meas = perturbed_truths(cfg, initial_states(cfg, part))
        nominal_diff = max(nominal_diff, float(np.abs(truth[:, 0] - out["truth"][a:a + len(part)])
                                               .max()))
        phi, j_nuis, j_known = plant_information(truth, meas, cfg.fsw.sigma_tam_sc_nt,
                                                 cfg.fsw.sigma_tam_tet_nt)
        sl = slice(a, a + len(part))
        sig["plant"][sl] = sigma_from_information(phi, j_nuis, w0)
        sig["plant_prior"][sl] = sigma_from_information(phi, j_nuis, w0, prior)
        sig["plant_known_field"][sl] = sigma_from_information(phi, j_known, w0)
        cov60[sl] = covariance(phi[:, k60], j_nuis[:, k60], w0)[0]
        log(f"floors: {a + len(part)} / {len(runs)} runs")
    sig["flight"] = flight
    settle = {k: S._settle_time_s(np.all(v < S.BAND_RAD, axis=-1)) for k, v in sig.items()}
    return {"runs": runs, "sigma": sig, "settle_s": settle, "cov_60_s": cov60,
            "truth_err": S.angle_errors(out["truth"], out["est"]),
            "converged": out["converged"], "nominal_truth_diff": nominal_diff}


def inside_probability(cov: np.ndarray, draws: int = 20000, seed: int = 0) -> float:
    """P(all four errors inside the band) for a zero-mean Gaussian error of covariance ``cov``
    (what an efficient estimator would reach), by sampling."""
    rng = np.random.default_rng(seed)
    e = rng.multivariate_normal(np.zeros(4), cov, draws, method="eigh")
    return float(np.mean(np.all(np.abs(e) < S.BAND_RAD, axis=1)))


def summary(res: dict) -> dict:
    """Counts, agreement and the per-run rows (JSON-able)."""
    st = res["settle_s"]
    never = {k: np.nan_to_num(v, nan=np.inf) for k, v in st.items()}
    d = never["plant"] - never["flight"]
    fin = np.isfinite(d)
    ratios = {}
    for t in CHECK_TIMES_S:
        r = res["sigma"]["plant"][:, t] / res["sigma"]["flight"][:, t]
        ratios[f"t{t}_s"] = {"min": float(np.nanmin(r)), "max": float(np.nanmax(r))}
    conv = S.convergence_time_s(res["truth_err"])
    two = {k: np.nan_to_num(S._settle_time_s(np.all(2 * v < S.BAND_RAD, axis=-1)), nan=np.inf)
           for k, v in res["sigma"].items()}
    slow = np.flatnonzero(never["plant"] > 60)
    p_in = [inside_probability(res["cov_60_s"][i]) for i in slow]

    def num(v):
        return None if not np.isfinite(v) else float(v)
    rows = [{"run": int(r), **{k: num(v[i]) for k, v in st.items()},
             "plant_2sigma": num(two["plant"][i]), "fsw_truth_judged_s": num(conv[i])}
            for i, r in enumerate(res["runs"])]
    return {
        "runs": len(res["runs"]),
        "beyond_20_s": {k: int(np.sum(v > 20)) for k, v in never.items()},
        "beyond_60_s": {k: int(np.sum(v > 60)) for k, v in never.items()},
        "median_s": {k: float(np.median(v[np.isfinite(v)])) for k, v in never.items()},
        "max_s": {k: float(np.max(v[np.isfinite(v)])) for k, v in never.items()},
        "settle_diff_plant_minus_flight_s": {
            "max_abs": float(np.max(np.abs(d[fin]))) if fin.any() else None,
            "runs_differing": int(np.sum(d[fin] != 0)),
            "classification_60_s_differs": int(np.sum((never["plant"] > 60)
                                                      != (never["flight"] > 60)))},
        "sigma_ratio_plant_over_flight": ratios,
        "beyond_60_s_2sigma": {k: int(np.sum(v > 60)) for k, v in two.items()},
        "efficient_inside_at_60_s": {
            "runs": [int(res["runs"][i]) for i in slow], "p": p_in,
            "expected_inside": float(np.sum(p_in)), "p_all_inside": float(np.prod(p_in))},
        "fsw_truth_judged_beyond_60_s": int(np.sum(~(conv <= 60))),
        "fsw_slow_runs_with_2sigma_floor_beyond_60_s": int(np.sum(~(conv <= 60)
                                                                  & (two["plant"] > 60))),
        "nominal_truth_diff": res["nominal_truth_diff"],
        "per_run": rows,
    }


def _text(s: dict) -> str:
    keys = ("flight", "plant", "plant_prior", "plant_known_field")
    label = {"flight": "flight-model linearisation (mc_kernels.crlb_sigma)",
             "plant": "plant finite differences, field a nuisance",
             "plant_prior": "... with the paper's distribution as a Gaussian prior",
             "plant_known_field": "... with the field known (tether TAM alone)"}
    lines = [f"Cramér-Rao floor, 1-sigma of all four states inside the band for good, "
             f"{s['runs']} runs:",
             "| floor | median (s) | max (s) | beyond 20 s | beyond 60 s |", "|---|---|---|---|---|"]
    for k in keys:
        lines.append(f"| {label[k]} | {s['median_s'][k]:.0f} | {s['max_s'][k]:.0f} | "
                     f"{s['beyond_20_s'][k]} | {s['beyond_60_s'][k]} |")
    d = s["settle_diff_plant_minus_flight_s"]
    lines.append(f"plant - flight settle time: max |diff| {d['max_abs']} s, {d['runs_differing']}"
                 f" runs differ, beyond-60 s classification differs in "
                 f"{d['classification_60_s_differs']}")
    e = s["efficient_inside_at_60_s"]
    lines.append(f"2-sigma inside for good later than 60 s: {s['beyond_60_s_2sigma']}")
    lines.append(f"runs whose plant floor is beyond 60 s: {e['runs']}; an efficient Gaussian "
                 f"estimator is inside the band at 60 s with p = "
                 f"{', '.join(f'{p:.2f}' for p in e['p'])}: expected {e['expected_inside']:.1f}"
                 f" of {len(e['runs'])}, all of them with p = {e['p_all_inside']:.1e}")
    lines.append(f"the FSW (truth-judged) later than 60 s: {s['fsw_truth_judged_beyond_60_s']} "
                 f"runs, {s['fsw_slow_runs_with_2sigma_floor_beyond_60_s']} of them with the "
                 "2-sigma plant floor beyond 60 s")
    for t, r in s["sigma_ratio_plant_over_flight"].items():
        lines.append(f"1-sigma ratio plant / flight at {t}: {r['min']:.4f} .. {r['max']:.4f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = study_parser(__doc__).parse_args(argv)
    cfg = mc.MonteCarloConfig(runs=args.runs, duration_s=args.duration, seed=args.seed)
    res = compare(cfg, range(args.runs), progress)
    s = summary(res)
    print(json.dumps(s) if args.json else _text(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
