"""The Rerun web viewer in headless Chromium: open it on 127.0.0.1, block and count every
request to another host, find the dashboard's panels on a screenshot and tell whether each
shows data. Used by the browser test (hil_tests/test_browser_view.py) and the load-time
benchmark (bench/perf/rerun_load.py).

The browser is Debian's ``chromium`` driven by Playwright (``executable_path``: Playwright
downloads no browser). As root Chromium needs ``--no-sandbox``; the background-networking
flags stop its own calls home (update checks, component downloads), which a closed network
refuses anyway. There is no GPU here: WebGL runs on a CPU rasterizer (:data:`GL`), by default
SwiftShader, Chromium's own (what it uses on any machine without a usable GPU); or Mesa's
llvmpipe (Debian's software OpenGL ES, through ANGLE's EGL backend), about twice as fast on
this host. Either way every frame is slow: the timings are this host's, not a desktop's.

Panels are found from the screen, not assumed: Rerun draws a 1-pixel separator line of one
grey between the top bar and the viewport and between the viewport and the time panel;
between those the dashboard's layout (:func:`bench.loop.view.dashboard.layout`) fixes where each
panel is, by its shares. A panel *shows data* when enough pixels of its own series' colours
(those its writers log, :func:`bench.loop.view.dashboard.colors`) lie inside its data area (the
plot, right of its legend); a panel whose series are coloured at run time (the bus
counters) must show enough saturated pixels there instead.
"""
from __future__ import annotations

import collections
import io
import time
from dataclasses import dataclass
from urllib.parse import urlparse

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-default-apps", "--no-default-browser-check"]
# WebGL's rasterizer -> Chromium's flags for it (UNMASKED_RENDERER_WEBGL says which one ran:
# "... SwiftShader driver", "ANGLE (Mesa/X.org, llvmpipe (LLVM ...), OpenGL ES 3.2)").
GL = {"swiftshader": ["--disable-gpu"],
      "llvmpipe": ["--use-gl=angle", "--use-angle=gl-egl", "--ignore-gpu-blocklist"]}
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1", "[::1]"}
VIEWPORT = {"width": 1600, "height": 1000}
# Measured on Rerun 0.41's web viewer (dark theme): header height and title bars in pixels.
COLUMN_TAB_PX = 26       # the one-tab container heading each upper column
TITLE_PX = 26            # a view's title bar
AXIS_PX = 14             # the time-axis labels under a plot (its bottom edge, where a line at
                         # the axis minimum is drawn, stays inside the data area)
MARGIN_PX = 6
COLOR_TOL = 40.0         # RGB distance accepted as "the series colour" (anti-aliasing)
MIN_DATA_PX = 120        # a line across the data area is several hundred pixels
LEGEND_FRACTION = 0.4    # the legend sits in the plot's top left, within 40 % of its width


@dataclass
class Rect:
    x0: int
    y0: int
    x1: int
    y1: int

    def inner(self, top: int, bottom: int, side: int = MARGIN_PX) -> "Rect":
        return Rect(self.x0 + side, self.y0 + top, self.x1 - side, self.y1 - bottom)

    def crop(self, img: np.ndarray) -> np.ndarray:
        return img[self.y0:self.y1, self.x0:self.x1]


