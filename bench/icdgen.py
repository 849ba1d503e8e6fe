"""The generated parts of ``docs/icd.md`` (the interface control document) from ``protocols/edt.dbc``.

``docs/icd.md`` is prose written by hand with blocks generated from the DBC and the bench's
settings between markers::

    <!-- generated:NAME (python -m bench.icdgen --write docs/icd.md) -->
    ...
    <!-- /generated:NAME -->

:func:`refresh` replaces every block's body with what :data:`BLOCKS` makes now;
``hil_tests/test_icd_docs.py`` fails when the committed file differs from its refresh, so the
frame tables, the worked example in bytes and the timing figures cannot drift from the code.

Usage::

    python -m bench.icdgen --write docs/icd.md     # regenerate the blocks in place
    python -m bench.icdgen --check docs/icd.md     # exit 1 when they are stale
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import re
import sys
from pathlib import Path

from protocols import secoc
from protocols.codec import Codec
from protocols.docgen import MAC_EXAMPLE_KEY, _frame_section, _num

#: What a flight software does with each frame of the DBC (the ICD's policy; a new frame of
#: the DBC must be given a role here: the test of the ICD fails until it is), by direction.
SENDS = {
    "EDT_SWITCH_CMD": "**mandatory**: the answer to every SIM_TIME (ICD 6)",
    "FSW_STATE_ANG": "optional: estimate angles (ICD 10)",
    "FSW_STATE_RATE": "optional: estimate rates (ICD 10)",
    "FSW_HEALTH": "optional: filter health, CONVERGED (ICD 10)",
    "FSW_PARAMS": "optional: the ground parameters in use (ICD 10, 11)",
    "FSW_AUTH": "mandatory after each optional frame sent (ICD 7.3)",
}
RECEIVES = {
    "SIM_TIME": "**must use**: the step clock; answer each one (ICD 6)",
    "PLANT_AUTH": "**must use**: authenticates SIM_TIME and the sensors (ICD 7.3)",
    "TAM_SC": "may use: spacecraft magnetometer",
    "TAM_TETHER": "may use: tether-end magnetometer",
    "EDT_HK": "may use: current, switch state, watchdog",
    "GND_CMD": "may use: ground commands (ICD 11)",
}
#: frame name -> (direction, what the flight software does with it)
ROLES = {**{n: ("sends", w) for n, w in SENDS.items()},
         **{n: ("receives", w) for n, w in RECEIVES.items()}}
#: The worked example: key 00 01 .. 1F, step 70000 (its low 16 bits 4464, low 8 bits 112).
EXAMPLE_STEP = 70000
EXAMPLE_SIM_TIME = {"SIM_TIME_MS": 70_000_000, "STEP": EXAMPLE_STEP, "COUNTER": 5}
EXAMPLE_CMD = {"SWITCH_CMD": 1, "REASON": 0, "STEP": EXAMPLE_STEP, "COUNTER": 9}
_BLOCK = re.compile(r"(<!-- generated:(?P<name>[a-z_]+) [^>]*-->\n)(?P<body>.*?)"
                    r"(<!-- /generated:(?P=name) -->)", re.S)


def _hex(data: bytes) -> str:
    return data.hex(" ").upper()


def frames_block(codec: Codec) -> list[str]:
    """Every frame of the DBC with what a flight software does with it."""
    missing = sorted(set(codec.names) - set(ROLES))
    if missing:
        raise KeyError(f"bench/icdgen.py ROLES has no role for {', '.join(missing)}")
    out = ["| ID | frame | the flight software | cycle | secured by | role |",
           "|---|---|---|---|---|---|"]
    for role in ("receives", "sends"):
        for m in sorted(codec.db.messages, key=lambda m: m.frame_id):
            if ROLES[m.name][0] != role:
                continue
            sec = codec.secured_by(m.name)
            how = f"`{sec}`" if sec else ("its own `MAC`" if codec.authenticated(m.name) else "—")
            cycle = "each step" if m.cycle_time else "event"
            out.append(f"| 0x{m.frame_id:03X} | `{m.name}` | {role} | {cycle} | {how} | "
                       f"{ROLES[m.name][1]} |")
    return out


def layouts_block(codec: Codec) -> list[str]:
    """The signal tables and bit maps of the frames, what the flight software receives first."""
    out: list[str] = []
    order = [n for role in ("receives", "sends") for n in ROLES if ROLES[n][0] == role]
    for name in order:
        sec = _frame_section(codec, codec.db.get_message_by_name(name))
        out += ["#" + sec[0]] + sec[1:]
    return out[:-1]


def _steps(*pairs) -> list[str]:
    return [f"| {k} | {v} |" for k, v in pairs]


def _plant_auth(ex: Codec, key: bytes, st) -> tuple[bytes, bytes, int, object]:
    """The PLANT_AUTH of the example's SIM_TIME ``st``: (message hashed, tag, AUTHENTICATOR,
    the frame), computed here with hmac, independently of protocols.secoc's code."""
    st_id, st_data = st.arbitration_id, bytes(st.data)
    msg = secoc.PDU_LABEL + bytes((st_id & 0xFF, st_id >> 8, len(st_data))) + st_data + \
        EXAMPLE_STEP.to_bytes(8, "little")
    tag = hmac.new(key, msg, hashlib.sha256).digest()
    authenticator = int.from_bytes(tag[:5], "big")
    pdu = ex.encode("PLANT_AUTH", LINK=0, STEP=EXAMPLE_STEP, AUTHENTICATOR=authenticator,
                    COUNTER=6)
    return msg, tag, authenticator, pdu


