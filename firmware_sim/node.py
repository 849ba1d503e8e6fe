"""The flight software's bus node: :class:`FswNode`, the I/O around
:class:`firmware_sim.cycle.FlightSoftware` -- frames in, one cycle per SIM_TIME, frames out,
timestamps.

Per plant step k it pairs the measurements that arrived since the previous SIM_TIME (a frame
that did not arrive or was rejected by the protocol layer is absent; a STATUS other than
VALID is missing), runs one cycle and answers with EDT_SWITCH_CMD (STEP = k; sent every cycle,
it doubles as the heartbeat), then -- only while the estimate has converged -- FSW_STATE_ANG
and FSW_STATE_RATE, then FSW_PARAMS (the ground parameters the cycle's law used), then
FSW_HEALTH, each of the last four followed by its FSW_AUTH. Ground commands go to
:class:`firmware_sim.ground.GroundCommands`, the checkpoint to :mod:`firmware_sim.nvm`.

``edt-fsw`` (:mod:`firmware_sim.process`) builds it; the receive loop that feeds it is
:mod:`firmware_sim.shell`'s.
"""
from __future__ import annotations

import math
import time

import can

from firmware_sim.angles import wrap_pi
from firmware_sim.cycle import FlightSoftware
from firmware_sim.ground import GroundCommands
from firmware_sim.latency import LatencyStats
from protocols.bus import send_many

STATUS_VALID = 0
#: The frames this process produces (the DBC's transmitter FSW); others sending them are foreign.
FSW_FRAMES = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH",
              "FSW_AUTH")



def _finite(v: float, default: float = 0.0) -> float:
    return float(v) if v is not None and math.isfinite(v) else default


