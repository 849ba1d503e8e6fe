"""The JSON summary of one closed-loop run (pure: arrays and dicts in, dict out).

Inputs are what the processes leave in the run folder: ``truth.npz`` and ``plant_stats.json``
from the plant, the recorder's counts, and -- only when the flight software is ``edt-fsw`` --
its own ``fsw_stats.json`` (its schema; an extra, copied under ``fsw``). Every figure is taken
from what the bus carried, so it holds for any flight software; one that needs frames the
flight software did not send (estimate frames, edt-fsw's report) is ``"not_applicable"``,
with the reason in ``not_applicable`` (:func:`not_applicable`), never a pass. ``bus_integrity`` merges the three observers' counts of foreign,
implausible, bad-MAC frames, counter anomalies and losses (:mod:`bench.loop.recorder.integrity`). Latency and lateness distributions go through an HDR histogram
(hdrhistogram, 1 µs .. 1 h, 3 significant digits), so p50/p99/max are the same figures a
long run would report.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from hdrh.histogram import HdrHistogram

from bench.loop.recorder import integrity
from bench.loop.results import story
from firmware_sim.angles import wrap_pi

FSW_FRAMES = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH",
              "FSW_AUTH")
PLANT_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME", "PLANT_AUTH")
# Estimate error of a step is taken only after the filter has converged; the paper's Table 1
# statistics are over whole 1000 s runs, the EKF converges within ~100 samples from x0 = 0.
CONVERGENCE_SKIP_S = 100.0


def percentiles_ms(values_ns) -> dict[str, float | int | None]:
    """p50/p99/max [ms] of nanosecond samples through an HDR histogram (µs resolution)."""
    v = np.asarray([x for x in np.ravel(values_ns) if x is not None and x >= 0], dtype=np.int64)
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    h = HdrHistogram(1, 3_600_000_000, 3)  # µs
    for us in np.maximum(v // 1000, 1):
        h.record_value(int(us))
    return {"p50": h.get_value_at_percentile(50.0) / 1000.0,
            "p99": h.get_value_at_percentile(99.0) / 1000.0,
            "max": float(v.max()) / 1e6, "n": int(v.size)}


def estimate_errors(truth: dict, skip_s: float = CONVERGENCE_SKIP_S) -> dict:
    """Mean and 1-sigma of (FSW estimate - truth) per state, in deg and deg/s.

    Steps without an estimate (NaN) are skipped; so are the first ``skip_s`` seconds while the
    filter converges from x0 = 0 (fewer steps than that: all steps are used).
    """
    t = np.asarray(truth.get("t_s", []), float)
    out: dict[str, Any] = {}
    pairs = (("alpha", "alpha_rad", "est_alpha_rad", "deg"),
             ("beta", "beta_rad", "est_beta_rad", "deg"),
             ("alpha_rate", "alpha_rate_rad_s", "est_alpha_rate_rad_s", "deg/s"),
             ("beta_rate", "beta_rate_rad_s", "est_beta_rate_rad_s", "deg/s"))
    use = t >= (skip_s if t.size and t[-1] > 2 * skip_s else -1.0)
    for name, tkey, ekey, unit in pairs:
        if tkey not in truth or ekey not in truth:
            out[name] = {"mean": None, "sigma": None, "n": 0, "unit": unit}
            continue
        err = np.asarray(truth[ekey], float) - np.asarray(truth[tkey], float)
        if unit == "deg":
            err = wrap_pi(np.asarray(err))
        err = np.degrees(err[use[: err.size]] if use.size >= err.size else err)
        err = err[np.isfinite(err)]
        out[name] = {"mean": float(err.mean()) if err.size else None,
                     "sigma": float(err.std(ddof=1)) if err.size > 1 else None,
                     "n": int(err.size), "unit": unit}
    out["skip_s"] = skip_s
    return out


def energy_sma_m(r_eci_m, v_eci_m_s) -> float:
    """Semi-major axis [m] from the specific orbital energy including the J2 potential.

    E = v^2/2 + U_J2(r) is conserved by two-body + J2 gravity (axisymmetric), so
    a_E = -mu / (2E) changes only through non-conservative forces (here the ED force).
    The geometric altitude is no measure of decay over less than an orbit: J2 makes a
    "circular" orbit breathe radially by kilometres.
    """
    from bench.plant.constants import J2, MU_EARTH_M3_S2, R_EARTH_M

    r = np.asarray(r_eci_m, float)
    v = np.asarray(v_eci_m_s, float)
    r2 = float(r @ r)
    # U = -mu/r [1 - J2/2 (R/r)^2 (3 z^2/r^2 - 1)], the potential of bench.plant.orbit's
    # accel_m_s2 (same as orbit.potential_j_kg; numpy here so the summary needs no numba).
    u = -MU_EARTH_M3_S2 / math.sqrt(r2) * (1.0 - 0.5 * J2 * R_EARTH_M ** 2 / r2
                                           * (3.0 * r[2] ** 2 / r2 - 1.0))
    e = 0.5 * float(v @ v) + u
    return -MU_EARTH_M3_S2 / (2.0 * e)


def counters_continuous(receiver_stats: dict) -> bool | None:
    """True when a receiver saw no counter jump/repeat and no gap (None if unknown)."""
    if not receiver_stats:
        return None
    rej = receiver_stats.get("rejects", {})
    gaps = sum((receiver_stats.get("counter", {}).get("gaps") or {}).values())
    return not (rej.get("counter_jump", 0) or rej.get("counter_repeat", 0) or gaps)


def _accepted(rx: dict) -> dict:
    """Accepted frames per name from ``protocols.receiver.Receiver.stats()``."""
    return dict((rx or {}).get("accepted", {}))


def _rejected(rx: dict) -> dict:
    """Rejected frames per name (all reasons) from ``Receiver.stats()``."""
    return {name: sum(v.values()) for name, v in (rx or {}).get("rejects_by_frame", {}).items()}


def frame_table(plant_stats: dict, fsw_stats: dict, recorder: dict) -> dict:
    """``frames[name] = {sent, received, rejected, recorded}``.

    ``sent`` by the producer (the plant's send counts; edt-fsw's own per-frame counts -- the
    estimate frames go out only while its estimate has converged -- or, from an older stats
    file, one each per completed cycle less its send errors), ``received`` (accepted) and ``rejected`` by the
    consumer's receiver (edt-fsw's for plant frames, the plant's for FSW frames), and
    ``recorded`` by the passive recorder, an independent third receiver on the bus. Without an
    FSW stats file the plant frames' ``received``/``rejected`` come from the recorder.
    """
    fsw_stats = fsw_stats or {}
    fsw_rx = fsw_stats.get("receiver")
    rec_acc = _accepted(recorder)
    rec_rej = _rejected(recorder)
    out = {}
    for name in PLANT_FRAMES:
        acc = _accepted(fsw_rx) if fsw_rx else rec_acc
        rej = _rejected(fsw_rx) if fsw_rx else rec_rej
        out[name] = {"sent": plant_stats.get("sent", {}).get(name, 0),
                     "received": acc.get(name, 0), "rejected": rej.get(name, 0),
                     "recorded": rec_acc.get(name, 0),
                     "by": "edt-fsw" if fsw_rx else "recorder"}
    cycles = fsw_stats.get("cycles")
    errs = fsw_stats.get("send_errors", 0) or 0
    acc, rej = _accepted(plant_stats.get("receiver")), _rejected(plant_stats.get("receiver"))
    fsw_sent = fsw_stats.get("sent")
    for name in FSW_FRAMES:
        if fsw_sent is not None:
            sent = fsw_sent.get(name, 0)
        else:
            sent = ((cycles - errs if name != "EDT_SWITCH_CMD" else cycles)
                    if cycles is not None else None)
        out[name] = {"sent": sent,
                     "received": acc.get(name, 0), "rejected": rej.get(name, 0),
                     "recorded": rec_acc.get(name, 0), "by": "plant"}
    return out


def _plant_implausible_after_accept(plant_stats: dict) -> dict[str, int]:
    """Frames the plant accepted and then found implausible: estimates withdrawn, and commands
    that answered a step before the plant emitted it (early: edt-fsw took a replayed or forged
    SIM_TIME; the command was held and applied, but the bus was not clean)."""
    answers = plant_stats.get("answers") or {}
    out = dict(answers.get("withdrawn") or {})
    for name, n in (answers.get("early") or {}).items():
        out[name] = out.get(name, 0) + n
    return out


def bus_integrity(plant_stats: dict, fsw_stats: dict | None, recorder: dict,
                  gnd_node: dict | None = None) -> dict:
    """The observers' integrity counts merged (:func:`bench.loop.recorder.integrity.merge`): the
    recorder, the plant, edt-fsw and -- with the ground link on -- the GND node, which counts
    the frames under GND_CMD's ID that it did not send."""
    from protocols.codec import Codec

    names = Codec().names
    fsw_stats = fsw_stats or {}
    observers = {"recorder": integrity.from_receiver(names, recorder, recorder.get("too_fast"),
                                                     recorder.get("os_drops"),
                                                     recorder.get("withdrawn")),
                 "plant": integrity.from_receiver(
                     names, plant_stats.get("receiver"), os_drops=plant_stats.get("os_drops"),
                     withdrawn=_plant_implausible_after_accept(plant_stats))}
    if fsw_stats.get("receiver") is not None:
        observers["edt_fsw"] = integrity.from_receiver(names, fsw_stats["receiver"],
                                                       os_drops=fsw_stats.get("os_drops"))
    if gnd_node is not None:
        foreign = int(gnd_node.get("foreign_frames", 0))
        observers["gnd"] = integrity.from_receiver(
            names, {"rejects_by_frame": {"GND_CMD": {"foreign": foreign}} if foreign else {}},
            os_drops=gnd_node.get("os_drops"))
    return integrity.merge(names, observers, fsw_stats)


