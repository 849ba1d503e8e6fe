"""Restarts of the flight software over the Table 1 campaign: warm (from the checkpoint) and
cold against not killed, re-convergence declared and judged with the truth.

For every run of the campaign (300 runs x 1000 s, seed 1, the default FSW) and every kill time
t_k (:data:`KILL_TIMES_S`): the FSW runs on the run's readings up to t_k and is "killed"; its
last checkpoint is the state after the cycle at t_k (edt-fsw writes one after every cycle).
A new FSW takes the readings from t_k + gap on (gap = 10 s, the closed loop's kill at 30 s and
restart at 40 s), started

- **none**: not killed -- the uninterrupted FSW over the same samples (the reference);
- **warm**: :func:`firmware_sim.restart.decide` on that checkpoint (propagated over the gap,
  inflated, NIS gate before CONVERGED), the path ``edt-fsw --nvm`` takes;
- **cold**: the power-on state (the robust cold start at an arbitrary moment);
- **foreign**: warm from the checkpoint of *another* run at the same time (a file that does
  not belong to this plant): the NIS gate must reject it.

Per restart: the declared re-convergence (first CONVERGED sample, s after the first sample of
the new FSW), the truth-judged one (from then on all errors inside the band 0.3 deg,
0.01 deg/s), samples declared while outside the band, and whether the gate rejected.

    .venv/bin/python -m bench.studies.restarts [--runs 300] [--gap 10] [--kill-times 30,120]
        [--json]

A kill at 30 s hits most runs before their first convergence (the checkpoint then holds the
acquisition bank); from 120 s on nearly all have converged.  Kill times later than the
duration minus the gap are an error (exit 2).
"""
from __future__ import annotations

import json

import numpy as np

from bench.studies import mc_kernels as K
from bench.studies import mc_stats as S
from bench.studies import montecarlo as mc
from bench.studies.study_cli import progress, study_parser
from firmware_sim import restart, step

KILL_TIMES_S = (30, 120, 300, 600)
KINDS = ("none", "warm", "cold", "foreign")


def _run(st, cfg, meas, t0):
    n = meas.shape[0]
    est, nis = np.zeros((n, 4)), np.zeros(n)
    flags = np.zeros((n, K.N_FLAGS), dtype=np.int64)
    K.fsw_over_inputs(st, cfg, np.ascontiguousarray(meas), est, nis, flags, float(t0))
    return est, flags[:, K.F_CONVERGED].astype(bool)


def uninterrupted(cfg, meas, kill_times):
    """One FSW over the whole run: the state after the cycle at each kill time (what edt-fsw
    had written last), and its estimate (n, 4) and CONVERGED (n,) over the run (the
    reference "none": not killed)."""
    st = step.new_state(cfg)
    ckpts, ests, convs, k0 = [], [], [], 0
    for t in (*kill_times, meas.shape[0] - 1):
        est, conv = _run(st, cfg, meas[k0:t + 1], k0)
        ests.append(est)
        convs.append(conv)
        ckpts.append(st.copy())
        k0 = t + 1
    return ckpts[:-1], np.concatenate(ests), np.concatenate(convs)


def restart_run(kind, ckpt, cfg, config, truth, meas, t_first, ref):
    """One restart at sample ``t_first``: (declared s, truth-judged s, false samples,
    rejected) after the first sample of the new FSW; kind "none" reads the uninterrupted
    FSW's ``ref`` = (estimate, CONVERGED) from the same sample on."""
    info = None
    if kind == "none":
        est, conv = ref[0][t_first:], ref[1][t_first:]
    else:
        if kind == "cold":
            st = step.new_state(cfg)
        else:
            st, info = restart.decide(ckpt, "", cfg, config, float(t_first))
            if st is None:
                st = step.new_state(cfg)
        est, conv = _run(st, cfg, meas[t_first:], t_first)
    err = S.angle_errors(truth[t_first:], est)
    inside = S.inside_band(err)
    declared = float(np.argmax(conv)) if conv.any() else np.nan
    judged = S._settle_time_s(inside[None])[0]
    if info is not None:
        info.follow(st)
    rejected = info is not None and info.kind == "cold"
    return declared, judged, int(np.sum(conv & ~inside)), rejected


