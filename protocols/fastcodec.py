"""Per-frame layouts precompiled from the DBC: cantools' packing without cantools in the hot path.

For every message of ``edt.dbc`` whose signals are all integer, Intel (little-endian) signals
with one of cantools' three numeric conversions (identity, integer-linear, linear; an enum's
value table is a linear one underneath), :func:`layout` builds a :class:`Layout` that packs
and unpacks the 8 bytes with integer shifts and masks, the same arithmetic as cantools 45.1:

* encode, per signal: ``raw = round(value)`` (identity), ``divmod`` then ``round`` (integer
  scale and offset), ``round((value - offset) / scale)`` (linear); unused bits 0
  (``padding=False``); raw values outside the signal's width are not packed here;
* decode, per signal: ``raw`` (identity), ``raw * scale + offset`` (the others), signed
  signals sign-extended: the same numbers and the same types (int or float) in the same
  order as ``Message.decode_simple(data, decode_choices=False, scaling=True)``.

Anything a layout does not take -- a value that is not a plain ``int``/``float``, a raw value
outside its width, a message with a float, big-endian or multiplexed signal -- returns
``None`` from :meth:`Layout.encode` (or no layout at all) and the codec uses cantools, so the
behaviour (bytes or exception) stays cantools' own. ``hil_tests/test_fastcodec.py`` checks the
layouts byte for byte and value for value against cantools on random frames of every message.
``EDT_PERF_REFERENCE=1`` (:mod:`protocols.fastpath`, benchmarks only) turns them off.
"""
from __future__ import annotations

from typing import Any

from cantools.database.conversion import (IdentityConversion, LinearConversion,
                                          LinearIntegerConversion, NamedSignalConversion)

IDENTITY, LINEAR_INT, LINEAR = 0, 1, 2


def _kind(conversion) -> tuple[int, Any, Any] | None:
    """(kind, scale, offset) of a cantools conversion, or None when not one of ours."""
    if isinstance(conversion, NamedSignalConversion):
        conversion = conversion._conversion          # the numeric conversion underneath
    if getattr(conversion, "is_float", False):
        return None
    if type(conversion) is IdentityConversion:
        return IDENTITY, 1, 0
    if type(conversion) is LinearIntegerConversion:
        return LINEAR_INT, conversion.scale, conversion.offset
    if type(conversion) is LinearConversion:
        return LINEAR, conversion.scale, conversion.offset
    return None


class Layout:
    """The precompiled layout of one message (see the module docstring).

    Attributes
    ----------
    encode : callable
        ``encode(values) -> bytes | None``: the data bytes of ``values`` (every signal's
        physical value), or None: not taken here (the caller encodes with cantools).
    decode : callable
        ``decode(data) -> dict``: the physical values of ``data`` (``len(data) == length``),
        in the DBC's order.
    source : str
        The Python source both were compiled from (for reading, and for the tests).
    """

    __slots__ = ("name", "length", "names", "encode", "decode", "source")

    def __init__(self, name: str, length: int, signals: tuple) -> None:
        self.name = name
        self.length = length
        self.names = tuple(s[0] for s in signals)
        self.source = _source(length, signals)
        scope = _compiled(name, self.source)
        self.encode, self.decode = scope["encode"], scope["decode"]


_COMPILED: dict[str, dict] = {}


def _compiled(name: str, source: str) -> dict:
    """The functions compiled from ``source``, once per process (every Codec shares them:
    they keep no state)."""
    scope = _COMPILED.get(source)
    if scope is None:
        scope = {}
        exec(compile(source, f"<fastcodec {name}>", "exec"), scope)  # noqa: S102 - our source
        _COMPILED[source] = scope
    return scope


def range_check(name: str, checks) -> Any:
    """``inside(values) -> bool``, compiled: True when every signal of ``checks`` ((signal,
    lo, hi, choices or None) each) lies in ``[lo, hi]`` and, for an enum, in its choices.
    False sends the caller to its own signal-by-signal check, which says what is wrong."""
    terms = []
    for sig, lo, hi, choices in checks:
        x = f"v[{sig!r}]"
        terms.append(f"{float(lo)!r} <= {x} <= {float(hi)!r}")
        if choices is not None:     # a set display of constants: one frozenset, made once
            values = ", ".join(str(c) for c in sorted(int(c) for c in choices))
            terms.append(f"{x} in {{{values}}}")
    source = "def inside(v):\n    return " + (" and ".join(terms) or "True") + "\n"
    return _compiled(name, source)["inside"]


def _source(length: int, signals: tuple) -> str:
    """Straight-line encode/decode functions for one message's signals.

    ``signals``: (name, start, length, signed, kind, scale, offset) per signal; the numbers
    are written with ``repr`` so that the compiled arithmetic is cantools' to the bit.
    """
    enc = ["def encode(v):", "    bits = 0", "    try:"]
    dec = ["def decode(data):", "    bits = int.from_bytes(data, 'little')", "    return {"]
    pre = []
    for i, (name, start, n, signed, kind, scale, offset) in enumerate(signals):
        mask = (1 << n) - 1
        lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed else (0, mask)
        enc += [f"        x = v[{name!r}]",
                "        if type(x) is not int and type(x) is not float:",
                "            return None"]
        if kind == IDENTITY:
            enc.append("        r = round(x)")
        elif kind == LINEAR_INT:
            enc += [f"        r = x - {offset!r}",
                    f"        q, m = divmod(r, {scale!r})",
                    f"        r = round(q if m == 0 else r / {scale!r})"]
        else:
            enc.append(f"        r = round((x - {offset!r}) / {scale!r})")
        enc += [f"        if r < {lo} or r > {hi}:", "            return None",
                f"        bits |= (r & {mask:#x}) << {start}"]
        raw = f"((bits >> {start}) & {mask:#x})"
        if signed:
            pre.append(f"    r{i} = {raw}")
            pre.append(f"    if r{i} & {1 << (n - 1):#x}:")
            pre.append(f"        r{i} -= {1 << n:#x}")
            raw = f"r{i}"
        dec.append(f"        {name!r}: {raw}," if kind == IDENTITY else
                   f"        {name!r}: {raw} * {scale!r} + {offset!r},")
    enc += ["    except (ArithmeticError, LookupError, ValueError, TypeError):",
            "        return None  # cantools says what is wrong",
            f"    return bits.to_bytes({length}, 'little')"]
    dec = dec[:2] + pre + dec[2:] + ["    }"]
    return "\n".join(enc + [""] + dec) + "\n"


def layout(message) -> Layout | None:
    """The :class:`Layout` of a cantools message, or None when it has a signal we do not take."""
    if getattr(message, "is_container", False) or message.is_multiplexed():
        return None
    signals = []
    for sig in message.signals:
        kind = _kind(sig.conversion)
        if kind is None or sig.byte_order != "little_endian" or sig.is_multiplexer or \
                sig.multiplexer_ids or sig.start + sig.length > 8 * message.length:
            return None
        signals.append((sig.name, sig.start, sig.length, bool(sig.is_signed), *kind))
    return Layout(message.name, message.length, tuple(signals))


__all__ = ["Layout", "layout"]
