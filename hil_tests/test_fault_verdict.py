"""The faults' verdict (bench.faults.observe, bench.faults.verdict) on synthetic runs: the
observed reaction times, and each bound passing exactly when the reaction is inside it — so a
reaction just outside a bound is seen to fail."""
from __future__ import annotations

import numpy as np
import pytest

from bench.faults.observe import RunView, reaction
from bench.faults.spec import make
from bench.faults.verdict import evaluate

N = 200


def clean_truth() -> dict:
    t = np.arange(N, dtype=float)
    alpha = np.radians(10.0) * np.sin(2e-3 * t)
    return {"t_s": t, "alpha_rad": alpha, "beta_rad": np.zeros(N),
            "est_alpha_rad": alpha + np.radians(0.05), "est_beta_rad": np.full(N, 0.001),
            "cmd_rx_ns": np.arange(N) + 1, "watchdog": np.zeros(N, int),
            "switch_closed": np.ones(N, int), "cmd_reason": np.full(N, 1),
            "est_resets": np.zeros(N), "fsw_tam_sc_missing": np.zeros(N, int),
            "fsw_tam_tet_missing": np.zeros(N, int), "est_diverged": np.zeros(N),
            "current_a": np.full(N, 0.2)}


CFG = {"run": {"step_s": 1.0, "duration_s": float(N)}, "control": {"mode": "active"},
       "switch": {"watchdog_s": 3.0, "default_closed": True}}


def verdict(truth, inj, counts=None, process=None, summary=None, plant_stats=None,
            recorder=None):
    plant = [] if process else [{"name": inj.name, "at_s": inj.at_s,
                                 "duration_s": inj.duration_s, "counts": counts or {},
                                 "first_s": inj.at_s,
                                 "last_s": inj.at_s + max(inj.duration_s - 1, 0)}]
    s = {"steps": N, **(summary or {})}
    return evaluate([inj], plant, process, truth, s, plant_stats or {}, CFG, recorder or {})[0]


def silent(truth, at, dur, flag_delay, recover_delay=1):
    tr = dict(truth)
    flag = np.zeros(N, int)
    flag[at + flag_delay: at + dur] = 1
    tr["fsw_tam_sc_missing"] = flag
    reason = tr["cmd_reason"].copy()
    reason[at + flag_delay: at + dur + recover_delay] = 4          # held safe
    tr["cmd_reason"] = reason
    return tr


def test_reaction_times_of_a_clean_run_are_none_but_recovery():
    view = RunView(clean_truth(), 1.0, N)
    r = reaction(view, 50.0, 69.0)
    assert r["nominal_before"] and r["watchdog_at_s"] is None and r["detected_at_s"] is None
    assert r["reconverged_at_s"] == 69.0 and r["recovered_at_s"] == 69.0


def test_a_later_faults_watchdog_is_not_this_ones():
    """A watchdog 10 steps after a fault's end is its reaction, unless the run's next fault
    began before it (then it is the next one's)."""
    tr = clean_truth()
    tr["watchdog"] = tr["watchdog"].copy()
    tr["watchdog"][80:83] = 1
    view = RunView(tr, 1.0, N)
    assert reaction(view, 50.0, 70.0)["watchdog_at_s"] == 80.0
    assert reaction(view, 50.0, 70.0, next_at_s=78.0)["watchdog_at_s"] is None
    assert reaction(view, 50.0, 70.0, next_at_s=85.0)["watchdog_at_s"] == 80.0


@pytest.mark.parametrize("flag_delay, passed", [(2, True), (3, True), (4, False)])
def test_tam_silent_detection_bound_3_s(flag_delay, passed):
    inj = make("tam_sc_silent", 50, 20)
    e = verdict(silent(clean_truth(), 50, 20, flag_delay), inj, {"silent": 20})
    assert e["reaction"]["detected_at_s"] == 50 + flag_delay
    assert e["passed"] is passed, e["failures"]


