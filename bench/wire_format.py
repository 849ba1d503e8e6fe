"""The bus format's facts that the rest of the bench needs, read from the DBC through the codec.

``protocols/edt.dbc`` is the single source of truth for every scale (LSB) and range. The plant
core (:mod:`bench.plant`) imports no bus module and reads no file (docs/architecture.md), yet
its instruments deliver their readings in the frames' resolution and range, so that the
offline engines see what edt-fsw sees on the bus. The shell reads those facts here and hands
them in: :func:`sensor_config` is the one constructor of a bus-format sensor configuration.
"""
from __future__ import annotations

from functools import lru_cache

from bench.plant.sensors import ReadingFormat, SensorConfig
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


@lru_cache(maxsize=1)
def reading_format() -> ReadingFormat:
    """The resolution and range of the TAM and ammeter readings, as the frames carry them.

    The TAM range is symmetric: the largest magnitude both signs can carry (the int16's extra
    negative code, −65 536 nT, stays unused). The ammeter reads 0..max of ``EDT_HK.CURRENT``
    (mA in the DBC, A here).
    """
    codec = Codec()
    tam = [signal_spec(codec, f, a) for f in TAM_FRAMES for a in TAM_AXES]
    current = signal_spec(codec, "EDT_HK", "CURRENT")
    if current.minimum != 0.0:
        raise ValueError(f"edt.dbc: EDT_HK.CURRENT must start at 0 mA (got {current.minimum})")
    return ReadingFormat(tam_lsb_nt=tam_lsb_nt(codec),
                         tam_range_nt=min(min(-s.minimum, s.maximum) for s in tam),
                         current_lsb_a=current.scale / 1000.0,
                         current_range_a=current.maximum / 1000.0)


def sensor_config(**fields) -> SensorConfig:
    """A :class:`~bench.plant.sensors.SensorConfig` whose readings have the bus format
    (``fields`` as SensorConfig's: noise, biases, faults)."""
    return SensorConfig(reading=reading_format(), **fields)
