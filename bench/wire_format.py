"""The bus format's facts that the rest of the bench needs, read from the DBC through the codec.

``protocols/edt.dbc`` is the single source of truth for every scale (LSB) and range. The plant
core (:mod:`bench.plant`) imports no bus module and reads no file (docs/architecture.md), yet
its instruments deliver their readings in the frames' resolution and range, so that the
offline engines see what edt-fsw sees on the bus. The shell reads those facts here and hands
them in (:func:`reading_format` → ``SensorConfig(reading=...)``).
"""
from __future__ import annotations

from protocols.codec import Codec, FrameError, SignalSpec

TAM_FRAMES = ("TAM_SC", "TAM_TETHER")
TAM_AXES = ("BX", "BY", "BZ")


def signal_spec(codec: Codec, frame: str, signal: str) -> SignalSpec:
    """The DBC facts (scale, minimum, maximum in the DBC's units) of one payload signal."""
    for sig in codec.spec(frame).signals:
        if sig.name == signal:
            return sig
    raise FrameError("unknown_signal", f"{frame} has no signal {signal!r}", frame)


def tam_lsb_nt(codec: Codec) -> float:
    """The TAM frames' field resolution (nT), the same for every axis of both frames."""
    scales = {signal_spec(codec, f, a).scale for f in TAM_FRAMES for a in TAM_AXES}
    if len(scales) != 1:
        raise ValueError(f"edt.dbc: the TAM axes have different scales {sorted(scales)}")
    return scales.pop()
