"""The replayer: a bench node that feeds a recorded log to a flight software, in lock-step.

Open loop, no plant: per step k of the log (:mod:`bench.replay.log`) the replayer sends the
step's recorded frames in their recorded order (``TAM_SC``, ``TAM_TETHER``, ``EDT_HK``,
``GND_CMD`` as recorded, ``SIM_TIME`` last), waits for the flight software's
``EDT_SWITCH_CMD(STEP k)`` and the frames that follow it up to ``FSW_HEALTH(STEP k)`` and its
``FSW_AUTH`` (the cycle's last frame, docs/icd.md), records them, and goes on to step k+1.
The answers are recorded, never applied: the measurements are the original run's.

**Keys.** The recorded MACs were made under the original run's key, which is gone. The
replayer makes a fresh key (:func:`protocols.secoc.write_key_file`, a 0600 file in a private
temporary folder, removed at the end) and authenticates every frame again under it, as the
plant and the ground node do: each of ``SIM_TIME``, ``TAM_SC``, ``TAM_TETHER`` and
``EDT_HK`` goes out with its recorded data bytes (counter and CRC included) followed by a
new ``PLANT_AUTH`` for step k (:meth:`protocols.codec.Codec.crypto_pdu`); a ``GND_CMD`` gets
its MAC again over its recorded bytes, with the full step its 8-bit ``STEP`` resolves to
(:class:`protocols.ground_cmd.CommandWindow`), and its CRC again. A frame the recorder refused
goes out as it was recorded, never authenticated again (:mod:`bench.replay.log`). The flight
software's answers
are checked under the same key (``EDT_SWITCH_CMD``'s MAC, each ``FSW_AUTH`` at step k); an
answer that does not verify is counted and not used.

**Start and restarts.** The flight software is started before the first step and, after an
outage of the recording, again before the first answered step after it; each time the
replayer repeats that step's frames every 0.5 s of wall time until it is answered, like the
plant's start-up handshake (which waits 0.5, 1, 2, then 4 s: a replay would lose up to 4 s
per start to it), and once more at once when the flight software says it listens
(``fsw.ready()``: edt-fsw's ready file). Before an outage the flight software is
stopped with SIGTERM once it answered the last step before it (edt-fsw then finishes the
cycle and its checkpoint, so the new one resumes from the same checkpoint every time); where
the original's new one resumed from an older checkpoint, the replay's does too
(:mod:`bench.replay.checkpoint`).

**Waiting.** An answer not there within ``step_timeout_s`` of wall time leaves the step
unanswered. A step ends with ``FSW_HEALTH``'s ``FSW_AUTH``; a flight software that did not
send it at its first answered step (the optional frames, ICD 10) is waited for only
:data:`OPTIONAL_S` after its ``EDT_SWITCH_CMD`` (after :data:`LEARN_STEPS` steps, 3x the
latest optional frame it sent, at least 5 ms); after :data:`SHORT_AFTER` unanswered steps in a row the wait is 3x the slowest
answer seen (at least 50 ms) until one comes again. These are the replay's only wall-clock
dependences: an answer later than the wait (a flight software descheduled for seconds) is a
missing frame, never a different value.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from protocols import secoc
from protocols.dbc import FrameError
from protocols.ground_cmd import CommandWindow

from bench.replay.log import ANSWERS

#: Handshake re-sends [s of wall after the first send], then every HANDSHAKE_EVERY_S.
HANDSHAKE_AT_S = (0.5,)
HANDSHAKE_EVERY_S = 0.5
#: How often the handshake looks for the flight software's ready file [s wall].
READY_POLL_S = 0.01
SHORT_AFTER = 3
MIN_SHORT_WAIT_S = 0.05
#: After EDT_SWITCH_CMD, the wait for the optional frames of a flight software that does not
#: send FSW_HEALTH (the cycle's last frame) [s wall].
OPTIONAL_S = 0.1
LEARN_STEPS = 10
SECURED_ANSWERS = ("FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH")


@dataclass
class Replayed:
    """What the flight software answered, per step, and how the feeding went."""

    answers: dict = field(default_factory=dict)      # k -> [Frame] in arrival order
    unanswered: list = field(default_factory=list)   # steps with no EDT_SWITCH_CMD
    incomplete: list = field(default_factory=list)   # steps without FSW_HEALTH's FSW_AUTH
    unauthenticated: dict = field(default_factory=dict)   # frame name -> count
    stray: int = 0           # verified answers naming another step (handshake duplicates)
    frames_sent: int = 0
    handshake_sends: int = 0
    starts: list = field(default_factory=list)       # steps a flight software started at
    wall_s: float = 0.0
    feed_wall_s: float = 0.0      # the lock-step feeding alone (no start-up)


def with_mac(codec, msg, freshness: int):
    """``msg`` (an authenticated frame, e.g. GND_CMD) with its MAC made again under the codec's
    key at step ``freshness``, and its CRC again; every other byte as recorded."""
    from protocols.e2e import frame_crc

    spec = codec.spec_by_id(msg.arbitration_id)
    start, length = spec.mac_field
    bits = int.from_bytes(bytes(msg.data), "little") & ~(((1 << length) - 1) << start)
    zeroed = bits.to_bytes(8, "little")
    mac = secoc.mac(codec._key, spec.frame_id, zeroed[:7], int(freshness), length)
    data = bytearray((bits | (mac << start)).to_bytes(8, "little"))
    data[7] = frame_crc(spec.frame_id, data)
    msg.data = data
    return msg


class Feeder:
    """Feeds a :class:`bench.replay.log.RecordedLog` to the flight software (module docstring).

    Parameters
    ----------
    bus : can.BusABC
        The replayer's own connection to the replay's bus.
    codec : protocols.codec.Codec
        With the replay's fresh key.
    fsw : object
        ``start()`` and ``stop()`` the flight software; ``alive()``, ``describe()``,
        ``keep_checkpoint(k)`` and ``restore_checkpoint()``; optionally ``ready()`` (True
        once it listens, None when it does not say).
    writer : can.Listener, optional
        Gets every frame sent and received (the replay's own log).
    step_timeout_s, startup_timeout_s : float
        Wall-time waits for a step's answers and for a (re)started flight software.
    clock : callable
        Wall clock [s] (injected for tests).
    """

    def __init__(self, bus, codec, fsw, writer=None, step_timeout_s: float = 2.0,
                 startup_timeout_s: float = 120.0, clock=time.monotonic):
        self.bus = bus
        self.codec = codec
        self.fsw = fsw
        self.writer = writer
        self.step_timeout_s = float(step_timeout_s)
        self.startup_timeout_s = float(startup_timeout_s)
        self.clock = clock
        self.out = Replayed()
        self.ground = CommandWindow()
        self._last_k: int | None = None
        self._slowest_s = 0.0
        self._misses = 0
        self._sends_health: bool | None = None    # does it send FSW_HEALTH (ICD 10)?
        self._tail_s = 0.0        # the latest optional frame after its EDT_SWITCH_CMD [s]

    def run(self, log) -> Replayed:
        """Feed every step; return what was answered."""
        t0 = self.clock()
        running = False
        feed_s = 0.0
        for step in log.steps:
            if step.restart and running:
                self.fsw.stop()
                running = False
            if not running:
                if self.out.starts and not step.restart:
                    continue                 # stopped before an outage: until the restart
                if self.out.starts:
                    self.fsw.restore_checkpoint()
                self.fsw.start()
                running = True
                self.out.starts.append(step.k)
                self._handshake(step)
            else:
                t = self.clock()
                self._feed(step)
                self._collect(step.k, self._wait_s())
                feed_s += self.clock() - t
            if step.keep_checkpoint:
                self.fsw.keep_checkpoint(step.k)
            if step.stop_after:
                self.fsw.stop()
                running = False
        if running:
            self.fsw.stop()
        self.out.wall_s = self.clock() - t0
        self.out.feed_wall_s = feed_s
        return self.out

    # ---- sending --------------------------------------------------------------------------
    def _frames(self, step):
        """The step's inputs as messages, in the order sent, each made as it is wanted (a
        generator): each secured one followed by its new PLANT_AUTH, a GND_CMD with its MAC
        made again, a refused frame as recorded."""
        codec = self.codec
        for rec in step.inputs:
            msg = rec.message()
            if rec.refused:                  # as it was on the bus: refused again
                yield msg
                continue
            name = rec.frame.name
            if codec.authenticated(name):                # GND_CMD: its own MAC
                ref = self._last_k if self._last_k is not None else step.k
                with_mac(codec, msg, self.ground.full_step(rec.frame.signals["STEP"], ref))
                yield msg
                continue
            yield msg
            if codec.secured_by(name) is not None:
                yield codec.crypto_pdu(msg, step.k)
        self._last_k = step.k

    def _feed(self, step) -> None:
        """Send the step's inputs, each as soon as it is made: the flight software works on
        the first while the next are made (measured: faster than making them all first, or
        ahead, while it computes the step before; docs/replay.md, Speed)."""
        for msg in self._frames(step):
            msg.timestamp = time.time()
            self.bus.send(msg)
            self.out.frames_sent += 1
            if self.writer is not None:
                self.writer.on_message_received(msg)

    def _handshake(self, step) -> None:
        """Repeat the step's frames until it is answered (module docstring), and once more at
        once when the flight software says it listens (``fsw.ready()``, edt-fsw's ready file:
        the frames sent before it opened the bus were lost)."""
        t0 = self.clock()
        marks = list(HANDSHAKE_AT_S)
        ready = getattr(self.fsw, "ready", None)
        waiting_ready = ready is not None and ready() is False
        while True:
            self._feed(step)
            self.out.handshake_sends += 1
            elapsed = self.clock() - t0
            nxt = marks.pop(0) if marks else elapsed + HANDSHAKE_EVERY_S
            nxt = min(nxt, self.startup_timeout_s)
            until = t0 + nxt
            while True:
                left = until - self.clock()
                if waiting_ready:
                    left = min(left, READY_POLL_S)
                if self._collect(step.k, max(left, 0.0), quiet=True):
                    return
                if waiting_ready and ready():
                    waiting_ready = False
                    break                            # it listens now: send again at once
                if self.clock() >= until:
                    break
            if self.clock() - t0 >= self.startup_timeout_s or not self.fsw.alive():
                self.out.unanswered.append(step.k)
                raise FswStartError(f"the flight software did not answer step {step.k} "
                                    f"within {self.startup_timeout_s:g} s of its start "
                                    f"({self.fsw.describe()})")

    # ---- receiving ------------------------------------------------------------------------
    def _optional_wait_s(self) -> float:
        """After EDT_SWITCH_CMD, for a flight software without FSW_HEALTH: OPTIONAL_S for the
        first LEARN_STEPS answers, then 3x the latest optional frame seen (>= 5 ms)."""
        if len(self.out.answers) < LEARN_STEPS:
            return OPTIONAL_S
        return min(OPTIONAL_S, max(0.005, 3.0 * self._tail_s))

    def _wait_s(self) -> float:
        if self._misses >= SHORT_AFTER:
            return min(self.step_timeout_s, max(MIN_SHORT_WAIT_S, 3.0 * self._slowest_s))
        return self.step_timeout_s

    def _collect(self, k: int, wait_s: float, quiet: bool = False) -> bool:
        """Receive step k's answers; True when its EDT_SWITCH_CMD came (quiet: a handshake
        attempt, whose silence is not yet an unanswered step)."""
        t0 = self.clock()
        deadline = t0 + wait_s
        got: list = []
        held: list = []
        switched = complete = False
        t_switch = t0
        while not complete:
            left = deadline - self.clock()
            if left <= 0:
                break
            msg = self.bus.recv(timeout=left)
            if msg is None:
                continue
            if self.writer is not None:
                self.writer.on_message_received(msg)
            frame = self._decode(msg)
            if frame is None:
                continue
            if frame.name == "EDT_SWITCH_CMD":
                if not self._verified_switch(frame, k, switched):
                    continue
                switched = True
                self._slowest_s = max(self._slowest_s, self.clock() - t0)
                t_switch = self.clock()
                if self._sends_health is False:
                    deadline = t_switch + self._optional_wait_s()
                else:
                    deadline = max(deadline, self.clock() + self.step_timeout_s)
                got.append(frame)
            elif frame.name in SECURED_ANSWERS:
                held.append(frame)
                if switched:
                    self._tail_s = max(self._tail_s, self.clock() - t_switch)
            elif frame.name == "FSW_AUTH":
                complete = self._pair(frame, held, got, k, switched)
        for frame in held:
            self._count_unauthenticated(frame.name)
        if not switched:
            if not quiet:
                self._misses += 1
                self.out.unanswered.append(k)
            return False
        self._misses = 0
        if self._sends_health is None:
            self._sends_health = complete     # learnt from the first answered step
        if not complete and self._sends_health:
            self.out.incomplete.append(k)
        self.out.answers[k] = got
        return True

    def _decode(self, msg):
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self._count_unauthenticated(f"0x{msg.arbitration_id:03X}")
            return None
        return frame if frame.name in ANSWERS or frame.name == "FSW_AUTH" else None

    def _verified_switch(self, frame, k: int, switched: bool) -> bool:
        step = secoc.full_step(int(frame.signals["STEP"]), k, 16)
        if not self.codec.verify(frame, step):
            self._count_unauthenticated(frame.name)
            return False
        if step != k or switched:
            self.out.stray += 1                     # a handshake duplicate or a late answer
            return False
        return True

    def _pair(self, pdu, held: list, got: list, k: int, switched: bool) -> bool:
        """Verify the held answer its FSW_AUTH links (at the step the answer names); True
        once FSW_HEALTH(k) is verified."""
        name = self.codec.link_of(pdu)
        for i, frame in enumerate(held):
            if frame.name != name:
                continue
            bits = self.codec.signal(name, "STEP").bits
            step = secoc.full_step(int(frame.signals["STEP"]), k, bits)
            if not self.codec.verify_pdu(pdu, frame, step):
                continue
            for old in held[:i]:
                if old.name == name:
                    self._count_unauthenticated(old.name)
            held[:i + 1] = [f for f in held[:i] if f.name != name]
            if step != k or not switched:
                self.out.stray += 1          # a handshake duplicate or a late answer
                return False
            got.append(frame)
            return name == "FSW_HEALTH"
        self._count_unauthenticated("FSW_AUTH")
        return False

    def _count_unauthenticated(self, name: str) -> None:
        u = self.out.unauthenticated
        u[name] = u.get(name, 0) + 1


class FswStartError(RuntimeError):
    """The flight software never answered after a start."""
