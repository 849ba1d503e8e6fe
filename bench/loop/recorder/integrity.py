"""``bus_integrity``: did the bus carry only what the bench's own nodes sent, as they sent it?

Three observers count what they refused: the plant and ``edt-fsw`` (each detects frames under
the IDs it produces that it did not send, checks MACs and plausibility) and the supervisor's
passive recorder (:mod:`bench.loop.recorder.bus_monitor`: the whole bus, unknown IDs, counter anomalies,
frames faster than their cycle). :func:`from_receiver` turns one observer's
``protocols.receiver.Receiver.stats()`` into its counts; :func:`merge` combines observers.

Keys (each a dict ``{frame name: n, ..., "total": n}``):

=====================  ===================================================================
``foreign_frames``     frames no bench node sent: under a node's own ID but not by it
                       (``foreign``), with an ID not in the DBC, an extended ID, or a
                       remote/error frame (``unknown``)
``implausible``        frames that failed plausibility (a SIM_TIME that is not the next step,
                       a command or estimate for a step the plant did not emit, a frame more
                       often than once per cycle ...)
``bad_mac``            authenticated frames (EDT_SWITCH_CMD) whose MAC failed
``counter_anomalies``  rolling-counter repeats and jumps
``lost_frames``        frames the counter gaps say were lost (including datagrams the kernel
                       dropped from a full receive queue)
``too_fast``           frames faster than the DBC cycle time (the recorder's count)
``unjudged_after_loss`` frames an observer refused without a verdict: it lost frames around
                       them (its receive queue overflowed), so the PDU that would verify one,
                       or what its plausibility or counter rests on, may be among the lost
                       (:mod:`protocols.receiver`, "the loss horizon"). Never counted as
                       ``bad_mac``, ``implausible`` or ``counter_anomalies``
=====================  ===================================================================

plus ``os_drops`` per observer (the kernel's receive-queue overflow count) and, from the flight
software, ``time_faults`` and ``filter_resets``. With the ground link on, the GND node is a fourth
observer: the frames under ``GND_CMD``'s ID that it did not send (``foreign_frames``). Each frame is seen by every observer, so the
merged count per frame name is the largest any one observer saw (a sum would count one forged
frame up to three times); ``by_observer`` keeps each observer's own. ``clean`` is false when
any frame was foreign, implausible or failed its MAC: the run's verdict.
``recording_incomplete`` is true when an observer lost frames (``os_drops`` above 0) or left
frames unjudged: what it saw is not the whole bus, which is a verdict of its own (``edt-bench
run`` exits 5), never an attack.
"""
from __future__ import annotations

COUNT_KEYS = ("foreign_frames", "implausible", "bad_mac", "counter_anomalies", "lost_frames",
              "too_fast", "unjudged_after_loss")
#: Keys whose counts make a run not clean.
VERDICT_KEYS = ("foreign_frames", "implausible", "bad_mac")
UNKNOWN = "unknown"
#: Receiver reject reasons of frames that no bench node sends.
_UNKNOWN_REASONS = ("unknown_id", "extended_id", "remote_or_error_frame")


def _per_frame(names, counts: dict[str, int]) -> dict[str, int]:
    out = {name: int(counts.get(name, 0)) for name in names}
    out.update({k: int(v) for k, v in counts.items() if k not in out})
    out["total"] = sum(v for k, v in out.items() if k != "total")
    return out


def from_receiver(names, stats: dict | None, too_fast: dict | None = None,
                  os_drops: int | None = None, withdrawn: dict | None = None) -> dict:
    """One observer's counts from its ``Receiver.stats()`` (names: the DBC's frame names).

    ``withdrawn``: frames accepted, then found implausible (an estimate of a step whose
    FSW_HEALTH says it had none); they count as implausible.
    """
    stats = stats or {}
    by_frame = stats.get("rejects_by_frame", {})
    counter = stats.get("counter", {})

    def reason(*reasons):
        return {n: sum(r.get(x, 0) for x in reasons) for n, r in by_frame.items()
                if n in names and any(r.get(x, 0) for x in reasons)}

    foreign = reason("foreign")
    unknown = sum(sum(r.get(x, 0) for x in _UNKNOWN_REASONS) for r in by_frame.values())
    if unknown:
        foreign[UNKNOWN] = unknown
    return {
        "foreign_frames": _per_frame(names, foreign),
        "implausible": _per_frame(names, _add(reason("implausible"), withdrawn or {})),
        "bad_mac": _per_frame(names, reason("bad_mac")),
        "counter_anomalies": _per_frame(names, reason("counter_repeat", "counter_jump")),
        "lost_frames": _per_frame(names, counter.get("lost_frames", {})),
        "too_fast": _per_frame(names, too_fast or {}),
        "unjudged_after_loss": _per_frame(names, reason("unjudged_after_loss")),
        "os_drops": os_drops,
    }


def _add(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    return {k: a.get(k, 0) + b.get(k, 0) for k in set(a) | set(b) if a.get(k, 0) + b.get(k, 0)}


def merge(names, observers: dict[str, dict], fsw_stats: dict | None = None) -> dict:
    """``bus_integrity`` from each observer's :func:`from_receiver` counts."""
    out: dict = {}
    for key in COUNT_KEYS:
        merged: dict[str, int] = {}
        for counts in observers.values():
            for name, n in (counts.get(key) or {}).items():
                if name != "total":
                    merged[name] = max(merged.get(name, 0), int(n))
        out[key] = _per_frame(names, merged)
    out["os_drops"] = {who: c.get("os_drops") for who, c in observers.items()}
    fsw_stats = fsw_stats or {}
    out["time_faults"] = fsw_stats.get("time_faults")
    out["filter_resets"] = fsw_stats.get("filter_resets")
    out["clean"] = not any(out[key]["total"] for key in VERDICT_KEYS)
    out["recording_incomplete"] = bool(out["unjudged_after_loss"]["total"] or any(
        (d or 0) > 0 for d in out["os_drops"].values()))
    out["by_observer"] = observers
    return out