class FswNode:
    """The I/O shell around :class:`FlightSoftware`: frames in, frames out, timestamps."""

    def __init__(self, fsw: FlightSoftware, codec, bus, telemetry=None,
                 clock_ns=time.perf_counter_ns, nvm=None):
        self.fsw = fsw
        self.nvm = nvm                       # firmware_sim.nvm.Checkpointer or None
        self.codec = codec
        self.bus = bus
        self.telemetry = telemetry
        self.clock_ns = clock_ns
        self.stats = LatencyStats()
        self.cycles = 0
        self.send_errors = 0
        self.sent: dict[str, int] = {}       # frames handed to the bus, by name
        self.status_rejects = 0
        self.duplicates = 0
        self._pending: dict[str, object] = {}
        self._out: list[tuple[str, object]] = []      # (name, message) put, not yet sent
        # udp_host's batch=1 (lock-step runs, docs/icd.md 2.2): the frames after the command
        # in one datagram; otherwise each frame leaves as it is made
        self._batch = bool(getattr(bus, "batch", False))
        self._cycle_step = 0
        self._last: tuple | None = None      # (t_s, step, CycleResult) of the last cycle
        self.ground = GroundCommands(fsw)

    def on_frame(self, frame, t_recv_ns: int) -> bool:
        """Take one decoded frame; returns True when it completed a cycle."""
        name = frame.name
        s = frame.signals
        if name in ("TAM_SC", "TAM_TETHER"):
            status = int(s.get("STATUS", STATUS_VALID))
            if status != STATUS_VALID:
                self.status_rejects += 1
            self._pending[name] = ((float(s["BX"]), float(s["BY"]), float(s["BZ"])), status)
        elif name == "EDT_HK":
            self._pending[name] = float(s["CURRENT"])              # mA (cathode current)
        elif name == "GND_CMD":
            self.ground.apply(s)                                   # from the next cycle on
        elif name == "SIM_TIME":
            # ms / 1000 is exact for whole seconds (ms * 1e-3 is not): offline runs step t = k
            self._run_cycle(float(s["SIM_TIME_MS"]) / 1000.0, int(s["STEP"]), t_recv_ns)
            return True
        return False

    def _send(self, name: str, **signals) -> None:
        # A frame with a STEP the caller leaves out (FSW_STATE_*) belongs to the cycle's step:
        # the one the cycle's EDT_SWITCH_CMD carried.
        if "STEP" in signals:
            self._cycle_step = signals["STEP"]
        elif "STEP" in self.codec.spec(name).payload_names:
            signals["STEP"] = self._cycle_step
        msg = self.codec.encode(name, saturate=True, **signals)
        self._put(name, msg)
        if self.codec.secured_by(name) is not None:
            # its cryptographic PDU right after it (protocols.secured), over the full step
            self._put(self.codec.secured_by(name), self.codec.crypto_pdu(msg, self._cycle_step))

    def _put(self, name: str, msg) -> None:
        if self._batch:
            self._out.append((name, msg))      # leaves with the others at the next flush
            return
        try:                                   # each frame as it is made (the 1 Hz path)
            self.bus.send(msg)
            self.sent[name] = self.sent.get(name, 0) + 1
        except (can.CanError, OSError):
            self.send_errors += 1

    def _flush(self) -> None:
        """Send the frames put since the last flush (udp_host with ``batch``), in order, in
        as few datagrams as the bus allows (one batch, docs/icd.md 2.2; the plant and the
        recorder read them in order)."""
        if not self._out:
            return
        out, self._out = self._out, []
        failed = {id(msg) for msg, _exc in send_many(self.bus, [msg for _name, msg in out])}
        for name, msg in out:
            if id(msg) in failed:
                self.send_errors += 1
            else:
                self.sent[name] = self.sent.get(name, 0) + 1

    def _run_cycle(self, t_s: float, step: int, t_recv_ns: int) -> None:
        p = self._pending
        if self._last is not None and self._last[0] == t_s and self._last[1] == step:
            # the same SIM_TIME again (the plant's start-up handshake re-sends step 0): answer
            # it again, but do not feed the same sample to the filter twice
            r = self._last[2]
            self.duplicates += 1
        else:
            sc, sc_status = p.get("TAM_SC", (None, STATUS_VALID))
            tet, tet_status = p.get("TAM_TETHER", (None, STATUS_VALID))
            if self.nvm is not None:
                self.nvm.before_cycle(t_s)               # first cycle: warm or cold start
            r = self.fsw.cycle(t_s, sc, tet, p.get("EDT_HK"), sc_status, tet_status)
            self._last = (t_s, step, r)
        self._pending = {}
        t_done = self.clock_ns()
        self._send("EDT_SWITCH_CMD", SWITCH_CMD=int(r.switch_closed), REASON=int(r.reason),
                   STEP=step)
        self._flush()             # the command alone first: the plant waits for it
        t_cmd = self.clock_ns()
        x = r.x_hat
        if r.converged:           # the step's domain check keeps these inside the DBC ranges
            self._send("FSW_STATE_ANG", ALPHA=wrap_pi(x[0]), BETA=wrap_pi(x[1]))
            self._send("FSW_STATE_RATE", ALPHA_RATE=x[2], BETA_RATE=x[3])
        # before FSW_HEALTH, which stays the cycle's last frame (plant_checks, bus_monitor)
        self._send("FSW_PARAMS", **self.ground.table())
        self._send("FSW_HEALTH", V_TILDE=r.v_tilde if r.converged else 0.0,
                   NIS=_finite(r.nis), DIVERGED=int(r.diverged), RESETS=min(r.resets, 7),
                   TAM_SC_MISSING=int(r.tam_sc_missing), TAM_TET_MISSING=int(r.tam_tet_missing),
                   CONVERGED=int(r.converged), STEP=step)
        self._flush()             # the rest of the cycle's frames in one datagram
        t_sent = self.clock_ns()
        if self.nvm is not None:                         # after the frames: off the deadline
            self.nvm.after_cycle(t_s, step)
        self.cycles += 1
        st = self.stats
        st.record("compute", t_done - t_recv_ns)
        st.record("send_cmd", t_cmd - t_recv_ns)
        st.record("send", t_sent - t_done)
        st.record("total", t_sent - t_recv_ns)
        if self.telemetry:
            self.telemetry.log_cycle(t_s, step, r)

    def report(self, receiver=None) -> dict:
        rep = {"cycles": self.cycles, "latency": self.stats.summary(),
               "send_errors": self.send_errors, "sent": dict(self.sent),
               "status_rejects": self.status_rejects,
               "duplicate_sim_time": self.duplicates,
               "filter_resets": self.fsw.resets, "time_faults": self.fsw.time_faults,
               "restart": self.nvm.report() if self.nvm is not None else
               {"kind": "cold", "reason": "no_nvm_file: started without --nvm",
                "age_s": None, "validated_at_s": None},
               "ground": self.ground.report()}
        if getattr(self, "jit", None) is not None:
            rep["jit"] = self.jit.report()
        if getattr(self, "gc", None) is not None:
            rep["gc"] = self.gc.report()
        if receiver is not None:
            rep["receiver"] = receiver.stats()
        return rep
