"""The Rerun web viewer's page, served by the bench with caching headers, so that a second
visit reuses what the browser already fetched and compiled.

The ``rerun`` binary's own web server (``rerun --serve-web``) sends the viewer's files with no
caching headers, and its page deletes ``WebAssembly.instantiateStreaming`` and hands the
43 MB ``re_viewer_bg.wasm`` to wasm-bindgen as a re-built ``Response`` (for a download
progress bar). So every visit fetches the 43 MB again and compiles them from scratch: a
browser caches compiled WebAssembly only for a module compiled by ``instantiateStreaming``
straight from a fetched, HTTP-cacheable response.

Here the viewer's files are taken **from the installed ``rerun`` binary** (its web server,
run once on 127.0.0.1; nothing is downloaded) into a cache directory keyed by the binary,
(the page as the binary sends it), and served by a small HTTP server bound to 127.0.0.1 (or the operator's address):

- ``/`` : the viewer's page, patched (:func:`patch_page`, when served): ``instantiateStreaming``
  is kept, the ``.wasm`` response goes to wasm-bindgen as fetched (no progress bar) from a
  versioned path, the viewer's debug-level console messages are dropped, and so are the
  page's web-font links (``fonts.googleapis.com``) and the viewer's update check at start-up
  (``api.github.com``: the viewer's own ``check_for_updates_on_startup`` option, which the
  binary's page does not set). Sent with ``Cache-Control: no-cache`` and an ``ETag`` (revalidated, 304).
- ``/<key>/re_viewer.js``, ``/<key>/re_viewer_bg.wasm``, icons: ``<key>`` names the binary's
  build, so they are ``Cache-Control: public, max-age=31536000, immutable`` with an ``ETag``.

The page connects to the run's gRPC proxy (``?url=rerun+http://.../proxy``) as with the
binary's page (:meth:`ViewerPageServer.url`), or opens saved recordings it serves itself:

- ``/recordings/<name>``: an ``.rrd`` file added with :meth:`ViewerPageServer.add_recording`
  (``edt-bench view``, and ``--rerun serve`` once the run's ``run.rrd`` is written), read from
  disk at each request, ``Cache-Control: no-cache`` with an ``ETag`` (size and mtime);
  :meth:`ViewerPageServer.recording_url` builds the viewer URL. The viewer downloads such a
  file in one HTTP response and ingests it as it streams in, which here takes about half the
  time of the same file replayed to it by a gRPC proxy (docs/operator.md, "Recording size and
  load time").
"""
from __future__ import annotations

import hashlib
import http.server
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from urllib.parse import quote

from telemetry.child import stop_child
from telemetry.rerun_binary import rerun_env, rerun_exe

ROOT = Path(__file__).resolve().parents[1]
FILES = ("index.html", "re_viewer.js", "re_viewer_bg.wasm", "favicon.ico",
         "apple-touch-icon.png")
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript",
         ".wasm": "application/wasm", ".ico": "image/x-icon", ".png": "image/png"}
IMMUTABLE = "public, max-age=31536000, immutable"
RECORDINGS = "/recordings/"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\.rrd")


class ViewerPageError(RuntimeError):
    """The viewer's files could not be taken from the ``rerun`` binary."""


def cache_root() -> Path:
    """Where extracted viewers live: ``EDT_RERUN_WEB_CACHE``, else the repository's
    ``.cache/rerun-web`` (git-ignored)."""
    env = os.environ.get("EDT_RERUN_WEB_CACHE")
    return Path(env) if env else ROOT / ".cache" / "rerun-web"


