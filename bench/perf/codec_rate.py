"""Encode and decode rate of the bench codec per frame type, against raw cantools.

Usage::

    .venv/bin/python -m bench.perf.codec_rate [--n 20000] [--repeats 5] [--json]

For every frame of ``protocols/edt.dbc`` it times, over ``--n`` frames and ``--repeats``
repeats, ``Codec.encode`` (range checks, counter, cantools packing, CRC),
``Codec.decode`` (ID/DLC/CRC checks, cantools unpacking, range checks), the full receive path
``Receiver.feed`` (decode + counter check + bookkeeping) and, as the baseline, cantools'
``Message.encode`` / ``Message.decode`` of the same values. Rates are frames per second; the
table shows min and median over the repeats and the ratio codec / cantools (medians).
The bench needs 8 frames/s per direction at 1 Hz: the figures say how much room is left.
"""
from __future__ import annotations

import statistics
import sys
import time

from bench.perf import figures
from protocols.codec import Codec
from protocols.receiver import Receiver


def _values(codec: Codec, name: str) -> dict:
    """Mid-range values of every payload signal (labels for enums)."""
    values = {}
    for sig in codec.spec(name).signals:
        if sig.choices:
            values[sig.name] = min(sig.choices)
        else:
            values[sig.name] = 0.5 * (sig.minimum + sig.maximum) + 0.37 * sig.scale
    return values


def _rate(fn, n: int, repeats: int) -> tuple[float, float]:
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rates.append(n / (time.perf_counter() - t0))
    return min(rates), statistics.median(rates)


def measure(n: int, repeats: int) -> dict:
    from protocols.secoc import new_key

    codec = Codec(key=new_key())   # EDT_SWITCH_CMD is authenticated: its MAC is in the cost
    results = {}
    for name in codec.names:
        spec = codec.spec(name)
        values = _values(codec, name)
        msg = codec.encode(name, **values)
        raw_values = dict(values, COUNTER=1, CRC=0, **({"MAC": 0} if spec.mac_field else {}))
        data = bytes(msg.data)
        cm = spec.message

        # Receiver.feed needs a fresh counter each frame: a ring of 16 pre-encoded frames.
        ring = [codec.encode(name, **values) for _ in range(1 << spec.counter_bits)]
        rx = Receiver(codec)
        idx = [0]

        def feed():
            rx.feed(ring[idx[0] & (len(ring) - 1)])
            idx[0] += 1

        row = {
            "encode": _rate(lambda: codec.encode(name, **values), n, repeats),
            "decode": _rate(lambda: codec.decode(msg), n, repeats),
            "feed": _rate(feed, n, repeats),
            "cantools_encode": _rate(lambda: cm.encode(raw_values, strict=False), n, repeats),
            "cantools_decode": _rate(lambda: cm.decode(data, decode_choices=False), n, repeats),
        }
        assert rx.rejected_total == 0, rx.stats()
        results[name] = {k: {"min": round(v[0]), "median": round(v[1])} for k, v in row.items()}
        results[name]["encode_vs_cantools"] = round(row["encode"][1] / row["cantools_encode"][1], 3)
        results[name]["decode_vs_cantools"] = round(row["decode"][1] / row["cantools_decode"][1], 3)
    return results


def _print(res: dict, args) -> None:
    print(f"frames/s over {args.n} frames x {args.repeats} repeats (min / median); "
          f"ratio = codec median / cantools median")
    hdr = (f"{'frame':<15} {'encode':>17} {'decode':>17} {'Receiver.feed':>17} "
           f"{'cantools enc':>17} {'cantools dec':>17} {'enc ratio':>9} {'dec ratio':>9}")
    print(hdr)
    print("-" * len(hdr))
    for name, r in res.items():
        cells = [f"{r[k]['min'] / 1e3:7.1f}k /{r[k]['median'] / 1e3:7.1f}k"
                 for k in ("encode", "decode", "feed", "cantools_encode", "cantools_decode")]
        print(f"{name:<15} " + " ".join(f"{c:>17}" for c in cells) +
              f" {r['encode_vs_cantools']:>9.2f} {r['decode_vs_cantools']:>9.2f}")


def main(argv: list[str] | None = None) -> int:
    args = figures.count_and_repeats("bench.perf.codec_rate", __doc__, argv, "n", 20000,
                                     "frames per repeat", 5, "repeats")
    if args is None:
        return 2
    res = measure(args.n, args.repeats)
    return figures.show({"n": args.n, "repeats": args.repeats, "frames_per_s": res}, args.json,
                        lambda: _print(res, args))


if __name__ == "__main__":
    sys.exit(main())
