"""Generate ``docs/protocol.md`` from ``protocols/edt.dbc`` (the DBC is the source of truth).

Usage::

    python -m protocols.docgen > docs/protocol.md

A test (``hil_tests/test_protocol_docs.py``) fails when the committed file differs from what
this module produces, so the docs cannot drift from the DBC.
"""
from __future__ import annotations

import sys

from protocols import secoc, udp_host
from protocols.codec import CRC_SIGNAL, COUNTER_SIGNAL, REASON_TEXT, REJECT_REASONS, Codec
from protocols.e2e import (AUTOSAR_CRC8_VECTORS, CRC8_INIT, CRC8_POLY, CRC8_XOROUT,
                           crc8_sae_j1850, default_max_delta)

# A worked example frame per the docs (values chosen to be easy to follow by hand).
EXAMPLE = ("TAM_SC", {"BX": 1000, "BY": -2, "BZ": 65534, "STATUS": 1, "COUNTER": 3})
# The MAC example: a key anyone can type (bytes 00 01 .. 1F), a command of step 70000.
MAC_EXAMPLE_KEY = bytes(range(32))
MAC_EXAMPLE = ("EDT_SWITCH_CMD", {"SWITCH_CMD": 0, "REASON": 2, "STEP": 70000, "COUNTER": 7})


def _num(x: float) -> str:
    """A DBC number as written: integers without a decimal point, others to 10 digits."""
    if float(x).is_integer():
        return str(int(x))
    return f"{x:.10g}"


def _type(sig) -> str:
    base = "int" if sig.is_signed else "uint"
    return f"{base}{sig.length}"


def _bytes_span(sig) -> str:
    first, last = sig.start, sig.start + sig.length - 1
    return f"{first // 8}.{first % 8} – {last // 8}.{last % 8}"


def _values(sig) -> str:
    if not sig.choices:
        return ""
    return ", ".join(f"{int(k)} {v}" for k, v in sig.choices.items())


def _bit_map(message) -> list[str]:
    """Rows ``| byte | bits 7..0 |`` naming which signal bits sit where (Intel order)."""
    owner: list[tuple[str, int] | None] = [None] * 64
    for sig in message.signals:
        for i in range(sig.length):
            owner[sig.start + i] = (sig.name, i)
    rows = ["| byte | bits 7 → 0 |", "|---:|---|"]
    for byte in range(8):
        parts = []
        bit = 7
        while bit >= 0:
            cur = owner[byte * 8 + bit]
            hi = bit
            while bit - 1 >= 0 and ((owner[byte * 8 + bit - 1] is None and cur is None) or (
                    cur is not None and owner[byte * 8 + bit - 1] is not None
                    and owner[byte * 8 + bit - 1][0] == cur[0])):
                bit -= 1
            lo = bit
            span = f"{hi}" if hi == lo else f"{hi}..{lo}"
            if cur is None:
                parts.append(f"{span}: unused (0)")
            else:
                top = owner[byte * 8 + hi][1]
                low = owner[byte * 8 + lo][1]
                field = f"[{top}]" if top == low else f"[{top}:{low}]"
                parts.append(f"{span}: `{cur[0]}{field}`")
            bit -= 1
        rows.append(f"| {byte} | " + " · ".join(parts) + " |")
    return rows


def _frame_section(codec: Codec, message) -> list[str]:
    spec = codec.spec(message.name)
    cycle = f"{message.cycle_time} ms" if message.cycle_time else "event"
    lines = [f"### 0x{message.frame_id:03X} `{message.name}`", ""]
    if message.comment:
        lines += [message.comment, ""]
    lines += [
        f"ID 0x{message.frame_id:03X} ({message.frame_id}), standard; DLC {message.length}; "
        f"cycle {cycle}; sender {', '.join(message.senders) or '—'}; "
        f"counter {spec.counter_bits} bit.",
        "",
        "| signal | start bit | byte.bit span | type | scale | offset | unit | range | values "
        "| description |",
        "|---|---:|---|---|---:|---:|---|---|---|---|",
    ]
    for sig in message.signals:
        rng = f"{_num(sig.minimum)} … {_num(sig.maximum)}" if sig.minimum is not None else ""
        lines.append(
            f"| `{sig.name}` | {sig.start} | {_bytes_span(sig)} | {_type(sig)} | "
            f"{_num(sig.scale)} | {_num(sig.offset)} | {sig.unit or ''} | {rng} | "
            f"{_values(sig)} | {(sig.comment or '').replace('|', '/')} |")
    lines += [""] + _bit_map(message) + [""]
    return lines


