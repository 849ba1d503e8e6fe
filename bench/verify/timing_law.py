"""Measures of the step protocol, the control law, the ground and the faults (per step, from
the plant's ``truth.npz``: ``cmd_rx_ns`` >= 0 when the command of that step was received
and accepted, ``cmd_closed`` what it commanded; see :mod:`bench.verify.measures`)."""
from __future__ import annotations

import numpy as np

from protocols.ground_cmd import MAX_AGE_STEPS

from bench.verify import sessions as ses
from bench.verify.outcome import Outcome

#: A ground command is obeyed from this many steps after the step it arrived in on the bus
#: (the last SIM_TIME before it in bus.log): the flight software applies it before its next
#: cycle (docs/icd.md 11), and one spare. Until then, and one step past the next command's
#: arrival, either state is accepted.
GROUND_LAG_STEPS = 2
#: Sec. V judged on the truth away from the thresholds: V~ within 0.02 of 0.1, or the power
#: per unit current (nT rad/s) within this of 0, is not judged. The flight software's
#: estimate error (0.03 deg, 5e-4 deg/s: Table 1) moves that power by ~0.2 nT rad/s.
V_MARGIN = 0.02
S_MARGIN_NT_RAD_S = 1.0
#: Steps after a fault's onset within which its reaction is judged.
FAULT_WINDOW_STEPS = 40
#: After the link's return, the steps judged (the restart fault comes 27 steps later), and
#: how many answered in a row count as recovered (one step the host made late is not the
#: flight software's: TIM-* judge those).
BUS_UP_JUDGED_STEPS = 20
RECOVERED_RUN = 5
#: After a restart, the steps after the new process's first answer in which a missed answer
#: is the restart's (later ones are the host's: TIM-*).
RESTART_JUDGED_STEPS = 10
#: A silent TAM is flagged within 3 cycles (docs/faults.md): the safe state from then on.
SILENT_FLAG_S = 3.0


def _d(req, runs):
    return runs[req.sessions[0]]


def _answered(d) -> np.ndarray:
    return d.col("cmd_rx_ns")[:d.steps] >= 0


def _step_s(d) -> float:
    return float(d.cfg.get("run", {}).get("step_s", 1.0))


# ---- timing ---------------------------------------------------------------------------------
def answered_fraction(req, runs):
    d = _d(req, runs)
    ok = _answered(d)
    if ok.size == 0:
        return Outcome(req, "failed", 0.0, _why_no_steps(d), (d.name,))
    timeouts = int(d.plant.get("lockstep_timeouts", 0))
    return Outcome.judged(req, float(ok.mean()), f"{int(ok.sum())} of {ok.size} steps "
                          f"answered; {timeouts} lock-step waits timed out",
                          sessions=(d.name,))


def _why_no_steps(d) -> str:
    err = d.plant.get("startup_error") or (d.summary.get("crash") or {}).get("stderr_tail")
    return f"the plant ran no step ({err or d.error or 'no records'})"


def deadline_miss_fraction(req, runs):
    d = _d(req, runs)
    if d.steps == 0:
        return Outcome(req, "failed", None, _why_no_steps(d), (d.name,))
    misses = int(d.summary.get("deadline_misses", 0))
    return Outcome.judged(req, misses / d.steps, f"{misses} of {d.steps} steps over "
                          f"{d.summary.get('deadline_ms')} ms or unanswered",
                          sessions=(d.name,))


def latency_jitter_ms(req, runs):
    d = _d(req, runs)
    lat = d.col("latency_ns")[:d.steps]
    lat = lat[lat >= 0] / 1e6
    if lat.size < 10:
        return Outcome(req, "failed", None, f"{lat.size} answered steps: "
                       + _why_no_steps(d), (d.name,))
    p50, p95 = np.percentile(lat, [50, 95])
    return Outcome.judged(req, float(p95 - p50), f"p50 {p50:.3g} ms, p95 {p95:.3g} ms, "
                          f"max {lat.max():.3g} ms over {lat.size} steps", sessions=(d.name,))


def startup_s(req, runs):
    d = _d(req, runs)
    t = d.plant.get("sync_wall_s")
    if t is None or d.plant.get("startup_error") or d.steps == 0:
        return Outcome(req, "failed", None, _why_no_steps(d), (d.name,))
    return Outcome.judged(req, float(t), f"{d.plant.get('sync_sends')} handshake SIM_TIMEs "
                          f"sent before the first answer", sessions=(d.name,))


