"""The dashboard in a real browser: a short closed-loop run's recording, served on 127.0.0.1
and opened by the web viewer in headless Chromium (Debian's package, driven by Playwright),
must show data in every panel, with every request to another host blocked and counted. Two
ways in: replayed by the run's kind of Rerun server (a gRPC proxy, as ``--rerun serve`` shows a
run; SwiftShader), and the saved file from the bench's page server (``edt-bench view``; Mesa's
llvmpipe, the load benchmark's other rasterizer).

The run is short but eventful (bench/perf/web_viewer.py explains how panels are found and
what counts as data): the Sec. V law from a large libration, TAM_TETHER silent for 30 s and
five TAM_SC frames with a bad CRC, so the filter-health lanes and the bus-integrity counters
have something to show. ``EDT_SCREENSHOT_DIR=docs/img`` keeps the screenshot for
docs/operator.md.
"""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
# What the web viewer page still fetches from outside when opened on the bench's URL, served
# by the bench (telemetry/rerun_web.py; docs/operator.md, "What Rerun contacts outside this
# machine"): the viewer's analytics only. A new host fails the test so the docs stay true. Not
# among them: the examples manifest (app.rerun.io: the URL hides the welcome screen that
# fetches it), the web fonts and the update check (fonts.googleapis.com, api.github.com: the
# bench's page drops the font links and turns the check off).
DOCUMENTED_HOSTS = {"tel.rerun.io"}
SCENARIO = """
[environment]
ionosphere = "constant"
[control]
mode = "active"
[libration]
alpha_deg = 15.0
beta_deg = 20.0
[faults]
tam_tether_silent = "850:30"
bit_flip = { at_s = 1000, frame = "TAM_SC", count = 5 }
[run]
duration_s = 1200.0
speed = "lockstep"
"""

pytestmark = [
    pytest.mark.bus, pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists(CHROMIUM),
                       reason=f"needs Debian's chromium at {CHROMIUM} (make test-browser "
                       "installs it)"),
    pytest.mark.skipif(importlib.util.find_spec("playwright") is None,
                       reason="needs playwright (pip install -e '.[test]')"),
]


@pytest.fixture(scope="module")
def recording(tmp_path_factory, bus_config_factory) -> tuple[Path, dict]:
    return _record(tmp_path_factory.mktemp("browser"), bus_config_factory())


def _record(tmp: Path, bus_config: dict) -> tuple[Path, dict]:
    from conftest import bus_config_to_cli

    sc = tmp / "s.toml"
    sc.write_text(SCENARIO)
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", str(sc), "--out",
           str(tmp / "run"), "--json", "--rerun", "save", *bus_config_to_cli(bus_config)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env=dict(os.environ, EDT_STARTUP_TIMEOUT_S="90"))
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout)
    return Path(summary["rerun"]["file"]), summary


def _every_panel(url: str, tmp_path: Path, gl: str) -> tuple:
    """Open ``url`` and wait until every panel shows data and the screen is stable; returns
    (screenshot, data pixels per panel, blocked requests by host)."""
    from bench.loop.view import dashboard as db
    from bench.perf import web_viewer as wv

    with wv.Browser(gl=gl) as browser:
        page = browser.page()
        wv.start_app(page, url)
        renderer = wv.webgl_renderer(page)
        assert {"swiftshader": "SwiftShader", "llvmpipe": "llvmpipe"}[gl] in renderer, renderer
        lay = db.layout()
        colors = {p.key: db.colors(p) for p in db.all_panels()}
        # Budget 180 ± 0 s for the CPU rasterizer to ingest and draw (~15-30 s here, loaded).
        try:
            img, counts, _ = wv.wait_for_data(page, lay, colors, db.UPPER_SHARE,
                                              db.panel_share, timeout_s=180, stable=True)
        finally:
            page.screenshot(path=str(tmp_path / "dashboard.png"))
        blocked = dict(browser.blocked)
    assert set(counts) == {p.key for p in db.all_panels()}
    assert all(v >= wv.MIN_DATA_PX for v in counts.values()), counts
    # Every request to another host was aborted (the route lets only 127.0.0.1 through) and
    # counted; the page tries the documented ones on every load.
    assert blocked and set(blocked) <= DOCUMENTED_HOSTS, blocked
    print(f"{gl}: {renderer}; blocked requests by host: {blocked}; data pixels per panel: "
          f"{counts}")
    return img, counts, blocked


def test_every_panel_shows_data_in_headless_chromium(tmp_path, recording):
    from telemetry.rerun_server import RerunServer

    rrd, summary = recording
    assert [f["name"] for f in summary["faults"]] == ["tam_tether_silent", "bit_flip"], \
        summary.get("faults")
    srv = RerunServer("web", grpc_port=0, web_port=0, inputs=[rrd],
                      log_path=tmp_path / "rerun.log").start()
    try:
        assert srv.web_url.startswith("http://127.0.0.1:")
        img, _, _ = _every_panel(srv.web_url, tmp_path, gl="swiftshader")
    finally:
        srv.stop()
    keep = os.environ.get("EDT_SCREENSHOT_DIR")
    if keep:
        _keep(Path(keep), tmp_path / "dashboard.png", img)


def test_the_saved_recording_from_edt_bench_view_shows_every_panel(tmp_path, recording):
    """The saved file straight from the page server, as ``edt-bench view`` serves it: the
    blueprint's time cursor follows the data, so the last-10-minutes panels sit at the end
    of the run (a file opened from its start would show them empty)."""
    import argparse

    from bench.commands import view

    rrd, _ = recording
    pages = view.open_server(argparse.Namespace(runs=[str(rrd.parent)], bind="127.0.0.1",
                                                port=0), log=lambda m: None)
    try:
        url = pages.recording_url()
        assert url.startswith(f"http://127.0.0.1:{pages.port}/?url=")
        _every_panel(url, tmp_path, gl="llvmpipe")
    finally:
        pages.stop()


def _keep(where: Path, shot: Path, img) -> None:
    """The screenshot and one crop per upper column (full resolution) for docs/operator.md."""
    from PIL import Image

    from bench.loop.view.dashboard import UPPER_SHARE
    from bench.perf.web_viewer import viewport_rows

    where.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, where / "dashboard.png")
    top, bottom = viewport_rows(img)
    split = int(top + (bottom - top) * UPPER_SHARE / (UPPER_SHARE + 1.0))
    im = Image.open(shot)
    w = im.size[0]
    for i, name in enumerate(("estimate", "law", "bus")):
        im.crop((i * w // 3, top, (i + 1) * w // 3, split)).save(
            where / f"dashboard-{name}.png", optimize=True)
