"""HIL: ``make demo``'s story happens. The demo scenario runs headless (no Rerun) through
``python -m bench.demo``, at its own 60x (about a minute); the assertions read the plant's
record of the bus (``truth.npz``) with their own few lines, not the demo's printout or its
story module, and then check that the printed story agrees with them.

Not lock-step: the supervisor injects the fault when the passive recorder sees its simulation
time, and in lock-step the recorder falls behind the plant by hundreds of steps on a loaded
host (measured: ~800 of 3000), so the kill can land after the run's end. Not faster than 60x:
at 100x a loaded 2-core host stalls edt-fsw for seconds of simulated time (watchdog trips,
the fault's watchdog bound missed).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wallclock
from test_hil_loop import CHILD_ENV, ROOT, STARTUP_BUDGET_S, bus_flags

pytestmark = pytest.mark.bus

LAW_OPEN, LAW_CLOSE = {3}, {1, 2}       # EDT_SWITCH_CMD.REASON: POWER_POSITIVE; LOW, NEGATIVE
ACQUIRING = 6


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory, bus_config_factory):
    tmp = tmp_path_factory.mktemp("demo")
    out = tmp / "run"
    # The demo's own 60x (3000 s in 50 s of wall) on the host. In the vcan stage's guest its
    # loop reached 3.8x of it and missed the restart's bound: there the pace is divided by
    # the measured round-trip slowdown (wallclock.paced; the restart's delay is in sim time).
    speed = wallclock.paced(60)
    pace = ["--speed", f"{speed:g}"] if wallclock.calibrated() else []
    cmd = [sys.executable, "-m", "bench.demo", "--rerun", "off", "--out", str(out), *pace,
           *bus_flags(bus_config_factory())]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=CHILD_ENV,
                         timeout=3 * 3000 / speed + 2 * STARTUP_BUDGET_S)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    with np.load(out / "truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    fsw = json.loads((out / "fsw_stats.json").read_text())   # the last edt-fsw's own report
    return res.stdout, json.loads((out / "summary.json").read_text()), truth, fsw


def _gaps(answered: np.ndarray, min_steps: int) -> list[tuple[int, int]]:
    idx = np.flatnonzero(~answered)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
    return [(int(r[0]), int(r[-1]) + 1) for r in runs if r.size >= min_steps]


def test_the_story_happened(demo_run):
    stdout, summary, tr, fsw = demo_run
    t, closed, reason = tr["t_s"], tr["switch_closed"], tr["cmd_reason"]
    estimate = np.isfinite(tr["est_alpha_rad"])
    answered = tr["cmd_rx_ns"] >= 0
    k_conv = int(np.argmax(estimate))
    # CONVERGED claims the band at 2 sigma: from the demo's start (the ascending node, beta
    # the rotation about a nearly horizontal field) the Cramer-Rao 2-sigma of every state is
    # inside the band from 259 s (bench.studies.closed_loop --scenario demo)
    assert estimate[k_conv] and t[k_conv] < 300.0, "no convergence within 300 s"
    # edt-fsw killed: the longest gap in its commands (30 s and the new process's start-up;
    # a loaded host may add gaps of a few steps), after the convergence.
    gaps = [g for g in _gaps(answered, 1) if g[0] > k_conv]
    a, b = max(gaps, key=lambda g: g[1] - g[0])
    assert t[b] - t[a] >= 30.0, gaps
    assert b < t.size, "edt-fsw never answered again"
    # The law acted: its commands changed the state they ask for, both ways, and the switch
    # followed at the next step (unless the watchdog held it: a loaded host).
    law = np.flatnonzero(np.isin(reason, list(LAW_OPEN | LAW_CLOSE)))
    asked = tr["cmd_closed"][law]
    turns = law[1:][np.diff(asked) != 0]
    followed = turns[(turns + 1 < t.size) &
                     (closed[np.minimum(turns + 1, t.size - 1)] == tr["cmd_closed"][turns])]
    opens = followed[tr["cmd_closed"][followed] == 0]
    closes = followed[tr["cmd_closed"][followed] == 1]
    assert opens.size >= 1 and closes.size >= 1, (opens, closes)
    first_open = law[0] if tr["cmd_closed"][law[0]] == 0 else opens[0]
    assert first_open < a, "the law did not act before the kill"
    # A new edt-fsw: warm from the old one's checkpoint (NVM), or acquiring without an
    # estimate; either way its estimate is back (converged) and the law commands again.
    restart = fsw.get("restart") or {}
    assert restart.get("kind") == "warm" or (reason[b] == ACQUIRING and not estimate[b]), \
        (restart, reason[b])
    k_re = b + int(np.argmax(estimate[b:]))
    assert estimate[k_re] and t[k_re] - t[b] < 300.0   # the cold start's measured max, 293 s
    assert np.isin(reason[k_re:], list(LAW_OPEN | LAW_CLOSE)).any()
    assert tr["watchdog"][a:b].any(), "the switch watchdog never tripped while edt-fsw was dead"
    # The supervisor's account: killed after the convergence, restarted once, bound met.
    (fault,) = summary["faults"]
    assert fault["name"] == "fsw_crash_restart" and fault["end_s"] >= fault["at_s"] > t[k_conv]
    assert fault["passed"], fault["failures"]
    assert summary["ok"] is True and summary["bus_integrity"]["clean"]
    # The printed story says the same.
    s = summary["story"]
    assert s["converged_s"] == t[k_conv]
    assert (t[a], t[b], t[k_re]) in [(x["from_s"], x["to_s"], x["reconverged_s"])
                                     for x in s["silences"]]
    assert f"t = {t[k_conv]:6.0f} s  estimate converged" in stdout
    assert "ok: true" in stdout