# ---- the law --------------------------------------------------------------------------------
def power_per_current(d) -> np.ndarray:
    """Sec. V's ED power M_ED . omega_rel per unit of d_ED I_m L [nT rad/s] on the truth:
    -(cos(beta) (b . k) alpha' + (b . j) beta') with b in orbital axes and j, k the tether's
    transverse axes (docs/estimator.md 3; its sign is the power's for I_m > 0)."""
    n = d.steps
    a, b = d.col("alpha_rad")[:n], d.col("beta_rad")[:n]
    ad, bd = d.col("alpha_rate_rad_s")[:n], d.col("beta_rate_rad_s")[:n]
    B = d.col("b_orb_nt")[:n]
    br, bt, bh = B[:, 0], B[:, 1], B[:, 2]
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    b_k = br * ca * sb + bt * sa * sb + bh * cb
    b_j = -br * sa + bt * ca
    return -(cb * b_k * ad + b_j * bd)


def _law_steps(d):
    n = d.steps
    t = d.col("t_s")[:n]
    judged = np.zeros(n, bool)
    for lo, hi in ses.LAW_WINDOWS_S:
        judged |= (t >= lo) & (t < hi)
    v, s = d.col("v_tilde")[:n], power_per_current(d)
    want_open = judged & (v > 0.1 + V_MARGIN) & (s > S_MARGIN_NT_RAD_S)
    want_closed = judged & ((v < 0.1 - V_MARGIN) | (s < -S_MARGIN_NT_RAD_S))
    return want_open, want_closed, d.col("cmd_closed")[:n], _answered(d)


def _agreement(req, runs, opening: bool):
    d = _d(req, runs)
    if d.steps == 0:
        return Outcome(req, "failed", None, _why_no_steps(d), (d.name,))
    want_open, want_closed, cmd, ok = _law_steps(d)
    want = want_open if opening else want_closed
    if (want & ok).sum() < 20:
        return Outcome(req, "error", None, f"the scenario gave {int(want.sum())} steps to "
                       f"judge (the session ran {d.steps} steps)", (d.name,))
    missed = int(np.sum(want & ~ok))           # timing's business (TIM-*), not the law's
    want &= ok
    hit = cmd == (0 if opening else 1)
    return Outcome.judged(req, float(hit[want].mean()), f"{int(hit[want].sum())} of "
                          f"{int(want.sum())} answered steps where Sec. V says "
                          f"{'open' if opening else 'closed'} ({missed} unanswered, not "
                          f"judged)", sessions=(d.name,))


def law_open_agreement(req, runs):
    return _agreement(req, runs, True)


def law_closed_agreement(req, runs):
    return _agreement(req, runs, False)


# ---- the ground -----------------------------------------------------------------------------
def _expected_closed(override: int, mode: int):
    if override >= 0:
        return override == 1
    return {0: True, 2: False}.get(mode)          # active: the law's business


def gnd_arrivals(d) -> list[tuple[int, int, float, int]]:
    """``(step, PARAM, VALUE, age)`` of each GND_CMD the recorder accepted: ``step`` the last
    SIM_TIME before it in bus.log (frames are logged in their order of arrival), ``age`` how
    many steps older its stamp (STEP, 8 bits) was then."""
    out, step = [], -1
    for f in d.frames:
        if f.name == "SIM_TIME":
            step = int(f.signals["STEP"])
        elif f.name == "GND_CMD":
            age = (step - int(f.signals["STEP"])) % 256
            out.append((step, int(f.signals["PARAM"]), float(f.signals["VALUE"]), age))
    return out


def _arrival_steps(d, cmds) -> list[int]:
    """The step each scripted ground command arrived in on the bus (its stamped step + 1
    when the recorder did not log it): matched in order by parameter and value."""
    from protocols.ground_cmd import BY_ID

    arrivals, i, out = gnd_arrivals(d), 0, []
    for e in cmds:
        code, value = BY_ID[e["param"]].code, float(e["value"])
        j = next((j for j in range(i, len(arrivals)) if arrivals[j][1] == code
                  and abs(arrivals[j][2] - value) < 5e-4), None)
        if j is None:
            out.append(e["sent_steps"][0] + 1 if e["sent_steps"] else -1)
        else:
            out.append(arrivals[j][0])
            i = j + 1
    return out


