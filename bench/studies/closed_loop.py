"""Closed-loop convergence of a scenario over sensor-noise seeds: declared vs truth-judged.

For each seed the compiled closed loop (:func:`bench.studies.active_deorbit.run_active_deorbit`:
the scenario's plant, the bus's reading format and noise, the flight software's one step with
the configuration ``edt-bench run`` hands edt-fsw -- its ``fsw.toml`` -- and the law acting on
the plant) runs ``--duration`` seconds.  Per run:

- **declared**: the first sample with FSW_HEALTH.CONVERGED (what the bus says), s;
- **truth-judged**: the first sample from which all four errors stay inside the band
  (0.3 deg, 0.01 deg/s) to the end, s (NaN: outside at the end);
- samples declared while the truth is outside the band (of all declared), and the largest
  angle error then; samples declared with an error beyond 3 times the filter's own 1-sigma
  (from its covariance: the step replayed on the traced inputs, asserted identical);
- the Cramer-Rao floor of the same readings along the truth
  (:func:`bench.studies.mc_kernels.crlb_sigma`, truth-based, a reference, not FSW input): the
  first time from which its 1-sigma, and its 2-sigma, of every state stays inside the band,
  and the filter's beta 1-sigma over the floor's (median from 20 s) -- 1 is an efficient
  filter.

``--restart-at T[,T...]`` adds, per run and kill time T, the FSW "killed" after its cycle at
T and a new one from T + ``--gap`` s (default 10) on the same run's readings: **warm** from
the killed one's state (:func:`firmware_sim.restart.decide`, the ``edt-fsw --nvm`` path),
**cold** (the power-on state), and **none** (not killed, the reference); re-convergence
declared and truth-judged in s after the new FSW's first sample
(:func:`bench.studies.restarts.restart_run`), and for the cold one the Cramer-Rao floor of
the readings from that sample on (no prior: what a cold start could reach at best).  The readings are the uninterrupted loop's: the
restarted FSW's commands do not act on the plant (the law's switching does not change the
estimate, ``--mode`` shows it).

``--mode passive|active|open`` forces the law (passive: the circuit always closed, the ED
torque always acts; open: opened as soon as the law may act, i.e. once converged; before that
the safe state, closed), to separate the ED torque's and the switching's
part from the geometry's.  No run is selected with the truth: every seed is reported.  The
summary line's statistics over the runs are unconditioned; the declared samples outside the
band are pooled over all runs.

    .venv/bin/python -m bench.studies.closed_loop [--scenario active] [--seeds 10]
        [--duration 300] [--mode passive|active|open] [--restart-at 120,200 [--gap 10]]
        [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import tomllib

import dataclasses

import numpy as np

from bench.errors import BenchError
from bench.loop import scenario as scenario_mod
from bench.loop.plant_node.factory import build_plant
from bench.loop.supervisor import fsw_table
from bench.studies import mc_kernels as MK
from bench.studies import mc_stats as S
from bench.studies import restarts as R
from bench.studies.active_deorbit import run_active_deorbit
from bench.studies.active_kernels import TRACE_COLS
from firmware_sim import control, ekf, step
from firmware_sim.config import FSWConfig
from firmware_sim.options import add_fsw_arguments, fsw_overrides

_EST = [TRACE_COLS.index(c) for c in ("alpha_est_rad", "beta_est_rad", "alpha_rate_est_rad_s",
                                      "beta_rate_est_rad_s")]
_TRUTH = ("alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s")
_IN = [TRACE_COLS.index(c) for c in ("sc_x_nt", "sc_y_nt", "sc_z_nt", "tet_x_nt", "tet_y_nt",
                                     "tet_z_nt", "current_ma")]   # = mc_kernels' M_* columns


def setup(scenario: str):
    """(plant, FSWConfig) of the scenario as ``edt-bench run`` resolves it."""
    cfg = scenario_mod.resolve(scenario, environ={})
    plant = build_plant(cfg, progress=False)
    table = tomllib.loads(fsw_table(cfg))["fsw"]
    return plant, FSWConfig(**table).validate()


def replay_sigma(fsw_cfg: FSWConfig, tr: np.ndarray) -> np.ndarray:
    """The filter's own 1-sigma of each state at each traced sample (inf while empty): the
    step replayed on the trace's inputs, its estimate checked bit for bit against the trace."""
    cfg = step.make_config(fsw_cfg)
    st = step.new_state(cfg)
    sig = np.full((tr.shape[0], 4), np.inf)
    col = TRACE_COLS.index
    for k, row in enumerate(tr):
        step.fsw_step(st, cfg, row[col("t_s")], row[1:4].copy(), int(row[col("sc_status")]),
                      row[5:8].copy(), int(row[col("tet_status")]), row[col("current_ma")],
                      control.GROUND_NONE)
        if not np.array_equal(st["x"][0], row[_EST]):
            raise BenchError(f"closed_loop: the replay differs from the trace at sample {k}")
        if st["phase"][0] != step.PHASE_EMPTY:
            sig[k] = np.sqrt(np.diag(ekf.inv_spd(st["hY"][0][st["best"][0]].copy())))
    return sig