def test_tam_silent_fails_when_a_command_is_missing_or_the_watchdog_trips():
    inj = make("tam_sc_silent", 50, 20)
    tr = silent(clean_truth(), 50, 20, 2)
    tr["cmd_rx_ns"] = tr["cmd_rx_ns"].copy()
    tr["cmd_rx_ns"][60] = -1
    e = verdict(tr, inj, {"silent": 20})
    assert not e["passed"] and "steps without a command" in e["failures"][0]
    tr = silent(clean_truth(), 50, 20, 2)
    tr["watchdog"] = tr["watchdog"].copy()
    tr["watchdog"][64:] = 1
    e = verdict(tr, inj, {"silent": 20})
    assert not e["passed"] and any("watchdog" in f for f in e["failures"])


@pytest.mark.parametrize("recover_delay, passed", [(1, True), (5, True), (7, False)])
def test_tam_silent_recovery_bound_5_s(recover_delay, passed):
    inj = make("tam_sc_silent", 50, 20)
    e = verdict(silent(clean_truth(), 50, 20, 2, recover_delay), inj, {"silent": 20})
    assert e["passed"] is passed, (e["reaction"], e["failures"])


def test_upset_needs_detection_and_reconvergence():
    inj = make("tam_bias_step", 50, 30)
    tr = clean_truth()
    tr["est_diverged"] = np.where((np.arange(N) >= 55) & (np.arange(N) < 85), 1.0, 0.0)
    tr["est_beta_rad"] = np.where((np.arange(N) >= 52) & (np.arange(N) < 100),
                                  np.radians(5.0), 0.001)          # off until t = 100
    e = verdict(tr, inj, {"bias": 30})
    assert e["reaction"]["detected_at_s"] == 55.0 and e["reaction"]["reconverged_at_s"] == 100.0
    assert e["passed"], e["failures"]
    tr["est_beta_rad"] = np.where(np.arange(N) >= 52, np.radians(5.0), 0.001)  # never again
    e = verdict(tr, inj, {"bias": 30})
    assert not e["passed"] and "not re-converged" in " ".join(e["failures"])


def process_report(name, at, end, **extra):
    return [{"name": name, "requested_at_s": at, "duration_s": extra.pop("duration_s", 0.0),
             "at_s": at, "end_s": end, "wall_s": 1.0, "error": None, **extra}]


@pytest.mark.parametrize("trip_at, passed", [(43, True), (44, True), (45, False)])
def test_fsw_crash_watchdog_bound(trip_at, passed):
    """Last command at step 40, watchdog_s 3: the fallback is due at 43, 1 s of slack."""
    tr = clean_truth()
    tr["cmd_rx_ns"] = np.where(np.arange(N) <= 40, 1, -1)
    tr["watchdog"] = (np.arange(N) >= trip_at).astype(int)
    inj = make("fsw_crash", 40)
    e = verdict(tr, inj, process=process_report("fsw_crash", 40.0, 40.0))
    assert e["reaction"]["watchdog_at_s"] == trip_at and e["reaction"]["fallback_state"] == "closed"
    assert e["passed"] is passed, e["failures"]


def test_fsw_crash_restart_bounds():
    tr = clean_truth()
    k = np.arange(N)
    tr["cmd_rx_ns"] = np.where((k <= 40) | (k >= 60), 1, -1)
    tr["watchdog"] = ((k >= 43) & (k < 60)).astype(int)
    tr["est_alpha_rad"] = np.where((k > 40) & (k < 90), np.nan, tr["est_alpha_rad"])
    inj = make("fsw_crash_restart", 40, 10)
    rep = process_report("fsw_crash_restart", 40.0, 50.0, duration_s=10.0)
    e = verdict(tr, inj, process=rep)
    assert e["reaction"]["fsw_reset_at_s"] == 60.0 and e["passed"], e["failures"]
    tr["est_alpha_rad"] = np.where(k > 40, np.nan, tr["est_alpha_rad"])     # never converges
    e = verdict(tr, inj, process=rep)
    assert not e["passed"] and any("re-converged" in f for f in e["failures"])


