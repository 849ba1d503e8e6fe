"""The story of a run (bench.loop.results.story) on hand-made step records whose events are known."""
from __future__ import annotations

import numpy as np

from bench.loop.results import story

ACQ, LOW, NEG, POS = 6, 1, 2, 3


def _truth(n: int = 200) -> dict:
    """A run: acquiring until 20 s, the law opens at 21 s (command of 20 s), closes at 81 s
    with 3 toggles 80..82 s, edt-fsw silent 120..149 s (watchdog from 123 s), answering
    again (acquiring) at 150 s, converged again at 170 s, the law opens at 171 s."""
    t = np.arange(n, dtype=float)
    est = np.where((t >= 20) & ((t < 120) | (t >= 170)), 0.1, np.nan)
    reason = np.full(n, POS)
    reason[t < 20] = ACQ
    reason[(t >= 79) & (t < 120)] = NEG
    reason[t == 80] = POS            # the power estimate crosses 0 once more
    reason[(t >= 150) & (t < 170)] = ACQ
    reason[(t >= 120) & (t < 150)] = -1
    closed = np.ones(n, int)
    closed[1:] = np.isin(reason[:-1], [LOW, NEG, ACQ, -1]).astype(int)
    closed[0] = 1
    watchdog = ((t >= 123) & (t < 151)).astype(int)
    closed[watchdog == 1] = 1
    rx = np.where(reason >= 0, 1_000, -1)
    cmd_closed = np.where(reason < 0, -1, (reason != POS).astype(int))
    return {"t_s": t, "est_alpha_rad": est, "cmd_reason": reason, "switch_closed": closed,
            "cmd_closed": cmd_closed, "watchdog": watchdog, "cmd_rx_ns": rx}


def test_events_of_a_known_run():
    s = story.build(_truth(), [{"name": "fsw_crash_restart", "at_s": 119.0, "end_s": 140.0}])
    assert s["converged_s"] == 20.0
    acts = [(a["t_s"], a["action"], a["reason"], a["toggles"]) for a in s["law_actions"]]
    # 80: closed (NEG of 79), 81: opened (POS of 80), 82: closed (NEG of 81): one action.
    assert acts == [(21.0, "opened", "POWER_POSITIVE", 1), (80.0, "closed", "POWER_NEGATIVE", 3),
                    (171.0, "opened", "POWER_POSITIVE", 1)]
    assert s["silences"] == [{"from_s": 120.0, "to_s": 150.0, "watchdog_s": 123.0,
                              "acquiring": True, "reconverged_s": 170.0, "recovered_s": 170.0}]
    lines = story.describe(s, {"ok": True, "bus_integrity": {"clean": True}})
    assert lines[-1].endswith("ok: true")
    times = [float(ln.split("=")[1].split("s")[0]) for ln in lines[:-1]]
    assert times == sorted(times)


def test_short_gaps_and_watchdog_toggles_are_no_story():
    tr = _truth()
    tr["cmd_rx_ns"][50:55] = -1          # five missed deadlines: not a silence
    tr["switch_closed"][60:64] = 1       # the watchdog's fallback, not the law
    tr["watchdog"][60:64] = 1
    s = story.build(tr)
    assert [x["from_s"] for x in s["silences"]] == [120.0]
    assert [a["t_s"] for a in s["law_actions"]] == [21.0, 80.0, 171.0]


def test_a_law_decision_while_the_watchdog_holds_the_switch():
    """edt-fsw late 76..79 s (no command, watchdog from 79 s): the law's close at 79 s is
    applied while the watchdog holds the switch closed anyway; it is still the law's action."""
    tr = _truth()
    tr["cmd_reason"][76:79] = -1
    tr["cmd_closed"][76:79] = -1
    tr["watchdog"][78:82] = 1
    tr["cmd_reason"][80], tr["cmd_closed"][80] = NEG, 1      # no chatter this time
    s = story.build(tr)
    assert [(a["t_s"], a["action"], a["toggles"]) for a in s["law_actions"]] == \
        [(21.0, "opened", 1), (80.0, "closed", 1), (171.0, "opened", 1)]


def test_a_run_that_never_converged():
    tr = _truth()
    tr["est_alpha_rad"][:] = np.nan
    s = story.build(tr)
    assert s["converged_s"] is None
    assert story.describe(s)[0] == ("the estimate never converged (no estimate frame from the "
                                  "flight software)")
    assert story.build({})["steps"] == 0


def test_a_warm_restart_is_told_as_one():
    """A silence that holds the supervisor's restart, and edt-fsw's own account of a warm
    start: the new process resumed from its checkpoint, validated at its time."""
    faults = [{"name": "fsw_crash_restart", "at_s": 119.0, "end_s": 140.0, "passed": True}]
    warm = {"kind": "warm", "reason": "validated", "age_s": 30.0, "checkpoint_t_s": 119.0,
            "validated_at_s": 160.0}
    text = "\n".join(story.describe(story.build(_truth(), faults, warm)))
    assert "t =    150 s  the new flight software answering, warm: resumed from its checkpoint" in text
    assert "t =    160 s  edt-fsw's warm restart validated (checkpoint of t = 119 s" in text
    cold = dict(warm, kind="cold", reason="no_checkpoint")
    text = "\n".join(story.describe(story.build(_truth(), faults, cold)))
    assert "the new flight software answering, acquiring from scratch" in text
    assert "t =    140 s  the new edt-fsw started cold (no_checkpoint)" in text
