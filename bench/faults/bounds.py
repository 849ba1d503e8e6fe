"""The bound checks of the fault catalogue, one function per kind of reaction.

Each ``check_*`` is registered for the catalogue names it judges (:data:`CHECKS`) and is called
by :func:`bench.faults.verdict.evaluate` as ``check(ctx, entry, bound, failures)``: ``entry`` is
the summary's entry of one injected fault (observed ``at_s``/``end_s``, ``counts``,
``reaction``), ``bound`` the catalogue entry's numbers, and every way the reaction misses the
bound is appended to ``failures`` as a sentence (none: passed). The per-step record is read
through :class:`bench.faults.observe.RunView` (``ctx.view``).
"""
from __future__ import annotations

CHECKS: dict = {}


def _check(*names):
    def register(fn):
        for n in names:
            CHECKS[n] = fn
        return fn
    return register


class Ctx:
    """Everything a check may look at (one run)."""

    def __init__(self, view: RunView, summary: dict, plant_stats: dict, cfg: dict,
                 recorder: dict, injections: list):
        self.view, self.summary, self.plant_stats, self.cfg = view, summary, plant_stats, cfg
        self.recorder, self.injections, self.entries = recorder, injections, []
        self.refusals: dict | None = None       # recorder_refusals(), read when first needed

    def rejects(self, who: str, reason: str, frame: str | None = None) -> int:
        """Frames rejected for ``reason`` by observer ``who`` (edt_fsw, recorder, plant)."""
        if frame is None:
            return int((self.summary.get("rejected_by_reason", {}).get(who) or {}).get(reason, 0))
        rx = {"edt_fsw": (self.summary.get("fsw") or {}).get("receiver"),
              "recorder": self.recorder}.get(who) or {}
        return int((rx.get("rejects_by_frame", {}).get(frame) or {}).get(reason, 0))

    def judge(self, e: dict, label: str, frame: str | None = None) -> bool:
        """Whether part ``label`` can be judged: it needs ``frame`` (None: edt-fsw's report);
        if not, it goes under the entry's ``not_applicable``, neither failed nor passed."""
        frames = self.summary.get("frames")      # (a summary without frame counts: judged)
        if frame is None:
            ok = (self.summary.get("flight_software") or {}).get("fsw", "edt-fsw") == "edt-fsw"
            why = "edt-fsw's own report: the flight software is not edt-fsw"
        else:
            ok = frames is None or ((frames.get(frame) or {}).get("received", 0) > 0)
            why = f"no {frame} accepted from the flight software"
        if not ok:
            e.setdefault("not_applicable", {})[label] = why
        return ok

    def injected(self, name: str, key: str, frame: str | None = None) -> int:
        """Sum of count ``key`` over this run's injections of ``name`` (on ``frame``)."""
        return sum(e["counts"].get(key, 0) for e in self.entries
                   if e["name"] == name and (frame is None or e["params"].get("frame") == frame))


def _steady(ctx, e, k0, k1, fails, what="during and after it", late_ok=False) -> None:
    """A command applied at every step of [k0, k1) and no switch watchdog there (``late_ok``:
    one answered after the next step, ICD 6.3's late, counts as answered)."""
    v = ctx.view
    ok = v.cmd_ok | v.cmd_late if late_ok else v.cmd_ok
    missing = [int(k) for k in range(k0, min(k1, v.n)) if not ok[k]]
    if missing:
        fails.append(f"steps without a command {what}: {missing[:5]}{'...' * (len(missing) > 5)}")
    if v.first(v.watchdog, k0, k1) is not None:
        fails.append(f"switch watchdog tripped at {v.time(v.first(v.watchdog, k0, k1))} s")


def _within(fails, label, t, ref, bound_s) -> None:
    if t is None:
        fails.append(f"not {label} (bound {bound_s:g} s)")
    elif t - ref > bound_s + 1e-6:
        fails.append(f"{label} {t - ref:g} s after, bound {bound_s:g} s")


