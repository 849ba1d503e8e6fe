"""A recorded bus log, read and cut into the steps a replay feeds.

The log is the recorder's ``bus.log`` (candump ``-L`` text, ``(t) channel ID#DATA [R|T]``,
:mod:`bench.loop.recorder.node`), or a golden log that ``edt-bench replay`` wrote (the same
format). ``bus.log`` holds only frames that passed the recorder's checks, in their order of
arrival. The cryptographic PDUs (``PLANT_AUTH``, ``FSW_AUTH``) of those carry MACs of the
original run's key, which is gone: they are skipped here and made again under the replay's
key (:mod:`bench.replay.feed`).

**Refused frames.** The frames the recorder refused are in ``bus_rejected.log`` beside it
(a golden log keeps them on the channel ``refused``); the flight software heard them too. They
are merged in by their receive time and fed *as they were on the bus*: their recorded bytes,
never authenticated again (a refused secured frame's PDU, if any, is fed as recorded, and its
MAC, of the original key, does not verify under the replay's), so that the flight software
meets them as it met them then and refuses them again. The flight software's own frames the
recorder refused (a new edt-fsw's first frames after a restart are counter jumps to it) are
not fed: they mark their step as *refused in the recording* (:attr:`Step.refused`), where the
diff counts the replay's answer as such, not as an extra frame.

**Steps.** The plant sends, per step k, ``TAM_SC``, ``TAM_TETHER``, ``EDT_HK`` and then
``SIM_TIME(k)``; a ``GND_CMD`` of the ground node lies somewhere between two ``SIM_TIME``.
Step k's *inputs* are the plant and ground frames after ``SIM_TIME(k-1)`` up to and including
``SIM_TIME(k)``, in recorded order. Its *answers* are the flight software's frames that name
step k: ``EDT_SWITCH_CMD``, ``FSW_PARAMS`` and ``FSW_HEALTH`` by their 16-bit ``STEP``,
``FSW_STATE_ANG`` and ``FSW_STATE_RATE`` by their 4-bit ``STEP``, each resolved to the
nearest step at or before the last ``SIM_TIME`` (:func:`protocols.secoc.full_step`).

**The start-up handshake** repeats ``SIM_TIME(0)`` (with fresh measurements) until the flight
software answers: of the repeated bursts of one step, the one after which the first answer
came is the one the flight software used, and it is the one fed (the replayer does its own
handshake). A step repeated after it was answered is a re-send, not fed again.

**Restarts.** Where the recording has no answer at all for :data:`OUTAGE_STEPS` or more
steps in a row and answers come again, the flight software was down (killed, then a new one
started: ``fsw_crash_restart``): the replay stops its flight software after the last answered
step and starts a new one for the first answered step after the outage (or the step before,
when the recorder refused an ``EDT_SWITCH_CMD`` there: the new one's first, a counter jump to
the recorder), so that the new one meets the same steps (and the same checkpoint, ``--nvm``)
as the original. Where the answers stop for good (the flight software killed, not
restarted), the replay stops its flight software there too. What the original new one heard while it was starting up, before its first
answer, cannot be known from the log: the replay's starts at that step's full burst.

A log that cannot be replayed raises :class:`LogError` (``edt-bench replay`` exits 2): a line
that is not candump text (the first one: not a candump log at all), a truncated last line, an
ID or a CRC that is not the DBC's, no ``SIM_TIME``, a ``SIM_TIME`` whose time is not its step,
or steps that jump (a replay feeds every step; the recorder keeps every ``SIM_TIME`` that
passed).
"""
from __future__ import annotations

import gzip
import heapq
import re
from dataclasses import dataclass, field
from pathlib import Path

import can

from bench.errors import BenchError
from protocols.dbc import FrameError
from protocols.secoc import full_step

#: The frames a replay feeds: the plant's, and the ground node's as recorded.
INPUTS = ("TAM_SC", "TAM_TETHER", "EDT_HK", "GND_CMD", "SIM_TIME")
#: The flight software's answers, in the order edt-fsw sends them (FSW_HEALTH last).
ANSWERS = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH")
#: Cryptographic PDUs: made again under the replay's key, never read from a log.
PDUS = ("PLANT_AUTH", "FSW_AUTH")
#: Consecutive unanswered steps that make an outage (the flight software restarted).
OUTAGE_STEPS = 2
#: The refused frames' channel in a golden log (and the rejected log's, when merged).
REFUSED_CHANNEL = "refused"
REJECTED_LOG = "bus_rejected.log"
#: Lines :func:`peek_period_ms` reads for its guess (a few steps, the handshake's bursts too).
PEEK_LINES = 400
_LINE = re.compile(r"\((\d+(?:\.\d*)?)\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
                   r"([0-9A-Fa-f]*)(?:\s+[RT])?")


