"""The ``rerun`` CLI as a child process: a gRPC server + web viewer, or the native viewer.

Rerun 0.41's SDK calls that host a server (``serve_grpc``, ``serve_web_viewer``, ``spawn``)
take no bind address and listen on every interface; the ``rerun`` CLI takes ``--bind``. So the
bench starts the CLI itself and every process connects to it:

- ``RerunServer("web")``: a gRPC proxy (``rerun --serve-grpc --bind ADDR --port G``,
  ``rerun+http://ADDR:G/proxy``) plus the web viewer's page (``http://ADDR:W``), served by
  the bench itself (:mod:`telemetry.rerun_web`: the binary's own files, with caching
  headers, so that a second visit does not fetch and compile the 43 MB .wasm again), in a
  thread of this process. ``page="rerun"`` (or a viewer that cannot be extracted) serves the
  binary's page instead: ``rerun --serve-web ... --web-viewer-port W``.
- ``RerunServer("viewer")``: ``rerun --bind ADDR --port G``, the native viewer with its own
  gRPC server (what ``rr.spawn`` starts, but bound where we say).

Both bind 127.0.0.1 unless an address is named (then :attr:`RerunServer.exposed` is true and
the caller prints a warning). The default ports (9876, 9090) are used when free, else the
kernel picks free ones; the chosen ports are in the URLs. A child that loses a port race
(another program took the port between our probe and its bind) is restarted on new ports.

Analytics: the ``rerun`` binary's analytics pipeline (``re_analytics``, native) is skipped
when ``CI`` is set ("Analytics disabled on CI" in its debug log) unless
``FORCE_RERUN_ANALYTICS`` is set; :func:`rerun_env` sets the first and removes the second for
every ``rerun`` process the bench starts. The Python SDK of 0.41 has no analytics pipeline
(checked with ``RUST_LOG=re_analytics=trace``: nothing is initialised). What the *web
viewer page* fetches is up to the browser (docs/operator.md lists it).

The binary is started directly (``rerun_cli/rerun`` of the installed wheel), not through the
``rerun`` Python wrapper script: the wrapper runs the binary as its own child and leaves it
running when it is itself terminated.
"""
from __future__ import annotations

import ipaddress
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from urllib.parse import quote

from telemetry.child import stop_child
from telemetry.rerun_binary import rerun_env, rerun_exe  # noqa: F401 (re-exported)

LOCAL = "127.0.0.1"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
READY_TIMEOUT_S = 30.0
STOP_GRACE_S = 5.0
PORT_RETRIES = 3


class RerunServerError(RuntimeError):
    """The Rerun CLI is missing, or its child did not come up."""