def _orbit_and_attitude(tr: dict, steps: int, final: dict) -> dict:
    def col(name):
        a = np.asarray(tr.get(name, []), float)
        return a[:steps] if a.ndim == 1 else a
    alpha, beta, alt = col("alpha_rad"), col("beta_rad"), col("alt_m")
    altitude_lost = None
    r0, v0 = tr.get("r_eci_m"), tr.get("v_eci_m_s")
    if r0 is not None and v0 is not None and len(r0) and final.get("r_eci_m") is not None:
        altitude_lost = energy_sma_m(r0[0], v0[0]) - energy_sma_m(final["r_eci_m"],
                                                                  final["v_eci_m_s"])
    return {
        "max_abs_alpha_deg": float(np.degrees(np.nanmax(np.abs(wrap_pi(np.asarray(alpha))))))
        if alpha.size else None,
        "max_abs_beta_deg": float(np.degrees(np.nanmax(np.abs(beta)))) if beta.size else None,
        "altitude_lost_m": altitude_lost,
        "altitude_start_km": float(alt[0] / 1e3) if alt.size else None,
        "altitude_end_km": (final.get("alt_m") / 1e3) if final.get("alt_m") is not None
        else None,
    }


def build(truth: dict, plant_stats: dict, fsw_stats: dict | None, recorder: dict,
          meta: dict) -> dict:
    """Assemble the summary (see docs/operator.md, "Summary fields")."""
    tr = truth
    steps = int(plant_stats.get("steps_done", 0))
    switch = np.asarray(tr.get("switch_closed", []))[:steps]
    final = plant_stats.get("final_truth", {}) or {}
    lat_ns = np.asarray(tr.get("latency_ns", []))[:steps]
    late_ns = np.asarray(tr.get("lateness_ns", []))[:steps]
    plant_rx = plant_stats.get("receiver", {})
    fsw_rx = (fsw_stats or {}).get("receiver", {})
    rejects = {"plant": plant_rx.get("rejects", {}), "edt_fsw": fsw_rx.get("rejects", {}),
               "recorder": recorder.get("rejects", {})}
    summary = {
        "sim_time_s": float(plant_stats.get("sim_time_s", 0.0)),
        "wall_s": meta.get("wall_s"),
        "speed": plant_stats.get("speed"),
        "sim_per_wall": (plant_stats.get("sim_time_s", 0.0) / meta["loop_wall_s"]
                         if meta.get("loop_wall_s") else None),
        "steps": steps,
        "frames": frame_table(plant_stats, fsw_stats or {}, recorder),
        "rejected_by_reason": {k: {r: n for r, n in v.items() if n} for k, v in rejects.items()},
        "bus_integrity": bus_integrity(plant_stats, fsw_stats, recorder, meta.get("gnd_node")),
        **_orbit_and_attitude(tr, steps, final),
        "estimate_error": estimate_errors({k: np.asarray(v)[:steps] for k, v in tr.items()
                                           if np.ndim(v) == 1}),
        "switch_open_fraction": float(np.mean(switch == 0)) if switch.size else None,
        "latency_ms": percentiles_ms(lat_ns[lat_ns >= 0]),
        "lateness_ms": percentiles_ms(late_ns[late_ns >= 0]),
        "deadline_misses": int(plant_stats.get("deadline_misses", 0)),
        "deadline_ms": meta.get("deadline_ms"),
        "overruns": int(plant_stats.get("overruns", 0)),
        "handshake_sends": int(plant_stats.get("sync_sends", 0)),
        "lockstep_timeouts": int(plant_stats.get("lockstep_timeouts", 0)),
        # lock-step's backpressure (bench.loop.backpressure): how long the recorder held it
        "recorder_gate": plant_stats.get("recorder_gate"),
        "watchdog_trips": int(plant_stats.get("watchdog_trips", 0)),
        "watchdog_steps": int(np.sum(np.asarray(tr.get("watchdog", []))[:steps] == 1)),
        "counters_continuous": {"plant_rx": counters_continuous(plant_rx),
                                "fsw_rx": counters_continuous(fsw_rx),
                                "recorder": recorder.get("counters_continuous")},
        "plant_stalls": plant_stalls(plant_stats),
        "fsw_stage_latency_us": (fsw_stats or {}).get("latency"),
        "fsw_cycles": (fsw_stats or {}).get("cycles"),
        "telemetry_drops": {"plant": plant_stats.get("telemetry_drops", 0),
                            "fsw": (fsw_stats or {}).get("telemetry_drops")},
    }
    summary["not_applicable"] = not_applicable(summary, meta.get("flight_software"))
    fault_ctx = {k: meta[k] for k in FAULT_META if k in meta}
    summary.update({k: v for k, v in meta.items() if k not in summary and k not in FAULT_META})
    summary["faults"] = injected_faults(truth, plant_stats, fsw_stats, recorder, summary,
                                        fault_ctx)
    summary["story"] = story.build({k: np.asarray(v)[:steps] for k, v in tr.items()},
                                   summary["faults"], (fsw_stats or {}).get("restart"))
    return _clean(summary)


