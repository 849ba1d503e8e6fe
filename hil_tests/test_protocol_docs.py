"""docs/protocol.md is what protocols.docgen makes from the DBC now (so the two cannot drift)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools

from protocols.codec import DBC_PATH
from protocols.docgen import generate

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def test_committed_protocol_doc_matches_the_dbc():
    assert DOC.read_text(encoding="utf-8") == generate(), (
        "docs/protocol.md is stale: regenerate it with "
        "'.venv/bin/python -m protocols.docgen > docs/protocol.md'")


def test_doc_names_every_frame_and_signal():
    text = generate()
    for msg in cantools.database.load_file(str(DBC_PATH)).messages:
        assert f"### 0x{msg.frame_id:03X} `{msg.name}`" in text
        for sig in msg.signals:
            assert f"| `{sig.name}` | {sig.start} |" in text


def test_docgen_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "protocols.docgen"], capture_output=True,
                         text=True, check=True, timeout=60)
    assert out.stdout == generate()
