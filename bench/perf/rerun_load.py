"""How a run's Rerun recording compares with its chunk lower bound, and how fast it loads in
the web viewer here (headless Chromium on a CPU rasterizer: SwiftShader and Mesa's llvmpipe).

    python -m bench.perf.rerun_load                    # makes a one-hour lock-step run first
    python -m bench.perf.rerun_load --rrd runs/<ts>/run.rrd --repeats 5
    python -m bench.perf.rerun_load --rrd run.rrd --source both --gl swiftshader

1. ``rerun rrd stats`` of the recording: its chunks against the "theoretical lower bound"
   Rerun computes (object-store profile, ~2 MiB chunks); the issue's bar is 2x.
2. Load time, as an operator meets it: the web viewer's URL with the recording in it is
   opened and timed from the navigation: the page's first byte, the .wasm fetched, the app
   started, then **every panel of the dashboard shows data** (the browser test's pixel
   statistics) and the screen stable (the next screenshot identical: nothing left to ingest
   or draw). ``--source`` says how the recording reaches the viewer: ``http``, the file itself
   from the bench's page server (``edt-bench view``, and ``--rerun serve``'s ``saved_url``
   after a run), or ``grpc``, replayed by a local ``rerun`` gRPC proxy
   (``?url=rerun+http://.../proxy``, what ``rerun --serve-web run.rrd`` does); ``--gl`` which
   CPU rasterizer draws WebGL (web_viewer.GL).
   Each repeat starts a browser on a fresh profile on disk (as an operator's browser has):
   *cold* (nothing cached or compiled), then *warm* (the same URL again in that browser: a
   second visit), then *restarted* (the browser closed and started again on that profile).
   Requests to other hosts are blocked by Chromium itself (a refusing proxy, no name
   resolution; web_viewer.Browser ``block="network"``) and counted: Playwright's request
   interception, which the browser test uses, turns the HTTP cache off. ``--page`` says who
   serves the viewer's page for the gRPC source: the ``rerun`` binary (no caching headers) or
   the bench (telemetry/rerun_web.py, the default of ``edt-bench run --rerun serve``).
   Also measured the same way: a one-row recording with the same dashboard, i.e. what the
   viewer costs here whatever the data, so the difference is what the recording costs.

Figures follow the host: the script prints the load average with them (a 2-core machine
shared with other jobs), and the CPU seconds Chromium's processes used, which vary less.
"""
from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def rrd_stats(path: Path) -> dict:
    """Chunks of the recording store vs Rerun's lower bound (``rerun rrd stats``)."""
    from telemetry.rerun_server import rerun_env, rerun_exe

    out = subprocess.run([rerun_exe(), "rrd", "stats", str(path)], capture_output=True,
                         text=True, env=rerun_env(), timeout=300).stdout
    # Rerun groups thousands with a thin space (U+2009): "1 230 chunks".
    digits = r"(\d[\d\s]*)"
    low = re.search(rf"theoretical lower bound:\s+{digits} chunks", out)
    eff = re.search(rf"effective:\s+{digits} chunks", out)
    total = re.search(rf"^num_chunks = {digits}", out, re.M)
    num = (lambda m: int(re.sub(r"\D", "", m.group(1))) if m else None)  # noqa: E731
    res = {"lower_bound": num(low), "effective": num(eff), "all_stores": num(total)}
    if res["lower_bound"] and res["effective"]:
        res["ratio"] = res["effective"] / res["lower_bound"]
    return res


def make_run(duration_s: float, out: Path) -> Path:
    """A lock-step run of the active scenario on the host-only bus (udp_host)."""
    import random

    group = f"239.255.{random.randrange(1, 250)}.{random.randrange(1, 250)}"
    port = random.randrange(40000, 60000)
    cmd = [sys.executable, "-m", "bench.commands.run", "--scenario", "active", "--duration",
           f"{duration_s:g}", "--rerun", "save", "--out", str(out), "--json",
           "-i", "udp_host", "-c", group, "--bus-kwargs", f"port={port}"]
    print(f"making a {duration_s:g} s run: {' '.join(cmd[2:])}", file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, timeout=1800)
    return out / "run.rrd"


