"""The plant loop's bookkeeping and outputs: one row per step, ``truth.npz``, ``plant_stats.json``.

Per step ``k`` the row holds the truth (:data:`TRUTH_SCALARS`, :data:`TRUTH_VECTORS`), the
switch state, the flight software's estimate as it came back over the bus (``est_*``, only
from frames that passed every check), the command's receive/apply times, the end-to-end
latency and the emission lateness. Every column is declared once, in :data:`COLUMNS` (kind,
shape, meaning); each is allocated on first use (NaN or -1 = nothing received), so
``truth.npz`` holds the columns a run used.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from protocols.bus import os_drops

# Truth scalars stored per step (bench.plant.simulator.Plant.truth() keys).
TRUTH_SCALARS = ("t_s", "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s",
                 "beta_rate_rad_s", "v_tilde", "current_a", "i_mean_a", "e_m_v_m", "n_e_m3",
                 "lat_deg", "lon_deg", "d_ed_m")
TRUTH_VECTORS = ("b_orb_nt", "f_ed_n", "r_eci_m", "v_eci_m_s", "u_eci")
EST_FIELDS = ("est_alpha_rad", "est_beta_rad", "est_alpha_rate_rad_s", "est_beta_rate_rad_s",
              "est_v_tilde", "est_nis", "est_diverged", "est_resets")
#: Row columns per FSW estimate frame: (column, signal, dtype).
ESTIMATE_COLUMNS = {
    "FSW_STATE_ANG": (("est_alpha_rad", "ALPHA", float), ("est_beta_rad", "BETA", float)),
    "FSW_STATE_RATE": (("est_alpha_rate_rad_s", "ALPHA_RATE", float),
                       ("est_beta_rate_rad_s", "BETA_RATE", float)),
    "FSW_HEALTH": (("est_v_tilde", "V_TILDE", float), ("est_nis", "NIS", float),
                   ("est_diverged", "DIVERGED", float), ("est_resets", "RESETS", float),
                   ("fsw_tam_sc_missing", "TAM_SC_MISSING", int),
                   ("fsw_tam_tet_missing", "TAM_TET_MISSING", int)),
}


class Column(NamedTuple):
    """One per-step column: its kind (float: NaN = not received; int: -1), the shape of one
    row's value, and what it holds."""
    kind: type
    shape: tuple
    doc: str


def _estimate_columns() -> dict[str, Column]:
    return {column: Column(kind, (), f"{frame}.{signal} as received, only if it passed "
                           f"every check") for frame, cols in ESTIMATE_COLUMNS.items()
            for column, signal, kind in cols}


#: Every per-step column the plant loop writes (and truth.npz holds, once a column is used),
#: declared once: name -> :class:`Column`. :meth:`Columns.set` refuses any other name.
COLUMNS: dict[str, Column] = {
    **{name: Column(float, (), "truth (Plant.truth())") for name in TRUTH_SCALARS},
    **{name: Column(float, (3,), "truth (Plant.truth()), a 3-vector") for name in TRUTH_VECTORS},
    "switch_closed": Column(int, (), "the switch state the truth integrated (1 = closed)"),
    "emit_ns": Column(int, (), "TAM_SC of the step emitted, perf_counter ns"),
    "lateness_ns": Column(int, (), "the step's emission after its planned time, ns (paced)"),
    "integrate_ns": Column(int, (), "the plant's integration of the step, ns"),
    "watchdog": Column(int, (), "the switch unit's watchdog flag at emission"),
    "applied_closed_at_emit": Column(int, (), "the applied switch state at emission"),
    "cmd_rx_ns": Column(int, (), "EDT_SWITCH_CMD answering the step received, ns"),
    "cmd_apply_ns": Column(int, (), "... applied to the switch unit, ns"),
    "cmd_closed": Column(int, (), "... its SWITCH_CMD (1 = closed)"),
    "cmd_reason": Column(int, (), "... its REASON code"),
    "latency_ns": Column(int, (), "end to end: TAM_SC emitted -> command applied, ns"),
    "cmd_late_rx_ns": Column(int, (), "EDT_SWITCH_CMD answering the step received after the "
                             "next step was emitted (late: ICD 6.3), ns"),
    "plant_stall": Column(int, (), "1: the plant itself was stopped during the step"),
    **_estimate_columns(),
}