def test_bit_flip_counts_must_match_every_receiver():
    inj = make("bit_flip", 50, None, {"count": 5})
    rx = {"rejects_by_frame": {"TAM_SC": {"bad_crc": 5}}}
    ok = verdict(clean_truth(), inj, {"flipped": 5}, summary={"fsw": {"receiver": rx}},
                 recorder=rx)
    assert ok["passed"], ok["failures"]
    short = {"rejects_by_frame": {"TAM_SC": {"bad_crc": 4}}}
    bad = verdict(clean_truth(), inj, {"flipped": 5}, summary={"fsw": {"receiver": rx}},
                  recorder=short)
    assert not bad["passed"] and "recorder rejected 4 TAM_SC as bad_crc, 5" in bad["failures"][0]


def test_plant_stall_reported_and_no_burst():
    inj = make("plant_stall", 50, 3)
    rep = process_report("plant_stall", 50.0, 51.0, duration_s=3.0)
    good = verdict(clean_truth(), inj, process=rep,
                   plant_stats={"stalls": [{"step": 50, "t_s": 50.0, "wall_s": 2.8}]})
    assert good["passed"], good["failures"]
    tr = clean_truth()
    tr["cmd_rx_ns"] = np.where((np.arange(N) > 50) & (np.arange(N) < 55), -1, 1)   # a burst
    bad = verdict(tr, inj, process=rep,
                  plant_stats={"stalls": [{"step": 50, "t_s": 50.0, "wall_s": 2.8}]})
    assert not bad["passed"] and "without a command" in bad["failures"][0]
    none = verdict(clean_truth(), inj, process=rep, plant_stats={"stalls": []})
    assert not none["passed"] and "no plant stall reported" in none["failures"][0]


def test_never_injected_fails():
    inj = make("fsw_hang", 50, 5)
    e = evaluate([inj], [], [], clean_truth(), {"steps": N}, {}, CFG, {})[0]
    assert not e["passed"] and "never injected" in e["failures"][0]


def _sends(*frames) -> dict:
    """A summary's frame counts for a flight software that sends only ``frames`` (and the
    switch command)."""
    names = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_HEALTH")
    return {"frames": {n: {"received": N if n == "EDT_SWITCH_CMD" or n in frames else 0}
                       for n in names}}


def test_a_part_needing_frames_not_sent_is_not_applicable_not_passed_nor_failed():
    """A flight software that sends no FSW_HEALTH cannot flag a silent TAM: that part of the
    bound is not_applicable (with why); the rest (commands every step, recovery) is judged."""
    inj = make("tam_sc_silent", 50, 20)
    late_flag = silent(clean_truth(), 50, 20, 4)          # flagged 1 s after the bound
    assert not verdict(late_flag, inj, {"silent": 20}, summary=_sends("FSW_HEALTH"))["passed"]
    e = verdict(late_flag, inj, {"silent": 20}, summary=_sends())
    assert e["not_applicable"] == {"TAM_SC flagged missing":
                                   "no FSW_HEALTH accepted from the flight software"}
    assert e["passed"], e["failures"]
    tr = clean_truth()
    tr["cmd_rx_ns"] = tr["cmd_rx_ns"].copy()
    tr["cmd_rx_ns"][55] = -1                              # a missing command is still judged
    e = verdict(tr, inj, {"silent": 20}, summary=_sends())
    assert not e["passed"] and any("without a command" in f for f in e["failures"])


def test_edt_fsws_own_counts_are_not_applicable_to_another_flight_software():
    inj = make("bit_flip", 50, None, {"count": 2})
    other = dict(_sends("FSW_HEALTH", "FSW_STATE_ANG"), flight_software={"fsw": "my-fsw"},
                 fsw=None)
    rec = {"rejects_by_frame": {"TAM_SC": {"bad_crc": 2}}}
    e = verdict(clean_truth(), inj, {"flipped": 2}, summary=other, recorder=rec)
    assert e["passed"] and "edt-fsw rejected them" in e["not_applicable"], e
    e = verdict(clean_truth(), inj, {"flipped": 2}, summary={"fsw": None}, recorder=rec)
    assert not e["passed"] and any(f.startswith("edt_fsw rejected 0") for f in e["failures"])


