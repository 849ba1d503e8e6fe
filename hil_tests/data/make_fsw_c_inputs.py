"""Make hil_tests/data/fsw_c_inputs.csv: flight-software input sequences recorded from the
bench's closed loop, with the events a flight software must survive written into them.

The cross-check of the C flight algorithms (hil_tests/test_fsw_c_core.py) feeds these rows
to the Python step (firmware_sim.step.fsw_step through firmware_sim.cycle.FlightSoftware) and
to the C one (firmware_sim/c through firmware_sim.c_core) and compares what they decide.

Two runs of the compiled closed loop (bench.studies.active_deorbit.run_active_deorbit: the
scenario's plant with IGRF, the bus's TAM noise (50 nT) and LSBs, the flight software's step
acting on the plant), traced at 1 Hz:

- ``active``: the ``active`` scenario (alpha 10, beta 15 deg), seed 0, 600 s; the cold start
  converges at ~227 s and the law then switches.  From 330 s on the trace is edited with the
  EVENTS below (what a replay of these rows does is then what the recorded loop did only up
  to 330 s; both flight softwares get the same edited rows);
- ``large``: a cold start from a large libration (alpha 50, beta -35 deg, alpha_dot 0.6 w0:
  Vtilde 2.7, just below tumbling), seed 1, 400 s, unedited;
- ``bank``: a cold start at alpha -15, beta -30 deg, where the first sample's two branches
  (-15, -30) and (2.3, 28.1) deg are both plausible: two hypotheses compete until the
  likelihood prunes one (the other runs lock at once), seed 2, 400 s, unedited.

Columns: run, t_s, the two TAMs (nT) with STATUS and a present flag, current_ma (empty: no
EDT_HK), ground (-1 none, 0 open, 1 closed: the override in force), and the law parameters a
GND_CMD sets from that row on (empty: unchanged); the plant's truth (rad, rad/s) for
reference.

Run:  .venv/bin/python hil_tests/data/make_fsw_c_inputs.py   (about 3 min with a cold numba
cache, 10 s with a warm one)
"""
from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from bench.studies import closed_loop as CL
from bench.studies.active_deorbit import run_active_deorbit
from bench.studies.active_kernels import TRACE_COLS

OUT = Path(__file__).with_name("fsw_c_inputs.csv")
COLUMNS = ("run", "t_s", "sc_x_nt", "sc_y_nt", "sc_z_nt", "sc_status", "sc_present",
           "tet_x_nt", "tet_y_nt", "tet_z_nt", "tet_status", "tet_present", "current_ma",
           "ground", "mode", "v_tilde_threshold", "power_threshold_w",
           "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s")
TRUTH = ("alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s")
#: (first row, last row, what) of the ``active`` run; rows are seconds
EVENTS = (
    (330, 337, "sc_absent"),          # no TAM_SC frame: missing after silent_cycles, WATCHDOG
    (345, 349, "tet_saturated"),      # TAM_TETHER STATUS SATURATED: counts as missing
    (360, 372, "current_absent"),     # no EDT_HK: the last current is kept
    (380, 394, "tet_bias"),           # +1500 nT on the tether TAM: NIS high -> diverged,
                                      # branch check, reset (reset_cycles)
    (420, 429, "ground_open"),        # GND_OVR 0
    (430, 439, "ground_closed"),      # GND_OVR 1, then none again
    (450, 450, "mode_open"), (470, 470, "mode_passive"), (490, 490, "mode_active"),
    (500, 500, "vt_th_0.05"), (520, 520, "p_th_1e-4"), (540, 540, "law_defaults"),
    (560, 560, "time_repeated"),      # the previous row's time again (a time fault)
    (561, 561, "time_backwards"),     # 5 s back
    (590, 599, "gap_700s"),           # the clock jumps 700 s (> max_gap_s): reinitialised
)


