"""Per-stage latency of the flight-software cycle (HdrHistogram, nanoseconds in, microseconds out).

Stages of one cycle, all from ``time.perf_counter_ns`` (monotonic):

- ``compute``: SIM_TIME frame received -> cycle computed (estimator + law);
- ``send_cmd``: SIM_TIME received -> EDT_SWITCH_CMD handed to the bus;
- ``send``: cycle computed -> the last telemetry frame handed to the bus;
- ``total``: SIM_TIME received -> the last frame of the cycle handed to the bus.
"""
from __future__ import annotations

from hdrh.histogram import HdrHistogram

STAGES = ("compute", "send_cmd", "send", "total")
_MAX_NS = 60 * 10**9      # a cycle longer than a minute is clipped (and would be a fault)


class LatencyStats:
    """One histogram per stage; :meth:`summary` gives p50/p99/max in microseconds."""

    def __init__(self) -> None:
        self._h = {s: HdrHistogram(1, _MAX_NS, 3) for s in STAGES}

    def record(self, stage: str, ns: int) -> None:
        self._h[stage].record_value(min(max(int(ns), 1), _MAX_NS))

    def summary(self) -> dict:
        out = {}
        for s, h in self._h.items():
            n = h.get_total_count()
            out[s] = {
                "count": n,
                "p50_us": h.get_value_at_percentile(50) / 1e3 if n else None,
                "p99_us": h.get_value_at_percentile(99) / 1e3 if n else None,
                "max_us": h.get_max_value() / 1e3 if n else None,
            }
        return out

    @staticmethod
    def human(summary: dict) -> str:
        parts = []
        for s in STAGES:
            d = summary[s]
            if d["count"]:
                parts.append(f"{s} p50 {d['p50_us']:.0f} / p99 {d['p99_us']:.0f} / "
                             f"max {d['max_us']:.0f} us")
        return "; ".join(parts) if parts else "no cycles"