def _restart_truth(est_back_at: int | None, n: int = N) -> dict:
    """Killed at 40, a new flight software answering from 60 on, which sent estimates before
    the crash and none (NaN) after it until ``est_back_at`` (None: never again)."""
    tr = {c: a[:n] for c, a in clean_truth().items()}
    k = np.arange(n)
    tr["cmd_rx_ns"] = np.where((k <= 40) | (k >= 60), 1, -1)
    tr["watchdog"] = ((k >= 43) & (k < 60)).astype(int)
    back = n if est_back_at is None else est_back_at
    for c in ("est_alpha_rad", "est_beta_rad"):
        tr[c] = np.where((k > 40) & (k < back), np.nan, tr[c])
    return tr


@pytest.mark.parametrize("back_at, n, passed", [
    (115, N, True),          # 55 s after the first answer: within the 60 s bound
    (160, N, False),         # a cold restart silent for 100 s: outside the bound
    (None, N, False),        # estimates sent before the crash, never after it
    (115, 118, False),       # back at 55 s but the run ends 3 steps later: not shown
])
def test_fsw_crash_restart_missing_estimates_never_pass(back_at, n, passed):
    """Steps without an estimate frame are not converged: a flight software that sent
    estimates and then sends none within the bound after a restart fails the bound."""
    inj = make("fsw_crash_restart", 40, 10)
    rep = process_report("fsw_crash_restart", 40.0, 50.0, duration_s=10.0)
    tr = _restart_truth(back_at, n)
    e = evaluate([inj], [], rep, tr, {"steps": n}, {}, CFG, {})[0]
    assert e["reaction"]["fsw_reset_at_s"] == 60.0
    assert e["passed"] is passed, e["failures"]
    assert "re-converged" not in e.get("not_applicable", {})
    if not passed:
        assert any("re-converged" in f for f in e["failures"]), e["failures"]


def test_fsw_crash_restart_no_estimates_ever_is_not_applicable():
    """A flight software that never sends estimate frames: re-converged is not judged."""
    tr = _restart_truth(None)
    for c in ("est_alpha_rad", "est_beta_rad"):
        tr[c] = np.full(N, np.nan)
    inj = make("fsw_crash_restart", 40, 10)
    rep = process_report("fsw_crash_restart", 40.0, 50.0, duration_s=10.0)
    frames = {"EDT_SWITCH_CMD": {"received": 180}, "FSW_STATE_ANG": {"received": 0}}
    e = verdict(tr, inj, process=rep, summary={"frames": frames})
    assert e["passed"], e["failures"]
    assert "re-converged" in e["not_applicable"]


def test_an_attack_check_counts_a_late_answer_as_an_answer_and_a_missing_one_not():
    """The spoof/replay checks' steady loop (bounds._steady with late_ok): step 60 answered
    after step 61 was emitted (ICD 6.3's late: edt-fsw descheduled past its step) is answered;
    step 62, never answered, is what an attack that denies steps shows. The other checks keep
    the strict rule."""
    from types import SimpleNamespace

    from bench.faults.bounds import _steady

    tr = clean_truth()
    tr["cmd_rx_ns"] = tr["cmd_rx_ns"].copy()
    tr["cmd_rx_ns"][[60, 62]] = -1
    tr["cmd_late_rx_ns"] = np.full(N, -1)
    tr["cmd_late_rx_ns"][60] = 12345
    ctx = SimpleNamespace(view=RunView(tr, 1.0, N))
    for late_ok, missing in ((True, "[62]"), (False, "[60, 62]")):
        fails = []
        _steady(ctx, {}, 50, 70, fails, "during the attack", late_ok)
        assert fails == [f"steps without a command during the attack: {missing}"]
