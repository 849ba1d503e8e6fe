"""The bench's radio node ``GND``: ground commands from the MAVLink link onto the CAN bus.

Why here: the plant side of the bench models the spacecraft's radio, and the flight software
must learn of a ground command only from the bus. So the supervisor (``edt-bench run``), which
hosts the MAVLink socket, also hosts the node that a real spacecraft's receiver would be: a
CAN node of its own (``GND`` in ``edt.dbc``, the one producer of ``GND_CMD``) on a bus
connection of its own, so the passive recorder, the plant and ``edt-fsw`` hear its frames like
any other node's, and the plant's lock-step loop does no socket work for the ground.

Each command becomes one ``GND_CMD`` frame (:mod:`protocols.ground_cmd`), authenticated with
the run's key, stamped with the last ``SIM_TIME`` step this node heard on its own connection
(a SIM_TIME its ``PLANT_AUTH`` verified, :mod:`protocols.secured`, then judged like every
receiver's: :class:`protocols.plausibility.StepClock`, so a forged or replayed clock cannot
move it; the recorder's step until the node has one). Reading the bus just before
sending keeps the stamp the step now on the bus, so edt-fsw applies the command at its next
cycle and the plant's ``EDT_HK`` shows it two steps after the step it was sent in. At most one frame
goes out per step (the receivers refuse a second one as implausible): commands queue and leave
one per new step, from step 1 on (after the start-up handshake, so that ``edt-fsw`` listens). A frame under ``GND_CMD``'s ID that this node did not send is counted as
foreign (one producer per frame).

**The parameter table is the flight software's.** ``edt-fsw`` reports the parameters its law
uses in ``FSW_PARAMS`` every cycle; the node takes a report only once its ``FSW_AUTH``
verifies it (:class:`protocols.secured.Pairing`, the run's key, the full step as freshness),
for a step at least that of the last report taken and at most one ahead of the node's clock
(a replay of an older one, or a forged one, changes nothing and is counted in
``fsw_params``). The table the ground station reads (PARAM protocol) is the last report taken;
before the first one (edt-fsw starting) it is the resolved configuration's values, the ones
``edt-fsw`` is started with (``fsw_reported`` false in :meth:`GroundNode.stats`).

**A command is answered when it is applied.** A relayed command waits for a verified
``FSW_PARAMS`` that shows its value (within half the 0.001 LSB of ``GND_CMD``'s ``VALUE``):

* applied: an ``FSW_PARAMS`` of any cycle from the command's step on shows the value (edt-fsw
  applies a command before its next cycle, so normally the report of the step after it);
* not applied: the ``FSW_PARAMS`` of cycle ``step + CONFIRM_CYCLES`` or later still shows
  another value (the frame was dropped, refused, or edt-fsw restarted with its defaults), or
  no verified ``FSW_PARAMS`` of cycle ``step`` or later came within :data:`ANSWER_STEPS` of
  the node's clock (edt-fsw dead, hung, or never started).

Either way the callback gets the value the flight software reports (the table's: the last
report, or the configuration before any). The steps count ``SIM_TIME`` cycles, not wall time,
so the bound holds at any simulation speed; :data:`CONFIRM_CYCLES` is counted in edt-fsw's
own cycles, so an edt-fsw that answers late is not called one that did not apply.

**A restarted edt-fsw gets the ground's values again.** What the ground set lives in the
running ``edt-fsw`` only (its checkpoint holds the estimator's state, not the commands): a new
``edt-fsw`` starts from its configuration. The node learns of it from the bus, as a radio
node would: ``edt-fsw`` sends ``FSW_HEALTH`` every cycle with the cycle's ``STEP``, so when
``FSW_HEALTH`` comes back after at least :data:`SILENT_STEPS` steps without one, the node
queues every value of the ground's that edt-fsw had applied once more (a parameter with a
newer command still queued keeps that one; a command edt-fsw never applied is not sent again:
the ground station was told so); they leave one per step like any command, counted as ``resent``.
The bus cannot tell a restart from a long stall (a new edt-fsw can answer within 3 s of wall
time of the old one's death: the NVM warm start), so a stall gets them too: sending the same
values again to the same ``edt-fsw`` changes nothing. The node does not wait for
``FSW_HEALTH``'s ``FSW_AUTH``: a forged ``FSW_HEALTH`` can at most make it send the ground's
own values once more (each a genuine, authenticated ``GND_CMD``).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable

from protocols.ground_cmd import BY_ID, FRAME, MODE_NAMES, OVERRIDE_NONE, PARAMETERS
from protocols.plausibility import StepClock
from protocols.secoc import full_step
from protocols.secured import Pairing

REPORT = "FSW_PARAMS"
#: FSW_PARAMS signal -> MAVLink id (the DBC's labels are protocols.ground_cmd's).
REPORT_SIGNALS = {p.label: p.mavlink_id for p in PARAMETERS}
#: A value reads back as applied within half of GND_CMD's VALUE LSB (0.001).
MATCH_TOLERANCE = 0.0005


def initial_parameters(cfg: dict) -> dict[str, float]:
    """The parameter table at start, from the resolved scenario (bench.loop.scenario)."""
    control = cfg["control"]
    return {"EDT_GND_OVR": float(OVERRIDE_NONE),
            "EDT_MODE": float(MODE_NAMES.index(control["mode"])),
            "EDT_VT_TH": float(control["v_tilde_threshold"]),
            "EDT_P_TH": float(control["power_threshold_w"])}


#: Commands wait for this step: step 0 is the start-up handshake, when edt-fsw may not be
#: listening yet (the plant repeats it until edt-fsw answers).
FIRST_STEP = 1
#: FSW_HEALTH back after this many steps without one: edt-fsw restarted (or stalled), and is
#: sent the ground's values again. Above the one or two cycles a loaded host makes it miss.
SILENT_STEPS = 4
#: FSW_HEALTH's STEP signal is 16 bits.
HEALTH_STEP_MODULUS = 1 << 16
#: edt-fsw's cycles after a command's step by which its FSW_PARAMS must show it: edt-fsw
#: applies a command before the cycle of the next SIM_TIME on the bus (normally step + 1); the
#: node stamps the step it read just before sending, so two more cover a SIM_TIME or two it
#: had not read yet (the node descheduled between reading and sending), and one more spare.
CONFIRM_CYCLES = 4
#: Steps of the node's clock after a command's step without a verified FSW_PARAMS of that
#: cycle or later: edt-fsw is not running (dead, hung, not started). Twice SILENT_STEPS, after
#: which the node already takes edt-fsw for gone (it sends the ground's values again when it
#: returns), so an edt-fsw a few cycles late on a loaded host is still waited for.
ANSWER_STEPS = 2 * SILENT_STEPS


class GroundNode:
    """Relays commands as ``GND_CMD`` frames, one per simulation step.

    Parameters
    ----------
    bus : can.BusABC
        A bus connection of the node's own (closed by :meth:`close`).
    codec : protocols.codec.Codec
        A codec with the run's key (the node's own transmit counters).
    parameters : dict
        The initial table (:func:`initial_parameters`).
    log : callable
        Where send errors go.
    """

    def __init__(self, bus, codec, parameters: dict[str, float], log: Callable[[str], None],
                 step_s: float = 1.0):
        self.bus = bus
        self.codec = codec
        self.frame_id = codec.frame_id(FRAME)
        self.sim_time_id = codec.frame_id("SIM_TIME")
        self.pdu_id = codec.frame_id(codec.secured_by("SIM_TIME"))
        self.report_id = codec.frame_id(REPORT)
        self.report_pdu_id = codec.frame_id(codec.secured_by(REPORT))
        self._pairing = Pairing(codec)
        self.report_step: int | None = None     # step of the last FSW_PARAMS taken
        self.fsw_params = {"verified": 0, "unverified": 0, "bad_pdu": 0, "stale": 0}
        self._awaiting: list = []               # (mavlink id, value, step, done) relayed
        self.applied = 0
        self.not_applied = 0
        self._outer_step = -1                   # the recorder's step (service's argument)
        self.health_id = codec.frame_id("FSW_HEALTH")
        self._health_step: int | None = None   # STEP of the last FSW_HEALTH heard
        self.ground_set: dict[str, float] = {}  # what edt-fsw applied of the ground's, per id
        self.fsw_returns = 0                    # FSW_HEALTH back after a silence
        self.resent = 0                         # commands sent again (after a return)
        self.clock = StepClock(period_ms=1000.0 * step_s)
        self.parameters = dict(parameters)
        self.log = log
        self._queue: deque = deque()          # (mavlink id, value, done, relayed)
        self._lock = threading.Lock()
        self._last_step = -1
        self.frames_sent = 0
        self.send_errors = 0
        self.foreign_frames = 0

    def submit(self, mavlink_id: str, value: float, done: Callable[[bool, float], None],
               relayed: Callable[[], None] | None = None) -> None:
        """Queue a checked command. ``relayed()`` runs once its frame is on the bus;
        ``done(applied, value)`` once edt-fsw's ``FSW_PARAMS`` shows it applied (True) or
        shows that it was not, or edt-fsw is silent (False; see the module docstring), with
        the value the flight software reports."""
        with self._lock:
            self._queue.append((mavlink_id, float(value), done, relayed))

    def pending(self) -> int:
        with self._lock:
            return len(self._queue)

    def service(self, step: int) -> None:
        """Read the bus (its SIM_TIME step, edt-fsw's FSW_PARAMS; frames under this node's ID
        are foreign), answer the commands edt-fsw is silent about, then send the next queued
        command if the step (this node's, else ``step``, the recorder's) is a new one."""
        self._outer_step = step
        self._watch()
        if self.clock.step is not None:
            step = self.clock.step
        self._expire(step)
        if step < FIRST_STEP or step <= self._last_step:
            return
        with self._lock:
            if not self._queue:
                return
            mavlink_id, value, done, relayed = self._queue.popleft()
        param = BY_ID[mavlink_id]
        try:
            self.bus.send(self.codec.encode(FRAME, PARAM=param.code, VALUE=value, STEP=step))
        except Exception as exc:  # noqa: BLE001 - a full socket buffer must not stop the link
            self.send_errors += 1
            self.log(f"edt-bench run: GND_CMD send failed: {exc}")
            return
        self._last_step = step
        self.frames_sent += 1
        self._awaiting.append((mavlink_id, value, step, done))
        if relayed is not None:
            relayed()

    def _watch(self) -> None:
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            if msg.is_extended_id:
                continue
            if msg.arbitration_id == self.frame_id:
                self.foreign_frames += 1   # a bus object never hears its own frames
            elif msg.arbitration_id in (self.sim_time_id, self.pdu_id):
                self._sim_time(msg)
            elif msg.arbitration_id == self.health_id:
                self._health(msg)
            elif msg.arbitration_id in (self.report_id, self.report_pdu_id):
                self._report(msg)

    def _sim_time(self, msg) -> None:
        """A SIM_TIME is held until its PLANT_AUTH verifies it; then the clock judges it."""
        from protocols.codec import FrameError
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            return                          # the recorder counts it; this node just ignores it
        if frame.name == "SIM_TIME":
            self._pairing.hold(frame)       # beyond its memory the oldest is just dropped
            return
        if self.codec.link_of(frame) != "SIM_TIME":
            return
        match = self._pairing.pair(frame, lambda f: self.clock.full_step(
            f.signals["SIM_TIME_MS"], f.signals["STEP"]))
        if match.frame is None:
            return
        sig = match.frame.signals
        why, k = self.clock.check(sig["SIM_TIME_MS"], sig["STEP"])
        if why is None and k == match.step:
            self.clock.commit(k)

    def _report(self, msg) -> None:
        """An FSW_PARAMS or its FSW_AUTH: a report is held until its PDU verifies it, then
        taken when its step is plausible (module docstring)."""
        from protocols.codec import FrameError
        if self._now() < 0:
            return                          # no step to resolve it against yet
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            return                          # the recorder counts it; this node just ignores it
        if frame.name == REPORT:
            self.fsw_params["unverified"] += len(self._pairing.hold(frame))
            return
        if self.codec.link_of(frame) != REPORT:
            return
        match = self._pairing.pair(frame, self._report_step)
        self.fsw_params["unverified"] += len(match.earlier)
        if match.frame is None:
            if self._pairing.holding(REPORT):
                self.fsw_params["bad_pdu"] += 1   # verifies none of the held reports
            return
        k = match.step
        if self.report_step is not None and k < self.report_step:
            self.fsw_params["stale"] += 1         # an older one of this run's, replayed
            return
        self.fsw_params["verified"] += 1
        self.report_step = k
        self.parameters.update({REPORT_SIGNALS[name]: float(match.frame.signals[name])
                                for name in REPORT_SIGNALS})
        self._settle(k)

    def _now(self) -> int:
        """The node's step (its own clock; the recorder's until it has one; -1: none)."""
        return self.clock.step if self.clock.step is not None else self._outer_step

    def _report_step(self, frame) -> int:
        """The full step of a report: its 16-bit STEP, at or before one past the node's step."""
        bits = self.codec.signal(REPORT, "STEP").bits
        return full_step(int(frame.signals["STEP"]), self._now() + 1, bits)

    def _settle(self, k: int) -> None:
        """A report of cycle ``k`` taken: the commands it shows applied, or not applied."""
        still = []
        for mavlink_id, value, step, done in self._awaiting:
            now = self.parameters[mavlink_id]
            if k >= step and abs(now - value) <= MATCH_TOLERANCE:
                self.applied += 1
                self.ground_set[mavlink_id] = value
                done(True, now)
            elif k >= step + CONFIRM_CYCLES:
                self.not_applied += 1
                done(False, now)
            else:
                still.append((mavlink_id, value, step, done))
        self._awaiting = still

    def _expire(self, step: int) -> None:
        """Commands still undecided ANSWER_STEPS steps after theirs: not applied (a report of
        cycle step + CONFIRM_CYCLES would have decided them)."""
        late = [a for a in self._awaiting if step >= a[2] + ANSWER_STEPS]
        for entry in late:
            self._awaiting.remove(entry)
            self.not_applied += 1
            entry[3](False, self.parameters[entry[0]])

    def _health(self, msg) -> None:
        """An FSW_HEALTH frame: after a silence of SILENT_STEPS or more, send the ground's
        values again (module docstring)."""
        from protocols.codec import FrameError
        try:
            step = int(self.codec.decode(msg).signals["STEP"])
        except FrameError:
            return
        last, self._health_step = self._health_step, step
        silent = (step - last) % HEALTH_STEP_MODULUS - 1 if last is not None else 0
        if silent >= SILENT_STEPS:
            self.fsw_returns += 1
            self._resend()

    def _resend(self) -> None:
        """Queue each ground-set value again, unless a newer command for it is queued."""
        with self._lock:
            queued = {entry[0] for entry in self._queue}
            for mavlink_id, value in self.ground_set.items():
                if mavlink_id not in queued:
                    self._queue.append((mavlink_id, value, self._resent_done,
                                        self._count_resent))
        if self.ground_set:
            self.log(f"edt-bench run: edt-fsw back after >= {SILENT_STEPS} silent steps: "
                     f"ground values sent again ({', '.join(sorted(self.ground_set))})")

    def _count_resent(self) -> None:
        self.resent += 1

    @staticmethod
    def _resent_done(applied: bool, value: float) -> None:
        """Nobody waits for a value sent again (counted in applied / not_applied)."""

    def stats(self) -> dict:
        from protocols.bus import os_drops
        return {"frames_sent": self.frames_sent, "send_errors": self.send_errors,
                "os_drops": os_drops(self.bus),
                "foreign_frames": self.foreign_frames, "queued": self.pending(),
                "parameters": dict(self.parameters), "fsw_returns": self.fsw_returns,
                "resent": self.resent, "applied": self.applied,
                "not_applied": self.not_applied, "awaiting": len(self._awaiting),
                "fsw_reported": self.report_step is not None, "report_step": self.report_step,
                "fsw_params": dict(self.fsw_params)}

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001
            pass


