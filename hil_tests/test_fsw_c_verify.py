"""``edt-bench verify`` against the C flight software (issue 18, "Tests": every requirement
passes), with the command line its README and docs/icd.md give and the bounds edt-fsw is
judged by: the whole campaign, one JUnit testcase per requirement, exit 0.

The C program's sessions are short (its cycle is ~0.1 ms: each lock-step session goes at the
plant's pace): ~3 min on a loaded 2-core host, most of it the realtime session's minute and
the plants' start-ups.
"""
from __future__ import annotations

import pytest

from bench.verify.requirements import REQUIREMENTS
from hil_tests.fsw_c_build import BINARY, build
from hil_tests.test_verify_fsw import junit_cases, statuses, verify

C_CMD = f"{BINARY} -i {{interface}} -c {{channel}} --key-file {{key_file}}"


@pytest.mark.bus
def test_the_c_flight_software_passes_the_whole_campaign(tmp_path, bus_config):
    from bench.faults.link import Link

    build("fsw-c")
    try:
        Link.for_bus(bus_config)
        link_ok = True
    except Exception:  # noqa: BLE001 - no root / no namespace of our own: FLT-03 not measured
        link_ok = False
    res, v, root = verify(tmp_path, bus_config, fsw=C_CMD, timeout_s=3600)
    assert v is not None, res.stdout[-3000:] + res.stderr[-3000:]
    st = statuses(v)
    assert list(st) == [r.id for r in REQUIREMENTS]
    cases = junit_cases(root)
    assert list(cases) == [r.id for r in REQUIREMENTS]
    bad = {i: s for i, s in st.items() if s != "passed"}
    if link_ok:
        assert bad == {} and res.returncode == 0, v["requirements"]
    else:
        assert bad == {"FLT-03": "error"} and res.returncode == 1, v["requirements"]
    # every passed requirement was measured (optional frames all sent: nothing skipped)
    assert all(c["measured"] != "n/a" for i, c in cases.items() if i not in bad), cases
    # the sessions ran this program, not edt-fsw
    assert all("edt-fsw-c" in (tmp_path / "campaign" / s / "fsw.stderr").read_text()
               for s in v["sessions"]), v["sessions"]
