"""HIL: the sensor and housekeeping faults of the catalogue (docs/faults.md) in one closed-loop
run — each fault in a window of its own, far enough apart that the loop is nominal again before
the next one (every reaction is judged from "nominal before" to "recovered after").

One lock-step run on the test bus (timing is not the point; lock-step makes it deterministic
and fast), active law from alpha 3, beta 6 deg: below the law's Vtilde threshold, so the circuit
stays closed and current flows (the ammeter and cathode faults need it), while a fault's safe
state (reason WATCHDOG) and the estimate's excursion are still plain to see.

Each test asserts its fault's entry in the summary (``faults[].passed``: the catalogue's bound,
checked by bench.faults.verdict) and the reaction again from the run's own record
(``truth.npz``, the candump log decoded with cantools), so a wrong verdict does not go unseen.

The faults are injected by the plant, the same on any bus: not repeated in the vcan micro-VM
(the frame faults are, in test_faults_frames.py).
"""
from __future__ import annotations

import can
import cantools
import numpy as np
import pytest

from test_hil_loop import ROOT, campaign_scenario, run_loop

pytestmark = pytest.mark.bus

#: (fault, value) of the campaign; the windows are 100-150 s apart.
CAMPAIGN = {
    "tam_sc_silent": '"200:20"',       # after CONVERGED (~178 s from this start)
    "tam_tether_silent": '"250:20"',
    "tam_saturated": '{ at_s = 350, duration_s = 10, tam = "TAM_TETHER" }',
    "hk_lost": '"420:30"',
    "ammeter_fail": '"500:30"',
    "cathode_fault": '"580:30"',
    "tam_bias_step": '"660:30"',
    "tam_noise_burst": '"800:20"',
    "tam_stuck": '"920:60"',
}
DURATION_S = 1120


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, bus_config_factory):
    tmp = tmp_path_factory.mktemp("sensor_campaign")
    sc = campaign_scenario(tmp, CAMPAIGN, DURATION_S)
    res, s, out, wall = run_loop(tmp, bus_config_factory(), sc, timeout_s=300)
    db = cantools.database.load_file(ROOT / "protocols" / "edt.dbc")
    hk = {}
    step = -1
    for m in can.LogReader(str(out / "bus.log")):
        name = db.get_message_by_frame_id(m.arbitration_id).name
        if name == "SIM_TIME":
            step = int(db.decode_message(m.arbitration_id, bytes(m.data))["STEP"])
        elif name == "EDT_HK":
            hk[step + 1] = db.decode_message(m.arbitration_id, bytes(m.data),
                                             decode_choices=False)
    return res, s, np.load(out / "truth.npz"), hk


def entry(s, name):
    found = [f for f in s["faults"] if f["name"] == name]
    assert len(found) == 1, s["faults"]
    return found[0]


def check(campaign, name):
    """The fault's verdict entry, asserted passed, with the run's record."""
    res, s, tr, hk = campaign
    assert s["completed"] and s["crash"] is None, res.stderr[-3000:]
    e = entry(s, name)
    assert e["passed"], (e["failures"], e["reaction"])
    return e, tr, hk


def window(e):
    return int(e["at_s"]), int(e["end_s"]) + 1


def test_run_is_ok(campaign):
    """Every fault met its bound, so the run is ok (exit 0) and the bus was clean."""
    res, s, tr, hk = campaign
    assert res.returncode == 0 and s["ok"], [(f["name"], f["failures"]) for f in s["faults"]
                                             if not f["passed"]]
    assert s["watchdog_trips"] == 0 and s["lockstep_timeouts"] == 0
    assert [f["name"] for f in s["faults"]] == list(CAMPAIGN)


def _missing(campaign, name, flag):
    e, tr, hk = check(campaign, name)
    a, b = window(e)
    miss = tr[flag]
    on = a + int(np.flatnonzero(miss[a:b])[0])
    assert on - a <= 3                                    # flagged after 3 missing cycles
    assert not miss[a - 20:a].any() and miss[on:b].all()
    assert np.all(tr["cmd_reason"][on:b] == 4)            # held in the safe state (WATCHDOG)
    assert np.all(tr["switch_closed"][on + 1:b] == 1)
    assert np.all(tr["cmd_rx_ns"][a:b + 10] >= 0) and not tr["watchdog"][a:b + 10].any()
    assert not miss[b:b + 5].any()                        # clear as soon as it reads again
    assert e["reaction"]["recovered_at_s"] - (b - 1) <= 5


