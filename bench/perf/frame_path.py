"""The frame work of one lock-step step, in one process: the fast paths against the reference.

One step carries the plant's SIM_TIME, TAM_SC, TAM_TETHER and EDT_HK, each followed by its
PLANT_AUTH, then edt-fsw's EDT_SWITCH_CMD (with its MAC), FSW_STATE_ANG, FSW_STATE_RATE,
FSW_PARAMS and FSW_HEALTH, the secured ones followed by their FSW_AUTH. This benchmark does,
per step, what the processes do with them, without the bus:

* encode every frame and every cryptographic PDU (its producer; MACs included);
* decode and verify them where they are received: edt-fsw the plant's 8, the plant edt-fsw's
  10, the recorder all 18 (decode, CRC, ranges, the MAC or the PDU's authenticator).

It times ``--steps`` such steps with a codec on the reference paths (``EDT_PERF_REFERENCE=1``:
cantools, ``hmac.new``) and with one on the fast paths (:mod:`protocols.fastcodec`,
:mod:`protocols.mac`), alternated ``--repeats`` times, and prints min and median µs per step
of each and their ratio, in this thread's CPU time (``time.thread_time``: the time the thread
is descheduled does not count), so the figures hold on a loaded machine;
it leaves out the syscalls, the receivers' bookkeeping and the physics (``lockstep_speed``
measures the whole loop).

usage:
  python -m bench.perf.frame_path [--steps 2000] [--repeats 7] [--json]
"""
from __future__ import annotations

import os
import statistics
import sys
import time

from bench.perf import figures
from protocols.codec import Codec
from protocols.fastpath import ENV

PLANT = (("SIM_TIME", {"SIM_TIME_MS": 0, "STEP": 0}),
         ("TAM_SC", {"BX": 21002.0, "BY": -3498.0, "BZ": 40000.0, "STATUS": 0}),
         ("TAM_TETHER", {"BX": 20900.0, "BY": -3600.0, "BZ": 40100.0, "STATUS": 0}),
         ("EDT_HK", {"CURRENT": 412.35, "SWITCH_STATE": 1, "WATCHDOG": 0, "CATHODE": 1,
                     "DEPLOYED_LEN": 1000.0}))
FSW = (("EDT_SWITCH_CMD", {"SWITCH_CMD": 1, "REASON": 2, "STEP": 0}),
       ("FSW_STATE_ANG", {"ALPHA": 0.1234567, "BETA": -0.2345678, "STEP": 0}),
       ("FSW_STATE_RATE", {"ALPHA_RATE": 0.00123456, "BETA_RATE": -0.00023456, "STEP": 0}),
       ("FSW_PARAMS", {"VT_TH": 1.5, "P_TH": 2.0, "MODE": 1, "GND_OVR": 0, "STEP": 0}),
       ("FSW_HEALTH", {"V_TILDE": 1.2345, "NIS": 3.45, "DIVERGED": 0, "RESETS": 0,
                       "TAM_SC_MISSING": 0, "TAM_TET_MISSING": 0, "CONVERGED": 1, "STEP": 0}))


def _codec(key: bytes, reference: bool) -> Codec:
    old = os.environ.get(ENV)
    os.environ[ENV] = "1" if reference else "0"
    try:
        return Codec(key=key)
    finally:
        if old is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = old


def _produce(codec: Codec, frames, k: int) -> list:
    """The messages of one producer's step ``k``: each frame, then its PDU if it has one."""
    out = []
    for name, values in frames:
        v = dict(values)
        if "STEP" in v:
            v["STEP"] = k
        if name == "SIM_TIME":
            v["SIM_TIME_MS"] = 1000 * k
        msg = codec.encode(name, **v)
        out.append(msg)
        if codec.secured_by(name):
            out.append(codec.crypto_pdu(msg, k))
    return out


def _receive(codec: Codec, msgs, k: int) -> int:
    """Decode and verify one receiver's messages of step ``k``; returns the verified count."""
    ok = 0
    last = None
    for msg in msgs:
        frame = codec.decode(msg)
        if codec.is_crypto_pdu(frame.name):
            ok += codec.verify_pdu(frame, last, k)
        elif codec.authenticated(frame.name):
            ok += codec.verify(frame, k)
        else:
            last = frame
    return ok


def step(codec: Codec, k: int) -> int:
    plant = _produce(codec, PLANT, k)
    fsw = _produce(codec, FSW, k)
    return _receive(codec, plant, k) + _receive(codec, fsw, k) + _receive(codec, plant + fsw, k)


def measure(steps: int, repeats: int) -> dict:
    key = os.urandom(32)
    codecs = {"reference": _codec(key, True), "fast": _codec(key, False)}
    expect = None
    times: dict[str, list[float]] = {m: [] for m in codecs}
    for _ in range(repeats):
        for mode, codec in codecs.items():
            t0 = time.thread_time()          # CPU time: a descheduled thread does not count
            verified = sum(step(codec, k) for k in range(steps))
            times[mode].append(1e6 * (time.thread_time() - t0) / steps)
            if expect is None:
                expect = verified
            if verified != expect or verified != steps * 2 * 9:
                raise SystemExit(f"error: {mode}: {verified} verifications, expected "
                                 f"{steps * 2 * 9}")
    out = {m: {"min_us": min(t), "median_us": statistics.median(t)} for m, t in times.items()}
    out["ratio_fast_to_reference_min"] = out["fast"]["min_us"] / out["reference"]["min_us"]
    return out


def _print(res: dict, args) -> None:
    print(f"frame work of one lock-step step (encode 18 messages, decode + verify 36), "
          f"{args.steps} steps x {args.repeats} repeats; load {os.getloadavg()[0]:.2f}")
    for mode in ("reference", "fast"):
        print(f"  {mode:<10} CPU min {res[mode]['min_us']:8.1f} us/step   median "
              f"{res[mode]['median_us']:8.1f} us/step")
    print(f"  fast / reference (min): x{res['ratio_fast_to_reference_min']:.2f}")


def main(argv=None) -> int:
    args = figures.count_and_repeats("bench.perf.frame_path", __doc__, argv, "steps", 2000,
                                     "steps per repeat", 7, "repeats per mode")
    if args is None:
        return 2
    res = measure(args.steps, args.repeats)
    return figures.show(res, args.json, lambda: _print(res, args))


if __name__ == "__main__":
    sys.exit(main())