def _switch_mac(ex: Codec, key: bytes, cmd_id: int) -> tuple[bytes, bytes, int]:
    """The example EDT_SWITCH_CMD's MAC: (message hashed, tag, MAC), computed with hmac."""
    zeroed = ex.encode("EDT_SWITCH_CMD", MAC=0, **EXAMPLE_CMD)
    msg = secoc.LABEL + bytes((cmd_id & 0xFF, cmd_id >> 8)) + bytes(zeroed.data[:7]) + \
        EXAMPLE_STEP.to_bytes(8, "little")
    tag = hmac.new(key, msg, hashlib.sha256).digest()
    return msg, tag, int.from_bytes(tag[:3], "big")


def example_block(codec: Codec | None = None) -> list[str]:
    """Step 70000 worked in bytes: SIM_TIME and its PLANT_AUTH in, EDT_SWITCH_CMD out."""
    ex = Codec(key=MAC_EXAMPLE_KEY)
    key = MAC_EXAMPLE_KEY
    st = ex.encode("SIM_TIME", **EXAMPLE_SIM_TIME)
    st_id, st_data = st.arbitration_id, bytes(st.data)
    auth_msg, auth_tag, authenticator, pdu = _plant_auth(ex, key, st)
    cmd = ex.encode("EDT_SWITCH_CMD", **EXAMPLE_CMD)
    cmd_id, cmd_data = cmd.arbitration_id, bytes(cmd.data)
    mac_msg, mac_tag, mac = _switch_mac(ex, key, cmd_id)
    crc_in = bytes((cmd_id & 0xFF, cmd_id >> 8)) + cmd_data[:7]
    return [
        f"Key `{_hex(key)}` (bytes 00 to 1F; a test key, never a run's), step {EXAMPLE_STEP} "
        f"(low 16 bits {EXAMPLE_STEP & 0xFFFF}, low 8 bits {EXAMPLE_STEP & 0xFF}). All "
        f"bytes in hex, in the order they are sent or hashed.",
        "",
        "**1. The plant sends `SIM_TIME`** (SIM_TIME_MS 70000000, STEP 70000 → 4464, COUNTER 5):",
        "",
        "| item | bytes |",
        "|---|---|",
        *_steps(("ID", f"0x{st_id:03X}"), ("data", f"`{_hex(st_data)}`")),
        "",
        "**2. then its `PLANT_AUTH`** (LINK 0 = SIM_TIME, STEP 112, COUNTER 6). Verify it: "
        "HMAC-SHA256 over",
        "",
        "| part | bytes |",
        "|---|---|",
        *_steps((f"label `{secoc.PDU_LABEL.decode()}`", f"`{_hex(secoc.PDU_LABEL)}`"),
                ("SIM_TIME's ID, little-endian", f"`{_hex(auth_msg[15:17])}`"),
                ("DLC", f"`{_hex(auth_msg[17:18])}`"),
                ("SIM_TIME's 8 data bytes as received", f"`{_hex(st_data)}`"),
                ("full step 70000, 8 bytes little-endian", f"`{_hex(auth_msg[26:])}`"),
                ("= tag", f"`{_hex(auth_tag)}`"),
                ("AUTHENTICATOR = first 40 bits", f"0x{authenticator:010X}")),
        "",
        f"`PLANT_AUTH` as sent: ID 0x{pdu.arbitration_id:03X}, data "
        f"`{_hex(bytes(pdu.data))}`. The flight software takes step 70000 as authentic only "
        "when its own computation gives the same AUTHENTICATOR and STEP is 70000's low 8 bits.",
        "",
        "**3. The flight software answers with `EDT_SWITCH_CMD`** (SWITCH_CMD 1 closed, REASON 0 "
        "MODE, STEP 4464, COUNTER 9). Encode bytes 0..6 with MAC 0, then HMAC-SHA256 over",
        "",
        "| part | bytes |",
        "|---|---|",
        *_steps((f"label `{secoc.LABEL.decode()}`", f"`{_hex(secoc.LABEL)}`"),
                ("ID 0x040, little-endian", f"`{_hex(mac_msg[11:13])}`"),
                ("data bytes 0..6, MAC field 0", f"`{_hex(mac_msg[13:20])}`"),
                ("full step 70000, 8 bytes little-endian", f"`{_hex(mac_msg[20:])}`"),
                ("= tag", f"`{_hex(mac_tag)}`"),
                ("MAC = first 24 bits", f"0x{mac:06X} (bits 24..47)")),
        "",
        f"With the MAC in place, the CRC-8 over `{_hex(crc_in)}` (ID low, ID high, bytes 0..6) "
        f"is 0x{cmd_data[7]:02X}: the frame sent is ID 0x{cmd_id:03X}, data "
        f"`{_hex(cmd_data)}`.",
    ]