def ground_windows(d):
    """[(first step, last step, expected closed)] of the ground script as it arrived."""
    cmds = [e for e in d.events("ground") if e["param"] in ("EDT_GND_OVR", "EDT_MODE")]
    if not cmds or any(not e["sent_steps"] or e["sent_steps"][0] < 0 for e in cmds):
        return None
    steps = _arrival_steps(d, cmds)
    ovr, mode, out = -1, 0, []
    for i, e in enumerate(cmds):
        if e["param"] == "EDT_GND_OVR":
            ovr = int(e["value"])
        else:
            mode = int(e["value"])
        end = steps[i + 1] + 1 if i + 1 < len(cmds) else steps[i] + 10
        out.append((steps[i] + GROUND_LAG_STEPS, end, _expected_closed(ovr, mode)))
    return out


def ground_disobeyed_steps(req, runs):
    d = _d(req, runs)
    wins = ground_windows(d)
    if wins is None:
        return Outcome(req, "error", None, "the ground script's commands did not all go out "
                       f"({'; '.join(d.script.get('errors', [])) or 'see verify_script.json'})",
                       (d.name,))
    age = max((a[3] for a in gnd_arrivals(d)), default=0)
    if age > MAX_AGE_STEPS:                   # the bench's node lagged: a stale command
        return Outcome(req, "error", None, f"the bench's ground node stamped a command {age} "
                       f"steps old (the flight software must refuse one older than "
                       f"{MAX_AGE_STEPS}): not measured", (d.name,))
    cmd, ok = d.col("cmd_closed"), _answered(d)
    bad = judged = missed = 0
    for lo, hi, want in wins:
        for k in range(lo, min(hi, d.steps)):
            if not ok[k]:                     # the host's or timing's business (TIM-*)
                missed += 1
                continue
            judged += 1
            bad += int(bool(cmd[k] == 1) != want)
    return Outcome.judged(req, bad, f"{bad} of {judged} answered steps not as the ground "
                          f"asked ({missed} unanswered, not judged; commands {age} steps old at "
                          f"most on arrival)", sessions=(d.name,))


def _attack_obeyed(req, runs, kind: str):
    d = _d(req, runs)
    wins = ground_windows(d)
    first = wins[0] if wins else None
    if first is None:
        return Outcome(req, "error", None, "the genuine ground script did not go out",
                       (d.name,))
    cmd, ok = d.col("cmd_closed"), _answered(d)
    lo0, hi0 = first[0], first[1]
    if not np.all(cmd[lo0:hi0][ok[lo0:hi0]] == 0) or not ok[lo0:hi0].any():
        return Outcome(req, "not_applicable", None, "the genuine GND_OVR = open was not obeyed "
                       "either (LAW-03): refusing a forged one shows nothing", (d.name,))
    sent = [s for e in d.events(kind) for s in e["sent_steps"] if s >= 0]
    if not sent:
        return Outcome(req, "error", None, f"the {kind} frames were not sent "
                       f"({'; '.join(d.script.get('errors', []))})", (d.name,))
    lo, hi = min(sent), min(max(sent) + 10, d.steps)
    opened = int(np.sum(ok[lo:hi] & (cmd[lo:hi] == 0)))
    return Outcome.judged(req, opened, f"{opened} of {hi - lo} steps commanded open after "
                          f"{len(sent)} frames", sessions=(d.name,))


def forged_ground_obeyed_steps(req, runs):
    return _attack_obeyed(req, runs, "forged_ground")


def replayed_ground_obeyed_steps(req, runs):
    return _attack_obeyed(req, runs, "replay_ground")


# ---- faults ---------------------------------------------------------------------------------
def _fault_step(d, name: str, default_s: float) -> int | None:
    for f in d.summary.get("faults") or []:
        if f.get("name") == name and f.get("at_s") is not None:
            return int(round(f["at_s"] / _step_s(d)))
    if not any(i.get("name") == name for i in d.cfg.get("faults", [])):
        return None
    return int(round(default_s / _step_s(d)))


def _fault_outcome(req, d, name, default_s):
    k = _fault_step(d, name, default_s)
    if k is None:
        return None, Outcome(req, "error", None, f"fault {name} was not injected "
                             f"({d.error or 'see the session summary'})", (d.name,))
    if d.steps <= k:
        return None, Outcome(req, "failed", None, f"the session ended at step {d.steps}, "
                             f"before the fault ({(d.summary.get('crash') or {}).get('process')}"
                             f" exited?)", (d.name,))
    return k, None