#: Figures that need the estimate frames: (frame, the estimate_error states it carries).
ESTIMATE_FIGURES = (("FSW_STATE_ANG", ("alpha", "beta")),
                    ("FSW_STATE_RATE", ("alpha_rate", "beta_rate")))
#: Figures of edt-fsw's own report (fsw_stats.json), absent for another flight software.
FSW_REPORT_FIGURES = ("fsw_stage_latency_us", "fsw_cycles")
NOT_APPLICABLE = "not_applicable"


def not_applicable(summary: dict, flight_software: dict | None) -> dict[str, str]:
    """Mark the figures the flight software's frames cannot give (in place) and say why.

    An estimate state is not applicable when the plant accepted no frame carrying it (a
    flight software may send no estimate frames; ``edt-fsw`` sends them only while its
    estimate has converged); ``story.converged_s`` likewise. ``edt-fsw``'s own report
    (stage latencies, cycles) is not applicable for another flight software. Returns
    ``{figure: why}`` (dotted figure names).
    """
    out: dict[str, str] = {}
    frames = summary.get("frames") or {}
    ee = summary.get("estimate_error") or {}
    for frame, states in ESTIMATE_FIGURES:
        if (frames.get(frame) or {}).get("received", 0):
            continue
        for st in states:
            ee[st] = NOT_APPLICABLE
            out[f"estimate_error.{st}"] = f"no {frame} accepted from the flight software"
    if not (frames.get("FSW_STATE_ANG") or {}).get("received", 0):
        out["story.converged_s"] = "no estimate frame (FSW_STATE_ANG) from the flight software"
    fsw = (flight_software or {}).get("fsw", "edt-fsw")
    if fsw != "edt-fsw":
        why = "edt-fsw's own report (fsw_stats.json): the flight software is not edt-fsw"
        for fig in FSW_REPORT_FIGURES:
            summary[fig] = NOT_APPLICABLE
            out[fig] = why
        summary["telemetry_drops"]["fsw"] = NOT_APPLICABLE
        out["telemetry_drops.fsw"] = why
        summary["counters_continuous"]["fsw_rx"] = NOT_APPLICABLE
        out["counters_continuous.fsw_rx"] = why + " (what it received is its own business)"
    return out


