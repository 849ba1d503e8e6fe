"""The fault catalogue: every fault the bench can inject, its expected reaction and bound.

One registry (:data:`CATALOGUE`), read by ``edt-bench faults``, by the injectors (plant send
hooks :mod:`bench.faults.send_hooks`, supervisor :mod:`bench.faults.process`), by the verdict
(:mod:`bench.faults.verdict`, which checks each injected fault's observed reaction against the
``bound`` numbers below) and by ``docs/faults.md`` (its table is generated from here:
``python -m bench.faults.docgen``). Times are seconds of simulation time unless the text says
wall time.

Timing words of the reactions (``summary.json`` ``faults[].reaction``): *detected* = the first
step at which edt-fsw reported the fault (FSW_HEALTH flag or the WATCHDOG reason of its
command); *watchdog* = the plant's switch unit fell back (EDT_HK.WATCHDOG); *FSW reset* = the
filter re-initialised or a new edt-fsw answered; *re-converged* = the estimate came back to the
truth (alpha within 0.5 deg, beta within 1.5 deg, 10 steps in a row); *recovered* = the loop is
nominal again (a command applied every step, no watchdog, no FSW fault flag, 10 steps in a row).
"""
from __future__ import annotations

from dataclasses import replace

from bench.faults.registry import FaultSpec, Param

_TAM = Param("TAM_SC", "which magnetometer", choices=("TAM_SC", "TAM_TETHER"))
_PLANT_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME")
_T_SENSORS = "hil_tests/test_faults_sensors.py"
_T_FRAMES = "hil_tests/test_faults_frames.py"
_T_PROC = "hil_tests/test_faults_process.py"
_T_BUS = "hil_tests/test_faults_bus.py"
_SAME = "same"          # vcan_test: the entry's own test also runs in the micro-VM
#: Common bound numbers: a silent TAM is flagged after firmware_sim's silent_cycles (3) cycles;
#: the flight-software issue's re-convergence bound is 60 s.
_SILENT = {"detect_s": 3.0, "recover_s": 5.0}
_UPSET = {"detect_s": 8.0, "recover_s": 60.0}
#: The frames a frame fault may hit: every plant frame, or its measurement frames only.
_DATA_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK")


def _frame_fault(name, injected, reaction, *timing, frames=_PLANT_FRAMES, params=None, **kw):
    """A fault of one frame on the bus: layer "frame", a ``frame`` parameter (default TAM_SC,
    one of ``frames``) besides ``params``, tested by test_faults_frames.py::test_NAME, which
    runs on vcan0 in the micro-VM too."""
    params = {"frame": Param("TAM_SC", "which frame", choices=frames), **(params or {})}
    return FaultSpec(name, "frame", injected, reaction, f"{_T_FRAMES}::test_{name}", *timing,
                     params=params, bus_related=True, vcan_test=_SAME, **kw)