def generate(codec: Codec | None = None) -> str:
    """Return the full text of ``docs/protocol.md``."""
    codec = codec if codec is not None else Codec()
    messages = sorted(codec.db.messages, key=lambda m: m.frame_id)
    out = _intro() + _frame_table(codec, messages) + ["", "## Frame layouts", ""]
    for m in messages:
        out += _frame_section(codec, m)
    out += _e2e_section() + _counter_section() + _secoc_section(codec) + \
        _crypto_pdu_section(codec) + _plausibility_section() + _reasons_section() + _bus_section()
    return "\n".join(out)


def _intro() -> list[str]:
    return [
        "# The bench CAN protocol",
        "",
        "<!-- Generated from protocols/edt.dbc by `python -m protocols.docgen > "
        "docs/protocol.md`. Do not edit by hand: hil_tests/test_protocol_docs.py fails when "
        "this file and the DBC disagree. -->",
        "",
        "The single source of truth is `protocols/edt.dbc`; `protocols.codec.Codec` encodes and "
        "decodes with cantools and adds the end-to-end counter and CRC; "
        "`protocols.receiver.Receiver` is the receive path that checks and counts.",
        "",
        "## Conventions",
        "",
        "- Classical CAN, standard 11-bit IDs, 8 data bytes in every frame.",
        "- Signals are little-endian (Intel). *Start bit* counts from bit 0 = least significant "
        "bit of byte 0 up to bit 63 = most significant bit of byte 7; a signal occupies start "
        "bit … start bit + length − 1. *byte.bit* = start bit // 8 . start bit % 8.",
        "- Physical value = raw × scale + offset, in the unit shown. Encoders round to the "
        "nearest raw value; `STEP` signals carry the low 16 bits of a step number.",
        "- Every frame ends with `COUNTER` and `CRC` (byte 7). Unused bits are sent as 0 and "
        "are covered by the CRC.",
        "- Lower ID wins arbitration: `EDT_SWITCH_CMD` has the lowest ID on the bus.",
        "",
    ]


def _frame_table(codec: Codec, messages) -> list[str]:
    out = ["## Frames", "",
           "| ID | name | sender | cycle | counter | payload signals | description |",
           "|---|---|---|---|---|---|---|"]
    for m in messages:
        payload = ", ".join(f"`{s.name}`" for s in m.signals
                            if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL))
        out.append(f"| 0x{m.frame_id:03X} | `{m.name}` | {', '.join(m.senders)} | "
                   f"{f'{m.cycle_time} ms' if m.cycle_time else 'event'} | "
                   f"{codec.spec(m.name).counter_bits} bit | {payload} | "
                   f"{m.comment or ''} |")
    return out


def _e2e_section() -> list[str]:
    name, values = EXAMPLE
    msg = Codec().encode(name, **values)
    fid = msg.arbitration_id
    crc_input = bytes([fid & 0xFF, fid >> 8]) + bytes(msg.data[:7])
    args = ", ".join(f"{k}={v}" for k, v in values.items())
    out = [
        "## End-to-end protection (E2E)",
        "",
        "In the style of AUTOSAR E2E profile 1 with Data ID mode \"both bytes\":",
        "",
        "| item | value |",
        "|---|---|",
        "| CRC | CRC-8 SAE-J1850 (reveng `CRC-8/SAE-J1850`, AUTOSAR `Crc_CalculateCRC8`) |",
        f"| polynomial | 0x{CRC8_POLY:02X} (x⁸ + x⁴ + x³ + x² + 1), MSB first, no reflection |",
        f"| initial value | 0x{CRC8_INIT:02X} |",
        f"| final XOR | 0x{CRC8_XOROUT:02X} |",
        f"| check value | CRC(\"123456789\") = 0x{crc8_sae_j1850(b'123456789'):02X} |",
        "| CRC input | ID low byte, ID high byte (the 11-bit ID as Data ID), then data bytes 0..6 |",
        "| CRC position | byte 7 (bits 56..63) |",
        "| counter | rolling, +1 per transmitted frame of that ID, wraps to 0: 4 bit (0..15), "
        "8 bit (0..255) in `EDT_SWITCH_CMD` |",
        "",
        "AUTOSAR CRC library test vectors for this CRC (the unit tests check each):",
        "",
        "| input bytes | CRC |",
        "|---|---|",
    ]
    out += [f"| `{data.hex(' ').upper()}` | 0x{crc:02X} |" for data, crc in AUTOSAR_CRC8_VECTORS]
    return out + [
        "",
        f"Worked example: `Codec().encode(\"{name}\", {args})` gives ID 0x{fid:03X} and data "
        f"`{bytes(msg.data).hex(' ').upper()}`; the CRC input is "
        f"`{crc_input.hex(' ').upper()}`.",
        "",
    ]