def trace(init_overrides: dict, scenario: str, seed: int, duration_s: int):
    """(trace rows, truth rows) of one closed-loop run."""
    plant, cfg = CL.setup(scenario)
    init = dataclasses.replace(plant.initial, **init_overrides)
    res = run_active_deorbit(plant.system, plant.env, init, config=cfg,
                             sensors=plant.sensors.config, seed=seed, decimate_s=1.0,
                             max_days=duration_s / 86400.0, trace_steps=duration_s)
    tr, se = res.trace, res.series
    rows = np.searchsorted(se["t_s"], tr[:, 0])
    truth = np.stack([se[c][rows] for c in TRUTH], axis=1)
    return tr, truth, cfg


def base_rows(run: str, tr, truth) -> list[dict]:
    col = TRACE_COLS.index
    out = []
    for r, x in zip(tr, truth):
        out.append({"run": run, "t_s": r[col("t_s")],
                    "sc": [r[col("sc_x_nt")], r[col("sc_y_nt")], r[col("sc_z_nt")]],
                    "sc_status": int(r[col("sc_status")]), "sc_present": 1,
                    "tet": [r[col("tet_x_nt")], r[col("tet_y_nt")], r[col("tet_z_nt")]],
                    "tet_status": int(r[col("tet_status")]), "tet_present": 1,
                    "current_ma": r[col("current_ma")], "ground": -1, "mode": "",
                    "v_tilde_threshold": "", "power_threshold_w": "", "truth": list(x)})
    return out


def _edit(row: dict, what: str, prev: dict) -> None:
    """Apply one event to one row (module doc)."""
    if what == "sc_absent":
        row["sc_present"] = 0
    elif what == "tet_saturated":
        row["tet_status"] = 1
    elif what == "current_absent":
        row["current_ma"] = ""
    elif what == "tet_bias":
        row["tet"] = [v + 1500.0 for v in row["tet"]]
    elif what.startswith("ground_"):
        row["ground"] = 0 if what == "ground_open" else 1
    elif what.startswith("mode_"):
        row["mode"] = what[5:]
    elif what == "vt_th_0.05":
        row["v_tilde_threshold"] = 0.05
    elif what == "p_th_1e-4":
        row["power_threshold_w"] = 1e-4
    elif what == "law_defaults":
        row["v_tilde_threshold"], row["power_threshold_w"] = 0.1, 0.0
    elif what == "time_repeated":
        row["t_s"] = prev["t_s"]
    elif what == "time_backwards":
        row["t_s"] = row["t_s"] - 5.0
    elif what == "gap_700s":
        row["t_s"] = row["t_s"] + 700.0
    else:
        raise ValueError(what)


def edited(rows: list[dict]) -> list[dict]:
    out = [dict(r) for r in rows]
    for first, last, what in EVENTS:
        for k in range(first, last + 1):
            _edit(out[k], what, out[k - 1])
    return out


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)


def _fmt_truth(v) -> str:
    return f"{float(v):.10g}"                  # a reference only: 10 digits are plenty


def write(rows: list[dict]) -> None:
    with open(OUT, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r["run"], _fmt(r["t_s"]), *map(_fmt, r["sc"]), r["sc_status"],
                        r["sc_present"], *map(_fmt, r["tet"]), r["tet_status"],
                        r["tet_present"], _fmt(r["current_ma"]), r["ground"], r["mode"],
                        r["v_tilde_threshold"], r["power_threshold_w"],
                        *map(_fmt_truth, r["truth"])])


def main() -> None:
    tr, truth, _ = trace({}, "active", 0, 600)
    rows = edited(base_rows("active", tr, truth))
    w0 = CL.setup("active")[1].omega0_resolved_rad_s
    tr, truth, _ = trace({"alpha_rad": math.radians(50.0), "beta_rad": math.radians(-35.0),
                          "alpha_rate_rad_s": 0.6 * w0}, "active", 1, 400)
    rows += base_rows("large", tr, truth)
    tr, truth, _ = trace({"alpha_rad": math.radians(-15.0), "beta_rad": math.radians(-30.0)},
                         "active", 2, 400)
    rows += base_rows("bank", tr, truth)
    write(rows)
    print(f"wrote {OUT} ({len(rows)} rows)")


if __name__ == "__main__":
    main()
