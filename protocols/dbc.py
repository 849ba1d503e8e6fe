"""The bench DBC as the codec sees it: frame and signal facts, the decoded frame, the errors.

:func:`load_database` parses ``protocols/edt.dbc`` (once per path); :func:`build_spec` turns
each message into a :class:`FrameSpec` (its counter width, its payload signals' ranges, the
place of its MAC if it is authenticated, :mod:`protocols.secoc`). :class:`Frame` is what the
receive path hands out, :class:`FrameError` what it raises. :mod:`protocols.codec` encodes and
decodes with these.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import cantools

from protocols import secoc

DBC_PATH = Path(__file__).with_name("edt.dbc")

COUNTER_SIGNAL = "COUNTER"
CRC_SIGNAL = "CRC"
#: Signals carrying the low bits of a step number; encode takes them modulo 2**bits.
WRAPPING_SIGNALS = frozenset({"STEP"})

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
    data : bytes
        The 8 data bytes as received.
    mac : int or None
        The MAC of an authenticated frame (:mod:`protocols.secoc`), else None.
    """

    name: str
    signals: dict[str, Any]
    timestamp: float
    counter: int
    arbitration_id: int
    data: bytes = b""
    mac: int | None = None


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
    #: (start bit, length) of the MAC of an authenticated frame, else None.
    mac_field: tuple[int, int] | None = None


@lru_cache(maxsize=4)
def load_database(dbc_path: str | Path | None = None):
    """Parse the DBC once per path (cantools parsing costs milliseconds)."""
    path = Path(dbc_path) if dbc_path is not None else DBC_PATH
    try:
        return cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError:
        raise FrameError("dbc_not_found", f"DBC file not found: {path}") from None


def build_spec(message) -> FrameSpec:
    """The :class:`FrameSpec` of one cantools message (raises ValueError on a bad layout)."""
    signals = []
    counter_bits = 0
    mac_field = None
    for sig in message.signals:
        if sig.name == COUNTER_SIGNAL:
            counter_bits = sig.length
            continue
        if sig.name == secoc.MAC_SIGNAL:
            if sig.start + sig.length > 56 or sig.is_signed or sig.byte_order != "little_endian":
                raise ValueError(f"{message.name}: MAC must be an unsigned Intel signal in "
                                 f"bytes 0..6")
            mac_field = (sig.start, sig.length)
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
    if mac_field and not any(s.name == secoc.FRESHNESS_SIGNAL for s in signals):
        raise ValueError(f"{message.name}: an authenticated frame (MAC) needs a "
                         f"{secoc.FRESHNESS_SIGNAL} signal for its freshness")
    cycle = message.cycle_time
    return FrameSpec(
        name=message.name,
        frame_id=message.frame_id,
        message=message,
        counter_bits=counter_bits,
        cycle_time_s=cycle / 1000.0 if cycle else None,
        signals=tuple(signals),
        payload_names=frozenset(s.name for s in signals),
        mac_field=mac_field,
    )
