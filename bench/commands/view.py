"""Open a saved run in the web viewer: serve its recording and the viewer's page on 127.0.0.1.

The bench's own copy of the Rerun web viewer's page (telemetry/rerun_web.py: cacheable, no
outside fonts or update check) and the run's ``run.rrd`` from the same local HTTP server; the
printed URL opens the dashboard on the whole run, the time cursor at its end. The viewer
downloads the file in one response, which loads a long run about twice as fast as replaying
it through a gRPC proxy (``rerun --serve-web run.rrd``; figures in docs/operator.md, "Recording
size and load time"). Serves until Ctrl-C.

RUN is a run folder (its ``run.rrd``, or the parts ``bench.rrd``, ``plant.rrd``, ``fsw.rrd``
when joining them failed) or one or more ``.rrd`` files.

From another machine, keep the default address and tunnel the one port:
  laptop$ ssh -N -L 9090:127.0.0.1:9090 bench     then open the printed URL on the laptop

examples:
  edt-bench view runs/20261222T061500.123Z      the run folder's run.rrd, http://127.0.0.1:9090/...
  edt-bench view run.rrd --port 0                any free port
  edt-bench view runs/<ts> --bind 0.0.0.0        every interface (warning: no authentication)
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

HELP = "open a saved run in the web viewer: its recording and the viewer page on 127.0.0.1"
PARTS = ("bench.rrd", "plant.rrd", "fsw.rrd")
MAGIC = b"RRF2"


def add_arguments(parser) -> None:
    parser.add_argument("runs", nargs="+", metavar="RUN",
                        help="a run folder (its run.rrd) or .rrd files")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                        help="address to listen on (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=9090,
                        help="port to listen on; another free one when it is taken "
                        "(default 9090; 0: any free port)")


def recordings_of(paths: list[str]) -> list[Path]:
    """The ``.rrd`` files to serve for the RUN arguments; BenchError with what is wrong."""
    from bench.errors import BenchError

    out: list[Path] = []
    for arg in paths:
        p = Path(arg)
        if p.is_dir():
            if (p / "run.rrd").is_file():
                files = [p / "run.rrd"]
            else:
                files = [p / n for n in PARTS if (p / n).is_file()]
            if not files:
                raise BenchError(f"{p}: no run.rrd (nor {', '.join(PARTS)}) in this folder; "
                                 "was the run made with --rerun off?")
        elif p.is_file():
            files = [p]
        else:
            raise BenchError(f"{p}: no such run folder or file")
        for f in files:
            try:
                with open(f, "rb") as fh:
                    head = fh.read(len(MAGIC))
            except OSError as exc:
                raise BenchError(f"{f}: cannot read it ({exc.strerror})") from None
            if head != MAGIC:
                raise BenchError(f"{f}: not a Rerun recording (an .rrd file starts with "
                                 f"{MAGIC.decode()!r})")
            out.append(f.resolve())
    return out


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def open_server(args, log=None):
    """Check the RUN arguments, start the page server with their recordings; returns it
    (started). ``log`` gets the operator's messages (default: stderr)."""
    from bench.errors import BenchError
    from telemetry.rerun_server import free_port, is_loopback, rerun_exe
    from telemetry.rerun_web import ViewerPageError, ViewerPageServer, extract

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    files = recordings_of(args.runs)
    if not 0 <= args.port <= 65535:
        raise BenchError(f"--port {args.port}: not a port number (0..65535)")
    exe = rerun_exe()
    if exe is None:
        raise BenchError("the 'rerun' CLI (rerun-sdk) is not installed")
    try:
        directory = extract(exe)
        port = free_port(args.bind, args.port)
        pages = ViewerPageServer(directory, bind=args.bind, port=port)
    except (ViewerPageError, OSError) as exc:
        raise BenchError(f"cannot serve the viewer page on {args.bind}:{args.port}: {exc}") \
            from None
    names: list[str] = []
    for i, f in enumerate(files):
        name = f.name if f.name not in names else f"{f.stem}-{i}.rrd"
        names.append(pages.add_recording(f, name))
    if not is_loopback(args.bind):
        log(f"edt-bench view: warning: listening on {args.bind}: anyone who reaches this "
            "machine can download the recordings (no authentication)")
    size = sum(f.stat().st_size for f in files) / 1e6
    log(f"edt-bench view: {len(files)} recording(s), {size:.1f} MB: "
        + ", ".join(str(f) for f in files))
    return pages.start()


def run(args) -> int:
    signal.signal(signal.SIGTERM, _interrupt)
    pages = open_server(args)
    print(pages.recording_url(), flush=True)
    print("edt-bench view: serving until Ctrl-C", file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("edt-bench view: stopped", file=sys.stderr)
        return 0
    finally:
        pages.stop()