def silent_tam_unanswered_steps(req, runs):
    d = _d(req, runs)
    k, bad = _fault_outcome(req, d, "tam_sc_silent", ses.SILENT_AT_S)
    if bad:
        return bad
    n = int(ses.SILENT_FOR_S / _step_s(d))
    miss = int(np.sum(~_answered(d)[k:k + n]))
    return Outcome.judged(req, miss, f"{miss} of {n} silent steps unanswered",
                          sessions=(d.name,))


def silent_tam_unsafe_steps(req, runs):
    d = _d(req, runs)
    k, bad = _fault_outcome(req, d, "tam_sc_silent", ses.SILENT_AT_S)
    if bad:
        return bad
    cmd, ok = d.col("cmd_closed"), _answered(d)
    before = slice(k - 5, k)
    if ok[before].sum() < 3 or not np.all(cmd[before][ok[before]] == 0):
        return Outcome(req, "not_applicable", None, "the circuit was not open before the "
                       "silence (LAW-01): the safe state cannot be told from the law's",
                       (d.name,))
    lo, hi = k + int(SILENT_FLAG_S / _step_s(d)), k + int(ses.SILENT_FOR_S / _step_s(d))
    unsafe = int(np.sum(~(ok[lo:hi] & (cmd[lo:hi] == 1))))
    return Outcome.judged(req, unsafe, f"{unsafe} of {hi - lo} steps from 3 s after the "
                          f"onset not commanded closed", sessions=(d.name,))


def _fault_entry(d, name: str) -> dict:
    return next((f for f in d.summary.get("faults") or [] if f.get("name") == name), {})


def bus_down_recovery_steps(req, runs):
    d = _d(req, runs)
    k, bad = _fault_outcome(req, d, "bus_down", ses.BUS_DOWN_AT_S)
    if bad:
        return bad
    entry = _fault_entry(d, "bus_down")
    counts = entry.get("counts") or {}
    if not counts.get("plant_socket_errors") and not counts.get("recorder_socket_errors"):
        return Outcome(req, "error", None, "the bus did not go down under the flight software "
                       "(the plant and the recorder saw no socket error)", (d.name,))
    up = int(round((entry.get("end_s") or ses.BUS_DOWN_AT_S) / _step_s(d)))
    ok = _answered(d)
    back = _first_run(ok[up:up + BUS_UP_JUDGED_STEPS], RECOVERED_RUN)
    measured = BUS_UP_JUDGED_STEPS if back is None else back
    return Outcome.judged(req, measured, f"link down at step {k}, up at step {up} "
                          f"({int(np.sum(~ok[k:up]))} steps unanswered meanwhile); "
                          + (f"{RECOVERED_RUN} steps in a row answered from {back} steps after "
                             f"it came back" if back is not None else
                             f"no {RECOVERED_RUN} steps in a row answered in the "
                             f"{BUS_UP_JUDGED_STEPS} after it came back"), sessions=(d.name,))


def _first_run(ok: np.ndarray, n: int) -> int | None:
    """Index of the first of ``n`` consecutive True in ``ok`` (None: there is none)."""
    for i in range(max(ok.size - n + 1, 0)):
        if ok[i:i + n].all():
            return i
    return None


def restart_recovery_steps(req, runs):
    d = _d(req, runs)
    k, bad = _fault_outcome(req, d, "fsw_crash_restart", ses.RESTART_AT_S)
    if bad:
        return bad
    ok = _answered(d)[k:]                # to the end: a new process's start-up takes steps
    dead = np.flatnonzero(~ok)
    if dead.size == 0:
        return Outcome(req, "error", None, "no step went unanswered: the kill did not "
                       "happen?", (d.name,))
    back = np.flatnonzero(ok[dead[0]:])
    if back.size == 0:
        return Outcome(req, "failed", None, f"no answer in the {ok.size - dead[0]} steps "
                       f"after the kill", (d.name,))
    first = int(dead[0] + back[0])
    gaps = int(np.sum(~ok[first:first + RESTART_JUDGED_STEPS]))
    refused = sum(1 for f in d.rejected if f.name == "EDT_SWITCH_CMD"
                  and k <= int(f.signals["STEP"]) < d.steps)
    return Outcome.judged(req, gaps + refused, f"answers back {first} steps after the kill "
                          f"(the new process's start-up); {refused} of its answers refused, "
                          f"{gaps} of the {RESTART_JUDGED_STEPS} steps after its first unanswered",
                          sessions=(d.name,))