class LogError(BenchError):
    """A log that cannot be replayed (``error: ...``, exit 2)."""


@dataclass(slots=True)
class Record:
    """One frame of the log: its line, timestamp [s] and the decoded frame."""

    line_no: int
    t_s: float
    frame: object            # protocols.dbc.Frame; None for a refused frame it cannot decode
    raw: can.Message | None = None   # a refused frame as it was on the bus

    @property
    def refused(self) -> bool:
        return self.raw is not None

    @property
    def name(self) -> str | None:
        return None if self.frame is None else self.frame.name

    def message(self) -> can.Message:
        """The frame as a message with the recorded data bytes."""
        if self.raw is not None:
            r = self.raw
            return can.Message(arbitration_id=r.arbitration_id, is_extended_id=r.is_extended_id,
                               dlc=r.dlc, data=bytes(r.data), timestamp=self.t_s)
        f = self.frame
        return can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, dlc=8,
                           data=f.data, timestamp=self.t_s)


@dataclass
class Step:
    """One simulation step of the log."""

    k: int
    inputs: list = field(default_factory=list)        # Records, SIM_TIME last
    answers: list = field(default_factory=list)       # Records, in recorded order
    refused: set = field(default_factory=set)         # answer names the recorder refused
    restart: bool = False     # a new flight software starts here (after an outage)
    stop_after: bool = False  # the flight software stops after this step's answers
    keep_checkpoint: bool = False  # its checkpoint is the one a restart resumes from


@dataclass
class RecordedLog:
    """A log cut into steps (see the module docstring)."""

    path: Path
    steps: list
    period_ms: float
    lines: int
    orphans: int = 0          # answers naming no step of the log
    unfed: int = 0            # inputs after the last SIM_TIME
    refused_inputs: int = 0   # refused frames fed as recorded
    refused_answers: int = 0  # the flight software's frames the recorder refused
    rejected_log: Path | None = None

    def answered(self) -> int:
        return sum(1 for s in self.steps if s.answers)

    def restarts(self) -> list[int]:
        return [s.k for s in self.steps if s.restart]

    def outages(self) -> list[tuple[int, int]]:
        """(last answered step, first answered step after) of each outage."""
        out, last = [], None
        for s in self.steps:
            if s.restart and last is not None:
                out.append((last, s.k))
            if s.answers:
                last = s.k
        return out


def _open_text(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="ascii", errors="replace", newline="")
    return open(path, encoding="ascii", errors="replace", newline="")


