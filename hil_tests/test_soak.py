"""The soak (bench.perf.soak) for 3 minutes: the active scenario in real time, watched for lost
frames, growing memory and timing, with CI bounds. The hour-long figures are in docs/faults.md
("Soak"), printed by ``python -m bench.perf.soak``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest

from test_hil_loop import ROOT, STARTUP_BUDGET_S

pytestmark = [pytest.mark.bus, pytest.mark.slow,
              pytest.mark.not_in_vm(reason="real-time figures are not representative under "
                                           "TCG; the soak is a host benchmark")]

MINUTES = 3.0


def test_soak_3_minutes(tmp_path):
    from bench.perf.loop_latency import noise_loop

    noise: dict = {}
    th = threading.Thread(target=lambda: noise.update(noise_loop(MINUTES * 60, period_s=0.5)),
                          daemon=True)
    th.start()
    res = subprocess.run([sys.executable, "-m", "bench.perf.soak", "--minutes", f"{MINUTES:g}",
                          "--json", "--sample-s", "30", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, cwd=ROOT,
                         timeout=MINUTES * 60 + 2 * STARTUP_BUDGET_S)
    th.join(timeout=30)
    assert res.returncode == 0, res.stderr[-3000:]
    fig = json.loads(res.stdout)
    assert fig["run"]["exit_code"] == 0 and fig["run"]["ok"], fig["run"]
    assert fig["run"]["steps"] == MINUTES * 60
    # Nothing lost: every frame sent was received by its consumer and recorded. The start-up
    # handshake repeats step 0 until edt-fsw answers; the repeats sent before it joined the
    # bus are lost to it: at most handshake_sends - 1 of each plant frame (and four PLANT_AUTH
    # each), none of edt-fsw's (as test_hil_loop.assert_frames_clean; a slow edt-fsw start on
    # a loaded host made 5 handshake sends, so 4 early TAM_SC, which a flat "<= 3" failed).
    early = json.loads((tmp_path / "run" / "summary.json").read_text())["handshake_sends"] - 1
    for name, f in fig["frames"].items():
        assert f["recorded"] == f["sent"], (name, f)
        allowed = early if name in ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME") else \
            4 * early if name == "PLANT_AUTH" else 0
        assert 0 <= f["sent"] - f["received"] <= allowed, (name, f, early)
    # Memory: after the first minute (imports, numba kernels, buffers in place) no process
    # grows by more than 20 % in 3 minutes (the hour's figure is in docs/faults.md).
    assert len(fig["rss_mb"]) >= 5, fig["rss_mb"]
    for proc, g in fig["rss_growth_pct"].items():
        assert g is not None and g <= 20.0, (proc, fig["rss_growth_pct"])
    # Timing, CI budget on a shared 2-core host: p50 latency 5 +- 5 ms; while the host let a
    # plain deadline loop run on time (its max below 50 ms) also p99 <= 50 ms and no deadline
    # miss (> 100 ms). The real figures: docs/faults.md "Soak".
    noise_max_ms = max(d["max"] or 0.0 for d in noise.values()) if noise else float("inf")
    assert fig["latency_ms"]["p50"] <= 10.0, fig["latency_ms"]
    assert fig["lateness_ms"]["p50"] <= 1.0, fig["lateness_ms"]
    if noise_max_ms < 50.0:
        assert fig["latency_ms"]["p99"] <= 50.0, (fig["latency_ms"], noise)
        assert fig["deadline_misses"] == 0, (fig, noise)