def _counter_section() -> list[str]:
    return [
        "### Receiver counter check",
        "",
        "delta = (received counter − last accepted counter) mod 2^bits; the tolerated gap is "
        f"{default_max_delta(4)} for 4-bit and {default_max_delta(8)} for 8-bit counters "
        "(half the circle minus one; `Receiver(max_delta=...)` changes it).",
        "",
        "| delta | meaning | action |",
        "|---|---|---|",
        "| first frame of an ID | no history | accept |",
        "| 1 | the next frame | accept |",
        "| 2 … max | delta − 1 frames lost | accept; count in `gaps` and `lost_frames` |",
        "| 0 | the same frame again | reject: `counter_repeat` |",
        "| > max | late / out of order, or a gap too long to tell | reject: `counter_jump`; "
        "the next frame that follows the rejected one re-synchronises (`resyncs`) |",
        "",
    ]


def _secoc_section(codec: Codec) -> list[str]:
    auth = [m.name for m in sorted(codec.db.messages, key=lambda m: m.frame_id)
            if codec.authenticated(m.name)]
    name, values = MAC_EXAMPLE
    example = Codec(key=MAC_EXAMPLE_KEY)
    msg = example.encode(name, **values)
    start, bits = example.spec(name).mac_field
    mac = (int.from_bytes(bytes(msg.data), "little") >> start) & ((1 << bits) - 1)
    args = ", ".join(f"{k}={v}" for k, v in values.items())
    return [
        "## Authenticated frames (SecOC style)",
        "",
        f"Authenticated: {', '.join(f'`{n}`' for n in auth)}. A frame opts in by carrying a "
        f"signal named `{secoc.MAC_SIGNAL}` (unsigned, in bytes 0..6) and a "
        f"`{secoc.FRESHNESS_SIGNAL}` signal; the codec then computes the MAC on encode and "
        "`Codec.verify` checks it; the receiver rejects a failing frame as `bad_mac` before its "
        "counter is looked at. A new authenticated frame (e.g. a ground command) needs nothing "
        "but those two signals in its `BO_`.",
        "",
        "| item | value |",
        "|---|---|",
        "| MAC | HMAC-SHA256, truncated to the MAC signal's length (the first bits of the tag, "
        "big-endian) |",
        f"| MAC input | `{secoc.LABEL.decode()}` ‖ ID (2 bytes, little-endian) ‖ data bytes "
        "0..6 with the MAC field 0 (the counter is covered) ‖ freshness (8 bytes, "
        "little-endian) |",
        "| freshness | the full step number; the frame carries its low bits in `STEP`, the "
        "receiver rebuilds the full value from its own step (nearest at or before it) |",
        "| CRC | computed after the MAC, over it too |",
        f"| key | {secoc.KEY_BYTES} random bytes per run, a file of mode 0600 holding 64 hex "
        "digits (`python -m protocols.secoc new-key FILE`; `edt-bench run` makes one per run "
        "and removes it after); never logged |",
        "",
        f"Worked example, key 00 01 02 … 1F: `encode(\"{name}\", {args})` gives data "
        f"`{bytes(msg.data).hex(' ').upper()}`, MAC 0x{mac:0{bits // 4}X} (bits {start}.."
        f"{start + bits - 1}).",
        "",
    ]


