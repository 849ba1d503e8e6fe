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