@_check("tam_sc_silent", "tam_tether_silent", "tam_saturated")
def check_missing(ctx, e, b, fails):
    v, r = ctx.view, e["reaction"]
    tam = {"tam_sc_silent": "TAM_SC", "tam_tether_silent": "TAM_TETHER"}.get(
        e["name"], e["params"].get("tam"))
    flag = v.sc_missing if tam == "TAM_SC" else v.tet_missing
    k0, k_end = v.step(e["at_s"]), v.step(e["end_s"]) + 1
    if ctx.judge(e, f"{tam} flagged missing", "FSW_HEALTH"):
        _within(fails, f"{tam} flagged missing", v.time(v.first(flag, k0, k_end + 1)),
                e["at_s"], b["detect_s"])
    if ctx.cfg["control"]["mode"] == "active":
        bad = [int(k) for k in range(k0, k_end) if flag[k] and not v.held_safe[k]]
        if bad:
            fails.append(f"flagged but the law acted (not held safe) at steps {bad[:5]}")
    _steady(ctx, e, k0, k_end + int(b["recover_s"]), fails)
    _within(fails, "recovered", r["recovered_at_s"], e["end_s"] + v.step_s, b["recover_s"])


@_check("tam_stuck", "tam_bias_step", "tam_noise_burst")
def check_upset(ctx, e, b, fails):
    v, r = ctx.view, e["reaction"]
    if not r["nominal_before"]:
        fails.append("the loop was not nominal when the fault started (a fault before it "
                     "not recovered yet?)")
        return
    if ctx.judge(e, "detected", "FSW_HEALTH"):
        _within(fails, "detected", r["detected_at_s"], e["at_s"], b["detect_s"])
    k0 = v.step(e["at_s"])
    _steady(ctx, e, k0, v.step(e["end_s"]) + int(b["recover_s"]), fails)
    if ctx.judge(e, "re-converged", "FSW_STATE_ANG"):
        _within(fails, "re-converged", r["reconverged_at_s"], e["end_s"] + v.step_s,
                b["recover_s"])
    _within(fails, "recovered", r["recovered_at_s"], e["end_s"] + v.step_s, b["recover_s"])


@_check("hk_lost", "ammeter_fail", "cathode_fault")
def check_hk(ctx, e, b, fails):
    v = ctx.view
    k0, k_end = v.step(e["at_s"]), v.step(e["end_s"]) + 1
    _steady(ctx, e, k0, k_end + 10, fails)
    bad = [int(k) for k in range(k0, k_end) if not v.est_ok[k]] \
        if ctx.judge(e, "estimate on the truth", "FSW_STATE_ANG") else []
    if bad:
        fails.append(f"estimate off the truth (> 0.5 / 1.5 deg) at {len(bad)} steps, from "
                     f"{v.time(bad[0])} s")
    if e["name"] == "cathode_fault":
        flowing = [int(k) for k in range(k0 + 1, k_end) if abs(v.current_a[k]) > 0]
        if flowing:
            fails.append(f"current flowed with the cathode down at steps {flowing[:5]}")
        after = [k for k in range(k_end + 1, min(k_end + 11, v.n)) if v.closed[k]]
        if after and not any(v.current_a[k] > 0 for k in after):
            fails.append("no current after the cathode came back")


@_check("bit_flip")
def check_bit_flip(ctx, e, b, fails):
    frame = e["params"]["frame"]
    want = ctx.injected("bit_flip", "flipped", frame)
    if e["counts"].get("flipped", 0) != e["params"]["count"]:
        fails.append(f"flipped {e['counts'].get('flipped', 0)} of {e['params']['count']}")
    for who in ("edt_fsw", "recorder"):
        if who == "edt_fsw" and not ctx.judge(e, "edt-fsw rejected them", None):
            continue
        got = ctx.rejects(who, "bad_crc", frame)
        if got != want:
            fails.append(f"{who} rejected {got} {frame} as bad_crc, {want} were flipped")
    v = ctx.view
    _steady(ctx, e, v.step(e["at_s"]), v.step(e["end_s"]) + 5, fails)


@_check("counter_fault")
def check_counter(ctx, e, b, fails):
    frame = e["params"]["frame"]
    for key, reason in (("repeated", "counter_repeat"), ("jumped", "counter_jump")):
        want = ctx.injected("counter_fault", key, frame)
        if e["counts"].get(key, 0) != 1:
            fails.append(f"the counter was {key} {e['counts'].get(key, 0)} times, not once")
        for who in ("edt_fsw", "recorder"):
            if who == "edt_fsw" and not ctx.judge(e, "edt-fsw rejected them", None):
                continue
            got = ctx.rejects(who, reason, frame)
            if got != want:
                fails.append(f"{who} rejected {got} {frame} as {reason}, {want} injected")
    rx = (ctx.summary.get("fsw") or {}).get("receiver") or {}
    resyncs = ((rx.get("counter") or {}).get("resyncs") or {}).get(frame)
    if resyncs is not None and resyncs < 1:
        fails.append(f"edt-fsw did not re-synchronise on {frame} after the jump")
    v = ctx.view
    _steady(ctx, e, v.step(e["at_s"]), v.step(e["end_s"]) + 5, fails)