def read_records(path: str | Path, codec, refused: bool = False) -> tuple[list[Record], int]:
    """Every frame of a candump log, decoded and checked; (records, lines). LogError if the
    file is not a bench candump log (see the module docstring). ``refused``: every line is a
    refused frame (``bus_rejected.log``), kept as it was on the bus, decoded where it can be;
    else a line on :data:`REFUSED_CHANNEL` is one."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file")
    records: list[Record] = []
    try:
        with _open_text(path) as fh:
            text = fh.read()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise LogError(f"{path}: cannot read: {exc}") from None
    lines = text.split("\n")
    skip = {codec.frame_id(n) for n in PDUS}
    complete = text.endswith("\n")
    for no, line in enumerate(lines, 1):
        line = line.strip()
        if not line:
            continue
        m = _LINE.fullmatch(line)
        if m is None or len(m.group(4)) % 2:
            raise LogError(_bad_line(path, no, line, records,
                                     truncated=no == len(lines) and not complete))
        if refused or m.group(2) == REFUSED_CHANNEL:
            records.append(_refused(no, m, codec))
        elif int(m.group(3), 16) not in skip:    # a PDU of the original key: never read
            records.append(_record(path, no, m, codec))
    return records, len(lines) - complete


def _bad_line(path: Path, no: int, line: str, records: list, truncated: bool) -> str:
    shown = line if len(line) <= 60 else line[:57] + "..."
    if not records:
        return (f"{path} is not a candump log (line {no}: {shown!r}; expected "
                f"'(TIMESTAMP) CHANNEL ID#HEXDATA', the format of a run folder's bus.log)")
    if truncated:
        return (f"{path}: line {no} is truncated ({shown!r}): the log ends in the middle of "
                f"a line (a recording cut short?); remove the line to replay the rest")
    return f"{path}: line {no} is not a candump line: {shown!r}"


def _message(m: re.Match) -> can.Message:
    data = bytes.fromhex(m.group(4))
    return can.Message(arbitration_id=int(m.group(3), 16), is_extended_id=len(m.group(3)) == 8,
                       dlc=len(data), data=data, timestamp=float(m.group(1)))


def _record(path: Path, no: int, m: re.Match, codec) -> Record:
    msg = _message(m)
    try:
        frame = codec.decode(msg)
    except FrameError as exc:
        raise LogError(f"{path}: line {no}: ID 0x{msg.arbitration_id:03X} is not a frame of "
                       f"edt.dbc ({exc.reason}: {exc.detail}); is this a bench log?") from None
    return Record(no, msg.timestamp, frame)


def _refused(no: int, m: re.Match, codec) -> Record:
    msg = _message(m)
    try:
        frame = codec.decode(msg)
    except FrameError:
        frame = None                  # garbage, a foreign ID, a bad CRC: fed as it was
    return Record(no, msg.timestamp, frame, raw=msg)


def infer_period_ms(records: list[Record], default_ms: float) -> float:
    """The plant's step [ms of sim time] from the first two SIM_TIMEs of different steps."""
    first = None
    for r in records:
        if r.frame.name != "SIM_TIME":
            continue
        s = r.frame.signals
        if first is None:
            first = s
            continue
        d_step = (int(s["STEP"]) - int(first["STEP"])) % (1 << 16)
        if d_step:
            return (float(s["SIM_TIME_MS"]) - float(first["SIM_TIME_MS"])) / d_step
    if first is not None and int(first["STEP"]) > 0:
        return float(first["SIM_TIME_MS"]) / int(first["STEP"])
    return default_ms


def peek_period_ms(path: str | Path, codec, default_period_ms: float = 1000.0,
                   lines: int = PEEK_LINES) -> float | None:
    """The plant's step from the log's first ``lines`` lines (:func:`infer_period_ms`), or
    None when they do not tell (not a log, a truncated last line, no SIM_TIME yet): a guess,
    to start the flight software while the whole log is read; :func:`read_log` has the
    word."""
    path = Path(path)
    records = []
    try:
        if path.suffix != ".gz":
            with open(path, "rb") as raw:     # a truncated last line: read_log refuses it
                raw.seek(-1, 2)
                if raw.read(1) != b"\n":
                    return None
        with _open_text(path) as fh:
            for no, line in zip(range(1, lines + 1), fh):
                m = _LINE.fullmatch(line.strip())
                if m is not None and m.group(2) != REFUSED_CHANNEL:
                    r = _record(path, no, m, codec)
                    if r.name == "SIM_TIME":
                        records.append(r)
    except (OSError, EOFError, gzip.BadGzipFile, LogError, ValueError):
        return None
    return infer_period_ms(records, default_period_ms) if len(records) >= 2 else None


def read_log(path: str | Path, codec, default_period_ms: float = 1000.0,
             rejected: str | Path | None = None) -> RecordedLog:
    """Read a log and cut it into steps (module docstring); LogError if it cannot be replayed.
    ``rejected``: the recorder's ``bus_rejected.log``, merged in by receive time."""
    records, n_lines = read_records(path, codec)
    if rejected is not None:
        refused, _n = read_records(rejected, codec, refused=True)
        records = list(heapq.merge(records, refused, key=lambda r: r.t_s))
    if not any(r.name == "SIM_TIME" and not r.refused for r in records):
        raise LogError(f"{path}: no SIM_TIME frame in {len(records)} frames: nothing to replay "
                       f"(a replay is paced by the plant's SIM_TIME)")
    period_ms = infer_period_ms([r for r in records if not r.refused], default_period_ms)
    if not period_ms > 0:
        raise LogError(f"{path}: its SIM_TIME frames go back in time (period {period_ms:g} ms)")
    log = RecordedLog(Path(path), [], period_ms, n_lines,
                      rejected_log=Path(rejected) if rejected is not None else None)
    _cut_steps(log, records)
    _mark_outages(log.steps)
    return log