def binary_key(exe: str) -> str:
    """A short name for this build of the ``rerun`` binary (its size and mtime, and its
    version from the wheel's metadata)."""
    st = os.stat(exe)
    try:
        from importlib.metadata import version
        ver = version("rerun-sdk")
    except Exception:  # noqa: BLE001 - a binary on PATH without the wheel
        ver = "bin"
    h = hashlib.sha256(f"{exe}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:10]
    return f"{ver}-{h}"


QUIET_CONSOLE = """
      // edt-bench: the viewer logs at debug level to the console (~9000 console.debug calls
      // in a load, most of them naga translating shaders); a browser keeps every message for
      // its developer tools (and sends it to any attached tool, Playwright too). Dropped;
      // info, warnings and errors still go to the console.
      console.debug = function () {};
"""


def patch_page(html: str, key: str, quiet_console: bool = True) -> str:
    """The binary's page with ``instantiateStreaming`` kept and the ``.wasm`` response handed
    to wasm-bindgen as fetched, both from ``/<key>/``; with ``quiet_console`` the viewer's
    debug-level console messages dropped (:data:`QUIET_CONSOLE`). Raises ViewerPageError
    when the page is not the one this was written for (rerun-sdk is pinned)."""
    out, n = re.subn(r"\n\s*delete WebAssembly\.instantiateStreaming;\n",
                     QUIET_CONSOLE if quiet_console else "\n", html)
    if n != 1:
        raise ViewerPageError("the viewer page no longer deletes instantiateStreaming")
    out, n = re.subn(r'<script src="re_viewer\.js"></script>',
                     f'<script src="{key}/re_viewer.js"></script>', out)
    if n != 1:
        raise ViewerPageError("the viewer page loads no re_viewer.js")
    start = out.find("async function wasm_with_progress() {")
    end = out.find("wasm_with_progress();", start)
    if start < 0 or end < 0:
        raise ViewerPageError("the viewer page has no wasm_with_progress()")
    body = ("async function wasm_with_progress() {\n"
            "          // edt-bench: the fetched response itself, so that the browser can\n"
            "          // compile it while it streams and cache the compiled code.\n"
            f'          wasm_bindgen(fetch("./{key}/re_viewer_bg.wasm"))\n'
            "            .then(() => (clearTimeout(timeoutId), on_wasm_loaded()))\n"
            "            .catch(on_wasm_error);\n"
            "        }\n\n        ")
    out = out[:start] + body + out[end:]
    # Local only: no web font from outside (the viewer draws with its own fonts; the page's
    # loading text falls back to a local sans-serif), no update check at start-up.
    out, n = re.subn(r'\s*<link rel="preconnect" href="https://fonts\.[a-z.]+"[^>]*/>', "", out)
    out, m = re.subn(r'\s*<link\s+href="https://fonts\.googleapis\.com/[^"]*"\s+'
                     r'rel="stylesheet"\s*/>', "", out)
    if n != 2 or m != 1:
        raise ViewerPageError("the viewer page's font links changed")
    out, n = re.subn(r"(\n\s*)enable_history: true,",
                     r"\1enable_history: true,\1check_for_updates_on_startup: false,", out)
    if n != 1:
        raise ViewerPageError("the viewer page builds its options differently")
    out = out.replace('href="favicon.ico"', f'href="{key}/favicon.ico"')
    out = out.replace('href="apple-touch-icon.png"', f'href="{key}/apple-touch-icon.png"')
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def extract(exe: str | None = None, root: Path | None = None, timeout_s: float = 60.0) -> Path:
    """The directory holding this binary's viewer files (``FILES``, the page patched),
    extracting them first if needed: ``rerun --serve-web`` on 127.0.0.1 (analytics off),
    its files fetched over loopback, written atomically. Returns the directory."""
    exe = exe or rerun_exe()
    if exe is None:
        raise ViewerPageError("the 'rerun' CLI (rerun-sdk) is not installed")
    key = binary_key(exe)
    root = root or cache_root()
    done = root / key
    if all((done / f).is_file() for f in FILES):
        return done
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
    gp, wp = _free_port(), _free_port()
    cmd = [exe, "--bind", "127.0.0.1", "--port", str(gp), "--serve-web",
           "--web-viewer-port", str(wp)]
    if shutil.which("setpriv"):
        cmd = ["setpriv", "--pdeathsig", "TERM", "--", *cmd]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=rerun_env(), start_new_session=True)
    try:
        deadline = time.monotonic() + timeout_s
        for name in FILES:
            path = "" if name == "index.html" else name
            while True:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{wp}/{path}",
                                                timeout=timeout_s) as resp:
                        data = resp.read()
                    break
                except OSError as exc:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise ViewerPageError(f"cannot take the viewer's {name} from "
                                              f"{exe}: {exc}") from None
                    time.sleep(0.1)
            (tmp / name).write_bytes(data)
        try:
            tmp.rename(done)
        except OSError:  # another process extracted it meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
    finally:
        stop_child(proc, signal.SIGTERM, grace_s=5.0)
        shutil.rmtree(tmp, ignore_errors=True)
    return done