def _crypto_pdu_section(codec: Codec) -> list[str]:
    pdus = [m.name for m in sorted(codec.db.messages, key=lambda m: m.frame_id)
            if codec.is_crypto_pdu(m.name)]
    rows = [f"| `{pdu}` | {', '.join(f'`{n}`' for n in codec.names if codec.secured_by(n) == pdu)}"
            f" |" for pdu in pdus]
    example = Codec(key=MAC_EXAMPLE_KEY)
    tam = example.encode("TAM_SC", BX=1000, BY=-2, BZ=65534, STATUS=0, COUNTER=3)
    pdu = example.decode(example.crypto_pdu(tam, 70000))
    return [
        "## Cryptographic PDUs (SecOC secured I-PDU collection)",
        "",
        "The frames without room for a MAC (the measurements keep the flight TAM layout) travel "
        "unchanged, each followed by a cryptographic PDU of its transmitter "
        "(`protocols/secured.py`); a receiver holds the frame until a PDU verifies it, and uses, "
        "stores or records only verified ones (edt-fsw, the plant and the recorder share one "
        "holding pen, `HoldingPen`, for the rules below):",
        "",
        "| cryptographic PDU | authenticates |",
        "|---|---|",
        *rows,
        "",
        "| item | value |",
        "|---|---|",
        f"| `{secoc.LINK_SIGNAL}` | message linker: which frame (the value table above) |",
        f"| `{secoc.FRESHNESS_SIGNAL}` | the frame's step, low 8 bits (truncated freshness); the "
        "receiver resolves the full step from its own (nearest at or before its reference) |",
        f"| `{secoc.AUTHENTICATOR_SIGNAL}` | HMAC-SHA256 truncated to 40 bits (the first bits of "
        "the tag, big-endian) |",
        f"| input | `{secoc.PDU_LABEL.decode()}` ‖ the frame's ID (2 bytes, little-endian) ‖ DLC "
        "‖ its 8 data bytes as sent (counter and CRC included) ‖ freshness (8 bytes, "
        "little-endian) |",
        "| order | right after its frame; one per frame, so a lost or corrupted frame loses "
        "only itself |",
        "| receiver | a PDU verifies the first held frame of its link whose MAC matches; the "
        "frames of that link held before it are `bad_mac` (unless the receiver's queue "
        "overflowed: then loss), and so is a plant frame that no PDU verified within a step "
        "(an edt-fsw frame is then lost, `timed_out`: it may have stopped between the two); "
        "a PDU "
        "that verifies none of the held frames is `bad_mac`; one with no frame held (its frame "
        "was lost or corrupted) is only counted (`unlinked`, and as a lost PDU). The PDU's "
        "own counter is not checked: the step in its MAC rules out a repeat |",
        "",
        "Worked example, key 00 01 02 … 1F: `encode(\"TAM_SC\", BX=1000, BY=-2, BZ=65534, "
        f"STATUS=0, COUNTER=3)` (data `{bytes(tam.data).hex(' ').upper()}`) at step 70000 gets "
        f"the PDU `{pdu.name}` with data `{bytes(pdu.data).hex(' ').upper()}`: LINK "
        f"{pdu.signals['LINK']}, STEP {pdu.signals['STEP']} (70000 mod 256), AUTHENTICATOR "
        f"0x{pdu.signals['AUTHENTICATOR']:010X}.",
        "",
    ]