def one_row_recording(path: Path) -> Path:
    """The dashboard's blueprint with one sample: the viewer's own cost here."""
    import rerun as rr

    from bench.loop.view.dashboard import blueprint
    from telemetry.rerun_stream import APP_ID

    rec = rr.RecordingStream(APP_ID)
    rec.save(str(path), default_blueprint=blueprint())
    rec.set_time("sim_time", duration=0.0)
    rec.log("plant/truth/alpha_deg", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return path


def chromium_cpu_s() -> dict[str, float]:
    """CPU seconds used so far by this machine's Chromium processes, by process type
    (``browser``, ``renderer``: the page and its wasm, ``gpu-process``: SwiftShader's
    rasterizer threads, ``utility``, ...)."""
    tck = os.sysconf("SC_CLK_TCK")
    total: dict[str, float] = collections.Counter()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            # Chromium rewrites its argv: the arguments are separated by spaces, not NULs.
            args = (d / "cmdline").read_bytes().replace(b"\0", b" ").split(b" ")
            if not args or b"chromium" not in args[0]:
                continue
            kind = next((a[7:].decode() for a in args if a.startswith(b"--type=")),
                        "browser")
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            total[kind] += (int(f[11]) + int(f[12])) / tck
        except OSError:
            continue
    return total


def open_viewer(browser, url: str, panels: tuple | None, shared: bool) -> dict:
    """Open the viewer page on ``url`` (the recording's URL in it) and time its phases.

    Seconds from the navigation: ``app`` (the wasm fetched, compiled and the app started:
    ``window._handle``), ``data`` (every panel shows data on a screenshot) and ``stable``
    (also the next screenshot identical: nothing left to draw); with ``panels`` None only
    ``stable``. ``ttfb``/``wasm`` from the page's performance timeline, ``cpu`` the Chromium
    CPU seconds spent meanwhile by process type.
    """
    from bench.loop.view import dashboard as db
    from bench.perf import web_viewer as wv

    page = browser.page(shared=shared)
    cpu0, t0 = chromium_cpu_s(), time.monotonic()
    page.goto(url, wait_until="commit")
    page.wait_for_function("window._handle !== undefined", timeout=180_000, polling=50)
    res = {"app": time.monotonic() - t0, "data": None}
    if panels:
        lay, colors = panels
        args = (page, lay, colors, db.UPPER_SHARE, db.panel_share)
        try:
            res["data"] = wv.wait_for_data(*args, timeout_s=DATA_TIMEOUT_S)[2] - t0
        except TimeoutError as exc:
            raise TimeoutError(
                f"{exc}; a recording made before the dashboard's time cursor followed the data "
                "(2026-12-22) opens at its start when served as a file, so its last-10-minutes "
                "panels stay empty: measure it with --source grpc, or make a new run") from None
        res["stable"] = wv.wait_for_data(*args, timeout_s=DATA_TIMEOUT_S, stable=True)[2] - t0
    else:
        res["stable"] = _wait_stable(page, wv) - t0
    cpu1 = chromium_cpu_s()
    tl = wv.page_timeline(page)
    res.update(renderer=wv.webgl_renderer(page),
               ttfb=tl["ttfb"] / 1e3, wasm=(tl["wasm_fetched"] or 0) / 1e3,
               wasm_mb=(tl["wasm_bytes"] or 0) / 1e6, loadavg=os.getloadavg()[0],
               cpu={k: cpu1[k] - cpu0.get(k, 0.0) for k in cpu1 if cpu1[k] > cpu0.get(k, 0)})
    page.close()
    return res


PAGES = {
    "rerun": "the rerun binary's page (rerun --serve-web: no caching headers, "
             "instantiateStreaming deleted)",
    "bench": "the bench's page (telemetry/rerun_web.py: the same files with caching headers, "
             "instantiateStreaming kept, the viewer's debug console messages dropped)",
    "bench-verbose": "the bench's page with the viewer's debug console messages kept",
}
VISITS = ("cold", "warm", "restarted")
GLS = ("swiftshader", "llvmpipe")
GOAL_S = 10.0       # the goal for a one-hour run
DATA_TIMEOUT_S = 300.0


SOURCES = {
    "http": "the file from the bench's page server (edt-bench view)",
    "grpc": "replayed by a rerun gRPC proxy (rerun --serve-web FILE)",
}


def _serve(rrd: Path, source: str, page: str, url_extra: str):
    """Start what serves the viewer and ``rrd``; returns (url, [things to stop])."""
    from telemetry.rerun_server import RerunServer
    from telemetry.rerun_web import ViewerPageServer, extract

    if source == "http":
        pages = ViewerPageServer(extract(), quiet_console=page != "bench-verbose").start()
        pages.add_recording(rrd, rrd.name if rrd.suffix == ".rrd" else "run.rrd")
        return pages.recording_url(extra=url_extra), [pages]
    srv = RerunServer("web", grpc_port=0, web_port=0, inputs=[rrd],
                      page="rerun" if page == "rerun" else "bench").start()
    if page != "bench-verbose":
        return srv.web_url + url_extra, [srv]
    pages = ViewerPageServer(extract(), quiet_console=False).start()
    return pages.url(srv.grpc_url, extra=url_extra), [srv, pages]


def load_times(rrd: Path, repeats: int, check_panels: bool, page: str = "bench",
               url_extra: str = "", chromium_args=(), source: str = "grpc",
               gl: str = "swiftshader") -> tuple[dict, dict]:
    """Per repeat, a browser on a fresh profile (on disk, as an operator's) opens the viewer
    URL (``cold``: nothing cached or compiled), then opens it again in the same browser
    (``warm``: a second visit, with its HTTP cache, V8's code cache and the GPU process's
    caches), then is closed and started again on that profile and opens it a third time
    (``restarted``: what is cached on disk only). ``source`` (:data:`SOURCES`) says how the
    recording reaches the viewer, ``page`` who serves the viewer's page (:data:`PAGES`; the
    ``http`` source is always the bench's page), ``gl`` which rasterizer draws WebGL
    (web_viewer.GL). Returns the timings by visit and the requests to other hosts blocked (by
    host); each timing has the WebGL ``renderer`` the browser reported."""
    from bench.loop.view import dashboard as db
    from bench.perf import web_viewer as wv

    panels = None
    if check_panels:
        panels = (db.layout(), {p.key: db.colors(p) for p in db.all_panels()})
    url, servers = _serve(rrd, source, page, url_extra)
    out: dict = {v: [] for v in VISITS}
    blocked: collections.Counter = collections.Counter()
    leaked: list[str] = []
    try:
        for _ in range(repeats):
            with tempfile.TemporaryDirectory(prefix="rerun_load_profile_") as prof:
                opts = dict(profile=Path(prof), args=chromium_args, block="network", gl=gl)
                with wv.Browser(**opts) as browser:
                    out["cold"].append(open_viewer(browser, url, panels, shared=True))
                    out["warm"].append(open_viewer(browser, url, panels, shared=True))
                blocked.update(browser.blocked)
                leaked += browser.leaked
                with wv.Browser(**opts) as browser:
                    out["restarted"].append(open_viewer(browser, url, panels, shared=True))
                blocked.update(browser.blocked)
                leaked += browser.leaked
    finally:
        for srv in servers:
            srv.stop()
    if leaked:
        raise RuntimeError(f"requests to other hosts went through: {leaked}")
    return out, dict(blocked)


def _wait_stable(page, wv, timeout_s: float = 600.0) -> float:
    prev, t_prev = None, 0.0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        img = wv.screenshot(page)
        t = time.monotonic()           # the frame shown was drawn by now (wv.wait_for_data)
        if prev is not None and prev.shape == img.shape and (prev == img).all():
            return t_prev
        prev, t_prev = img, t
    raise TimeoutError("the viewer never settled")


def _stat(vals: list) -> str:
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    return f"{min(vals):.1f} / {statistics.median(vals):.1f} s"


def _mb(runs: list[dict]) -> str:
    return "/".join(f"{r['wasm_mb']:.0f}" for r in runs)


def _summary(name: str, runs: list[dict]) -> str:
    """One line per kind of visit: min / median of each phase, CPU, load averages."""
    kinds = sorted({k for r in runs for k in r["cpu"]})
    cpu = ", ".join(f"{k} {statistics.median(r['cpu'].get(k, 0.0) for r in runs):.1f}"
                    for k in kinds if statistics.median(r["cpu"].get(k, 0.0) for r in runs)
                    >= 0.1)
    total = _stat([sum(r["cpu"].values()) for r in runs]).replace(" s", "")
    each = ", ".join(f"{r['data'] if r['data'] is not None else r['stable']:.1f}"
                     for r in runs)
    loads = ", ".join(f"{r['loadavg']:.1f}" for r in runs)
    return (f"{name}, min / median of {len(runs)}: every panel shows data "
            f"{_stat([r['data'] for r in runs])} (each: {each}); screen stable "
            f"{_stat([r['stable'] for r in runs])}; of which page first byte "
            f"{_stat([r['ttfb'] for r in runs])}, wasm fetched {_stat([r['wasm'] for r in runs])} "
            f"({_mb(runs)} MB over the wire), app started {_stat([r['app'] for r in runs])}; "
            f"Chromium CPU {total} s (median by process: {cpu}); load average {loads}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="recording to measure (default: make a run)")
    ap.add_argument("--duration", type=float, default=3600.0,
                    help="simulated seconds of the run made when no --rrd is given")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--source", choices=[*SOURCES, "both"], default="http",
                    help="how the recording reaches the viewer: http (the file, edt-bench "
                    "view; the default), grpc (a rerun gRPC proxy's replay) or both")
    ap.add_argument("--gl", choices=[*GLS, "both"], default="both",
                    help="WebGL's CPU rasterizer: swiftshader (Chromium's), llvmpipe "
                    "(Mesa's) or both (the default)")
    ap.add_argument("--page", choices=[*PAGES, "both"], default="bench",
                    help="who serves the viewer's page with --source grpc (default: bench; "
                    "both: rerun, then bench)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the one-row recording (the viewer's own cost)")
    ap.add_argument("--any-layout", action="store_true",
                    help="wait only for a stable screen, not for the dashboard's panels "
                    "(for recordings made with another layout)")
    ap.add_argument("--url-extra", default="",
                    help="appended to the viewer URL, e.g. '&renderer=webgl' (experiments)")
    ap.add_argument("--chromium-arg", action="append", default=[],
                    help="an extra Chromium flag (experiments; repeatable)")
    return ap


def _configs(args) -> list[tuple[str, str, str]]:
    """(source, GL, page) of every configuration to measure: a page only matters for grpc."""
    pages = ["rerun", "bench"] if args.page == "both" else [args.page]
    sources = list(SOURCES) if args.source == "both" else [args.source]
    gls = list(GLS) if args.gl == "both" else [args.gl]
    return [(src, gl, page) for src in sources for gl in gls
            for page in (pages if src == "grpc" else ["bench"])]


def _measure(args, rrd: Path, base: Path | None, config, blocked) -> str | None:
    """Print the load times of one configuration (and of the one-row baseline); the
    verdict's entry for it (None with --any-layout)."""
    src, gl, page = config
    opts = dict(url_extra=args.url_extra, chromium_args=args.chromium_arg)
    runs, b = load_times(rrd, args.repeats, not args.any_layout, page, source=src, gl=gl,
                         **opts)
    blocked.update(b)
    print(f"-- source: {SOURCES[src]}; WebGL: {runs['cold'][0]['renderer']}"
          + (f"; page: {PAGES[page]}" if src == "grpc" else ""), flush=True)
    for visit in VISITS:
        print(_summary(f"this recording, {visit}", runs[visit]), flush=True)
    entry = None
    if not args.any_layout:
        entry = (f"{src}/{gl}" + (f"/{page}" if src == "grpc" else "") + ": "
                 + ", ".join(f"{v} {_stat([r['data'] for r in runs[v]])}" for v in VISITS))
    if base is not None:
        runs, _ = load_times(base, args.repeats, False, page, source=src, gl=gl, **opts)
        for visit in VISITS:
            print(_summary(f"one-row recording, same dashboard, {visit}", runs[visit]),
                  flush=True)
    return entry


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="rerun_load_") as tmp:
        rrd = args.rrd or make_run(args.duration, Path(tmp) / "run")
        st = rrd_stats(rrd)
        ratio = st.get("ratio", float("nan"))
        print(f"recording {rrd} ({rrd.stat().st_size / 1e6:.1f} MB): {st['effective']} chunks "
              f"against a lower bound of {st['lower_bound']} ({ratio:.2f}x; target <= 2x); "
              f"{st['all_stores']} chunks with the blueprint")
        print(f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC, "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()}", flush=True)
        blocked: collections.Counter = collections.Counter()
        base = None if args.no_baseline else one_row_recording(Path(tmp) / "one_row.rrd")
        verdict = [v for config in _configs(args)
                   if (v := _measure(args, rrd, base, config, blocked)) is not None]
        if verdict:
            print(f"the recording, every panel shows data (min / median; goal <= {GOAL_S:g} s): "
                  + "; ".join(verdict))
        print(f"requests to other hosts, blocked: {dict(blocked)}")
        print(f"{time.strftime('%H:%M:%S', time.gmtime())} UTC, load average "
              f"{os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