def floor_sigma(fsw_cfg: FSWConfig, truth: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Cramer-Rao 1-sigma (n, 4) of the traced readings along the truth (module doc)."""
    meas = np.ascontiguousarray(tr[:, _IN])
    out = np.zeros((1,) + truth.shape)
    MK.crlb_sigma(truth[None].copy(), meas[None], step.make_config(fsw_cfg), out)
    return out[0]


def restart_figures(fsw_cfg: FSWConfig, truth, tr, kill_times_s, gap_s: int) -> list[dict]:
    """Per kill time and kind (none, warm, cold): the re-convergence of the module doc."""
    cfg = step.make_config(fsw_cfg)
    meas = np.ascontiguousarray(tr[:, _IN])
    ckpts, est, conv = R.uninterrupted(cfg, meas, list(kill_times_s))
    if not np.array_equal(est, tr[:, _EST]):
        raise BenchError("closed_loop: the readings replayed do not give the traced estimate")
    rows = []
    for t_kill, ck in zip(kill_times_s, ckpts):
        t1 = t_kill + gap_s
        floor = floor_sigma(fsw_cfg, truth[t1:].copy(), tr[t1:])   # from nothing at t1
        cold_2sigma = float(S._settle_time_s(np.all(2 * floor < S.BAND_RAD, axis=1)[None])[0])
        for kind in ("none", "warm", "cold"):
            d, j, f, rej = R.restart_run(kind, ck, cfg, fsw_cfg, truth, meas, t_kill + gap_s,
                                         (est, conv))
            rows.append({"kill_s": t_kill, "kind": kind, "declared_s": float(d),
                         "judged_s": float(j), "declared_outside_band": f,
                         "gate_rejected": bool(rej), "floor_2sigma_s": cold_2sigma})
    return rows


def one_run(plant, fsw_cfg: FSWConfig, seed: int, duration_s: int, restart_at=(),
            gap_s=10) -> dict:
    """The figures of the module doc for one noise seed."""
    res = run_active_deorbit(plant.system, plant.env, plant.initial, config=fsw_cfg,
                             sensors=plant.sensors.config, seed=seed, decimate_s=1.0,
                             max_days=duration_s / 86400.0, trace_steps=duration_s)
    tr, se = res.trace, res.series
    t_tr = tr[:, TRACE_COLS.index("t_s")]
    rows = np.searchsorted(se["t_s"], t_tr)          # the truth at each traced sample
    if np.any(rows >= se["t_s"].size) or not np.allclose(se["t_s"][rows], t_tr):
        raise BenchError("closed_loop: the series does not hold every traced sample")
    truth = np.stack([se[c][rows] for c in _TRUTH], axis=1)
    err = S.angle_errors(truth, tr[:, _EST])
    inside = S.inside_band(err)
    conv = tr[:, TRACE_COLS.index("converged")] > 0.5
    declared = float(t_tr[np.argmax(conv)]) if conv.any() else float("nan")
    judged = float(S._settle_time_s(inside[None])[0])
    bad = conv & ~inside
    sig = replay_sigma(fsw_cfg, tr)
    floor = floor_sigma(fsw_cfg, truth, tr)
    late = t_tr >= 20.0
    return {"restarts": restart_figures(fsw_cfg, truth, tr, restart_at, gap_s),
            "seed": seed, "declared_s": declared, "judged_s": judged,
            "declared_samples": int(conv.sum()), "declared_outside_band": int(bad.sum()),
            "declared_beyond_3_sigma": int(np.sum(conv & np.any(np.abs(err) > 3 * sig, axis=1))),
            "floor_1sigma_s": float(S._settle_time_s(np.all(floor < S.BAND_RAD, axis=1)[None])[0]),
            "floor_2sigma_s": float(S._settle_time_s(
                np.all(2 * floor < S.BAND_RAD, axis=1)[None])[0]),
            "beta_sigma_over_floor": float(np.median(sig[late, 1] / floor[late, 1]))
            if late.any() else None,
            "max_angle_err_declared_deg": float(np.degrees(np.abs(err[conv, :2])).max())
            if conv.any() else None}


def _dist(v) -> str:
    f = np.asarray(v, dtype=float)
    ok = f[np.isfinite(f)]
    if not ok.size:
        return "never"
    return (f"median {np.median(ok):.0f}, max {ok.max():.0f} s, within 60 s "
            f"{int(np.sum(f <= 60))} of {f.size}" + (f", never {int(np.sum(~np.isfinite(f)))}"
                                                    if ok.size < f.size else ""))


def _table(runs) -> list[str]:
    lines = ["| seed | declared (s) | truth-judged (s) | declared samples outside the band | "
             "declared beyond 3σ | max angle error while declared | Cramér–Rao 1σ / 2σ in the "
             "band from (s) | β 1σ / floor |", "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        m = r["max_angle_err_declared_deg"]
        q = r["beta_sigma_over_floor"]
        lines.append(f"| {r['seed']} | {r['declared_s']:.0f} | {r['judged_s']:.0f} | "
                     f"{r['declared_outside_band']} of {r['declared_samples']} | "
                     f"{r['declared_beyond_3_sigma']} | " + ("–" if m is None else f"{m:.2f}°")
                     + f" | {r['floor_1sigma_s']:.0f} / {r['floor_2sigma_s']:.0f} | "
                     + ("–" if q is None else f"{q:.3f}") + " |")
    return lines


def _restart_table(runs, kills, gap_s) -> list[str]:
    lines = [f"restarts {gap_s} s after the kill, times in s after the new FSW's first sample:",
             "| killed at | start | declared | truth-judged | declared samples outside the band "
             "| gate rejected | Cramér–Rao 2σ from the first sample, no prior |",
             "|---|---|---|---|---|---|---|"]
    for t_kill in kills:
        for kind in ("none", "warm", "cold"):
            rr = [x for r in runs for x in r["restarts"] if x["kill_s"] == t_kill
                  and x["kind"] == kind]
            lines.append(f"| {t_kill} s | {kind} | {_dist([x['declared_s'] for x in rr])} | "
                         f"{_dist([x['judged_s'] for x in rr])} | "
                         f"{sum(x['declared_outside_band'] for x in rr)} | "
                         + (str(sum(x["gate_rejected"] for x in rr)) if kind == "warm" else "–")
                         + " | " + (_dist([x["floor_2sigma_s"] for x in rr]) if kind == "cold"
                                    else "–") + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="active")
    ap.add_argument("--seeds", type=int, default=10, help="noise seeds 0..N-1 (default 10)")
    ap.add_argument("--duration", type=int, default=300, help="s per run (default 300)")
    add_fsw_arguments(ap, ["mode"], shown={"mode": "the scenario's"})
    ap.add_argument("--restart-at", default="", metavar="S,S",
                    help="kill times (s) of the restart figures (module doc)")
    ap.add_argument("--gap", type=int, default=10, help="s from a kill to the new FSW's "
                    "first sample (default 10)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.duration < 10:
        ap.error("need --seeds >= 1 and --duration >= 10")
    try:
        kills = [int(v) for v in args.restart_at.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--restart-at: whole seconds separated by commas (got {args.restart_at!r})")
    if any(not 0 <= k < args.duration - args.gap for k in kills) or args.gap < 1:
        ap.error("need 0 <= each --restart-at < --duration - --gap and --gap >= 1")
    try:
        plant, fsw_cfg = setup(args.scenario)
        if fsw_overrides(args):
            fsw_cfg = dataclasses.replace(fsw_cfg, **fsw_overrides(args)).validate()
        runs = [one_run(plant, fsw_cfg, s, args.duration, kills, args.gap)
                for s in range(args.seeds)]
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"scenario": args.scenario, "mode": fsw_cfg.mode, "runs": runs}))
        return 0
    print(f"{args.scenario}: {args.seeds} noise seeds x {args.duration} s, compiled closed loop, "
          f"law {fsw_cfg.mode}")
    print("\n".join(_table(runs)))
    print(f"declared: {_dist([r['declared_s'] for r in runs])}")
    print(f"truth-judged: {_dist([r['judged_s'] for r in runs])}")
    n_dec = sum(r["declared_samples"] for r in runs)
    n_bad = sum(r["declared_outside_band"] for r in runs)
    print(f"declared samples outside the band, pooled: {n_bad} of {n_dec}"
          + (f" ({n_bad / n_dec:.1%})" if n_dec else "")
          + f" in {sum(r['declared_outside_band'] > 0 for r in runs)} runs; beyond 3 of the "
          f"filter's 1σ: {sum(r['declared_beyond_3_sigma'] for r in runs)}")
    if kills:
        print("\n".join(_restart_table(runs, kills, args.gap)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
