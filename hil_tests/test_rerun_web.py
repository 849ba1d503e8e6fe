"""The bench's copy of the Rerun web viewer's page (telemetry/rerun_web.py): taken from the
installed ``rerun`` binary (nothing downloaded), patched so that the browser can compile the
.wasm while it streams and cache it, and served on 127.0.0.1 with caching headers."""
import http.client

import pytest

from telemetry import rerun_web
from telemetry.rerun_server import rerun_exe

pytestmark = pytest.mark.skipif(rerun_exe() is None, reason="needs the rerun CLI (rerun-sdk)")


@pytest.fixture(scope="module")
def viewer_dir(tmp_path_factory):
    return rerun_web.extract(root=tmp_path_factory.mktemp("rerun-web"))


def _get(port, path, headers=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r, body


def test_the_page_comes_from_the_binary_and_keeps_instantiate_streaming(viewer_dir):
    raw = (viewer_dir / "index.html").read_text()
    assert "delete WebAssembly.instantiateStreaming" in raw   # the binary's page, as sent
    assert (viewer_dir / "re_viewer_bg.wasm").read_bytes()[:4] == b"\0asm"
    key = viewer_dir.name
    page = rerun_web.patch_page(raw, key)
    assert "delete WebAssembly.instantiateStreaming" not in page
    assert f'<script src="{key}/re_viewer.js">' in page
    assert f'wasm_bindgen(fetch("./{key}/re_viewer_bg.wasm"))' in page
    assert "new ReadableStream" not in page                   # no re-built Response
    assert "console.debug = function" in page
    assert "fonts.googleapis.com" in raw and "fonts.g" not in page   # nothing from outside
    assert "check_for_updates_on_startup: false," in page
    assert "console.debug = function" not in rerun_web.patch_page(raw, key, False)
    with pytest.raises(rerun_web.ViewerPageError):
        rerun_web.patch_page("<html></html>", key)
    # a second call finds the extracted copy (same directory, nothing started)
    assert rerun_web.extract(root=viewer_dir.parent) == viewer_dir


def test_the_page_server_is_local_and_cacheable(viewer_dir):
    srv = rerun_web.ViewerPageServer(viewer_dir).start()
    try:
        url = srv.url("rerun+http://127.0.0.1:9876/proxy")
        assert url.startswith(f"http://127.0.0.1:{srv.port}/?url=rerun%2Bhttp")
        assert srv.httpd.server_address[0] == "127.0.0.1"
        r, body = _get(srv.port, "/?url=x")
        assert r.status == 200 and r.getheader("Cache-Control") == "no-cache"
        assert b"instantiateStreaming;" not in body and r.getheader("ETag")
        r2, body2 = _get(srv.port, "/", {"If-None-Match": r.getheader("ETag")})
        assert r2.status == 304 and body2 == b""
        r, body = _get(srv.port, f"/{srv.key}/re_viewer_bg.wasm")
        assert r.status == 200 and r.getheader("Content-Type") == "application/wasm"
        assert "immutable" in r.getheader("Cache-Control") and body[:4] == b"\0asm"
        assert int(r.getheader("Content-Length")) == len(body) > 10_000_000
        for missing in ("/re_viewer_bg.wasm", f"/{srv.key}/../index.html", "/x/y/z"):
            assert _get(srv.port, missing)[0].status == 404, missing
    finally:
        srv.stop()


# ---- saved recordings: /recordings/<name>, edt-bench view ------------------------------------

def _tiny_rrd(path):
    import rerun as rr

    rec = rr.RecordingStream("micro-edoard-bench")
    rec.save(str(path))
    rec.set_time("sim_time", duration=0.0)
    rec.log("plant/truth/alpha_deg", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return path


def test_the_page_server_serves_a_saved_recording_from_disk(viewer_dir, tmp_path):
    from urllib.parse import parse_qs, urlparse

    rrd = _tiny_rrd(tmp_path / "run.rrd")
    srv = rerun_web.ViewerPageServer(viewer_dir).start()
    try:
        assert srv.add_recording(rrd) == "run.rrd"
        r, body = _get(srv.port, "/recordings/run.rrd")
        assert r.status == 200 and body == rrd.read_bytes() and body[:4] == b"RRF2"
        assert r.getheader("Content-Type") == "application/octet-stream"
        assert r.getheader("Cache-Control") == "no-cache"
        etag = r.getheader("ETag")
        r2, body2 = _get(srv.port, "/recordings/run.rrd", {"If-None-Match": etag})
        assert r2.status == 304 and body2 == b""
        # A rewritten file is a new version (size/mtime in the tag).
        rrd.write_bytes(rrd.read_bytes() + b"\0")
        r3, body3 = _get(srv.port, "/recordings/run.rrd", {"If-None-Match": etag})
        assert r3.status == 200 and len(body3) == len(body) + 1
        # Only what was added: no other name, no path out of the table, a vanished file 404s.
        for path in ("/recordings/other.rrd", "/recordings/../index.html",
                     "/recordings/%2e%2e/run.rrd", "/recordings/"):
            assert _get(srv.port, path)[0].status == 404, path
        srv.add_recording(tmp_path / "gone.rrd")
        assert _get(srv.port, "/recordings/gone.rrd")[0].status == 404
        url = urlparse(srv.recording_url(["run.rrd"]))
        assert url.hostname == "127.0.0.1" and url.port == srv.port
        q = parse_qs(url.query, keep_blank_values=True)
        assert q["url"] == [f"http://127.0.0.1:{srv.port}/recordings/run.rrd"]
        assert "hide_welcome_screen" in q
    finally:
        srv.stop()
    for bad in ("../run.rrd", "a/b.rrd", "run.txt", ".rrd", "-x.rrd"):
        with pytest.raises(ValueError):
            srv.add_recording(rrd, bad)


def test_edt_bench_view_serves_a_run_folder_until_interrupted(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import urllib.request
    from urllib.parse import parse_qs, urlparse

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    rrd = _tiny_rrd(run_dir / "run.rrd")
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "view", str(run_dir),
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        line = proc.stdout.readline()
        url = urlparse(line.strip())
        assert url.scheme == "http" and url.hostname == "127.0.0.1", (line, proc.stderr.read())
        data = parse_qs(url.query)["url"][0]
        with urllib.request.urlopen(data, timeout=30) as r:
            assert r.read() == rrd.read_bytes()
        with urllib.request.urlopen(line.strip(), timeout=30) as r:
            assert b"re_viewer.js" in r.read()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        err = proc.stderr.read()
        assert "1 recording(s)" in err and "stopped" in err and "warning" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("what, message", [
    ("missing", "no such run folder or file"),
    ("empty_dir", "no run.rrd"),
    ("not_rrd", "not a Rerun recording"),
])
def test_edt_bench_view_says_what_is_wrong_with_its_argument(tmp_path, what, message):
    import subprocess
    import sys

    target = tmp_path / what
    if what == "empty_dir":
        target.mkdir()
    elif what == "not_rrd":
        target.write_text("hello")
    res = subprocess.run([sys.executable, "-m", "bench.cli", "view", str(target)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, \
        res.stderr


def test_edt_bench_view_on_a_named_address_warns(monkeypatch, tmp_path):
    """--bind ADDR listens where the operator says, and says what that exposes. (Nothing is
    bound: a test must not open a listener beyond loopback.)"""
    import argparse

    from bench.commands import view
    from telemetry import rerun_server

    class FakePages:
        def __init__(self, directory, bind, port):
            self.bind, self.port, self.recordings = bind, port, {}

        def add_recording(self, path, name):
            self.recordings[name] = path
            return name

        def start(self):
            return self

    monkeypatch.setattr(rerun_web, "ViewerPageServer", FakePages)
    monkeypatch.setattr(rerun_server, "free_port", lambda bind, port: 9090)
    _tiny_rrd(tmp_path / "a.rrd")
    _tiny_rrd(tmp_path / "b.rrd")
    (tmp_path / "sub").mkdir()
    _tiny_rrd(tmp_path / "sub" / "a.rrd")
    for bind, warned in (("0.0.0.0", True), ("127.0.0.1", False), ("::1", False)):
        lines = []
        args = argparse.Namespace(runs=[str(tmp_path / "a.rrd"), str(tmp_path / "b.rrd"),
                                        str(tmp_path / "sub" / "a.rrd")], bind=bind, port=9090)
        pages = view.open_server(args, log=lines.append)
        assert pages.bind == bind
        assert any("warning" in m and bind in m and "no authentication" in m
                   for m in lines) == warned, lines
        # Same file names from two folders are served under distinct names.
        assert sorted(pages.recordings) == ["a-2.rrd", "a.rrd", "b.rrd"]