__all__ = ["GroundNode", "initial_parameters", "PARAMETERS"]


def open_ground_link(link: tuple, bus_cfg: dict, run_key: bytes, cfg: dict, log):
    """Start the MAVLink ground link with its GND node (:func:`mavlink_link.resolve`'s
    ``(host, port, key)``, the run's bus configuration and CAN key)."""
    from bench.errors import BenchError
    from bench.loop.ground.mavlink_link import MavlinkLink, is_loopback
    from protocols.bus import enlarge_rcvbuf, open_bus
    from protocols.codec import Codec

    host, port, mav_key = link
    if not is_loopback(host):
        log(f"edt-bench run: warning: the MAVLink socket binds all interfaces to reach "
            f"{host}:{port}; anyone on that network can read the telemetry"
            f"{'' if mav_key else ' (and no command is accepted without --mavlink-key)'}")
    try:
        bus, _ = open_bus(dict(bus_cfg))
    except Exception as exc:  # noqa: BLE001
        raise BenchError(f"ground node: {exc}") from None
    enlarge_rcvbuf(bus)    # a thread of the supervisor: descheduled, it must not lose frames
    node = GroundNode(bus, Codec(key=run_key), initial_parameters(cfg), log,
                      step_s=cfg["run"]["step_s"])
    try:
        link_obj = MavlinkLink(host, port, key=mav_key, ground=node,
                               step_s=cfg["run"]["step_s"], log=log)
    except OSError as exc:
        node.close()
        raise BenchError(f"MAVLink socket to {host}:{port}: {exc.strerror or exc}") from None
    return link_obj.start()