class Browser:
    """Headless Chromium; every request to a non-local host is blocked and counted by host.

    Use as a context manager; :meth:`page` opens a fresh page (dark colour scheme).

    ``block="route"``: Playwright intercepts every request and aborts those to other hosts;
    interception turns the browser's HTTP cache off. ``block="network"`` (the load-time
    benchmark's warm visits need the cache): Chromium itself sends every request to another
    host to a proxy that refuses connections (loopback bypasses proxies) and resolves no host
    name but loopback's; the page's request events count them, and one that completed would
    be in :attr:`leaked`.
    ``profile``: a profile directory on disk (as an operator's browser has), whose HTTP
    cache and compiled-code cache outlive the browser; Playwright's contexts are otherwise
    off the record (no code cache at all).
    """

    def __init__(self, executable: str = CHROMIUM, profile=None, args=(),
                 block: str = "route", gl: str = "swiftshader"):
        if block not in ("route", "network"):
            raise ValueError(f"block must be 'route' or 'network' (got {block!r})")
        if gl not in GL:
            raise ValueError(f"gl must be one of {', '.join(GL)} (got {gl!r})")
        self.executable = executable
        self.profile = profile
        self.block = block
        self.gl = gl
        self.args = [*CHROMIUM_ARGS, *GL[gl], *args]
        self.blocked: collections.Counter = collections.Counter()
        self.blocked_urls: collections.Counter = collections.Counter()
        self.leaked: list[str] = []
        self._shared = None
        self.browser = None
        self._refuser = None

    def __enter__(self) -> "Browser":
        import socket

        from playwright.sync_api import sync_playwright

        if self.block == "network":
            # A bound, never listening port: connecting to it is refused.
            self._refuser = socket.socket()
            self._refuser.bind(("127.0.0.1", 0))
            port = self._refuser.getsockname()[1]
            self.args += [f"--proxy-server=http://127.0.0.1:{port}",
                          "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost, "
                          "EXCLUDE 127.0.0.1"]
        self._pw = sync_playwright().start()
        if self.profile is None:
            self.browser = self._pw.chromium.launch(executable_path=self.executable,
                                                    headless=True, args=self.args)
        else:
            # A profile on disk, as an operator's browser has: its HTTP cache and V8's code
            # cache (compiled wasm) persist between visits and browser restarts. (Playwright's
            # new_context() is off the record: no code cache at all.)
            self._shared = self._pw.chromium.launch_persistent_context(
                str(self.profile), executable_path=self.executable, headless=True,
                args=self.args, viewport=VIEWPORT, color_scheme="dark")
        return self

    def __exit__(self, *exc) -> None:
        try:
            (self.browser or self._shared).close()
        finally:
            self._pw.stop()
            if self._refuser is not None:
                self._refuser.close()

    @staticmethod
    def _local(url: str) -> bool:
        return (urlparse(url).hostname or "") in LOCAL_HOSTS or url.startswith(("data:",
                                                                                 "blob:"))

    def _count(self, request) -> None:
        if not self._local(request.url):
            self.blocked[urlparse(request.url).hostname or ""] += 1
            self.blocked_urls[request.url.split("?")[0]] += 1

    def _finished(self, request) -> None:
        if not self._local(request.url):
            self.leaked.append(request.url)

    def _route(self, route) -> None:
        url = route.request.url
        host = urlparse(url).hostname or ""
        if host in LOCAL_HOSTS or url.startswith(("data:", "blob:")):
            route.continue_()
            return
        self.blocked[host] += 1
        self.blocked_urls[url.split("?")[0]] += 1
        route.abort()

    def page(self, viewport: dict | None = None, shared: bool = False):
        """A page in a fresh browser context, or with ``shared`` in this browser's one shared
        context (its HTTP cache and storage persist from page to page: a second visit)."""
        opts = {"viewport": viewport or VIEWPORT, "color_scheme": "dark"}
        if not shared and self.browser is not None:
            page = self.browser.new_page(**opts)
        else:
            if self._shared is None:
                self._shared = self.browser.new_context(**opts)
            page = self._shared.new_page()
        if self.block == "route":
            page.route("**/*", self._route)
        else:
            page.on("request", self._count)
            page.on("requestfinished", self._finished)
        return page


def webgl_renderer(page) -> str:
    """The WebGL renderer this page's browser draws with (``UNMASKED_RENDERER_WEBGL``)."""
    return page.evaluate("""() => {
        const gl = document.createElement('canvas').getContext('webgl2');
        if (!gl) return 'no WebGL2';
        const ext = gl.getExtension('WEBGL_debug_renderer_info');
        return ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
    }""")


def start_app(page, web_url: str, timeout_s: float = 180.0) -> float:
    """Open the viewer page and wait until its app runs (``window._handle``); seconds taken."""
    t0 = time.monotonic()
    page.goto(web_url)
    page.wait_for_function("window._handle !== undefined", timeout=timeout_s * 1000)
    return time.monotonic() - t0


def page_timeline(page) -> dict:
    """Milliseconds from the navigation's start, from the page's performance timeline:
    ``ttfb`` (first byte of the page), ``wasm_fetched`` (the viewer's .wasm received) and
    ``wasm_bytes`` (its transferred size: smaller than 43 MB when served compressed)."""
    return page.evaluate("""() => {
        const nav = performance.getEntriesByType('navigation')[0];
        const wasm = performance.getEntriesByType('resource')
            .find(e => e.name.endsWith('.wasm'));
        return {ttfb: nav ? nav.responseStart : null,
                wasm_fetched: wasm ? wasm.responseEnd : null,
                wasm_bytes: wasm ? wasm.transferSize : null};
    }""")


def screenshot(page) -> np.ndarray:
    from PIL import Image

    # A screenshot waits for the next frame, which takes long on a busy host (Playwright's
    # default timeout, 30 s, was exceeded at load ~10 on 2 cores).
    shot = page.screenshot(timeout=180_000)
    return np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).astype(np.int16)


