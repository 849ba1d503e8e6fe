"""The plant as its own process: truth integration, sensor frames out, switch commands in.

One cycle ``k`` (simulation time ``t_k = k * step_s``):

1. the switch unit's watchdog is advanced to ``t_k`` (:mod:`bench.loop.switch_unit`);
2. the truth and the sensors are sampled and ``TAM_SC``, ``TAM_TETHER``, ``EDT_HK``,
   ``SIM_TIME`` (``STEP = k``) leave on the bus, in that order (faults may drop or corrupt some);
3. frames are received in this thread (a blocking ``bus.recv`` with a timeout: no hand-off
   between threads, so a command is applied the moment the kernel hands it over; see
   ``bench/perf/loop_latency.py``): ``EDT_SWITCH_CMD`` goes to the switch unit at once,
   ``FSW_STATE_ANG``/``FSW_STATE_RATE``/``FSW_HEALTH`` are stored beside the truth of their step;
4. the plant is integrated to ``t_{k+1}``.

Time modes: **lock-step** (``speed=None``) waits in step 3 until the command of step ``k`` has
arrived (its FSW_STATE/FSW_HEALTH frames are picked up during the next step's wait), at most
``lockstep_timeout_s`` of wall time; after three
timeouts in a row the wait shrinks to 50 ms until the flight software answers again, so a dead
FSW costs little wall time while the switch watchdog counts simulation steps. **Paced**
(``speed=N``): step 2 starts at absolute deadlines (:class:`bench.loop.pacing.Pacer`); a
command is applied at the simulation time that corresponds to its arrival (the plant is
integrated up to that instant first), so "the moment it arrives" holds in simulation time too.

Before step 0 the plant repeats the step-0 frames (after 0.5, 1, 2, then every 4 s) until
``edt-fsw`` answers (start-up handshake, bounded by ``startup_timeout_s``); the pacer's origin
is that answer.

Per cycle it records emit time, command receive and apply times (``time.monotonic_ns``, the
same clock in every process of the host), end-to-end latency (``TAM_SC`` emitted -> command
applied) and emission lateness; the run folder gets ``truth.npz`` and ``plant_stats.json``.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.errors import BenchError
from bench.loop.pacing import Pacer
from bench.loop.switch_unit import SwitchUnit

# Truth scalars stored per step (bench.plant.simulator.Plant.truth() keys).
TRUTH_SCALARS = ("t_s", "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s",
                 "beta_rate_rad_s", "v_tilde", "current_a", "i_mean_a", "e_m_v_m", "n_e_m3",
                 "lat_deg", "lon_deg", "d_ed_m")
TRUTH_VECTORS = ("b_orb_nt", "f_ed_n", "r_eci_m", "v_eci_m_s", "u_eci")
EST_FIELDS = ("est_alpha_rad", "est_beta_rad", "est_alpha_rate_rad_s", "est_beta_rate_rad_s",
              "est_v_tilde", "est_nis", "est_diverged", "est_resets")
SENT_FRAMES = ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME")
DEGRADED_WAIT_S = 0.05  # lock-step wait once the FSW has missed 3 steps in a row
SYNC_REPEAT_S = 0.5
RECV_MARGIN_NS = 5_000_000  # stop receiving 5 ms before a paced deadline (see run())


@dataclass
class Faults:
    """Fault injection on the plant's side (sim times in s; see bench/loop/scenario.py)."""

    drop_tam_tether_at_s: float = -1.0
    drop_tam_tether_for_s: float = 0.0
    corrupt_crc_frame: str = ""
    corrupt_crc_at_s: float = -1.0
    corrupt_crc_count: int = 0
    dropped: int = 0
    corrupted: int = 0

    def drop(self, name: str, t_s: float) -> bool:
        if name != "TAM_TETHER" or self.drop_tam_tether_at_s < 0:
            return False
        return self.drop_tam_tether_at_s <= t_s < self.drop_tam_tether_at_s + \
            self.drop_tam_tether_for_s

    def corrupt(self, name: str, t_s: float) -> bool:
        return (name == self.corrupt_crc_frame and self.corrupt_crc_at_s >= 0
                and t_s >= self.corrupt_crc_at_s and self.corrupted < self.corrupt_crc_count)