class _Handler(http.server.BaseHTTPRequestHandler):
    server_version = "edt-bench-viewer"
    protocol_version = "HTTP/1.1"

    def log_message(self, *args) -> None:  # quiet
        pass

    def do_HEAD(self) -> None:  # noqa: N802
        self.do_GET(body=False)

    def do_GET(self, body: bool = True) -> None:  # noqa: N802
        srv: ViewerPageServer = self.server.viewer  # type: ignore[attr-defined]
        path = self.path.split("?", 1)[0]
        if path.startswith(RECORDINGS):
            self._recording(srv.recordings.get(path[len(RECORDINGS):]), body)
            return
        if path in ("/", "/index.html"):
            name, cache = "index.html", "no-cache"
        elif path.startswith(f"/{srv.key}/") and path.count("/") == 2:
            name, cache = path.rsplit("/", 1)[1], IMMUTABLE
        else:
            name, cache = None, None
        item = srv.files.get(name) if name else None
        if item is None:
            self.send_response(404)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        data, etag = item
        if self.headers.get("If-None-Match") == etag:
            self.send_response(304)
            self.send_header("ETag", etag)
            self.send_header("Cache-Control", cache)
            self.end_headers()
            return
        self.send_response(200)
        self.send_header("Content-Type", TYPES.get(Path(name).suffix, "application/octet-stream"))
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", cache)
        self.send_header("ETag", etag)
        self.end_headers()
        if body:
            try:
                self.wfile.write(data)
            except (BrokenPipeError, ConnectionResetError):
                pass


    def _recording(self, file: Path | None, body: bool) -> None:
        """A saved recording, streamed from disk (it can be large)."""
        try:
            st = file.stat() if file is not None else None
        except OSError:
            st = None
        if st is None:
            self.send_response(404)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        etag = f'"{st.st_size:x}-{st.st_mtime_ns:x}"'
        if self.headers.get("If-None-Match") == etag:
            self.send_response(304)
            self.send_header("ETag", etag)
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            return
        self.send_response(200)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(st.st_size))
        self.send_header("Cache-Control", "no-cache")
        self.send_header("ETag", etag)
        self.end_headers()
        if not body:
            return
        try:
            with open(file, "rb") as f:
                shutil.copyfileobj(f, self.wfile, 1 << 20)
        except (BrokenPipeError, ConnectionResetError):
            pass


class ViewerPageServer:
    """The viewer's files (:func:`extract`) over HTTP on ``bind:port`` (port 0: a free one),
    in a daemon thread of this process. ``start()``, ``stop()``, :meth:`url`."""

    def __init__(self, directory: Path, bind: str = "127.0.0.1", port: int = 0,
                 quiet_console: bool = True):
        self.dir = Path(directory)
        self.key = self.dir.name
        self.bind = bind
        self.recordings: dict[str, Path] = {}
        self.files = {}
        for name in FILES:
            data = (self.dir / name).read_bytes()
            if name == "index.html":
                data = patch_page(data.decode(), self.key, quiet_console).encode()
            self.files[name] = (data, '"' + hashlib.sha256(data).hexdigest()[:20] + '"')
        family = socket.AF_INET6 if ":" in bind else socket.AF_INET
        cls = type("_Srv", (http.server.ThreadingHTTPServer,),
                   {"address_family": family, "daemon_threads": True})
        self.httpd = cls((bind, port), _Handler)
        self.httpd.viewer = self
        self.port = self.httpd.server_address[1]
        self._thread: threading.Thread | None = None

    def start(self) -> "ViewerPageServer":
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True,
                                        name="rerun-web-page")
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self.httpd.server_close()

    def add_recording(self, path: Path, name: str | None = None) -> str:
        """Serve the ``.rrd`` file ``path`` at ``/recordings/<name>`` (default: its file name);
        returns the name. Raises ValueError for a name that is no plain ``*.rrd`` file name."""
        name = name or Path(path).name
        if not _NAME.fullmatch(name):
            raise ValueError(f"a served recording needs a plain *.rrd file name (got {name!r})")
        self.recordings[name] = Path(path)
        return name

    def _host(self, host: str | None) -> str:
        host = host or self.bind
        if host in ("0.0.0.0", "", "::"):
            host = "127.0.0.1"
        return f"[{host}]" if ":" in host else host

    def url(self, grpc: str, host: str | None = None, extra: str = "") -> str:
        """The page opened on ``grpc`` (see :func:`telemetry.rerun_server.web_viewer_url`)."""
        return (f"http://{self._host(host)}:{self.port}/?url={quote(grpc, safe='')}"
                "&hide_welcome_screen" + extra)

    def recording_url(self, names=None, host: str | None = None, extra: str = "") -> str:
        """The page opened on the served recordings ``names`` (default: all of them), each
        given to the viewer as the URL of its file on this server."""
        names = list(self.recordings) if names is None else list(names)
        base = f"http://{self._host(host)}:{self.port}"
        urls = "&".join(f"url={quote(base + RECORDINGS + n, safe='')}" for n in names)
        return f"{base}/?{urls}&hide_welcome_screen{extra}"