def is_loopback(addr: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if addr == "localhost":
        return True
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def free_port(bind: str, preferred: int) -> int:
    """``preferred`` if it can be bound on ``bind`` now, else a port the kernel picks."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    for port in (preferred, 0):
        with socket.socket(family, socket.SOCK_STREAM) as s:
            try:
                s.bind((bind, port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise RerunServerError(f"cannot bind any port on {bind}")


def grpc_url(host: str, port: int) -> str:
    """The URL an SDK or viewer connects to (``rerun+http://HOST:PORT/proxy``)."""
    host = f"[{host}]" if ":" in host else host
    return f"rerun+http://{host}:{port}/proxy"


def web_viewer_url(host: str, web_port: int, grpc: str) -> str:
    """The web viewer page opened on ``grpc`` (the page itself connects to that URL).

    ``hide_welcome_screen``: the welcome screen is what fetches the examples manifest from
    outside (``app.rerun.io``); without it the page makes one outside request fewer.
    """
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{web_port}/?url={quote(grpc, safe='')}&hide_welcome_screen"


def _connectable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


class RerunServer:
    """One ``rerun`` child (see the module docstring).

    Parameters
    ----------
    kind : {"web", "viewer"}
        Web viewer + gRPC proxy, or the native viewer.
    bind : str
        Address to listen on (default 127.0.0.1).
    grpc_port, web_port : int
        Preferred ports (used when free).
    log_path : Path or None
        Where the child's output goes (None: discarded).
    detach : bool
        Leave the child running when this process dies (the native viewer is the operator's
        window); otherwise it gets SIGTERM when we die, even by SIGKILL (``setpriv
        --pdeathsig``, where util-linux has it).
    inputs : sequence of str
        Recordings (``.rrd`` paths) the server loads and serves besides what SDKs send.
    page : {"bench", "rerun"}
        Who serves the web viewer's page (see the module docstring).
    """

    def __init__(self, kind: str, bind: str = LOCAL, grpc_port: int = DEFAULT_GRPC_PORT,
                 web_port: int = DEFAULT_WEB_PORT, log_path: Path | None = None,
                 detach: bool = False, environ=None, inputs=(), page: str = "bench"):
        if kind not in ("web", "viewer"):
            raise ValueError(f"RerunServer kind must be 'web' or 'viewer' (got {kind!r})")
        if page not in ("bench", "rerun"):
            raise ValueError(f"RerunServer page must be 'bench' or 'rerun' (got {page!r})")
        self.page = page
        self.pages = None           # the bench's page server (telemetry.rerun_web)
        self.kind = kind
        self.bind = bind
        self.preferred = (int(grpc_port), int(web_port))
        self.log_path = Path(log_path) if log_path else None
        self.detach = detach
        self.inputs = [str(p) for p in inputs]
        self.env = rerun_env(environ)
        self.proc: subprocess.Popen | None = None
        self.grpc_port: int | None = None
        self.web_port: int | None = None

    # ---- addresses -------------------------------------------------------------------------
    @property
    def exposed(self) -> bool:
        """True when the server listens beyond this machine's loopback."""
        return not is_loopback(self.bind)

    @property
    def connect_host(self) -> str:
        """Where local clients connect: the bind address, or loopback for a wildcard bind."""
        if self.bind in ("0.0.0.0", "", "::"):
            return LOCAL
        return self.bind

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.connect_host, self.grpc_port)

    @property
    def web_url(self) -> str | None:
        if self.kind != "web":
            return None
        return web_viewer_url(self.connect_host, self.web_port, self.grpc_url)

    def _bench_page(self, exe: str):
        """The bench's page server on ``web_port`` (None: serve the binary's page)."""
        if self.kind != "web" or self.page != "bench":
            return None
        from telemetry.rerun_web import ViewerPageError, ViewerPageServer, extract

        try:
            directory = extract(exe)
        except (ViewerPageError, OSError) as exc:
            self._note(f"edt-bench: serving the rerun binary's own viewer page ({exc})")
            return None
        return ViewerPageServer(directory, bind=self.bind, port=self.web_port)

    def _note(self, line: str) -> None:
        if self.log_path:
            with open(self.log_path, "a") as f:
                f.write(line + "\n")

    # ---- life cycle ------------------------------------------------------------------------
    def _command(self, exe: str) -> list[str]:
        cmd = [exe, "--bind", self.bind, "--port", str(self.grpc_port)]
        if self.kind == "web" and self.pages is not None:
            cmd += ["--serve-grpc"]
        elif self.kind == "web":
            cmd += ["--serve-web", "--web-viewer-port", str(self.web_port)]
        else:
            cmd += ["--expect-data-soon"]
        cmd += self.inputs
        if not self.detach and shutil.which("setpriv"):
            cmd = ["setpriv", "--pdeathsig", "TERM", "--", *cmd]
        return cmd

    def start(self) -> "RerunServer":
        """Pick the ports, start the child and wait until it accepts connections.

        Raises
        ------
        RerunServerError
            No ``rerun`` binary, or the child exited / did not listen within
            ``READY_TIMEOUT_S``.
        """
        exe = rerun_exe()
        if exe is None:
            raise RerunServerError("the 'rerun' CLI (rerun-sdk) is not installed")
        last = ""
        for attempt in range(PORT_RETRIES):
            pg, pw = self.preferred if attempt == 0 else (0, 0)
            self.grpc_port = free_port(self.bind, pg)
            self.web_port = free_port(self.bind, pw) if self.kind == "web" else None
            if self.web_port == self.grpc_port:
                self.web_port = free_port(self.bind, 0)
            try:
                self.pages = self._bench_page(exe)
            except OSError as exc:      # lost the web port's race
                last = f"cannot serve the viewer page on port {self.web_port}: {exc}"
                continue
            last = self._spawn(self._command(exe))
            if not last:
                if self.pages is not None:
                    self.pages.start()
                return self
            if self.pages is not None:
                self.pages.stop()
                self.pages = None
        raise RerunServerError(f"rerun {self.kind} server did not start: {last}")

    def _spawn(self, cmd: list[str]) -> str:
        """Start one child; '' when it listens, else why it failed (the child is gone)."""
        out = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT, env=self.env,
                                         start_new_session=True)
        except OSError as exc:
            return f"cannot run {cmd[0]}: {exc}"
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        ports = [self.grpc_port] + ([self.web_port] if self.web_port else [])
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                return f"exited with code {self.proc.returncode}{self._log_tail()}"
            if all(_connectable(self.connect_host, p) for p in ports):
                return ""
            time.sleep(0.1)
        self.stop()
        return f"not listening on {ports} after {READY_TIMEOUT_S:g} s{self._log_tail()}"

    def _log_tail(self) -> str:
        if not self.log_path:
            return ""
        try:
            tail = self.log_path.read_text(errors="replace").strip().splitlines()[-3:]
        except OSError:
            return ""
        return (": " + " | ".join(tail)) if tail else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after ``STOP_GRACE_S``; returns the exit code (None if none)."""
        if self.pages is not None:
            self.pages.stop()
            self.pages = None
        return stop_child(self.proc, signal.SIGTERM, STOP_GRACE_S).returncode

    def describe(self) -> dict:
        """What the run summary says about the server."""
        return {"kind": self.kind, "bind": self.bind, "grpc_url": self.grpc_url,
                "web_url": self.web_url, "pid": self.proc.pid if self.proc else None,
                "exposed": self.exposed}


def optimize_rrd(parts: list[Path], out: Path, timeout_s: float = 300.0) -> None:
    """Merge Rerun parts into one compacted recording: ``rerun rrd optimize -o OUT parts``.

    ``rrd optimize`` merges like ``rrd merge`` and compacts the chunks (its ``object-store``
    profile, ~2 MiB chunks), so a viewer loads the run as a few dozen chunks instead of one
    per logging batch.

    Raises
    ------
    RerunServerError
        No CLI, no part, or the CLI failed (its message included).
    """
    exe = rerun_exe()
    if exe is None:
        raise RerunServerError("cannot merge the Rerun parts: the 'rerun' CLI (rerun-sdk) is "
                               "not installed")
    have = [str(p) for p in parts if Path(p).exists() and Path(p).stat().st_size > 0]
    if not have:
        raise RerunServerError("no Rerun parts were written (did the processes start?)")
    res = subprocess.run([exe, "rrd", "optimize", "-o", str(out), *have], capture_output=True,
                         text=True, timeout=timeout_s, env=rerun_env())
    if res.returncode != 0:
        raise RerunServerError(f"rerun rrd optimize failed ({res.returncode}): "
                               f"{res.stderr.strip()[-400:]}")
