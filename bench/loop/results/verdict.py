"""A run's verdict and its exit code, from its summary (docs/operator.md, "Exit codes").

One place for the supervisor (which writes ``verdict`` into the summary) and ``edt-bench run``
(which exits with its code). The first case that applies wins: interrupted (130), ok (0),
not_completed (1), fault_bound_missed (4: a fault missed its bound or a record was lost),
bus_not_clean (3: foreign, implausible or forged frames), recording_incomplete (5: an
observer lost frames from its full receive queue and nothing else is wrong; never an attack).
"""
from __future__ import annotations

EXIT_BUS_NOT_CLEAN = 3
EXIT_FAULT_BOUND = 4
EXIT_RECORDING_INCOMPLETE = 5
#: summary "verdict" -> exit code.
VERDICT_EXIT = {"ok": 0, "not_completed": 1, "bus_not_clean": EXIT_BUS_NOT_CLEAN,
                "fault_bound_missed": EXIT_FAULT_BOUND,
                "recording_incomplete": EXIT_RECORDING_INCOMPLETE, "interrupted": 130}


def verdict(summary: dict) -> str:
    """The run's verdict (module docstring)."""
    if summary.get("interrupted"):
        return "interrupted"
    if summary.get("ok"):
        return "ok"
    if not summary.get("completed"):
        return "not_completed"
    failed = [f for f in summary.get("faults") or [] if not f["passed"]]
    if failed or summary.get("not_recorded"):
        return "fault_bound_missed"
    bi = summary.get("bus_integrity") or {}
    if bi.get("recording_incomplete") and bi.get("clean"):
        return "recording_incomplete"
    return "bus_not_clean"


def exit_code(summary: dict) -> int:
    """The exit code of a run: :data:`VERDICT_EXIT` of :func:`verdict`."""
    return VERDICT_EXIT[verdict(summary)]