def _step_of(path: Path, r: Record, period_ms: float) -> int:
    s = r.frame.signals
    ms = float(s["SIM_TIME_MS"])
    k = int(round(ms / period_ms))
    if abs(ms - k * period_ms) > 1.0 or k % (1 << 16) != int(s["STEP"]):
        raise LogError(f"{path}: line {r.line_no}: SIM_TIME_MS {ms:g} is not STEP "
                       f"{s['STEP']} x {period_ms:g} ms")
    return k


def _cut_steps(log: RecordedLog, records: list[Record]) -> None:
    pending: list[Record] = []
    by_k: dict[int, Step] = {}
    last_switch_k = None
    for r in records:
        name = r.name
        if r.refused:
            last_switch_k = _refused_frame(log, r, pending, by_k, last_switch_k)
            continue
        if name in PDUS:
            continue
        if name in INPUTS and name != "SIM_TIME":
            pending.append(r)
        elif name == "SIM_TIME":
            k = _step_of(log.path, r, log.period_ms)
            _add_step(log, by_k, k, pending + [r], r)
            pending = []
        elif name in ANSWERS:
            k = _answer_step(r, log.steps, last_switch_k)
            if k is None or k not in by_k:
                log.orphans += 1
                continue
            if name == "EDT_SWITCH_CMD":
                last_switch_k = k
            by_k[k].answers.append(r)
    log.unfed = len(pending)


def _refused_frame(log: RecordedLog, r: Record, pending: list, by_k: dict,
                   last_switch_k: int | None) -> int | None:
    """A refused frame: an answer marks its step, anything else is fed as recorded."""
    if r.name == "FSW_AUTH":
        return last_switch_k
    if r.name in ANSWERS:
        log.refused_answers += 1
        k = _answer_step(r, log.steps, last_switch_k)
        if k in by_k:
            by_k[k].refused.add(r.name)
        return last_switch_k
    pending.append(r)
    log.refused_inputs += 1
    return last_switch_k


def _add_step(log: RecordedLog, by_k: dict, k: int, inputs: list, r: Record) -> None:
    steps = log.steps
    if steps and k == steps[-1].k:
        if not steps[-1].answers:          # the handshake: the earlier burst went unheard
            steps[-1].inputs = inputs
        return                              # a re-send after the answer: not fed again
    if steps and k != steps[-1].k + 1:
        raise LogError(f"{log.path}: line {r.line_no}: the steps jump: SIM_TIME of step {k} "
                       f"after step {steps[-1].k} (a replay feeds every step; this log lost "
                       f"or reordered SIM_TIME frames)")
    step = Step(k, inputs)
    steps.append(step)
    by_k[k] = step


def _answer_step(r: Record, steps: list, last_switch_k: int | None) -> int | None:
    """The full step an answer names (module docstring), None before any SIM_TIME."""
    if not steps:
        return None
    lo = int(r.frame.signals["STEP"])
    if r.frame.name in ("FSW_STATE_ANG", "FSW_STATE_RATE"):
        ref = last_switch_k if last_switch_k is not None else steps[-1].k
        return full_step(lo, ref, 4)
    return full_step(lo, steps[-1].k, 16)


def _mark_outages(steps: list) -> None:
    """Mark the restarts: answers again after OUTAGE_STEPS or more unanswered steps. The new
    flight software's first EDT_SWITCH_CMD may be one the recorder refused (its counter starts
    again): a refused one right before the first answered step starts the new one there."""
    last_answered, silent = None, 0
    for i, step in enumerate(steps):
        if not step.answers:
            silent += 1
            continue
        if last_answered is not None and silent >= OUTAGE_STEPS:
            prev = steps[i - 1]
            first = prev if silent > OUTAGE_STEPS and "EDT_SWITCH_CMD" in prev.refused else step
            first.restart = True
            last_answered.stop_after = True
        last_answered, silent = step, 0
    if last_answered is not None and silent >= OUTAGE_STEPS:
        last_answered.stop_after = True     # answers never came again: stopped for good