def timing_block(codec: Codec | None = None) -> list[str]:
    """The bench's timing settings a flight software meets (their defaults and keys)."""
    from bench.loop.plant_node import process as pp
    from bench.loop.scenario import SCHEMA

    run, sw = SCHEMA["run"], SCHEMA["switch"]

    def key(section, name, spec, what):
        return (f"| `{section}.{name}` | {_num(spec.default)} | {_num(spec.lo)} … "
                f"{_num(spec.hi)} | {what} |")
    return [
        "| scenario key | default | range | meaning for the flight software |",
        "|---|---:|---|---|",
        key("run", "step_s", run["step_s"], "the step period [s of simulation time]: "
            "SIM_TIME_MS = STEP × step_s × 1000"),
        key("run", "deadline_ms", run["deadline_ms"], "the answer deadline [ms wall]: "
            "`TAM_SC` of step k sent → `EDT_SWITCH_CMD` of step k applied; later is a "
            "deadline miss (counted, the command is still applied)"),
        key("run", "lockstep_timeout_s", run["lockstep_timeout_s"], "lock-step only: how long "
            "the plant waits for the answer before it moves on without it [s wall]"),
        key("run", "startup_timeout_s", run["startup_timeout_s"], "how long the plant repeats "
            "step 0 for the first authenticated answer (`--fsw-wait`) [s wall]"),
        key("run", "rt_priority", run["rt_priority"], "0: your process runs under the normal "
            "scheduler; N: under `SCHED_FIFO` N, as the plant's loop thread (`--rt-priority N`). "
            "Block while you wait for frames, never spin: a spinning FIFO process keeps a core "
            "from everything below it"),
        key("switch", "watchdog_s", sw["watchdog_s"], "no applied command for this long → the "
            "switch falls back to its default (closed) and `EDT_HK.WATCHDOG` = 1 [s sim]"),
        "",
        f"Start-up repeats of step 0: after {pp.SYNC_REPEAT_S:g} s, then each interval "
        f"doubled up to {pp.SYNC_REPEAT_MAX_S:g} s, until the first authenticated answer or "
        "`startup_timeout_s`.",
    ]


def ground_block(codec: Codec | None = None) -> list[str]:
    """``GND_CMD``'s parameters (protocols/ground_cmd.py)."""
    from protocols.ground_cmd import MAX_AGE_STEPS, PARAMETERS

    out = ["| `PARAM` | code | MAVLink id | range | meaning |", "|---|---:|---|---|---|"]
    for p in PARAMETERS:
        unit = f" {p.unit}" if p.unit else ""
        out.append(f"| `{p.label}` | {p.code} | `{p.mavlink_id}` | {_num(p.minimum)} … "
                   f"{_num(p.maximum)}{unit} | {p.doc} |")
    return out + ["", f"A command is at most {MAX_AGE_STEPS} steps old when it may be used "
                  "(its 8-bit STEP resolved at or before the current step)."]


BLOCKS = {"frames": frames_block, "layouts": layouts_block, "example": example_block,
          "timing": timing_block, "ground": ground_block}


def refresh(text: str, codec: Codec | None = None) -> str:
    """``text`` with every generated block's body made again (KeyError: an unknown block)."""
    codec = codec if codec is not None else Codec()

    def one(m: re.Match) -> str:
        name = m.group("name")
        if name not in BLOCKS:
            raise KeyError(f"docs/icd.md: unknown generated block {name!r} "
                           f"(known: {', '.join(BLOCKS)})")
        body = "\n".join(BLOCKS[name](codec))
        return f"{m.group(1)}{body}\n{m.group(4)}"
    return _BLOCK.sub(one, text)


def block_names(text: str) -> list[str]:
    """The generated blocks of ``text``, in order."""
    return [m.group("name") for m in _BLOCK.finditer(text)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.icdgen",
                                 description="regenerate the DBC-made blocks of docs/icd.md")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", metavar="FILE", help="regenerate the blocks of FILE in place")
    g.add_argument("--check", metavar="FILE", help="exit 1 when FILE's blocks are stale")
    args = ap.parse_args(argv)
    path = Path(args.write or args.check)
    try:
        text = path.read_text(encoding="utf-8")
        new = refresh(text)
    except (OSError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f"error: {path} is stale: run python -m bench.icdgen --write {path}",
                  file=sys.stderr)
            return 1
        return 0
    path.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
