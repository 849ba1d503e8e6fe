"""Physical signal values against the DBC, and the bit fields of a frame's 8 bytes.

:func:`physical` is what :meth:`protocols.codec.Codec.encode` does with a value that is not a
plain number inside its signal's range: a label becomes its enum value, a wrapping signal
(``STEP``) is taken modulo 2**bits, NaN and a value outside the range are refused (or, with
``saturate``, clipped to it), an enum value without a label is refused; every refusal is a
:class:`protocols.dbc.FrameError` ``out_of_range`` that says which signal and why.
:func:`with_field` sets one Intel-order bit field (a MAC) in a frame's bytes.
"""
from __future__ import annotations

import math
from typing import Any

from protocols.dbc import WRAPPING_SIGNALS, FrameError, SignalSpec

__all__ = ["physical", "with_field"]


def physical(name: str, sig: SignalSpec, value: Any, saturate: bool) -> float | int:
    """The value of signal ``sig`` of frame ``name`` that cantools packs (module docstring)."""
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


def with_field(data: bytearray, field: tuple[int, int], value: int) -> bytearray:
    """``data`` with the Intel-order bit field (start bit, length) set to ``value``."""
    start, length = field
    bits = int.from_bytes(data, "little")
    mask = ((1 << length) - 1) << start
    bits = (bits & ~mask) | ((value << start) & mask)
    return bytearray(bits.to_bytes(len(data), "little"))
