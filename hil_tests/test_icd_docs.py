"""docs/icd.md: its generated blocks are what bench.icdgen makes from the DBC now, and its worked
example in bytes holds when recomputed here by hand (hashlib, the CRC of the flight software
written from the ICD alone), not through protocols/."""
from __future__ import annotations

import hashlib
import hmac
import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from bench import icdgen
from fsw_doubles.icd_minimal import crc8_j1850
from protocols.codec import DBC_PATH, Codec

ROOT = Path(__file__).resolve().parents[1]
ICD = ROOT / "docs" / "icd.md"
DOUBLE = ROOT / "hil_tests" / "fsw_doubles" / "icd_minimal.py"


def _text() -> str:
    return ICD.read_text(encoding="utf-8")


def test_committed_icd_is_current():
    text = _text()
    assert text == icdgen.refresh(text), (
        "docs/icd.md is stale: regenerate it with "
        "'.venv/bin/python -m bench.icdgen --write docs/icd.md'")
    assert icdgen.block_names(text) == ["frames", "layouts", "timing", "example", "ground"]


def test_every_frame_has_a_role_and_a_layout():
    text = _text()
    db = cantools.database.load_file(str(DBC_PATH))
    assert set(icdgen.ROLES) == {m.name for m in db.messages}
    for m in db.messages:
        assert f"#### 0x{m.frame_id:03X} `{m.name}`" in text
        assert re.search(rf"\| 0x{m.frame_id:03X} \| `{m.name}` \| (sends|receives) \|", text)
        for sig in m.signals:
            assert f"| `{sig.name}` | {sig.start} |" in text
    # exactly one mandatory frame to send
    mandatory = [n for n, (role, what) in icdgen.ROLES.items()
                 if role == "sends" and what.startswith("**mandatory**")]
    assert mandatory == ["EDT_SWITCH_CMD"]


def test_a_frame_without_a_role_is_refused():
    class Fake:
        names = ("NEW_FRAME",) + tuple(icdgen.ROLES)
    with pytest.raises(KeyError, match="no role for NEW_FRAME"):
        icdgen.frames_block(Fake())


def _row(section: str, label: str) -> bytes:
    m = re.search(rf"^\| {re.escape(label)} \| `([0-9A-F ]+)` \|$", section, re.M)
    assert m, label
    return bytes.fromhex(m.group(1))


def test_the_worked_example_recomputes_by_hand():
    text = _text()
    ex = text.split("<!-- generated:example")[1].split("<!-- /generated:example")[0]
    key = bytes(range(32))
    assert f"Key `{key.hex(' ').upper()}`" in ex
    step = (70000).to_bytes(8, "little")
    # 1-2: SIM_TIME and its PLANT_AUTH
    sim = bytes.fromhex(re.search(r"\| data \| `([0-9A-F ]+)` \|", ex).group(1))
    assert crc8_j1850(b"\x80\x00" + sim[:7]) == sim[7]
    word = int.from_bytes(sim, "little")
    assert word & (1 << 36) - 1 == 70_000_000 and (word >> 36) & 0xFFFF == 70000 % 65536
    msg = b"EDT-SecOC-PDU-1" + b"\x80\x00\x08" + sim + step
    assert _row(ex, "SIM_TIME's 8 data bytes as received") == sim
    tag = hmac.new(key, msg, hashlib.sha256).digest()
    assert _row(ex, "= tag") == tag                                # the first tag row
    pdu = bytes.fromhex(re.search(r"`PLANT_AUTH` as sent: ID 0x118, data `([0-9A-F ]+)`",
                                  ex).group(1))
    w = int.from_bytes(pdu, "little")
    assert w & 0xF == 0 and (w >> 4) & 0xFF == 70000 % 256
    assert (w >> 12) & (1 << 40) - 1 == int.from_bytes(tag[:5], "big")
    assert crc8_j1850(b"\x18\x01" + pdu[:7]) == pdu[7]
    # 3: the answer
    cmd = bytes.fromhex(re.search(r"the frame sent is ID 0x040, data `([0-9A-F ]+)`",
                                  ex).group(1))
    w = int.from_bytes(cmd, "little")
    assert w & 1 == 1 and (w >> 1) & 0xF == 0 and (w >> 8) & 0xFFFF == 70000 % 65536
    zeroed = (w & ~(0xFFFFFF << 24)).to_bytes(8, "little")[:7]
    assert _row(ex, "data bytes 0..6, MAC field 0") == zeroed
    tag = hmac.new(key, b"EDT-SecOC-1" + b"\x40\x00" + zeroed + step, hashlib.sha256).digest()
    assert (w >> 24) & 0xFFFFFF == int.from_bytes(tag[:3], "big")
    assert crc8_j1850(b"\x40\x00" + cmd[:7]) == cmd[7]
    # and the bench's own codec takes the answer as authentic
    c = Codec(key=key)
    import can
    frame = c.decode(can.Message(arbitration_id=0x40, data=cmd, is_extended_id=False))
    assert c.verify(frame, 70000) and not c.verify(frame, 70001)


def test_the_double_uses_the_dbc_ids_and_none_of_the_bench():
    """The ICD-only flight software names the DBC's IDs and imports only the standard library."""
    src = DOUBLE.read_text()
    c = Codec()
    ids = re.search(r"ID_SWITCH_CMD, ID_SIM_TIME, ID_PLANT_AUTH = (0x\w+), (0x\w+), (0x\w+)",
                    src).groups()
    assert [int(x, 16) for x in ids] == [c.frame_id(n) for n in
                                         ("EDT_SWITCH_CMD", "SIM_TIME", "PLANT_AUTH")]
    imports = {m.group(1).split(".")[0] for m in
               re.finditer(r"^(?:from|import) (\w[\w.]*)", src, re.M)}
    assert imports <= set(sys.stdlib_module_names) | {"__future__"}, imports


def test_icdgen_check_and_write(tmp_path):
    stale = tmp_path / "icd.md"
    stale.write_text(_text().replace("| 0x040 | `EDT_SWITCH_CMD` |", "| 0x040 | `X` |", 1))
    run = [sys.executable, "-m", "bench.icdgen"]
    res = subprocess.run(run + ["--check", str(stale)], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 1 and res.stderr.startswith("error: ") and "stale" in res.stderr
    assert subprocess.run(run + ["--write", str(stale)], cwd=ROOT, timeout=120).returncode == 0
    assert stale.read_text() == _text()
    bad = tmp_path / "bad.md"
    bad.write_text("<!-- generated:nonesuch (x) -->\n<!-- /generated:nonesuch -->\n")
    res = subprocess.run(run + ["--check", str(bad)], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 2 and "unknown generated block 'nonesuch'" in res.stderr