class Columns:
    """Column store of per-step records: the columns of a declared schema (:data:`COLUMNS`),
    each allocated on first use for every row (NaN / -1 = not received)."""

    def __init__(self, n: int, schema: dict[str, Column] | None = None):
        self.n = n
        self.schema = COLUMNS if schema is None else schema
        self.f: dict[str, np.ndarray] = {}
        self.i: dict[str, np.ndarray] = {}
        self._arrays: dict[str, np.ndarray] = {}    # f and i in one, for set

    def set(self, name: str, k: int, value) -> None:
        arr = self._arrays.get(name)
        if arr is not None:              # allocated already (every column after step 0)
            arr[k] = value
            return
        col = self.schema.get(name)
        if col is None:
            raise KeyError(f"{name!r} is not a declared per-step column "
                           f"(bench.loop.plant_node.records.COLUMNS)")
        store = self.f if col.kind is float else self.i
        arr = store.get(name)
        if arr is None:
            shape = (self.n,) + col.shape
            arr = np.full(shape, np.nan) if col.kind is float else np.full(shape, -1, np.int64)
            store[name] = arr
            self._arrays[name] = arr
        arr[k] = value

    def get(self, name: str, k: int, default=None):
        arr = self.f.get(name, self.i.get(name))
        return default if arr is None else arr[k]

    def clear(self, name: str, k: int) -> None:
        """Back to "not received" (NaN / -1)."""
        if name in self.f:
            self.f[name][k] = np.nan
        elif name in self.i:
            self.i[name][k] = -1

    def arrays(self, upto: int) -> dict[str, np.ndarray]:
        out = {k: v[:upto] for k, v in self.f.items()}
        out.update({k: v[:upto] for k, v in self.i.items()})
        return out


class StepRecords:
    """What the plant loop keeps per step, and the counts derived from it.

    Parameters
    ----------
    n_steps : int
        Rows to allocate.
    deadline_ms : float
        End-to-end budget (TAM_SC emitted -> command applied); a step over it, or without a
        command, is a deadline miss.
    """

    def __init__(self, n_steps: int, deadline_ms: float):
        self.rows = Columns(n_steps)
        self.deadline_ms = deadline_ms
        self.deadline_misses = 0
        self.stall_misses = 0          # late steps the plant's own stall explains

    @property
    def n(self) -> int:
        return self.rows.n

    def truth(self, k: int, truth: dict, switch_closed: bool) -> None:
        """Store the truth of step ``k`` (``Plant.truth()``) and the applied switch state."""
        for name in TRUTH_SCALARS:
            if name in truth:
                self.rows.set(name, k, float(truth[name]))
        for name in TRUTH_VECTORS:
            if name in truth:
                self.rows.set(name, k, np.asarray(truth[name], float))
        self.rows.set("switch_closed", k, int(bool(truth.get("switch_closed", switch_closed))))

    def command(self, step: int, rx_ns: int, apply_ns: int, closed: bool, reason: int) -> None:
        """The command of ``step`` as received and applied."""
        self.rows.set("cmd_rx_ns", step, rx_ns)
        self.rows.set("cmd_apply_ns", step, apply_ns)
        self.rows.set("cmd_closed", step, int(closed))
        self.rows.set("cmd_reason", step, int(reason))

    def estimate(self, name: str, step: int, signals: dict) -> None:
        """The columns of one FSW estimate frame (:data:`ESTIMATE_COLUMNS`) in row ``step``."""
        for column, signal, dtype in ESTIMATE_COLUMNS[name]:
            value = signals.get(signal, 0)
            self.rows.set(column, step, float(value) if dtype is float else int(value))

    def forget_estimate(self, name: str, step: int) -> None:
        """Clear the columns of one estimate frame in row ``step`` (its value is not trusted)."""
        for column, _signal, _dtype in ESTIMATE_COLUMNS[name]:
            self.rows.clear(column, step)

    def late_command(self, step: int, k: int, rx_ns: int) -> None:
        """A command of ``step`` received in step ``k``: late when ``step < k`` (after the next
        step was emitted); the first late one of a step is kept."""
        if 0 <= step < min(k, self.n) and self.rows.get("cmd_late_rx_ns", step, -1) < 0:
            self.rows.set("cmd_late_rx_ns", step, rx_ns)

    def stalled(self, k: int) -> None:
        """The plant was not running during step ``k`` (``plant_stall`` = 1): a late command
        of that step is a stall miss, the plant's, not a deadline miss of the flight software."""
        self.rows.set("plant_stall", k, 1)

    def latency(self, k: int) -> None:
        """End-to-end latency of step ``k`` and its deadline miss (step 0 is the handshake)."""
        if k == 0:
            return  # step 0 is the start-up handshake (sync_wall_s), not a timed loop cycle
        emit = self.rows.i["emit_ns"][k]
        apply_arr = self.rows.i.get("cmd_apply_ns")
        apply = apply_arr[k] if apply_arr is not None else -1
        late = apply < 0
        if apply >= 0:
            lat = apply - emit
            self.rows.set("latency_ns", k, lat)
            late = lat > self.deadline_ms * 1e6
        if late and self.rows.get("plant_stall", k, -1) == 1:
            self.stall_misses += 1
        elif late:
            self.deadline_misses += 1

    def row(self, k: int) -> dict:
        """Row ``k`` as a dict (for the Rerun telemetry)."""
        row = {name: arr[k] for name, arr in self.rows.f.items()}
        row.update({name: arr[k] for name, arr in self.rows.i.items()})
        row["step"] = k
        return row

    def arrays(self, steps_done: int) -> dict[str, np.ndarray]:
        """The ``truth.npz`` columns of the steps done (the handshake's step 0 at least)."""
        upto = max(steps_done, 1 if self.rows.i.get("emit_ns") is not None else 0)
        out = self.rows.arrays(upto)
        out["step"] = np.arange(upto)
        return out


