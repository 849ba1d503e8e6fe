"""How a run's Rerun recording compares with its chunk lower bound, and how fast it loads in
the web viewer here (headless Chromium, SwiftShader WebGL).

    python -m bench.perf.rerun_load                    # makes a one-hour lock-step run first
    python -m bench.perf.rerun_load --rrd runs/<ts>/run.rrd --repeats 5

1. ``rerun rrd stats`` of the recording: its chunks against the "theoretical lower bound"
   Rerun computes (object-store profile, ~2 MiB chunks); the issue's bar is 2x.
2. Load time: the web viewer page is opened on a local ``rerun --serve-web`` (empty) and,
   once its app runs, told to read the recording from a second local server
   (``WebHandle.add_receiver``); the clock runs from there until every panel of the dashboard
   shows its data *and* two consecutive screenshots are identical (nothing left to ingest or
   draw). Every repeat uses a fresh page. Also measured the same way: a one-row recording
   with the same dashboard, i.e. what the viewer costs here whatever the data (its first
   frames in SwiftShader), so the difference is what the recording itself costs.

Figures follow the host: the script prints the load average with them (a 2-core machine
shared with other jobs), and the CPU seconds Chromium's processes used, which vary less.
"""
from __future__ import annotations

import argparse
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

    from bench.loop.dashboard import blueprint
    from telemetry.rerun_stream import APP_ID

    rec = rr.RecordingStream(APP_ID)
    rec.save(str(path), default_blueprint=blueprint())
    rec.set_time("sim_time", duration=0.0)
    rec.log("plant/truth/alpha_deg", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return path


def chromium_cpu_s() -> float:
    """CPU seconds used so far by every Chromium process of this machine."""
    tck = os.sysconf("SC_CLK_TCK")
    total = 0
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if b"chromium" not in (d / "cmdline").read_bytes():
                continue
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            total += int(f[11]) + int(f[12])
        except OSError:
            continue
    return total / tck


def load_times(rrd: Path, repeats: int, check_panels: bool) -> list[dict]:
    """Seconds from ``add_receiver`` to a complete, stable dashboard, per repeat."""
    from bench.loop import dashboard as db
    from bench.perf import web_viewer as wv
    from telemetry.rerun_server import RerunServer

    lay = db.layout()
    colors = {p.key: db.colors(p) for p in db.all_panels()} if check_panels else None
    page_srv = RerunServer("web", grpc_port=0, web_port=0).start()
    data_srv = RerunServer("web", grpc_port=0, web_port=0, inputs=[rrd]).start()
    out = []
    try:
        with wv.Browser() as browser:
            for _ in range(repeats):
                page = browser.page()
                wv.start_app(page, f"http://127.0.0.1:{page_srv.web_port}/")
                time.sleep(1.0)  # the page settles after its app started
                cpu0, t0 = chromium_cpu_s(), time.monotonic()
                page.evaluate(f"window._handle.add_receiver({data_srv.grpc_url!r})")
                if check_panels:
                    _, _, t_done = wv.wait_for_data(page, lay, colors, db.UPPER_SHARE,
                                                    db.panel_share, timeout_s=600, stable=True)
                else:
                    t_done = _wait_stable(page, wv)
                out.append({"load_s": t_done - t0, "cpu_s": chromium_cpu_s() - cpu0,
                            "loadavg": os.getloadavg()[0]})
                page.close()
            blocked = dict(browser.blocked)
    finally:
        page_srv.stop()
        data_srv.stop()
    for r in out:
        r["blocked"] = blocked
    return out


def _wait_stable(page, wv, timeout_s: float = 600.0) -> float:
    prev, t_prev = None, 0.0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        t = time.monotonic()
        img = wv.screenshot(page)
        if prev is not None and prev.shape == img.shape and (prev == img).all():
            return t_prev
        prev, t_prev = img, t
    raise TimeoutError("the viewer never settled")


def _summary(name: str, runs: list[dict]) -> str:
    ts = [r["load_s"] for r in runs]
    cpu = [r["cpu_s"] for r in runs]
    each = ", ".join(f"{t:.1f}" for t in ts)
    loads = ", ".join(f"{r['loadavg']:.1f}" for r in runs)
    return (f"{name}: load {min(ts):.1f} s min / {statistics.median(ts):.1f} s median of "
            f"{len(ts)} (each: {each}); Chromium CPU {min(cpu):.1f} / "
            f"{statistics.median(cpu):.1f} s; load average {loads}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="recording to measure (default: make a run)")
    ap.add_argument("--duration", type=float, default=3600.0,
                    help="simulated seconds of the run made when no --rrd is given")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the one-row recording (the viewer's own cost)")
    ap.add_argument("--any-layout", action="store_true",
                    help="wait only for a stable screen, not for the dashboard's panels "
                    "(for recordings made with another layout)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="rerun_load_") as tmp:
        rrd = args.rrd or make_run(args.duration, Path(tmp) / "run")
        st = rrd_stats(rrd)
        ratio = st.get("ratio", float("nan"))
        print(f"recording {rrd} ({rrd.stat().st_size / 1e6:.1f} MB): {st['effective']} chunks "
              f"against a lower bound of {st['lower_bound']} ({ratio:.2f}x; target <= 2x); "
              f"{st['all_stores']} chunks with the blueprint")
        print(f"uptime: {os.getloadavg()}", flush=True)
        runs = load_times(rrd, args.repeats, not args.any_layout)
        print(_summary("web viewer, this recording", runs), flush=True)
        if not args.no_baseline:
            base = one_row_recording(Path(tmp) / "one_row.rrd")
            print(_summary("web viewer, one-row recording, same dashboard",
                           load_times(base, args.repeats, False)))
        print(f"requests to other hosts, blocked: {runs[-1]['blocked']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
