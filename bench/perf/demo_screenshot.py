"""The screenshot of ``make demo``'s dashboard in docs/operator.md and the README.

Runs the demo (``python -m bench.demo --rerun save``, its own 60x, about a minute), serves the
recording with the bench's web-viewer server on 127.0.0.1 and opens it in headless Chromium
with the browser test's machinery (:mod:`bench.perf.web_viewer`: every request to another
host blocked and counted; the panels found on the screen and waited for until each shows
data and the screen stops changing), then saves the screenshot::

    python -m bench.perf.demo_screenshot docs/img/demo.png [edt-bench run flags, e.g. -i udp_host]

It prints the demo's story, the data pixels per panel and the blocked requests. Exit 1 when a
panel shows no data or the demo's summary is not ok.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_demo(out: Path, extra: list[str]) -> dict:
    """``python -m bench.demo --rerun save --out OUT``; returns its summary."""
    cmd = [sys.executable, "-m", "bench.demo", "--rerun", "save", "--out", str(out), *extra]
    res = subprocess.run(cmd, cwd=ROOT, text=True, capture_output=True, timeout=600)
    print("\n".join(ln for ln in res.stdout.splitlines() if "sim t =" not in ln))
    if res.returncode not in (0, 3, 4):
        raise SystemExit(f"error: the demo failed (exit {res.returncode}):\n{res.stderr[-2000:]}")
    return json.loads((out / "summary.json").read_text())


def shoot(rrd: Path, png: Path, log_dir: Path) -> dict:
    """Open ``rrd`` in the web viewer, wait for every panel's data, save the screenshot."""
    from bench.loop.view import dashboard as db
    from bench.perf import web_viewer as wv
    from telemetry.rerun_server import RerunServer

    srv = RerunServer("web", grpc_port=0, web_port=0, inputs=[rrd],
                      log_path=log_dir / "rerun.log").start()
    try:
        with wv.Browser() as browser:
            page = browser.page()
            wv.start_app(page, srv.web_url)
            colors = {p.key: db.colors(p) for p in db.all_panels()}
            try:
                _, counts, _ = wv.wait_for_data(page, db.layout(), colors, db.UPPER_SHARE,
                                                db.panel_share, timeout_s=240, stable=True)
            finally:
                page.screenshot(path=str(png))
            blocked = dict(browser.blocked)
    finally:
        srv.stop()
    return {"data_px": counts, "blocked": blocked}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        print("usage: python -m bench.perf.demo_screenshot OUT.png [edt-bench run flags]\n"
              "error: give the PNG to write first", file=sys.stderr)
        return 2
    png = Path(argv[0]).resolve()
    tmp = Path(tempfile.mkdtemp(prefix="edt-demo-shot-"))
    try:
        summary = run_demo(tmp / "run", argv[1:])
        png.parent.mkdir(parents=True, exist_ok=True)
        got = shoot(Path(summary["rerun"]["file"]), png, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"screenshot {png}; data pixels per panel {got['data_px']}; blocked requests by "
          f"host {got['blocked']}; demo ok: {summary.get('ok')}")
    from bench.perf.web_viewer import MIN_DATA_PX
    return 0 if summary.get("ok") and min(got["data_px"].values()) >= MIN_DATA_PX else 1


if __name__ == "__main__":
    sys.exit(main())