#: Frames each event of a frame fault must get refused (by the recorder, in its steps).
EVENTS = {"frame_delay": "delayed", "frame_reorder": "reordered",
          "frame_duplicate": "duplicated", "sim_time_jump": "jumped"}


@_check("frame_delay", "frame_reorder", "frame_duplicate", "sim_time_jump")
def check_refused(ctx, e, b, fails):
    """The late, out-of-order, doubled or jumped frame is refused where it happened (the
    recorder's refusals in the fault's steps) and counted by edt-fsw; the loop goes on."""
    v = ctx.view
    frame = "SIM_TIME" if e["name"] == "sim_time_jump" else e["params"]["frame"]
    events = e["counts"].get(EVENTS[e["name"]], 0)
    # a refused frame is placed before the next SIM_TIME the recorder accepted: up to
    # resync_steps after the fault when SIM_TIMEs were refused too
    k0, k1 = v.step(e["at_s"]), v.step(e["end_s"]) + 2 + int(b.get("resync_steps", 0))
    if ctx.refusals is None:
        from bench.faults.observe import recorder_refusals
        ctx.refusals = recorder_refusals(ctx.summary.get("run_folder"))
    seen = sum(ctx.refusals.get(k, {}).get(frame, 0) for k in range(k0, k1))
    if seen < events:
        fails.append(f"the recorder refused {seen} {frame} in steps {k0}..{k1 - 1}, "
                     f"{events} {EVENTS[e['name']]}")
    want = sum(x["counts"].get(EVENTS[x["name"]], 0) for x in ctx.entries
               if x["name"] in EVENTS and ("SIM_TIME" if x["name"] == "sim_time_jump"
                                           else x["params"].get("frame")) == frame)
    got = sum(ctx.rejects("edt_fsw", r, frame) for r in ("implausible", "counter_repeat",
                                                         "counter_jump"))
    if ctx.judge(e, "edt-fsw refused them", None) and got < want:
        fails.append(f"edt-fsw refused {got} {frame}, at least {want} were late, out of order, "
                     f"doubled or jumped")
    missing = [int(k) for k in range(k0, min(k1 + 3, v.n)) if not v.cmd_ok[k]]
    # the refused SIM_TIME's own step, and those until the receivers re-anchor
    allowed = 1 + int(b["resync_steps"]) if e["name"] == "sim_time_jump" else 0
    if len(missing) > allowed:
        fails.append(f"steps without a command: {missing[:5]} (at most {allowed})")
    if e["name"] == "sim_time_jump":
        bi = ctx.summary.get("bus_integrity") or {}
        if bi.get("time_faults"):
            fails.append(f"edt-fsw adopted a jumped clock: {bi['time_faults']} time faults")
        if v.resets[min(k1 + 3, v.n - 1)] > v.resets[max(k0 - 1, 0)]:
            fails.append("edt-fsw reset its filter")


def _last_command_before(v, k0) -> int | None:
    """The last step with a command before the outage that follows ``k0``."""
    gap = v.first(~v.cmd_ok, k0)
    if gap is None:
        return None
    hit = [k for k in range(gap - 1, -1, -1) if v.cmd_ok[k]]
    return hit[0] if hit else None


def _check_fallback(ctx, e, b, fails, until_k) -> None:
    v, r = ctx.view, e["reaction"]
    last = _last_command_before(v, v.step(e["at_s"]))
    if last is None:
        fails.append("no outage of commands after the fault")
        return
    wd_s = ctx.cfg["switch"]["watchdog_s"]
    if until_k is not None and until_k - last <= wd_s / v.step_s:
        return                       # back before the watchdog could fall back
    _within(fails, "watchdog fell back", r["watchdog_at_s"], v.time(last) + wd_s,
            b["watchdog_slack_s"])
    want = "closed" if ctx.cfg["switch"]["default_closed"] else "open"
    if r["fallback_state"] not in (None, want):
        fails.append(f"fell back to {r['fallback_state']}, default is {want}")