_ENTRIES = [
    FaultSpec(
        "tam_sc_silent", "sensor",
        "TAM_SC is not produced (a silent sensor: no frame, its counter does not advance).",
        "edt-fsw predicts through and flags TAM_SC_MISSING within {detect_s:g} s; the switch "
        "holds its safe state (reason WATCHDOG) while flagged, a command every step (no switch "
        "watchdog); recovered within {recover_s:g} s after the frames return.",
        f"{_T_SENSORS}::test_tam_sc_silent", 60.0, 20.0, "silent for, s (sim)", (1.0, 3600.0),
        bound=dict(_SILENT)),
    FaultSpec(
        "tam_tether_silent", "sensor",
        "TAM_TETHER is not produced (a silent sensor).",
        "As tam_sc_silent, with TAM_TET_MISSING: flagged within {detect_s:g} s, a command every "
        "step, recovered within {recover_s:g} s after the frames return.",
        f"{_T_SENSORS}::test_tam_tether_silent", 60.0, 20.0, "silent for, s (sim)",
        (1.0, 3600.0), bound=dict(_SILENT)),
    FaultSpec(
        "tam_stuck", "sensor",
        "The TAM repeats the reading it had at the start (valid STATUS, fresh counters).",
        "The field turns under the frozen reading: edt-fsw's innovations grow until it declares "
        "the filter diverged (detected within {detect_s:g} s) and holds the safe state; "
        "re-converged and recovered within {recover_s:g} s after the sensor moves again.",
        f"{_T_SENSORS}::test_tam_stuck", 60.0, 60.0, "stuck for, s (sim)", (1.0, 3600.0),
        params={"tam": _TAM}, bound={"detect_s": 30.0, "recover_s": 60.0}),
    FaultSpec(
        "tam_saturated", "sensor",
        "The TAM reads full scale on every axis (sign of the true field) with STATUS = "
        "SATURATED.",
        "A reading whose STATUS is not VALID is missing: flagged within {detect_s:g} s, a "
        "command every step, recovered within {recover_s:g} s after it reads VALID again.",
        f"{_T_SENSORS}::test_tam_saturated", 60.0, 10.0, "saturated for, s (sim)",
        (1.0, 3600.0), params={"tam": _TAM}, bound=dict(_SILENT)),
    FaultSpec(
        "tam_bias_step", "sensor",
        "A bias step of bias_nt on every axis of the TAM (valid STATUS).",
        "The innovations jump: edt-fsw declares the filter diverged within {detect_s:g} s and "
        "holds the safe state; re-converged and recovered within {recover_s:g} s after the bias "
        "is gone.",
        f"{_T_SENSORS}::test_tam_bias_step", 60.0, 30.0, "biased for, s (sim)", (1.0, 3600.0),
        params={"tam": _TAM, "bias_nt": Param(2000.0, "bias on every axis [nT]",
                                               lo=-60000.0, hi=60000.0)},
        bound=dict(_UPSET)),
    FaultSpec(
        "tam_noise_burst", "sensor",
        "White noise of sigma_nt added to every axis of the TAM (valid STATUS).",
        "As tam_bias_step: diverged within {detect_s:g} s, safe state, re-converged and "
        "recovered within {recover_s:g} s after the burst.",
        f"{_T_SENSORS}::test_tam_noise_burst", 60.0, 20.0, "noisy for, s (sim)", (1.0, 3600.0),
        params={"tam": _TAM, "sigma_nt": Param(1000.0, "1-sigma of the added noise [nT]",
                                                lo=1.0, hi=60000.0),
                "seed": Param(7, "noise seed", lo=0, hi=2**32 - 1)},
        bound=dict(_UPSET)),
    _frame_fault(
        "bit_flip",
        "One data bit (bits 0..55, not the CRC byte) flipped in each of count frames of frame, "
        "one a step from the start.",
        "CRC-8 SAE-J1850 catches every single-bit error: edt-fsw and the recorder reject "
        "exactly count frames as bad_crc; no flipped value is used; a command every step.",
        params={"count": Param(5, "frames to corrupt", lo=1, hi=10**6),
                "seed": Param(3, "which bits (seeded)", lo=0, hi=2**32 - 1)}),
    _frame_fault(
        "counter_fault",
        "The rolling counter of frame repeats once at the start, and jumps ahead by half its "
        "circle duration_s later (the frames are otherwise valid, CRC recomputed).",
        "The repeat is rejected as counter_repeat and the jump as counter_jump by edt-fsw and "
        "the recorder (exactly one frame each); edt-fsw re-synchronises on the frame after the "
        "jump; a command every step. Counter anomalies are not an integrity failure.",
        60.0, 5.0, "jump after the repeat, s (sim)", (1.0, 3600.0)),
    _frame_fault(
        "frame_delay",
        "One frame held back on the plant's transmit path for duration_s (>= 2 steps: past its "
        "step's deadline), then sent.",
        "edt-fsw runs that step without it (predict only); when it arrives (its PLANT_AUTH "
        "with it) it is authentic but of an old step: refused as implausible by edt-fsw and "
        "the recorder in the step it arrives in, never used for a step it does not belong to, "
        "while that step's own frame is used; a command every step. The bus carried an "
        "implausible frame: the run is not ok (exit 3).",
        60.0, 2.0, "held back for, s (sim)", (2.0, 60.0), frames=_DATA_FRAMES),
    _frame_fault(
        "frame_reorder",
        "In each step of the window, frame is sent after that step's SIM_TIME instead of "
        "before it.",
        "edt-fsw runs each reordered step without the late frame (predict only); the late frame "
        "(authentic, of the step before) is refused as implausible by edt-fsw and the recorder "
        "in the next step, so it is never used for it; a command every step; the run is not "
        "ok (exit 3).",
        60.0, 1.0, "steps reordered, s (sim)", (1.0, 600.0), frames=_DATA_FRAMES),
    _frame_fault(
        "frame_duplicate",
        "Each frame of the window is sent twice (the same bytes, the same counter).",
        "Each copy comes with a PLANT_AUTH of its own and claims a step its original already "
        "has: one is used, the other refused as implausible by edt-fsw and the recorder, so no "
        "reading is used twice; a command every step; the run is not ok (exit 3).",
        60.0, 5.0, "duplicated for, s (sim)", (1.0, 3600.0)),
    FaultSpec(
        "hk_lost", "frame",
        "EDT_HK (current, switch state, watchdog, cathode) is not produced.",
        "edt-fsw keeps the last current for its model and the power sign: a command every step, "
        "no switch watchdog, the estimate stays converged (alpha within 0.5 deg, beta within "
        "1.5 deg) through the gap.",
        f"{_T_SENSORS}::test_hk_lost", 60.0, 30.0, "lost for, s (sim)", (1.0, 3600.0)),
    FaultSpec(
        "sim_time_jump", "frame",
        "One SIM_TIME carries a time jump_s ahead of the plant's clock (its STEP is right).",
        "edt-fsw and the recorder refuse it as implausible (not the next step's time) and never "
        "adopt it: no time fault, no filter reset. Its step gets no command (the measurements "
        "held for it are dropped), and neither do the next ones until the receivers re-anchor "
        "on consistent SIM_TIMEs: at most {resync_steps:g} more (they follow no clock a step "
        "ahead without an evidenced loss), so the switch unit may fall back meanwhile; the "
        "bus carried an implausible frame, so the run is not ok (exit 3).",
        f"{_T_FRAMES}::test_sim_time_jump",
        params={"jump_s": Param(3600.0, "how far ahead [s]", lo=-1e6, hi=1e6)},
        bound={"resync_steps": 2}, bus_related=True, vcan_test=_SAME),
    FaultSpec(
        "cathode_fault", "plant",
        "The hollow cathode stops emitting: no tether current flows whatever the switch says, "
        "EDT_HK reports CATHODE = FAULT and the ammeter 0.",
        "The truth carries no current in the window and again current after it; edt-fsw, which "
        "does not read CATHODE, keeps commanding (a command every step, no switch watchdog) and "
        "its estimate stays converged.",
        f"{_T_SENSORS}::test_cathode_fault", 60.0, 30.0, "fault for, s (sim)", (1.0, 3600.0)),
    FaultSpec(
        "ammeter_fail", "sensor",
        "The ammeter reads 0 mA while current flows (EDT_HK valid otherwise).",
        "edt-fsw models no ED torque and keeps the last flowing current for the power sign: a "
        "command every step, no switch watchdog, the estimate stays converged.",
        f"{_T_SENSORS}::test_ammeter_fail", 60.0, 30.0, "failed for, s (sim)", (1.0, 3600.0)),
    FaultSpec(
        "fsw_crash", "process",
        "edt-fsw killed (SIGKILL) and not restarted.",
        "The switch unit falls back to its default state (closed) at most {watchdog_slack_s:g} "
        "s after watchdog_s past the last command, sets EDT_HK.WATCHDOG and stays there; the "
        "plant completes the run.",
        f"{_T_PROC}::test_fsw_crash", 20.0, bound={"watchdog_slack_s": 1.0}),
    FaultSpec(
        "fsw_crash_restart", "process",
        "edt-fsw killed (SIGKILL); a new edt-fsw started duration_s later (same bus, key and "
        "configuration).",
        "Watchdog fallback as for fsw_crash; the new edt-fsw's commands are accepted from its "
        "first cycle on (watchdog cleared within {accept_s:g} s of its first answer), its "
        "estimate re-converges (truth-judged) within {reconverge_s:g} s of that answer and the "
        "law acts again. The new edt-fsw resumes warm from the run's checkpoint (fsw_nvm.bin, "
        "docs/estimator.md 2.4): issue 10's 60 s.",
        f"{_T_PROC}::test_fsw_crash_restart", 30.0, 10.0, "restarted after, s (sim)",
        (0.0, 3600.0), bound={"watchdog_slack_s": 1.0, "accept_s": 2.0, "reconverge_s": 60.0}),
    FaultSpec(
        "fsw_hang", "process",
        "edt-fsw stopped (SIGSTOP) for duration_s, then continued (SIGCONT).",
        "Watchdog fallback as for fsw_crash; after SIGCONT its answers to the steps it missed "
        "come late and are not applied (counted late by the plant), and commands are applied "
        "again within {recover_s:g} s (watchdog cleared).",
        f"{_T_PROC}::test_fsw_hang", 30.0, 5.0, "stopped for, s (sim)", (0.5, 3600.0),
        bound={"watchdog_slack_s": 1.0, "recover_s": 5.0}),
    FaultSpec(
        "plant_stall", "process",
        "The plant stopped (SIGSTOP) for duration_s of wall time, then continued.",
        "Accounted to the plant: the stall is reported (plant_stalls: its step and wall time, "
        "within {stall_tolerance_s:g} s: it is seen from a receive or sleep that came back "
        "late); a paced run re-anchors its deadlines, so no switch watchdog, no lock-step "
        "timeout, no step without its command (no burst) and no deadline miss blamed on "
        "edt-fsw.",
        f"{_T_PROC}::test_plant_stall", 20.0, 3.0, "stopped for, s (wall)", (0.2, 600.0),
        bound={"stall_tolerance_s": 0.5}),
    FaultSpec(
        "bus_down", "link",
        "The bus interface goes down for duration_s of wall time, then up: vcan0 (ip link set "
        "vcan0 down/up) on SocketCAN, the loopback interface on udp_host (sends fail with a "
        "socket error).",
        "Both processes survive (send/receive errors counted, no crash); the switch unit falls "
        "back if the outage outlasts watchdog_s; within {recover_s:g} s of the link coming "
        "back a command is applied every step again. The first SIM_TIME after it is many steps "
        "ahead of the last one heard: edt-fsw and the recorder refuse it (and its step's "
        "measurements) as implausible until they re-anchor, at most {resync_steps:g} steps, "
        "so the run is not ok (exit 3).",
        f"{_T_BUS}::test_bus_down", 20.0, 3.0, "down for, s (wall)", (0.2, 600.0),
        bound={"recover_s": 5.0, "resync_steps": 3}, bus_related=True, vcan_test=_SAME,
        needs="root (CAP_NET_ADMIN); on udp_host a network namespace of its own, as "
              "tools/netns_run.sh makes"),
    FaultSpec(
        "spoof", "attack",
        "A third node sends frame with the given signals at rate_hz for duration_s of wall "
        "time: a valid CRC, the genuine producer's counter, STEP following the live SIM_TIME, "
        "and a MAC it cannot compute (edt-bench inject spoof, without the run's key).",
        "Every spoofed frame is refused and counted (EDT_SWITCH_CMD: bad_mac; a frame under "
        "another node's ID: foreign), at least {refused_fraction:g} of those sent; none is "
        "applied: the switch follows edt-fsw, whose commands are applied every step; the bus "
        "carried forged frames, so the run is not ok (exit 3).",
        f"{_T_BUS}::test_spoof_and_replay", 20.0, 5.0, "spoofing for, s (wall)", (0.5, 600.0),
        params={"frame": Param("EDT_SWITCH_CMD", "which frame",
                               choices=("EDT_SWITCH_CMD",) + _PLANT_FRAMES),
                "signals": Param("SWITCH_CMD=OPEN REASON=0", "NAME=VALUE ... of the frame"),
                "rate_hz": Param(5.0, "frames per second", lo=0.1, hi=10000.0)},
        bound={"refused_fraction": 0.95}, bus_related=True,
        # the supervisor's injection is bus-independent; bus trust's VM run spoofs vcan0
        vcan_test="hil_tests/test_bus_attacks.py::"
                  "test_random_and_forged_frames_are_refused_and_counted"),
    FaultSpec(
        "replay", "attack",
        "A third node sends again, with their recorded spacing, the frames this run's "
        "recorder logged up to the start (edt-bench inject replay of bus.log), for "
        "duration_s of wall time.",
        "The replayed frames are refused and counted (under a node's own IDs foreign to it; "
        "authentic, being this run's, but of old steps: implausible, never adopted, never "
        "taking a counter); no replayed command is applied "
        "(the switch follows edt-fsw, a command every step); the run is not ok (exit 3).",
        f"{_T_BUS}::test_spoof_and_replay", 40.0, 5.0, "replaying for, s (wall)",
        (0.5, 600.0), bus_related=True),
    FaultSpec(
        "babble", "attack",
        "A babbling node: one ID (default 0x000, the highest priority) as fast as the bus "
        "takes it, for duration_s of wall time (edt-bench inject babble).",
        "The loop goes on (no crash, every step run; while the flood lasts commands may come "
        "late, deadline misses and a switch-watchdog fallback are counted); the babbler is "
        "counted as foreign by every observer; what the flood cost the bench's frames is "
        "counted per frame name "
        "(lost_frames from counter gaps, the kernel's os_drops): every frame a bench node sent "
        "is received by its consumer or counted lost or rejected; the run is not ok (exit 3).",
        f"{_T_BUS}::test_babble", 20.0, 3.0, "babbling for, s (wall)", (0.5, 600.0),
        params={"id": Param("0x000", "the CAN ID"),
                "rate": Param("max", "frames per second, or max")},
        bus_related=True),
    FaultSpec(
        "disk_full", "storage",
        "The run folder's file system fills up: every write into it fails (No space left on "
        "device).",
        "A clear message (edt-bench run: warning: ...); the loop goes on to the end (both "
        "processes exit normally); the summary lists what was not recorded (not_recorded) and "
        "the run is not ok.",
        f"{_T_PROC}::test_disk_full", 30.0,
        needs="root (CAP_SYS_ADMIN): the run folder becomes a small tmpfs in a private mount "
              "namespace"),
]

#: name -> entry, in the docs' order.
CATALOGUE: dict[str, FaultSpec] = {
    f.name: replace(f, vcan_test=f.test) if f.vcan_test == _SAME else f for f in _ENTRIES}