#: meta keys that only feed :func:`injected_faults` (not copied into the summary).
FAULT_META = ("injections", "process_faults", "config", "gnd_node")


def plant_stalls(plant_stats: dict) -> dict:
    """The plant's own stalls (it was not running: stopped, starved): how many, how long."""
    stalls = plant_stats.get("stalls") or []
    return {"count": len(stalls), "total_s": round(sum(s["wall_s"] for s in stalls), 3),
            "max_s": round(max((s["wall_s"] for s in stalls), default=0.0), 3),
            "stall_misses": int(plant_stats.get("stall_misses", 0)), "list": stalls[:20]}


def injected_faults(truth: dict, plant_stats: dict, fsw_stats: dict | None, recorder: dict,
                    summary: dict, ctx: dict) -> list:
    """``faults``: each injected fault with its observed reaction and whether it met the
    catalogue's bound (:func:`bench.faults.verdict.evaluate`); [] without injections."""
    if not ctx.get("injections"):
        return []
    from bench.faults.spec import Injection
    from bench.faults.verdict import evaluate

    summary = dict(summary, fsw=fsw_stats or {})
    return evaluate([Injection.from_json(d) for d in ctx["injections"]],
                    plant_stats.get("faults"), ctx.get("process_faults"), truth, summary,
                    plant_stats, ctx["config"], recorder)


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
