"""Speed of the compiled active deorbit (bench/studies/active_deorbit.py) against the Python-hook path.

Usage::

    .venv/bin/python -m bench.perf.active_deorbit_speed [--days 0.5] [--python-steps 1800] [--json]

Runs ``--days`` of the closed loop from 650 km (F10.7 = 150, PyIRI grid from the cache or, if
it is not cached, a constant n_e; Vtilde_th = 0.01, EKF step 0.1 s) with the field held over
the step (default engine) and per RK4 stage, after one warm-up call that loads the numba
cache; then ``--python-steps`` cycles of ``run_deorbit(..., controller=FswController)``.
Prints one-second steps per wall second and per CPU second of this process (the CPU figure is
what the machine's load does not change) and the projection to the ~1.05e7 steps of a full
650 -> 200 km run.  The load average is printed because the wall figures scale with it.
"""
from __future__ import annotations

import os
import time

from bench.perf import figures

FULL_RUN_STEPS = 1.05e7            # ~121 days of one-second cycles (the passive 650 -> 200 km)


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def _measure(args) -> dict:
    """The figures: warm-up, the compiled engine (field held, field per stage) over
    ``args.days`` and the Python-hook engine over ``args.python_steps`` steps."""
    from bench.errors import BenchError
    from bench.plant import simulator as S
    from bench.studies.active_deorbit import fsw_config, run_active_deorbit
    from bench.studies.fsw_adapter import FswController
    from bench.wire_format import sensor_config

    try:
        env = S.Environment.build(f107=150.0, progress=False)
        ion = "pyiri"
    except BenchError:
        env = S.Environment.build(ionosphere="constant", ne_m3=5e11, progress=False)
        ion = "constant"
    init = S.InitialState()
    cfg = fsw_config(step_s=0.1, v_tilde_threshold=0.01)
    _, warm_s, _ = _timed(lambda: run_active_deorbit(None, env, init, cfg, max_days=60 / 86400))
    out = {"ionosphere": ion, "load_avg_1min": os.getloadavg()[0], "warmup_s": warm_s}
    n = int(round(args.days * 86400))
    for name, fps in (("compiled_field_held", False), ("compiled_field_per_stage", True)):
        _, wall, cpu = _timed(lambda: run_active_deorbit(None, env, init, cfg,
                                                         max_days=args.days,
                                                         field_per_stage=fps))
        out[name] = {"steps": n, "wall_s": wall, "cpu_s": cpu, "steps_per_wall_s": n / wall,
                     "steps_per_cpu_s": n / cpu,
                     "full_run_wall_min": FULL_RUN_STEPS / (n / wall) / 60,
                     "full_run_cpu_min": FULL_RUN_STEPS / (n / cpu) / 60}
    m = args.python_steps
    ctl = FswController(step_s=0.1, v_tilde_threshold=0.01)
    _, wall, cpu = _timed(lambda: S.run_deorbit(None, env, init, controller=ctl,
                                                sensors=sensor_config(), max_days=m / 86400))
    out["python_hook"] = {"steps": m, "wall_s": wall, "cpu_s": cpu, "steps_per_wall_s": m / wall,
                          "steps_per_cpu_s": m / cpu,
                          "full_run_cpu_h": FULL_RUN_STEPS / (m / cpu) / 3600}
    out["cpu_speedup_held_vs_python"] = (out["compiled_field_held"]["steps_per_cpu_s"]
                                         / out["python_hook"]["steps_per_cpu_s"])
    return out


def _print(out: dict) -> None:
    print(f"active deorbit speed (ionosphere {out['ionosphere']}, load "
          f"{out['load_avg_1min']:.1f}, warm-up {out['warmup_s']:.1f} s)")
    for name in ("compiled_field_held", "compiled_field_per_stage"):
        r = out[name]
        print(f"  {name:26s} {r['steps']} steps: {r['steps_per_wall_s']:8.0f} steps/wall-s, "
              f"{r['steps_per_cpu_s']:8.0f} steps/cpu-s -> full run {r['full_run_wall_min']:.1f} "
              f"min wall here, {r['full_run_cpu_min']:.1f} min on an idle core")
    r = out["python_hook"]
    print(f"  {'python_hook':26s} {r['steps']} steps: {r['steps_per_wall_s']:8.0f} steps/wall-s, "
          f"{r['steps_per_cpu_s']:8.0f} steps/cpu-s -> full run {r['full_run_cpu_h']:.1f} h on "
          "an idle core")
    print(f"  compiled (field held) / python hook, per CPU second: "
          f"{out['cpu_speedup_held_vs_python']:.0f}x")


def main(argv=None) -> int:
    ap = figures.parser("bench.perf.active_deorbit_speed", __doc__)
    ap.add_argument("--days", type=float, default=0.5, help="simulated days of each compiled "
                    "run (default 0.5)")
    ap.add_argument("--python-steps", type=int, default=1800,
                    help="one-second steps of the Python-hook run (default 1800)")
    args = ap.parse_args(argv)
    out = _measure(args)
    return figures.show(out, args.json, lambda: _print(out))


if __name__ == "__main__":
    raise SystemExit(main())
