"""pytest plugin: write the wall-clock window of every test to ``$EDT_CANDUMP_WINDOWS``.

``candump -L`` stamps each frame with the kernel's wall clock (``gettimeofday``), the same clock
as :func:`time.time` in this process. Each bus test opens its own senders, so the rolling
counters of a frame restart with every test; the recording check
(``hil_tests/test_vcan_recording.py``) uses these windows to split the recording into one
stream per test and then asks for continuous counters inside each window.

Loaded by ``tools/vcan_vm/bus_run.sh`` with ``-p candump_windows`` (this folder on PYTHONPATH).
The file is a JSON list of ``{"nodeid", "start_s", "end_s", "outcome"}`` (passed, failed,
skipped), rewritten after every
test so that a crash still leaves the windows of the tests before it.
"""

from __future__ import annotations

import json
import os
import time

import pytest

_windows: list[dict] = []


def _path() -> str | None:
    return os.environ.get("EDT_CANDUMP_WINDOWS") or None


_outcomes: dict[str, str] = {}


def pytest_runtest_logreport(report):
    """The test's outcome: failed if any phase failed, skipped if it was skipped, else passed
    (so that a stage stopped at its time limit still says what ran: test_vcan.sh counts these)."""
    if report.failed:
        _outcomes[report.nodeid] = "failed"
    elif report.skipped and _outcomes.get(report.nodeid) != "failed":
        _outcomes[report.nodeid] = "skipped"
    elif report.when == "call" and report.passed:
        _outcomes.setdefault(report.nodeid, "passed")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Record [start of setup, end of teardown] of one test, in time.time() seconds."""
    start_s = time.time()
    yield
    path = _path()
    if path is None:
        return
    _windows.append({"nodeid": item.nodeid, "start_s": start_s, "end_s": time.time(),
                     "outcome": _outcomes.get(item.nodeid, "failed")})
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(_windows, fh, indent=1)
    os.replace(tmp, path)