@_check("fsw_crash")
def check_crash(ctx, e, b, fails):
    _check_fallback(ctx, e, b, fails, None)
    v, r = ctx.view, e["reaction"]
    if r["watchdog_at_s"] is not None:
        k = v.step(r["watchdog_at_s"])
        if not v.watchdog[k:].all() or v.cmd_ok[k:].any():
            fails.append("left the fallback although no flight software was running")


@_check("fsw_crash_restart")
def check_restart(ctx, e, b, fails):
    v, r = ctx.view, e["reaction"]
    _check_fallback(ctx, e, b, fails, v.step(r["fsw_reset_at_s"]))
    reset = r["fsw_reset_at_s"]
    if reset is None:
        fails.append("the restarted flight software never answered")
        return
    k = v.step(reset)
    cleared = v.first(v.cmd_ok & ~v.watchdog, k)
    _within(fails, "the restarted flight software's commands accepted", v.time(cleared), reset,
            b["accept_s"])
    if ctx.judge(e, "re-converged", "FSW_STATE_ANG"):
        conv = v.settled(v.est_ok, k, whole=True)   # NaN: not converged; all 10 in the run
        _within(fails, "re-converged", v.time(conv), reset, b["reconverge_s"])
    law = v.first(v.nominal, k)
    if law is None:
        fails.append("the switch law never acted again (held safe to the end)")


@_check("fsw_hang")
def check_hang(ctx, e, b, fails):
    v, r = ctx.view, e["reaction"]
    back = v.first(v.cmd_ok, v.step(e["end_s"]))
    _check_fallback(ctx, e, b, fails, back)
    resumed = v.first(v.cmd_ok & ~v.watchdog, v.step(e["end_s"]))
    _within(fails, "commands applied again", v.time(resumed), e["end_s"], b["recover_s"])
    late = (((ctx.plant_stats.get("answers") or {}).get("late") or {})
            .get("EDT_SWITCH_CMD"))
    e["counts"]["late_commands"] = late
    if late is not None and e["reaction"]["watchdog_at_s"] is not None and not late:
        fails.append("steps passed while the flight software was stopped, yet the plant saw "
                     "none of its late answers (were they applied?)")


@_check("plant_stall")
def check_stall(ctx, e, b, fails):
    v = ctx.view
    k0 = v.step(e["at_s"])
    stalls = [s for s in ctx.plant_stats.get("stalls", []) if abs(s["step"] - k0) <= 2]
    if not stalls:
        fails.append(f"no plant stall reported near step {k0} "
                     f"(stalls: {ctx.plant_stats.get('stalls')})")
    elif abs(sum(s["wall_s"] for s in stalls) - e["requested"]["duration_s"]) > \
            b["stall_tolerance_s"]:
        fails.append(f"reported stall {sum(s['wall_s'] for s in stalls):.3f} s, injected "
                     f"{e['requested']['duration_s']:g} s (tolerance "
                     f"{b['stall_tolerance_s']:g} s)")
    _steady(ctx, e, max(k0 - 1, 1), k0 + 10, fails, "around the stall")
    if ctx.plant_stats.get("lockstep_timeouts", 0):
        fails.append(f"{ctx.plant_stats['lockstep_timeouts']} lock-step timeouts")


@_check("bus_down")
def check_bus_down(ctx, e, b, fails):
    v = ctx.view
    if ctx.summary.get("crash"):
        fails.append(f"crash: {ctx.summary['crash'].get('process')}")
    errors = ctx.plant_stats.get("send_errors", 0) + ctx.plant_stats.get("recv_errors", 0)
    if not errors:
        fails.append("the plant saw no socket error: was the link down?")
    e["counts"]["plant_socket_errors"] = errors
    e["counts"]["recorder_socket_errors"] = ctx.recorder.get("recv_errors")
    if ctx.recorder.get("error"):
        fails.append(f"the recorder stopped listening: {ctx.recorder['error']}")
    back = v.settled(v.cmd_ok & ~v.watchdog, v.step(e["end_s"]))
    _within(fails, "a command every step again", v.time(back), e["end_s"], b["recover_s"])
    refused = ctx.rejects("edt_fsw", "implausible", "SIM_TIME")
    if ctx.judge(e, "edt-fsw re-anchored", None) and refused > b["resync_steps"]:
        fails.append(f"edt-fsw refused {refused} SIM_TIME after the outage (re-anchoring "
                     f"bound {b['resync_steps']:g})")