def final_truth(truth: dict) -> dict:
    """The plant's last truth as JSON-able numbers and lists."""
    return {k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in truth.items()
            if isinstance(v, (int, float, bool, np.ndarray, list, np.generic))}


def write_outputs(out_dir: Path, arrays: dict, stats: dict) -> None:
    """``truth.npz`` and ``plant_stats.json`` into ``out_dir``, each whole or not at all (a
    temporary file renamed: a full disk leaves no truncated file behind; OSError then)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    _atomic(out_dir / "truth.npz", lambda fh: np.savez_compressed(fh, **arrays))
    _atomic(out_dir / "plant_stats.json",
            lambda fh: fh.write(json.dumps(jsonable(stats), indent=2).encode()))


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def jsonable(obj):
    """``obj`` with numpy values as Python ones and non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def plant_stats(loop) -> dict:
    """The figures of ``plant_stats.json`` of a :class:`~.process.PlantLoop` (the receiver's
    rejects include the foreign, bad-MAC and implausible frames; ``answers`` the late and
    unanchored ones)."""
    rx = loop.io.receiver
    return {
        "steps_done": loop.steps_done,
        "steps_planned": loop.s.n_steps,
        "sim_time_s": loop.steps_done * loop.s.step_s,
        "speed": "lockstep" if loop.s.speed is None else loop.s.speed,
        "sent": dict(loop.io.sent),
        "send_errors": loop.io.send_errors,
        "recv_errors": loop.io.recv_errors,
        "receiver": jsonable(rx.stats()),
        "os_drops": os_drops(loop.io.bus),
        "answers": loop.checks.counts(),
        "crypto_pdus": loop.auth.counts(),
        "deadline_misses": loop.records.deadline_misses,
        "stall_misses": loop.records.stall_misses,
        "stalls": loop.timing.stalls,
        "overruns": loop.timing.overruns,
        "lockstep_timeouts": loop.timing.lockstep_timeouts,
        "lockstep": loop.timing.lockstep_counts(),
        "watchdog_trips": loop.switch.watchdog_trips,
        "switch_commands": loop.switch.commands,
        "faults": loop.s.faults.reports(),
        "sync_wall_s": loop.sync_wall_s,
        "sync_sends": loop.sync_sends,
        "startup_error": loop.startup_error,
        "startup_heard": loop.startup_heard,
        "stopped_early": loop.stop_requested and loop.steps_done < loop.s.n_steps,
        "final_truth": loop.final_truth,
        "telemetry_drops": getattr(loop.telemetry, "dropped", 0),
        "recorder_gate": loop.gate.counts() if loop.gate is not None else None,
    }
