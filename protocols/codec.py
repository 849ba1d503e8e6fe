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

import hmac
import operator
from pathlib import Path
from typing import Any

import can

from protocols import fastcodec, secoc
from protocols.dbc import (COUNTER_SIGNAL, CRC_SIGNAL, DBC_PATH, WRAPPING_SIGNALS, Frame,
                           FrameError, FrameSpec, SignalSpec, build_spec, load_database)
from protocols.e2e import RollingCounter, frame_crc, frame_crc_bytewise
from protocols.fastpath import reference
from protocols.mac import KeyedHmac
from protocols.reasons import (COUNTER_REASONS, DECODE_REASONS, REASON_TEXT, REJECT_REASONS,
                               UNJUDGED)
from protocols.values import physical, with_field

__all__ = ["Codec", "Frame", "FrameError", "FrameSpec", "SignalSpec", "load_database",
           "DBC_PATH", "COUNTER_SIGNAL", "CRC_SIGNAL", "WRAPPING_SIGNALS", "DECODE_REASONS",
           "COUNTER_REASONS", "REJECT_REASONS", "REASON_TEXT", "UNJUDGED"]


class Codec:
    """Encode/decode the bench frames of ``edt.dbc`` with the E2E counter and CRC.

    Parameters
    ----------
    dbc_path : path, optional
        Another DBC to use (tests); default ``protocols/edt.dbc``.
    key : bytes, optional
        The run's key for authenticated frames (:mod:`protocols.secoc`): encoding one needs
        it, and so does :meth:`verify`.

    Notes
    -----
    One ``Codec`` keeps one transmit counter per frame name: give each sending process its own
    instance. Decoding is stateless (it does not check MACs: :meth:`verify` does, with the
    freshness the receiver knows); the counter check lives in
    :class:`protocols.receiver.Receiver`.
    """

    def __init__(self, dbc_path: str | Path | None = None, key: bytes | None = None) -> None:
        self.db = load_database(dbc_path)
        self._key = bytes(key) if key is not None else None
        # Fast paths (protocols.fastpath): the keyed HMAC states, the per-frame layouts and
        # the two-byte CRC table, each the same bytes as its reference (hmac.new, cantools,
        # the bytewise CRC); the reference paths under EDT_PERF_REFERENCE=1 (benchmarks only).
        fast = not reference()
        self._mac_key = KeyedHmac(self._key) if fast and self._key is not None else self._key
        self._fast: dict[str, fastcodec.Layout | None] = {}
        self._crc = frame_crc if fast else frame_crc_bytewise
        self._inside: dict[str, object] = {}
        self._by_name: dict[str, FrameSpec] = {}
        self._by_id: dict[int, FrameSpec] = {}
        for message in self.db.messages:
            spec = build_spec(message)
            self._by_name[spec.name] = spec
            self._by_id[spec.frame_id] = spec
            self._fast[spec.name] = fastcodec.layout(message) if fast else None
            self._inside[spec.name] = fastcodec.range_check(
                spec.name, [(s.name, s.lo, s.hi, s.choices) for s in spec.signals]) \
                if fast else None
        self._tx = {name: RollingCounter(spec.counter_bits)
                    for name, spec in self._by_name.items()}
        self._signals = {name: {sig.name: sig for sig in spec.signals}
                         for name, spec in self._by_name.items()}
        # secured frame -> (its cryptographic PDU, LINK code); crypto PDU -> {code: frame}
        self._secured_by: dict[str, tuple[str, int]] = {}
        self._links: dict[str, dict[int, str]] = {}
        for spec in self._by_name.values():
            if {secoc.LINK_SIGNAL, secoc.AUTHENTICATOR_SIGNAL} <= spec.payload_names:
                labels = self.signal(spec.name, secoc.LINK_SIGNAL).labels
                self._links[spec.name] = {code: name for name, code in labels.items()}
                for name, code in labels.items():
                    self.spec(name)                      # a link names a frame of the DBC
                    self._secured_by[name] = (spec.name, code)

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

    @property
    def has_key(self) -> bool:
        """True when the codec can make and check MACs."""
        return self._key is not None

    def authenticated(self, name: str) -> bool:
        """True when frame ``name`` carries a MAC (:mod:`protocols.secoc`)."""
        return self.spec(name).mac_field is not None

    def secured_by(self, name: str) -> str | None:
        """The cryptographic PDU that authenticates frame ``name`` (None: it has none)."""
        pair = self._secured_by.get(name)
        return pair[0] if pair else None

    def is_crypto_pdu(self, name: str) -> bool:
        """True for a cryptographic PDU (``PLANT_AUTH``, ``FSW_AUTH``)."""
        return name in self._links

    def link_of(self, pdu: Frame) -> str:
        """The name of the frame a decoded cryptographic PDU authenticates."""
        return self._links[pdu.name][int(pdu.signals[secoc.LINK_SIGNAL])]

    def crypto_pdu(self, msg: can.Message, step: int) -> can.Message:
        """The cryptographic PDU of an authentic frame ``msg`` of step ``step`` (needs the key;
        :mod:`protocols.secoc`). Its own counter is the codec's."""
        spec = self._by_id.get(msg.arbitration_id)
        if spec is None or spec.name not in self._secured_by:
            raise FrameError("unknown_frame", f"ID 0x{msg.arbitration_id:03X} has no "
                             f"cryptographic PDU in edt.dbc")
        pdu_name, code = self._secured_by[spec.name]
        if self._key is None:
            raise FrameError("no_key", f"{spec.name} is authenticated ({pdu_name}): the codec "
                             f"needs the run's key (--key-file)", spec.name)
        bits = self.signal(pdu_name, secoc.AUTHENTICATOR_SIGNAL).bits
        tag = secoc.pdu_mac(self._mac_key, spec.frame_id, bytes(msg.data), int(step), bits)
        return self.encode(pdu_name, LINK=code, STEP=int(step), AUTHENTICATOR=tag)

    def verify_pdu(self, pdu: Frame, frame: Frame, freshness: int) -> bool:
        """True when cryptographic PDU ``pdu`` authenticates ``frame`` at step ``freshness``:
        it links that frame, its STEP is the step's low bits and its authenticator matches.
        False without a key."""
        if self._key is None or freshness < 0 or self.link_of(pdu) != frame.name:
            return False
        step_sig = self.signal(pdu.name, secoc.FRESHNESS_SIGNAL)
        if int(pdu.signals[secoc.FRESHNESS_SIGNAL]) != freshness % (1 << step_sig.bits):
            return False
        bits = self.signal(pdu.name, secoc.AUTHENTICATOR_SIGNAL).bits
        expected = secoc.pdu_mac(self._mac_key, frame.arbitration_id, frame.data, freshness,
                                 bits)
        width = (bits + 7) // 8
        return hmac.compare_digest(expected.to_bytes(width, "big"),
                                   int(pdu.signals[secoc.AUTHENTICATOR_SIGNAL]).to_bytes(width, "big"))

    def signal(self, name: str, signal: str) -> SignalSpec:
        """The :class:`SignalSpec` of one payload signal (raises FrameError if unknown)."""
        sig = self._signals.get(name, {}).get(signal)
        if sig is not None:
            return sig
        self.spec(name)                               # an unknown frame says so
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
            codec's rolling counter for this frame is used and advanced. An authenticated
            frame (:mod:`protocols.secoc`) gets its ``MAC`` from the codec's key with the
            full ``STEP`` given as freshness; a ``MAC`` given is sent as it is (tests, the
            injector).

        Returns
        -------
        can.Message
            Standard ID, DLC 8, CRC in byte 7.

        Raises
        ------
        FrameError
            ``unknown_frame``, ``missing_signal``, ``unknown_signal``, ``out_of_range``, or
            ``no_key`` (an authenticated frame and no key).
        """
        spec = self.spec(name)
        counter = signals.pop(COUNTER_SIGNAL, None)
        mac = signals.pop(secoc.MAC_SIGNAL, None) if spec.mac_field else None
        values = self._payload(spec, signals, saturate)
        values[COUNTER_SIGNAL] = self._next_counter(spec, counter)
        values[CRC_SIGNAL] = 0
        if spec.mac_field is not None:
            values[secoc.MAC_SIGNAL] = 0
        fast = self._fast[name]
        packed = fast.encode(values) if fast is not None else None
        if packed is None:      # not taken by the layout (or the reference path): cantools
            packed = spec.message.encode(values, scaling=True, padding=False, strict=False)
        data = bytearray(packed)
        if spec.mac_field is not None:
            if mac is None:
                mac = self._mac(spec, data, signals[secoc.FRESHNESS_SIGNAL])
            elif not (isinstance(mac, int) and 0 <= mac < 1 << spec.mac_field[1]):
                raise FrameError("out_of_range", f"MAC = {mac!r} is not a "
                                 f"{spec.mac_field[1]}-bit integer", name)
            data = with_field(data, spec.mac_field, mac)
        data[7] = self._crc(spec.frame_id, data)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, dlc=8,
                           data=data, timestamp=timestamp)

    def _payload(self, spec: FrameSpec, signals: dict[str, Any], saturate: bool
                 ) -> dict[str, Any]:
        """The payload signals as cantools values, checked (or clipped) against the DBC."""
        name = spec.name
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
                values[sig.name] = physical(name, sig, value, saturate)
        return values

    def _next_counter(self, spec: FrameSpec, counter: Any) -> int:
        """The codec's next counter, or the given one (checked; the codec continues from it)."""
        if counter is None:
            return self._tx[spec.name].next()
        modulus = 1 << spec.counter_bits
        given = counter
        try:  # int or numpy integer; not a float, bool or string
            counter = None if isinstance(given, bool) else operator.index(given)
        except TypeError:
            counter = None
        if counter is None or not 0 <= counter < modulus:
            raise FrameError("out_of_range", f"COUNTER = {given!r} is not an integer in "
                             f"0..{modulus - 1}", spec.name)
        self._tx[spec.name].set(counter)
        return counter

    def _mac(self, spec: FrameSpec, data: bytearray, step: Any) -> int:
        if self._key is None:
            raise FrameError("no_key", f"{spec.name} is authenticated (MAC): the codec needs the "
                             f"run's key (--key-file)", spec.name)
        try:  # as the field takes it (int(value) modulo 2**bits), but not wrapped
            freshness = int(step)
        except (TypeError, ValueError, OverflowError):
            raise FrameError("out_of_range", f"{secoc.FRESHNESS_SIGNAL} = {step!r} is not an "
                             f"integer step", spec.name) from None
        if freshness < 0:
            raise FrameError("out_of_range", f"{secoc.FRESHNESS_SIGNAL} = {step!r}: a step is "
                             f">= 0", spec.name)
        return secoc.mac(self._mac_key, spec.frame_id, bytes(data[:7]), freshness,
                         spec.mac_field[1])

    def verify(self, frame: Frame, freshness: int) -> bool:
        """True when an authenticated frame's MAC matches ``freshness`` (a full step);
        True for a frame without a MAC; False without a key."""
        spec = self.spec(frame.name)
        if spec.mac_field is None:
            return True
        if self._key is None or freshness < 0 or frame.mac is None:
            return False
        data = with_field(bytearray(frame.data), spec.mac_field, 0)
        expected = secoc.mac(self._mac_key, spec.frame_id, bytes(data[:7]), freshness,
                             spec.mac_field[1])
        width = (spec.mac_field[1] + 7) // 8
        return hmac.compare_digest(expected.to_bytes(width, "big"),
                                   int(frame.mac).to_bytes(width, "big"))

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
        crc = self._crc(frame_id, data)
        if crc != data[7]:
            raise FrameError("bad_crc", f"CRC 0x{data[7]:02X}, expected 0x{crc:02X}", spec.name)
        data = bytes(data)
        fast = self._fast[spec.name]
        values = fast.decode(data) if fast is not None else \
            spec.message.decode_simple(data, decode_choices=False, scaling=True)
        counter = values.pop(COUNTER_SIGNAL)
        del values[CRC_SIGNAL]
        mac = int(values.pop(secoc.MAC_SIGNAL)) if spec.mac_field is not None else None
        inside = self._inside[spec.name]
        if inside is not None and inside(values):
            return Frame(spec.name, values, msg.timestamp, counter, frame_id, data, mac)
        for sig in spec.signals:                       # which signal, and why (the reference)
            value = values[sig.name]
            if value < sig.lo or value > sig.hi:
                raise FrameError("out_of_range", f"{sig.name} = {value:g} outside "
                                 f"[{sig.minimum:g}, {sig.maximum:g}]", spec.name)
            if sig.choices is not None and value not in sig.choices:
                raise FrameError("out_of_range", f"{sig.name} = {value} has no label",
                                 spec.name)
        return Frame(spec.name, values, msg.timestamp, counter, frame_id, data, mac)