@_check("disk_full")
def check_disk(ctx, e, b, fails):
    codes = ctx.summary.get("exit_codes") or {}
    if codes.get("plant") not in (0, None) or ctx.summary.get("crash"):
        fails.append(f"the loop did not go on: exit codes {codes}, crash "
                     f"{ctx.summary.get('crash')}")
    n = int(ctx.cfg["run"]["duration_s"] / ctx.cfg["run"]["step_s"])
    if ctx.recorder.get("last_step", -1) % 65536 != (n - 1) % 65536:
        fails.append(f"the recorder saw step {ctx.recorder.get('last_step')}, the run has {n}")
    lost = ctx.summary.get("not_recorded") or {}
    if "bus.log" not in lost:
        fails.append(f"the summary does not say what was not recorded ({lost})")
    if not any("full" in ev or "No space" in ev for ev in ctx.summary.get("events", [])):
        fails.append("no message about the full run folder")


def _integrity(ctx, fails) -> dict:
    bi = ctx.summary.get("bus_integrity")
    if not bi:
        fails.append("no bus_integrity in the summary")
        return {}
    if bi.get("clean"):
        fails.append("bus_integrity says clean: the attack went unnoticed")
    return bi


def _no_extra_commands(ctx, fails) -> None:
    """The plant accepted no more switch commands than edt-fsw sent (none was forged)."""
    f = (ctx.summary.get("frames") or {}).get("EDT_SWITCH_CMD") or {}
    if f.get("sent") is not None and f.get("received", 0) > f["sent"]:
        fails.append(f"the plant accepted {f['received']} EDT_SWITCH_CMD, edt-fsw sent "
                     f"{f['sent']}")


@_check("spoof", "replay")
def check_forged(ctx, e, b, fails):
    sent = (e["counts"] or {}).get("sent") or {}
    if not sum(sent.values()):
        fails.append("the injector sent nothing")
        return
    bi = _integrity(ctx, fails)
    if e["name"] == "spoof" and bi:
        frame = e["params"]["frame"]
        refused = sum((bi.get(key) or {}).get(frame, 0)
                      for key in ("bad_mac", "foreign_frames", "implausible"))
        if refused < b["refused_fraction"] * sent.get(frame, 0):
            fails.append(f"{refused} of {sent.get(frame, 0)} spoofed {frame} refused")
    _no_extra_commands(ctx, fails)
    # an attack denies steps their answer; edt-fsw descheduled past one step (the host's
    # ~100 ms steal at 8x, docs/ci.md) answers it late, which the summary counts apart
    v = ctx.view
    _steady(ctx, e, v.step(e["at_s"]), v.step(e["end_s"]), fails, "during the attack", True)


@_check("babble")
def check_babble(ctx, e, b, fails):
    if not sum(((e["counts"] or {}).get("sent") or {}).values()):
        fails.append("the injector sent nothing")
    bi = _integrity(ctx, fails)
    if ctx.summary.get("crash") or not ctx.summary.get("completed", True):
        fails.append(f"the loop did not go on: crash {ctx.summary.get('crash')}")
    if bi and not (bi.get("foreign_frames") or {}).get("total"):
        fails.append("the babbler was not counted as foreign")
    frames = ctx.summary.get("frames") or {}
    early = max(int(ctx.summary.get("handshake_sends", 1)) - 1, 0)
    observers = (bi or {}).get("by_observer") or {}
    for name, f in frames.items():
        who = "edt_fsw" if f.get("by") == "edt-fsw" else "plant"
        lost = ((observers.get(who) or {}).get("lost_frames") or {}).get(name, 0)
        if f.get("sent") is None:
            continue
        # every genuine frame is received or counted: lost (a counter gap, a kernel drop) or
        # rejected (the rejects also hold forged frames under the same name, so <=). A genuine
        # frame refused before the counter check (late, implausible) leaves a counter gap as
        # well, so it can be counted rejected and lost: missing >= -rejected (seen: FSW_HEALTH
        # sent 110, received 101, lost 11, rejected 12 on an idle host).
        missing = f["sent"] - f["received"] - lost
        if not -f["rejected"] <= missing <= f["rejected"] + early:
            fails.append(f"{name}: sent {f['sent']}, received {f['received']}, counted lost "
                         f"{lost}, rejected {f['rejected']}: {missing} not accounted for")