@dataclass
class LoopSettings:
    """How the plant process runs (from the resolved configuration)."""

    duration_s: float = 600.0
    step_s: float = 1.0
    speed: float | None = None          # None = lock-step
    deadline_ms: float = 100.0
    lockstep_timeout_s: float = 2.0
    startup_timeout_s: float = 60.0
    watchdog_s: float = 3.0
    default_closed: bool = True
    faults: Faults = field(default_factory=Faults)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.step_s))


class _Rows:
    """Column store of per-step records, pre-allocated (NaN = not received)."""

    def __init__(self, n: int):
        self.n = n
        self.f = {}
        self.i = {}

    def set(self, name: str, k: int, value, dtype=float):
        store = self.f if dtype is float else self.i
        arr = store.get(name)
        if arr is None:
            shape = (self.n,) + np.shape(value)
            arr = np.full(shape, np.nan) if dtype is float else np.full(shape, -1, np.int64)
            store[name] = arr
        arr[k] = value

    def arrays(self, upto: int) -> dict[str, np.ndarray]:
        out = {k: v[:upto] for k, v in self.f.items()}
        out.update({k: v[:upto] for k, v in self.i.items()})
        return out


class PlantLoop:
    """The plant side of the closed loop (bus, clock and plant injected).

    Parameters
    ----------
    plant :
        Object with ``set_switch(closed)``, ``step(dt_s)``, ``truth() -> dict``,
        ``measure() -> dict`` (bench.plant.simulator.Plant or a test fake).
    bus : can.BusABC
        The bench bus.
    codec, receiver :
        ``protocols.codec.Codec`` and ``protocols.receiver.Receiver``.
    settings : LoopSettings
    clock_ns : callable
        Monotonic clock [ns].
    telemetry : object or None
        Optional Rerun logger with a non-blocking ``log_step(row: dict)``.
    """

    def __init__(self, plant, bus, codec, receiver, settings: LoopSettings,
                 clock_ns: Callable[[], int] = time.monotonic_ns, telemetry=None,
                 log: Callable[[str], None] | None = None):
        self.plant = plant
        self.bus = bus
        self.codec = codec
        self.receiver = receiver
        self.s = settings
        self.clock_ns = clock_ns
        self.telemetry = telemetry
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.switch = SwitchUnit(settings.watchdog_s, settings.default_closed)
        self.rows = _Rows(settings.n_steps)
        self.sent = {name: 0 for name in SENT_FRAMES}
        self.own_ids = frozenset(codec.frame_id(name) for name in SENT_FRAMES)
        self.own_frames_seen = 0
        self.send_errors = 0
        self.stop_requested = False
        self.steps_done = 0
        self.t_s = 0.0
        self.k = 0
        self.cmd_seen_step = -1
        self.health_seen_step = -1
        self.est_step = -1            # FSW_STATE_* frames belong to the last command's step
        self.pending_cmd: tuple[bool, int, int] | None = None  # (closed, rx_ns, step) in paced
        self.lockstep_timeouts = 0
        self.consecutive_timeouts = 0
        self.deadline_misses = 0
        self.pacer: Pacer | None = None
        self.sync_wall_s = float("nan")
        self.sync_sends = 0  # step-0 sends of the handshake (those before edt-fsw listened are lost to it)
        self.integrate_ns_ewma = 0.0
        self.plant.set_switch(self.switch.closed)
        self.final_truth: dict[str, Any] = {}
        self.startup_error: str | None = None

    # ---- sending ---------------------------------------------------------------------------
    def _send(self, name: str, t_s: float, **signals) -> int | None:
        f = self.s.faults
        if f.drop(name, t_s):
            f.dropped += 1
            return None
        msg = self.codec.encode(name, **signals)
        if f.corrupt(name, t_s):
            data = bytearray(msg.data)
            data[-1] ^= 0xA5  # the CRC byte (last byte of every bench frame)
            msg.data = data
            f.corrupted += 1
        t_ns = self.clock_ns()
        try:
            self.bus.send(msg)
        except Exception as exc:  # noqa: BLE001 - a full socket buffer must not stop the plant
            self.send_errors += 1
            if self.send_errors <= 3:
                self.log(f"plant: send {name} failed: {exc}")
            return None
        self.sent[name] += 1
        return t_ns

    def _emit(self, k: int) -> int:
        """Sample and send the four frames of step ``k``; returns the TAM_SC emit time [ns]."""
        m = self.plant.measure()
        t_s = self.t_s
        sc = np.clip(np.asarray(m["tam_sc_nt"], float), -65536.0, 65534.0)
        tet = np.clip(np.asarray(m["tam_tet_nt"], float), -65536.0, 65534.0)
        t_emit = self._send("TAM_SC", t_s, BX=sc[0], BY=sc[1], BZ=sc[2],
                            STATUS=int(m.get("tam_sc_status", 0)))
        t_emit_fallback = self.clock_ns()
        self._send("TAM_TETHER", t_s, BX=tet[0], BY=tet[1], BZ=tet[2],
                   STATUS=int(m.get("tam_tet_status", 0)))
        st = self.switch.state()
        cur_ma = min(max(float(m.get("current_a", 0.0)) * 1e3, 0.0), 3276.75)
        self._send("EDT_HK", t_s, CURRENT=cur_ma, SWITCH_STATE=int(st.closed),
                   WATCHDOG=int(st.watchdog), CATHODE=int(m.get("cathode_status", 1)),
                   DEPLOYED_LEN=min(max(float(m.get("deployed_length_m", 0.0)), 0.0), 3276.7))
        self._send("SIM_TIME", t_s, SIM_TIME_MS=int(round(t_s * 1000.0)), STEP=k & 0xFFFF)
        return t_emit if t_emit is not None else t_emit_fallback

    # ---- receiving -------------------------------------------------------------------------
    def _sim_time_of(self, rx_ns: int) -> float:
        """Simulation time [s] that corresponds to wall time ``rx_ns`` in a paced run."""
        if self.pacer is None:
            return self.t_s
        dl = self.pacer.deadline_ns(self.k)
        dt = (rx_ns - dl) * 1e-9 * self.pacer.speed
        return self.k * self.s.step_s + min(max(dt, 0.0), self.s.step_s)

    def _handle(self, msg, k: int) -> None:
        rx_ns = self.clock_ns()
        if msg.arbitration_id in self.own_ids:
            # A bus object never hears its own frames (udp_host, SocketCAN): a frame under
            # one of the plant's IDs came from another node; it is not the plant's input.
            self.own_frames_seen += 1
            return
        frame = self.receiver.feed(msg)
        if frame is None:
            return
        sig = frame.signals
        if frame.name == "EDT_SWITCH_CMD":
            step = self._full_step(int(sig["STEP"]), k)
            closed = bool(int(sig["SWITCH_CMD"]))
            if self.pacer is not None and self.rows.n and self.steps_done == k \
                    and self._integrated_to < (k + 1) * self.s.step_s - 1e-12:
                # Paced: integrate to the arrival instant, then switch (apply "at once").
                t_arr = self._sim_time_of(rx_ns)
                if t_arr > self._integrated_to:
                    self.plant.step(t_arr - self._integrated_to)
                    self._integrated_to = t_arr
            self.switch.command(closed, max(self._integrated_to, self.t_s))
            self.plant.set_switch(self.switch.closed)
            apply_ns = self.clock_ns()
            if 0 <= step < self.rows.n and step == k:
                self.rows.set("cmd_rx_ns", step, rx_ns, int)
                self.rows.set("cmd_apply_ns", step, apply_ns, int)
                self.rows.set("cmd_closed", step, int(closed), int)
                self.rows.set("cmd_reason", step, int(sig.get("REASON", -1)), int)
            self.cmd_seen_step = max(self.cmd_seen_step, step)
            self.est_step = step
        elif frame.name in ("FSW_STATE_ANG", "FSW_STATE_RATE"):
            step = self.est_step
            if 0 <= step < self.rows.n:
                if frame.name == "FSW_STATE_ANG":
                    self.rows.set("est_alpha_rad", step, float(sig["ALPHA"]))
                    self.rows.set("est_beta_rad", step, float(sig["BETA"]))
                else:
                    self.rows.set("est_alpha_rate_rad_s", step, float(sig["ALPHA_RATE"]))
                    self.rows.set("est_beta_rate_rad_s", step, float(sig["BETA_RATE"]))
        elif frame.name == "FSW_HEALTH":
            step = self._full_step(int(sig["STEP"]), k)
            if 0 <= step < self.rows.n:
                self.rows.set("est_v_tilde", step, float(sig["V_TILDE"]))
                self.rows.set("est_nis", step, float(sig["NIS"]))
                self.rows.set("est_diverged", step, float(sig["DIVERGED"]))
                self.rows.set("est_resets", step, float(sig["RESETS"]))
                self.rows.set("fsw_tam_sc_missing", step, int(sig.get("TAM_SC_MISSING", 0)), int)
                self.rows.set("fsw_tam_tet_missing", step, int(sig.get("TAM_TET_MISSING", 0)),
                              int)
            self.health_seen_step = max(self.health_seen_step, step)

    @staticmethod
    def _full_step(step16: int, k: int) -> int:
        """Undo the 16-bit wrap of STEP: the full step nearest to (at or before) ``k``."""
        base = k - ((k - step16) & 0xFFFF)
        return base

    def _recv_until(self, deadline_ns: int, done: Callable[[], bool], k: int) -> bool:
        """Receive and handle frames until ``done()`` or the deadline; True when done."""
        while not done():
            remaining = (deadline_ns - self.clock_ns()) / 1e9
            if remaining <= 0 or self.stop_requested:
                return False
            msg = self.bus.recv(timeout=min(remaining, 0.25))
            if msg is not None:
                self._handle(msg, k)
        return True

    # ---- the loop --------------------------------------------------------------------------
    def _record_truth(self, k: int) -> dict:
        tr = self.plant.truth()
        for name in TRUTH_SCALARS:
            if name in tr:
                self.rows.set(name, k, float(tr[name]))
        for name in TRUTH_VECTORS:
            if name in tr:
                self.rows.set(name, k, np.asarray(tr[name], float))
        self.rows.set("switch_closed", k, int(bool(tr.get("switch_closed", self.switch.closed))),
                      int)
        return tr

    def _sync(self) -> bool:
        """Start-up handshake: repeat step 0 until edt-fsw answers it."""
        t_start = self.clock_ns()
        limit = t_start + int(self.s.startup_timeout_s * 1e9)
        tries = 0
        repeat_s = SYNC_REPEAT_S
        while not self.stop_requested:
            tries += 1
            emit_ns = self._emit(0)
            self.rows.set("emit_ns", 0, emit_ns, int)
            # Back off (0.5, 1, 2, 4 s): an FSW that is up but still compiling its first cycle
            # would otherwise run one cycle per repeat of step 0.
            nxt = min(self.clock_ns() + int(repeat_s * 1e9), limit)
            repeat_s = min(2 * repeat_s, 4.0)
            if self._recv_until(nxt, lambda: self.cmd_seen_step >= 0, 0):
                self.sync_wall_s = (self.clock_ns() - t_start) / 1e9
                self.sync_sends = tries
                if tries > 1:
                    self.log(f"plant: edt-fsw answered after {self.sync_wall_s:.1f} s "
                             f"({tries} step-0 sends)")
                return True
            if self.clock_ns() >= limit:
                self.startup_error = (f"edt-fsw did not answer step 0 within "
                                      f"{self.s.startup_timeout_s:g} s (is it running on the same "
                                      f"bus and channel?)")
                self.log(f"plant: {self.startup_error}")
                return False
        return False

    def run(self) -> None:
        """Run all steps (or until :meth:`request_stop`)."""
        s = self.s
        n = s.n_steps
        self._integrated_to = 0.0
        if n == 0:
            return
        self.switch.tick(0.0)
        self._record_truth(0)
        if not self._sync():
            return
        if s.speed is not None:
            self.pacer = Pacer(period_s=s.step_s, speed=s.speed, clock_ns=self.clock_ns)
            self.pacer.start(int(self.rows.i["emit_ns"][0]))
        for k in range(n):
            if self.stop_requested:
                break
            self.k = k
            self.t_s = k * s.step_s
            if k > 0:
                late = self.pacer.wait(k) if self.pacer is not None else 0
                self.rows.set("lateness_ns", k, late, int)
                st = self.switch.tick(self.t_s)
                self.plant.set_switch(st.closed)
                self._record_truth(k)
                self.rows.set("emit_ns", k, self._emit(k), int)
            else:
                self.rows.set("lateness_ns", 0, 0, int)
            self.rows.set("watchdog", k, int(self.switch.watchdog), int)
            self.rows.set("applied_closed_at_emit", k, int(self.switch.closed), int)
            self._integrated_to = self.t_s
            self._wait_for_fsw(k)
            t_int = self.clock_ns()
            rest = (k + 1) * s.step_s - self._integrated_to
            if rest > 1e-12:
                self.plant.step(rest)
            self._integrated_to = (k + 1) * s.step_s
            dt_int = self.clock_ns() - t_int
            self.integrate_ns_ewma = dt_int if k == 0 else 0.9 * self.integrate_ns_ewma + \
                0.1 * dt_int
            self.rows.set("integrate_ns", k, dt_int, int)
            if self.pacer is not None:
                # Keep receiving (FSW_STATE frames, late commands) until shortly before the
                # next deadline: a blocking recv can return a few ms after its timeout on a
                # loaded host, which would make the next emission late.
                margin = min(RECV_MARGIN_NS, self.pacer.period_ns // 10)
                nxt = self.pacer.deadline_ns(k + 1) - margin
                self._recv_until(nxt, lambda: False, k)
            self.steps_done = k + 1
            self._latency_bookkeeping(k)
            if self.telemetry is not None and k > 0:
                # Row k-1 is complete now: its estimate frames arrived before command k.
                self.telemetry.log_step(self._row_dict(k - 1))
        if self.steps_done:
            last = self.steps_done - 1
            # The last step's estimate frames follow its command: collect them (<= 0.2 s).
            self._recv_until(self.clock_ns() + int(0.2e9),
                             lambda: self.health_seen_step >= last, last)
            if self.telemetry is not None:
                self.telemetry.log_step(self._row_dict(last))
        self.t_s = self.steps_done * s.step_s
        self.final_truth = {k: (np.asarray(v).tolist() if np.ndim(v) else float(v))
                            for k, v in self.plant.truth().items()
                            if isinstance(v, (int, float, bool, np.ndarray, list, np.generic))}

    def _wait_for_fsw(self, k: int) -> None:
        s = self.s
        if self.pacer is None:
            wait_s = s.lockstep_timeout_s if self.consecutive_timeouts < 3 else \
                min(s.lockstep_timeout_s, DEGRADED_WAIT_S)
            limit = self.clock_ns() + int(wait_s * 1e9)
            got = self._recv_until(limit, lambda: self.cmd_seen_step >= k, k)
            if got:
                # No wait for FSW_STATE_*/FSW_HEALTH(k): they follow command k on the bus and
                # arrive while the plant integrates (in-order delivery on one bus), so they are
                # stored in row k during the next step's receive (pipelined with the FSW).
                self.consecutive_timeouts = 0
            else:
                self.lockstep_timeouts += 1
                self.consecutive_timeouts += 1
        else:
            # Paced: until the command of step k is in, or the cut-off that leaves time to
            # integrate the rest of the step before the next deadline.
            margin_ns = max(5_000_000, int(3 * self.integrate_ns_ewma))
            cutoff = self.pacer.deadline_ns(k + 1) - margin_ns
            self._recv_until(cutoff, lambda: self.cmd_seen_step >= k, k)

    def _latency_bookkeeping(self, k: int) -> None:
        if k == 0:
            return  # step 0 is the start-up handshake (sync_wall_s), not a timed loop cycle
        emit = self.rows.i["emit_ns"][k]
        apply_arr = self.rows.i.get("cmd_apply_ns")
        apply = apply_arr[k] if apply_arr is not None else -1
        if apply >= 0:
            lat = apply - emit
            self.rows.set("latency_ns", k, lat, int)
            if lat > self.s.deadline_ms * 1e6:
                self.deadline_misses += 1
        else:
            self.deadline_misses += 1

    def _row_dict(self, k: int) -> dict:
        row = {name: arr[k] for name, arr in self.rows.f.items()}
        row.update({name: arr[k] for name, arr in self.rows.i.items()})
        row["step"] = k
        return row

    def request_stop(self, *_):
        self.stop_requested = True

    # ---- outputs ---------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        upto = max(self.steps_done, 1 if self.rows.i.get("emit_ns") is not None else 0)
        out = self.rows.arrays(upto)
        out["step"] = np.arange(upto)
        return out

    def stats(self) -> dict:
        rx = self.receiver.stats() if hasattr(self.receiver, "stats") else {}
        return {
            "steps_done": self.steps_done,
            "steps_planned": self.s.n_steps,
            "sim_time_s": self.steps_done * self.s.step_s,
            "speed": "lockstep" if self.s.speed is None else self.s.speed,
            "sent": dict(self.sent),
            "send_errors": self.send_errors,
            "own_frames_looped_back": self.own_frames_seen,
            "receiver": _jsonable(rx),
            "deadline_misses": self.deadline_misses,
            "overruns": self.pacer.overruns if self.pacer else 0,
            "lockstep_timeouts": self.lockstep_timeouts,
            "watchdog_trips": self.switch.watchdog_trips,
            "switch_commands": self.switch.commands,
            "faults": {"dropped": self.s.faults.dropped, "corrupted": self.s.faults.corrupted},
            "sync_wall_s": self.sync_wall_s,
            "sync_sends": self.sync_sends,
            "startup_error": self.startup_error,
            "stopped_early": self.stop_requested and self.steps_done < self.s.n_steps,
            "final_truth": self.final_truth,
            "telemetry_drops": getattr(self.telemetry, "dropped", 0),
        }

    def write(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out_dir / "truth.npz", **self.arrays())
        (out_dir / "plant_stats.json").write_text(json.dumps(_jsonable(self.stats()), indent=2))


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def settings_from_config(cfg: dict) -> LoopSettings:
    """LoopSettings from a resolved scenario (bench.loop.scenario.resolve)."""
    from bench.loop.pacing import parse_speed
    run, sw, fl = cfg["run"], cfg["switch"], cfg["faults"]
    return LoopSettings(
        duration_s=run["duration_s"], step_s=run["step_s"], speed=parse_speed(run["speed"]),
        deadline_ms=run["deadline_ms"], lockstep_timeout_s=run["lockstep_timeout_s"],
        startup_timeout_s=run["startup_timeout_s"], watchdog_s=sw["watchdog_s"],
        default_closed=sw["default_closed"],
        faults=Faults(drop_tam_tether_at_s=fl["drop_tam_tether_at_s"],
                      drop_tam_tether_for_s=fl["drop_tam_tether_for_s"],
                      corrupt_crc_frame=fl["corrupt_crc_frame"],
                      corrupt_crc_at_s=fl["corrupt_crc_at_s"],
                      corrupt_crc_count=fl["corrupt_crc_count"]))


def install_signal_handlers(loop: PlantLoop) -> None:
    """SIGINT/SIGTERM finish the current step, then the outputs are written."""
    signal.signal(signal.SIGINT, loop.request_stop)
    signal.signal(signal.SIGTERM, loop.request_stop)