def _plausibility_section() -> list[str]:
    return [
        "## Plausibility on receive",
        "",
        "No single frame can move a node's state out of what it can know. Each node rejects "
        "(`implausible`) and counts:",
        "",
        "| node | rule |",
        "|---|---|",
        "| every node | a frame under an ID it produces (the DBC's transmitter) is `foreign`: a "
        "bus object never hears its own frames, so another node sent it |",
        "| edt-fsw | a cycle starts only on a `SIM_TIME` its `PLANT_AUTH` verified, which must "
        "be the next step (time = step × period, the next step or up to 7 ahead after a loss, "
        "step 0 again during the start-up handshake); `TAM_SC`/`TAM_TETHER`/`EDT_HK` verified "
        "for that step, once (an older step's, delayed or reordered, is implausible); "
        "`GND_CMD` only when its step (8 low bits, resolved at or before the current step) is "
        "at most 32 steps old, once per step, with a `VALUE` its `PARAM` allows "
        "(`protocols/ground_cmd.py`) |",
        "| plant | `EDT_SWITCH_CMD` applied only when it answers a step the plant emitted, "
        "once, and a newer one than the last applied (late answers are counted; an authentic "
        "answer to the next step, which edt-fsw could give only for a SIM_TIME the plant had "
        "not emitted yet -- it authenticates them, so this is defence in depth -- is held until "
        "that step is emitted and counted as implausible); `GND_CMD` "
        "only for a step it emitted, once; "
        "`FSW_STATE_*`/`FSW_HEALTH` verified by their `FSW_AUTH`, then stored only for the "
        "current step, once (a contested row is cleared); `FSW_PARAMS` verified by its "
        "`FSW_AUTH`, for a step it emitted, once |",
        "| GND node | `SIM_TIME` only once its `PLANT_AUTH` verifies it, then the next step; "
        "`FSW_PARAMS` (the parameter table it answers the ground station from) only once its "
        "`FSW_AUTH` verifies it, at the step its 16-bit `STEP` names (resolved at or before "
        "one past the node's step), and not older than the last one taken (a replay); the "
        "forged, unverified and replayed ones are counted in `gnd_node.fsw_params` "
        "(`bench/loop/ground/node.py`) |",
        "| recorder | all of the above for the whole bus, plus frames faster than their cycle "
        "(`too_fast`), unknown IDs; only frames that passed are recorded (`bus.log`, a secured "
        "frame with its PDU after it), the others go to `bus_rejected.log` |",
        "",
    ]


def _reasons_section() -> list[str]:
    out = [
        "## Reject reasons",
        "",
        "A rejected frame is never returned by `Receiver.feed`, so it is never used as a "
        "measurement. The checks run in this order; the first failing one names the reason.",
        "",
        "| reason | the frame is |",
        "|---|---|",
    ]
    return out + [f"| `{reason}` | {REASON_TEXT[reason]} |" for reason in REJECT_REASONS] + [""]


def _bus_section() -> list[str]:
    return [
        "## Bus selection",
        "",
        "`protocols.bus.add_bus_arguments` adds python-can's options (`-i/--interface`, "
        "`-c/--channel`, `-b/--bitrate`, `--bus-kwargs KEY=VALUE`); `open_bus` resolves them "
        "with this precedence and prints one line saying which bus and why:",
        "",
        "1. command-line flags (or keyword arguments);",
        "2. environment: `CAN_INTERFACE`, `CAN_CHANNEL`, `CAN_BITRATE`, `CAN_CONFIG` (JSON);",
        "3. python-can configuration: the `can.rc` dict, then `~/can.conf`, `/etc/can.conf`, "
        "`~/.can`, `~/.canrc`;",
        "4. default: `socketcan` on `vcan0` when `/sys/class/net/vcan0` exists, otherwise "
        f"`udp_host` on group `{udp_host.DEFAULT_GROUP}`, port {udp_host.DEFAULT_PORT}. A channel "
        "given without an interface means `udp_host` if it is an IP address, else `socketcan`.",
        "",
        "`udp_host` (`protocols/udp_host.py`, registered with python-can as the `can.interface` "
        "entry point `udp_host`) is host-only: IPv4 multicast sent on loopback with hop limit 0, "
        "received on a socket bound to the group (not the wildcard address) that joined it on "
        "loopback only and drops any datagram that did not arrive on loopback. Spanning hosts "
        "is an explicit opt-in, `--bus-kwargs scope=lan [hop_limit=N]`, and every process "
        "prints the scope in its bus line. python-can's own `udp_multicast` (wildcard bind, "
        "groups routed onto the LAN) is refused unless `scope=lan` is given with it.",
        "",
        "A `udp_host` datagram carries one frame, or a batch of 2 to 16 classical 8-byte frames "
        "back to back (docs/icd.md 2.2: lock-step runs with `--bus-kwargs batch=1`), each "
        "decoded and checked on its own, in order; a batch lost is one drop of `SO_RXQ_OVFL`. "
        "`udp_host` gives no delivery or ordering guarantee; like SocketCAN, a bus object never "
        "hears its own frames (it recognises its own datagrams by their source address), so a "
        "node that receives a frame under one of its own IDs knows another node sent it.",
        "",
    ]


def main() -> int:
    sys.stdout.write(generate())
    return 0


if __name__ == "__main__":
    sys.exit(main())