def test_tam_sc_silent(campaign):
    _missing(campaign, "tam_sc_silent", "fsw_tam_sc_missing")


def test_tam_tether_silent(campaign):
    _missing(campaign, "tam_tether_silent", "fsw_tam_tet_missing")


def test_tam_saturated(campaign):
    e, tr, hk = check(campaign, "tam_saturated")
    assert e["counts"] == {"saturated": 10} and e["params"]["tam"] == "TAM_TETHER"
    _missing(campaign, "tam_saturated", "fsw_tam_tet_missing")


def _upset(campaign, name, detect_s):
    e, tr, hk = check(campaign, name)
    a, b = window(e)
    r = e["reaction"]
    assert r["nominal_before"] and r["detected_at_s"] - a <= detect_s
    k = int(r["detected_at_s"])
    health = (tr["est_diverged"][k] == 1 or tr["est_resets"][k] > tr["est_resets"][a - 1] or
              tr["cmd_reason"][k] in (4, 6))
    assert health, (k, tr["est_diverged"][k], tr["est_resets"][k], tr["cmd_reason"][k])
    assert np.all(tr["cmd_rx_ns"][a:b + 60] >= 0) and not tr["watchdog"][a:b + 60].any()
    conv = int(r["reconverged_at_s"])
    assert conv - (b - 1) <= 60
    settle = slice(conv, conv + 10)
    err_a = np.degrees(np.abs(tr["est_alpha_rad"][settle] - tr["alpha_rad"][settle]))
    assert np.all(err_a <= 0.5)
    return e, tr


def test_tam_bias_step(campaign):
    _upset(campaign, "tam_bias_step", 8)


def test_tam_noise_burst(campaign):
    _upset(campaign, "tam_noise_burst", 8)


def test_tam_stuck(campaign):
    _upset(campaign, "tam_stuck", 60)


def _steady(tr, a, b):
    assert np.all(tr["cmd_rx_ns"][a:b + 10] >= 0) and not tr["watchdog"][a:b + 10].any()
    ea = np.degrees(np.abs(tr["est_alpha_rad"][a:b] - tr["alpha_rad"][a:b]))
    eb = np.degrees(np.abs(tr["est_beta_rad"][a:b] - tr["beta_rad"][a:b]))
    assert np.all(ea <= 0.5) and np.all(eb <= 1.5), (ea.max(), eb.max())


def test_hk_lost(campaign):
    e, tr, hk = check(campaign, "hk_lost")
    a, b = window(e)
    assert e["counts"] == {"silent": 30}
    assert not any(a <= k < b for k in hk) and all(k in hk for k in range(a - 5, a))
    _steady(tr, a, b)


def test_ammeter_fail(campaign):
    e, tr, hk = check(campaign, "ammeter_fail")
    a, b = window(e)
    assert all(hk[k]["CURRENT"] == 0 for k in range(a, b))
    flowing = [k for k in range(a, b) if tr["current_a"][k] > 0]
    assert len(flowing) > 10                          # current flowed: the reading was wrong
    _steady(tr, a, b)


def test_cathode_fault(campaign):
    e, tr, hk = check(campaign, "cathode_fault")
    a, b = window(e)
    assert all(hk[k]["CATHODE"] == 2 and hk[k]["CURRENT"] == 0 for k in range(a, b))
    assert hk[a - 1]["CATHODE"] == 1 and hk[b]["CATHODE"] == 1
    assert np.all(tr["current_a"][a + 1:b] == 0)          # no emission, no current
    closed_after = [k for k in range(b + 1, b + 20) if tr["switch_closed"][k]]
    assert closed_after and all(tr["current_a"][k] > 0 for k in closed_after)
    _steady(tr, a, b)
