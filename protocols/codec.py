"""Encode and decode bench frames: cantools packs the signals, :mod:`protocols.e2e` protects them.

The DBC (``protocols/edt.dbc``) is the single source of truth for IDs, layouts, scales and
ranges. On top of cantools this module adds the end-to-end layer of every frame: the rolling
``COUNTER`` (filled per frame name on transmit) and the ``CRC`` in the last byte (CRC-8
SAE-J1850 over the ID's two bytes and data bytes 0..6).

Physical values are in the DBC's units (nT, mA, m, ms, rad, rad/s); enum signals travel as
their integer value (``Codec.choices`` maps them to labels). ``Frame.signals`` holds the
payload signals only: ``COUNTER`` is ``Frame.counter`` and ``CRC`` is checked, not returned.

Example
-------
>>> codec = Codec()
>>> msg = codec.encode("TAM_SC", BX=21000.0, BY=-3500.0, BZ=40000.0, STATUS="VALID")
>>> codec.decode(msg).signals["BX"]
21000
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import can
import cantools

from protocols.e2e import RollingCounter, frame_crc

DBC_PATH = Path(__file__).with_name("edt.dbc")

COUNTER_SIGNAL = "COUNTER"
CRC_SIGNAL = "CRC"
#: Signals carrying the low bits of a step number; encode takes them modulo 2**bits.
WRAPPING_SIGNALS = frozenset({"STEP"})

#: Why a received frame was rejected (decode-time reasons first, then the receiver's).
DECODE_REASONS = ("remote_or_error_frame", "extended_id", "unknown_id", "bad_dlc", "bad_crc",
                  "out_of_range")
COUNTER_REASONS = ("counter_repeat", "counter_jump")
#: ``decode_error`` counts an unexpected exception inside decoding (a bug; should stay 0).
REJECT_REASONS = DECODE_REASONS + COUNTER_REASONS + ("decode_error",)

REASON_TEXT = {
    "remote_or_error_frame": "a remote (RTR) or error frame; the bench bus carries data frames only",
    "extended_id": "a 29-bit extended ID; the bench bus uses 11-bit standard IDs",
    "unknown_id": "an ID that is not in edt.dbc",
    "bad_dlc": "a DLC or payload length other than 8, or a CAN FD frame",
    "bad_crc": "the CRC in byte 7 does not match ID + bytes 0..6",
    "out_of_range": "a signal outside its DBC range or an enum value without a label",
    "counter_repeat": "the same counter as the last accepted frame of that ID (a repeat)",
    "counter_jump": "a counter more than the tolerated gap ahead (stale or out of order)",
    "decode_error": "an unexpected exception while decoding (a bug: please report)",
}


class FrameError(ValueError):
    """A frame that cannot be encoded or must be rejected on decode.

    Attributes
    ----------
    reason : str
        Machine-readable reason, one of :data:`REJECT_REASONS` on decode; on encode one of
        ``unknown_frame``, ``missing_signal``, ``unknown_signal``, ``out_of_range``.
    detail : str
        One human line: which signal, which value, which range.
    frame_name : str or None
        The frame's DBC name when known.
    """

    def __init__(self, reason: str, detail: str = "", frame_name: str | None = None) -> None:
        self.reason = reason
        self.detail = detail
        self.frame_name = frame_name
        where = f"{frame_name}: " if frame_name else ""
        super().__init__(f"{where}{reason}: {detail}" if detail else f"{where}{reason}")


@dataclass(slots=True)
class Frame:
    """One accepted frame.

    Attributes
    ----------
    name : str
        DBC message name, e.g. ``"TAM_SC"``.
    signals : dict
        Payload signals in the DBC's physical units (enums as int), without COUNTER and CRC.
    timestamp : float
        ``can.Message.timestamp`` of the received message (s, the bus's clock).
    counter : int
        The frame's rolling counter.
    arbitration_id : int
        The 11-bit CAN ID.
    """

    name: str
    signals: dict[str, Any]
    timestamp: float
    counter: int
    arbitration_id: int


@dataclass(slots=True)
class SignalSpec:
    """Range facts of one payload signal, precomputed from the DBC."""

    name: str
    minimum: float
    maximum: float
    scale: float
    choices: frozenset[int] | None
    labels: dict[str, int] = field(default_factory=dict)
    bits: int = 0
    wraps: bool = False
    # Decode-time limits: the DBC range widened by half an LSB (the DBC prints decimals).
    lo: float = 0.0
    hi: float = 0.0

    def __post_init__(self) -> None:
        self.wraps = self.name in WRAPPING_SIGNALS
        self.lo = self.minimum - 0.5 * self.scale
        self.hi = self.maximum + 0.5 * self.scale


@dataclass(slots=True)
class FrameSpec:
    """One DBC message with what the codec needs at hand."""

    name: str
    frame_id: int
    message: Any  # cantools Message
    counter_bits: int
    cycle_time_s: float | None
    signals: tuple[SignalSpec, ...]
    payload_names: frozenset[str]


@lru_cache(maxsize=4)
def load_database(dbc_path: str | Path | None = None):
    """Parse the DBC once per path (cantools parsing costs milliseconds)."""
    path = Path(dbc_path) if dbc_path is not None else DBC_PATH
    try:
        return cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError:
        raise FrameError("dbc_not_found", f"DBC file not found: {path}") from None


def _build_spec(message) -> FrameSpec:
    signals = []
    counter_bits = 0
    for sig in message.signals:
        if sig.name == COUNTER_SIGNAL:
            counter_bits = sig.length
            continue
        if sig.name == CRC_SIGNAL:
            if sig.start != 56 or sig.length != 8:
                raise ValueError(f"{message.name}: CRC must be the last byte (bits 56..63)")
            continue
        choices = frozenset(int(k) for k in sig.choices) if sig.choices else None
        labels = {str(v): int(k) for k, v in sig.choices.items()} if sig.choices else {}
        signals.append(SignalSpec(sig.name, float(sig.minimum), float(sig.maximum),
                                  float(sig.scale), choices, labels, sig.length))
    if not counter_bits:
        raise ValueError(f"{message.name}: every bench frame needs a COUNTER signal")
    cycle = message.cycle_time
    return FrameSpec(
        name=message.name,
        frame_id=message.frame_id,
        message=message,
        counter_bits=counter_bits,
        cycle_time_s=cycle / 1000.0 if cycle else None,
        signals=tuple(signals),
        payload_names=frozenset(s.name for s in signals),
    )


class Codec:
    """Encode/decode the bench frames of ``edt.dbc`` with the E2E counter and CRC.

    Parameters
    ----------
    dbc_path : path, optional
        Another DBC to use (tests); default ``protocols/edt.dbc``.

    Notes
    -----
    One ``Codec`` keeps one transmit counter per frame name: give each sending process its own
    instance. Decoding is stateless; the counter check lives in :class:`protocols.receiver.Receiver`.
    """

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        self.db = load_database(dbc_path)
        self._by_name: dict[str, FrameSpec] = {}
        self._by_id: dict[int, FrameSpec] = {}
        for message in self.db.messages:
            spec = _build_spec(message)
            self._by_name[spec.name] = spec
            self._by_id[spec.frame_id] = spec
        self._tx = {name: RollingCounter(spec.counter_bits)
                    for name, spec in self._by_name.items()}

    # -- introspection -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Frame names in DBC order."""
        return tuple(self._by_name)

    def spec(self, name: str) -> FrameSpec:
        """The :class:`FrameSpec` of frame ``name`` (raises FrameError if unknown)."""
        try:
            return self._by_name[name]
        except KeyError:
            raise FrameError("unknown_frame", f"no frame {name!r} in edt.dbc; known: "
                             f"{', '.join(self._by_name)}") from None

    def spec_by_id(self, frame_id: int) -> FrameSpec | None:
        """The :class:`FrameSpec` of a CAN ID, or None."""
        return self._by_id.get(frame_id)

    def frame_id(self, name: str) -> int:
        """CAN ID of frame ``name``."""
        return self.spec(name).frame_id

    def choices(self, name: str, signal: str) -> dict[int, str]:
        """Value table of an enum signal, e.g. ``{0: 'VALID', 1: 'SATURATED', ...}``."""
        for sig in self.spec(name).signals:
            if sig.name == signal:
                return {v: k for k, v in sig.labels.items()}
        raise FrameError("unknown_signal", f"{name} has no signal {signal!r}", name)

    def signal(self, name: str, signal: str) -> SignalSpec:
        """The :class:`SignalSpec` of one payload signal (raises FrameError if unknown)."""
        for sig in self.spec(name).signals:
            if sig.name == signal:
                return sig
        raise FrameError("unknown_signal", f"{name} has no signal {signal!r}", name)

    def signal_modulus(self, name: str, signal: str) -> int:
        """2**bits of a signal: the period of a wrapping one such as ``STEP``."""
        return 1 << self.signal(name, signal).bits

    def next_counter(self, name: str) -> int:
        """The counter the next :meth:`encode` of ``name`` will use."""
        self.spec(name)
        return self._tx[name].peek()

    # -- encode --------------------------------------------------------------------------
    def encode(self, name: str, *, saturate: bool = False, timestamp: float = 0.0,
               **signals: Any) -> can.Message:
        """Build the 8-byte message of frame ``name`` from physical signal values.

        Parameters
        ----------
        name : str
            DBC frame name, e.g. ``"TAM_SC"``.
        saturate : bool
            Clip values outside the DBC range to its limits instead of raising.
        timestamp : float
            Stored in the message (s); the bus backend may overwrite it.
        **signals
            Every payload signal of the frame, in DBC units; enums as int or label string.
            ``STEP`` signals are taken modulo 2**bits. ``COUNTER`` is optional: without it the
            codec's rolling counter for this frame is used and advanced.

        Returns
        -------
        can.Message
            Standard ID, DLC 8, CRC in byte 7.

        Raises
        ------
        FrameError
            ``unknown_frame``, ``missing_signal``, ``unknown_signal`` or ``out_of_range``.
        """
        spec = self.spec(name)
        counter = signals.pop(COUNTER_SIGNAL, None)
        extra = signals.keys() - spec.payload_names
        if extra:
            raise FrameError("unknown_signal", f"unexpected {', '.join(sorted(extra))}; "
                             f"{name} carries {', '.join(s.name for s in spec.signals)}", name)
        values: dict[str, Any] = {}
        for sig in spec.signals:
            try:
                value = signals[sig.name]
            except KeyError:
                missing = [s.name for s in spec.signals if s.name not in signals]
                raise FrameError("missing_signal", f"missing {', '.join(missing)}", name) from None
            kind = type(value)
            # Fast path: a plain number inside the range (NaN fails the comparison).
            if (kind is float or kind is int) and sig.minimum <= value <= sig.maximum \
                    and not sig.wraps and (sig.choices is None or value in sig.choices):
                values[sig.name] = value
            else:
                values[sig.name] = self._physical(name, sig, value, saturate)
        if counter is None:
            counter = self._tx[name].next()
        else:
            modulus = 1 << spec.counter_bits
            given = counter
            try:  # int or numpy integer; not a float, bool or string
                counter = None if isinstance(given, bool) else operator.index(given)
            except TypeError:
                counter = None
            if counter is None or not 0 <= counter < modulus:
                raise FrameError("out_of_range", f"COUNTER = {given!r} is not an integer in "
                                 f"0..{modulus - 1}", name)
            self._tx[name].set(counter)
        values[COUNTER_SIGNAL] = counter
        values[CRC_SIGNAL] = 0
        data = bytearray(spec.message.encode(values, scaling=True, padding=False, strict=False))
        data[7] = frame_crc(spec.frame_id, data)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, dlc=8,
                           data=data, timestamp=timestamp)

    @staticmethod
    def _physical(name: str, sig: SignalSpec, value: Any, saturate: bool) -> float | int:
        if isinstance(value, str):
            try:
                return sig.labels[value]
            except KeyError:
                known = ", ".join(sig.labels) or "none (not an enum)"
                raise FrameError("out_of_range", f"{sig.name} = {value!r} is not a label; "
                                 f"labels: {known}", name) from None
        if isinstance(value, bool):
            value = int(value)
        if sig.name in WRAPPING_SIGNALS:
            try:
                return int(value) % (1 << sig.bits)
            except (TypeError, ValueError, OverflowError):
                raise FrameError("out_of_range", f"{sig.name} = {value!r} is not an integer",
                                 name) from None
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise FrameError("out_of_range", f"{sig.name} = {value!r} is not a number",
                             name) from None
        if math.isnan(number):
            raise FrameError("out_of_range", f"{sig.name} is NaN", name)
        if not sig.minimum <= number <= sig.maximum:
            if saturate:
                number = min(max(number, sig.minimum), sig.maximum)
            else:
                raise FrameError("out_of_range", f"{sig.name} = {value!r} outside "
                                 f"[{sig.minimum:g}, {sig.maximum:g}] (pass saturate=True to clip)",
                                 name)
        if sig.choices is not None and (number != round(number) or round(number) not in sig.choices):
            raise FrameError("out_of_range", f"{sig.name} = {value!r} has no label; labels: "
                             f"{', '.join(f'{v} {k}' for k, v in sig.labels.items())}", name)
        return number

    # -- decode --------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Frame:
        """Check and decode one received message.

        Raises
        ------
        FrameError
            With ``reason`` one of :data:`DECODE_REASONS`, checked in that order.
        """
        if msg.is_error_frame or msg.is_remote_frame:
            raise FrameError("remote_or_error_frame",
                             "error frame" if msg.is_error_frame else "remote frame")
        frame_id = msg.arbitration_id
        if msg.is_extended_id:
            raise FrameError("extended_id", f"extended ID 0x{frame_id:08X}")
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise FrameError("unknown_id", f"ID 0x{frame_id:03X}")
        data = msg.data
        if msg.is_fd or msg.dlc != 8 or len(data) != 8:
            raise FrameError("bad_dlc", f"DLC {msg.dlc}, {len(data)} data bytes"
                             f"{', CAN FD' if msg.is_fd else ''}; expected 8", spec.name)
        crc = frame_crc(frame_id, data)
        if crc != data[7]:
            raise FrameError("bad_crc", f"CRC 0x{data[7]:02X}, expected 0x{crc:02X}", spec.name)
        values = spec.message.decode_simple(bytes(data), decode_choices=False, scaling=True)
        counter = values.pop(COUNTER_SIGNAL)
        del values[CRC_SIGNAL]
        for sig in spec.signals:
            value = values[sig.name]
            if value < sig.lo or value > sig.hi:
                raise FrameError("out_of_range", f"{sig.name} = {value:g} outside "
                                 f"[{sig.minimum:g}, {sig.maximum:g}]", spec.name)
            if sig.choices is not None and value not in sig.choices:
                raise FrameError("out_of_range", f"{sig.name} = {value} has no label",
                                 spec.name)
        return Frame(spec.name, values, msg.timestamp, counter, frame_id)