def study(runs=300, duration_s=1000.0, seed=1, gap_s=10, kill_times=KILL_TIMES_S,
          log=None) -> dict:
    """Every restart of the module doc; arrays (kill time, run) per kind and figure."""
    log = log or (lambda m: None)
    mcc = mc.MonteCarloConfig(runs=runs, duration_s=duration_s, seed=seed)
    out = mc.simulate_runs(mcc, range(runs))
    cfg = step.make_config(mcc.fsw)
    truth, meas = out["truth"], out["meas"]
    ref = [uninterrupted(cfg, meas[i], kill_times) for i in range(runs)]
    ckpts = [r[0] for r in ref]
    shape = (len(kill_times), runs)
    res = {k: {f: np.full(shape, np.nan) for f in ("declared", "judged", "false", "rejected")}
           for k in KINDS}
    for a, t_kill in enumerate(kill_times):
        t_first = t_kill + gap_s
        for i in range(runs):
            for kind in KINDS:
                ck = ckpts[(i + 1) % runs][a] if kind == "foreign" else ckpts[i][a]
                r = restart_run(kind, ck, cfg, mcc.fsw, truth[i], meas[i], t_first, ref[i][1:])
                for f, v in zip(("declared", "judged", "false", "rejected"), r):
                    res[kind][f][a, i] = v
        log(f"restarts: kill at {t_kill} s done")
    return {"kill_times_s": list(kill_times), "gap_s": gap_s, "runs": runs, "res": res}


def _dist(v) -> dict:
    f = v[np.isfinite(v)]
    return {"median": float(np.median(f)) if f.size else None,
            "p95": float(np.percentile(f, 95)) if f.size else None,
            "max": float(f.max()) if f.size else None,
            "within_60_s": int(np.sum(v <= 60)), "never": int(np.sum(~np.isfinite(v)))}


def summary(s: dict) -> dict:
    """Per kill time and kind: the distributions (JSON-able)."""
    rows = []
    for a, t in enumerate(s["kill_times_s"]):
        for kind in KINDS:
            r = s["res"][kind]
            rows.append({"kill_s": t, "kind": kind, "declared": _dist(r["declared"][a]),
                         "judged": _dist(r["judged"][a]),
                         "false_samples": int(np.nansum(r["false"][a])),
                         "false_runs": int(np.sum(r["false"][a] > 0)),
                         "rejected": int(np.nansum(r["rejected"][a]))})
    return {"runs": s["runs"], "gap_s": s["gap_s"], "rows": rows}


def table(sm: dict) -> str:
    """Markdown table of :func:`summary`."""
    lines = [f"restart {sm['gap_s']} s after the kill, {sm['runs']} runs; times in s after the "
             "new FSW's first sample",
             "| killed at | start | declared median / p95 / max | declared within 60 s | "
             "truth-judged median / p95 / max | judged within 60 s | declared while outside "
             "the band | gate rejected |", "|---|---|---|---|---|---|---|---|"]

    def d(x):
        return "/".join("–" if x[k] is None else f"{x[k]:.0f}" for k in ("median", "p95", "max"))
    for r in sm["rows"]:
        lines.append(f"| {r['kill_s']} s | {r['kind']} | {d(r['declared'])} | "
                     f"{r['declared']['within_60_s']} (never {r['declared']['never']}) | "
                     f"{d(r['judged'])} | {r['judged']['within_60_s']} | "
                     f"{r['false_samples']} samples, {r['false_runs']} runs | "
                     f"{r['rejected'] if r['kind'] in ('warm', 'foreign') else '–'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = study_parser(__doc__)
    ap.add_argument("--gap", type=int, default=10, help="s from the kill to the new FSW's "
                    "first sample (default 10)")
    ap.add_argument("--kill-times", default=",".join(map(str, KILL_TIMES_S)), metavar="S,S",
                    help="sample times of the kills, s (default %(default)s)")
    args = ap.parse_args(argv)
    try:
        kills = tuple(int(v) for v in args.kill_times.split(","))
    except ValueError:
        ap.error(f"--kill-times must be integers, got {args.kill_times!r}")
    if args.runs < 1 or args.gap < 1 or not all(0 <= t < args.duration - args.gap for t in kills):
        ap.error("need --runs >= 1, --gap >= 1 and kill times in [0, duration - gap)")
    s = study(args.runs, args.duration, args.seed, args.gap, kills,
              log=progress)
    sm = summary(s)
    print(json.dumps(sm) if args.json else table(sm))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