def viewport_rows(img: np.ndarray) -> tuple[int, int]:
    """(top, bottom) of the viewport: the first and last full-width separator lines."""
    h, w, _ = img.shape
    sep = []
    for y in range(h):
        row = img[y, int(0.02 * w):int(0.98 * w)]
        if np.all(np.abs(row - row[0]).max(axis=1) <= 2) and 30 <= row[0].mean() <= 90:
            sep.append(y)
    if len(sep) < 2:
        raise ValueError("no viewport separators on the screenshot (is the viewer showing the "
                         "dashboard?)")
    top = next(y for y in sep if y > 10)
    bottom = max(y for y in sep if y > h * 0.6)
    return top + 1, bottom


def panel_rects(img: np.ndarray, lay: dict, upper_share: float, share_of) -> dict[str, Rect]:
    """Each panel's plot area on the screenshot (key -> Rect), from the layout's shares."""
    h, w, _ = img.shape
    top, bottom = viewport_rows(img)
    split = top + (bottom - top) * upper_share / (upper_share + 1.0)
    out: dict[str, Rect] = {}
    ncol = len(lay["columns"])
    for c, col in enumerate(lay["columns"]):
        x0, x1 = w * c / ncol, w * (c + 1) / ncol
        y = top + COLUMN_TAB_PX
        total = sum(share_of(p) for p in col)
        for p in col:
            dy = (split - top - COLUMN_TAB_PX) * share_of(p) / total
            out[p.key] = _data_area(Rect(int(x0), int(y), int(x1), int(y + dy)), p)
            y += dy
    widths = [getattr(p, "width", 1.0) for p in lay["bottom"]]
    x = 0.0
    for p, share in zip(lay["bottom"], widths):
        dx = w * share / sum(widths)
        out[p.key] = _data_area(Rect(int(x), int(split), int(x + dx), int(bottom)), p)
        x += dx
    return out


def _data_area(panel_rect: Rect, panel) -> Rect:
    """Where a panel's data is drawn: below its title, above its time axis, and for a plot
    right of its legend (top left, up to ~40 % of the width: its coloured dots must not
    count as data)."""
    r = panel_rect.inner(TITLE_PX, AXIS_PX)
    if getattr(panel, "kind", "time_series") == "time_series":
        r = Rect(r.x0 + int(LEGEND_FRACTION * (r.x1 - r.x0)), r.y0, r.x1, r.y1)
    return r


def color_pixels(region: np.ndarray, colors) -> int:
    """Pixels of ``region`` within COLOR_TOL of any of ``colors``."""
    if not colors:
        return 0
    d = np.min([np.sqrt(((region - np.asarray(c)) ** 2).sum(axis=2)) for c in colors], axis=0)
    return int((d <= COLOR_TOL).sum())


def saturated_pixels(region: np.ndarray) -> int:
    """Pixels with a clear hue (max − min channel > 60): data, not text or grid."""
    return int(((region.max(axis=2) - region.min(axis=2)) > 60).sum())


def panel_data(img: np.ndarray, rects: dict[str, Rect], colors_of: dict[str, list]) -> dict:
    """key -> pixel count of the panel's data (its colours; any hue if it has none)."""
    out = {}
    for key, rect in rects.items():
        region = rect.crop(img)
        cols = colors_of.get(key) or []
        out[key] = color_pixels(region, cols) if cols else saturated_pixels(region)
    return out


def wait_for_data(page, lay: dict, colors_of: dict, upper_share: float, share_of,
                  timeout_s: float = 120.0, stable: bool = False):
    """Screenshot until every panel shows data (and, with ``stable``, the screen stops
    changing). Returns ``(img, counts, t_done)``; ``t_done`` is the ``time.monotonic()`` when
    the first screenshot of the final state had *returned*: the frame it shows was drawn
    between the call and then (a call waits for the next frame, which can take seconds while
    the viewer is busy), so the start of the call would under-report. Raises TimeoutError
    with the last counts."""
    deadline = time.monotonic() + timeout_s
    prev = None
    counts: dict = {}
    while time.monotonic() < deadline:
        img = screenshot(page)
        t = time.monotonic()
        try:
            counts = panel_data(img, panel_rects(img, lay, upper_share, share_of), colors_of)
        except ValueError:
            counts = {}
        ok = bool(counts) and all(v >= MIN_DATA_PX for v in counts.values())
        if ok and not stable:
            return img, counts, t
        if ok and prev is not None and prev[0].shape == img.shape and \
                np.array_equal(prev[0], img):
            return img, counts, prev[1]
        prev = (img, t) if ok else None
    missing = {k: v for k, v in counts.items() if v < MIN_DATA_PX}
    raise TimeoutError(f"panels without data after {timeout_s:g} s: {missing or counts}")
