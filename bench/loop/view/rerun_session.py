"""The supervisor's side of the Rerun view: the server child, the blueprint, bus health, the
recording at the end.

One recording, several writers: the plant, ``edt-fsw`` and the supervisor each open a
``RecordingStream`` with the application id ``micro-edoard-bench`` and the same recording id
(a UUID the supervisor passes to both children). Per ``--rerun`` mode:

- ``spawn``: a native viewer (``rerun --bind 127.0.0.1 --port P``, P = 9876 or a free port)
  started for this run; every process streams to it *and* saves its part.
- ``serve[:ADDR]``: a gRPC proxy + web viewer (``rerun --serve-web --bind 127.0.0.1``, ports
  9876/9090 or free ones); the URL is printed. ``ADDR`` (e.g. ``0.0.0.0``) exposes it beyond
  this machine, with a warning: the server has no authentication. After the run the server
  keeps serving until Ctrl-C, and the bench's page server also serves the saved ``run.rrd``
  (``saved_url`` in the summary: the whole run in one download, as ``edt-bench view``).
- ``save[:FILE.rrd]``: parts only.
- ``off``: nothing.

In every mode but ``off`` each process writes its part (``plant.rrd``, ``fsw.rrd``,
``bench.rrd``: blueprint and bus health) and at the end the supervisor joins them with
``rerun rrd optimize`` into ``run.rrd`` (or FILE), a recording of a few dozen chunks that
loads in seconds; the parts are removed when that worked. Ctrl-C during the run stops the
server or viewer with everything else; a server is also stopped if the supervisor dies
(``setpriv --pdeathsig``, and at interpreter exit).

The bus-health series come from the supervisor's passive recorder, polled at 50 Hz and
logged when a counter changes or every 5 s of simulation (cumulative counts, drawn as
steps): ``Recorder.integrity()`` when the recorder has it (per-run integrity counters: each
key's total under ``bus/integrity``, the lost frames per frame name under ``bus/lost``, and
the corrupted frames its receiver refused, :data:`CORRUPTION_REASONS`, which bus_integrity
leaves out), else the recorder receiver's rejects per reason (``bus/integrity/<reason>``) and
lost frames per frame name (``bus/lost/<frame>``). ``bus/integrity/total`` and
``bus/lost/total`` are always drawn (a flat 0 is the healthy bus); a counter of its own
appears once it is non-zero, so the legend names what went wrong.
"""
from __future__ import annotations

import atexit
import os
import sys
import threading
import time
from pathlib import Path

from bench.errors import BenchError
from telemetry.rerun_server import LOCAL, RerunServer, RerunServerError, is_loopback, \
    optimize_rrd
from telemetry.rerun_stream import (APP_ID, LANE_COLORS, LIMIT, YELLOW, preload,
                                    recording_stream, send_styles, style)

PARTS = ("bench.rrd", "plant.rrd", "fsw.rrd")
# The recorder's counters are polled every BUS_POLL_S of wall time and logged when one changed
# (at the recorder's simulation time then: within BUS_POLL_S x speed of the event, 10 s of
# simulation at lock-step's ~500x) or BUS_EVERY_SIM_S of simulation passed.
BUS_POLL_S = 0.02
BUS_EVERY_SIM_S = 5.0
BUS_TOTALS = (("bus/integrity", "reasons", LIMIT), ("bus/lost", "frames", YELLOW))
MODES_HELP = "spawn, serve[:ADDR], save[:FILE.rrd] or off"


def default_mode(environ=None) -> str:
    """``spawn`` with a display, else ``save`` (into the run folder)."""
    environ = os.environ if environ is None else environ
    return "spawn" if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY") else "save"


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _from_integrity(data: dict) -> dict[str, float]:
    """``Recorder.integrity()`` (keys like ``bad_mac``, each ``{frame: n, ..., "total": n}``)
    -> one counter per key (its total) under ``bus/integrity``, and the lost frames per
    frame name under ``bus/lost``; per-observer copies and verdict flags are left out."""
    out: dict[str, float] = {}
    for key, val in data.items():
        if _number(val):
            out[f"bus/integrity/{key}"] = float(val)
        elif isinstance(val, dict) and key != "by_observer":
            per_frame = {k: float(v) for k, v in val.items() if k != "total" and _number(v)}
            if "lost" in key:
                out.update({f"bus/lost/{k}": v for k, v in per_frame.items()})
            else:
                total = val.get("total")
                out[f"bus/integrity/{key}"] = float(total) if _number(total) else \
                    sum(per_frame.values())
    return out


#: Receiver reject reasons of frames corrupted on the way (bus_integrity counts attacks, not
#: these): shown beside the integrity counters so a bad CRC is not only a lost frame.
CORRUPTION_REASONS = ("bad_dlc", "bad_crc", "out_of_range")


def bus_counters(recorder) -> dict[str, float]:
    """Entity path -> cumulative count, from the recorder (see the module docstring)."""
    fn = getattr(recorder, "integrity", None)
    if callable(fn):
        out = _from_integrity(fn())
        rx = getattr(recorder, "receiver", None)
        if rx is not None:
            rejects = rx.stats().get("rejects", {})
            out.update({f"bus/integrity/{r}": float(rejects.get(r, 0))
                        for r in CORRUPTION_REASONS})
        return out
    from protocols.codec import Codec
    from protocols.receiver import REJECT_REASONS

    st = recorder.receiver.stats()
    out = {f"bus/integrity/{r}": float(st["rejects"].get(r, 0)) for r in REJECT_REASONS}
    lost = st.get("counter", {}).get("lost_frames", {})
    for name in Codec().names:
        out[f"bus/lost/{name}"] = float(lost.get(name, 0))
    return out


class SupervisorView:
    """The run's Rerun side (see the module docstring): ``child_modes``/``start`` before the
    children, ``watch(recorder)``, ``finish()`` at the end, ``close()`` to stop a server."""

    def __init__(self, mode: str | None, recording_id: str, run_dir: Path, log=None):
        self.mode = (mode or default_mode()).strip()
        self.kind, _, self.arg = self.mode.partition(":")
        self.kind = self.kind.lower()
        self.recording_id = recording_id
        self.run_dir = Path(run_dir)
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.rec = None
        self.server: RerunServer | None = None
        self.save_to: Path | None = None
        self.url: str | None = None
        self.saved_url: str | None = None
        self._watch_stop = threading.Event()
        self._watcher: threading.Thread | None = None

    def child_modes(self) -> dict:
        """The ``--rerun`` mode of each child (``plant``, ``fsw``); cheap, no Rerun import."""
        if self.kind == "off":
            return {"plant": "off", "fsw": "off"}
        if self.kind not in ("save", "spawn", "serve") or (self.kind == "spawn" and self.arg):
            raise BenchError(f"--rerun must be {MODES_HELP} (got {self.mode!r})")
        if self.kind == "save":
            self.save_to = Path(self.arg) if self.arg else self.run_dir / "run.rrd"
        else:
            self.save_to = self.run_dir / "run.rrd"
        if not self.save_to.is_absolute():
            self.save_to = Path.cwd() / self.save_to
        live = f"connect:{self.server.grpc_url}," if self.server else ""
        return {name: f"{live}save:{self.run_dir / f'{name}.rrd'}" for name in ("plant", "fsw")}

    # ---- start -----------------------------------------------------------------------------
    def _start_server(self) -> None:
        bind = self.arg if self.kind == "serve" and self.arg else LOCAL
        kind = "web" if self.kind == "serve" else "viewer"
        self.server = RerunServer(kind, bind=bind, log_path=self.run_dir / "rerun.stderr",
                                  detach=(kind == "viewer"))
        try:
            self.server.start()
        except (RerunServerError, OSError) as exc:
            raise BenchError(f"--rerun {self.mode}: {exc}") from None
        if not self.server.detach:
            atexit.register(self.server.stop)
        s = self.server
        if kind == "viewer":
            self.log(f"edt-bench run: Rerun viewer started for this run (pid {s.proc.pid}), "
                     f"gRPC {s.grpc_url}")
        else:
            self.url = s.web_url
            self.log(f"edt-bench run: Rerun web viewer at {s.web_url} (gRPC {s.grpc_url}); "
                     f"open it in a browser, or 'rerun {s.grpc_url}'")
        if s.exposed:
            ports = f"{s.grpc_port}" + (f" and {s.web_port}" if s.web_port else "")
            self.log(f"edt-bench run: warning: the Rerun server listens on {bind} (ports "
                     f"{ports}): anyone who can reach this machine can watch the run and "
                     f"write into it; there is no authentication")
        elif not is_loopback(s.connect_host):
            self.log(f"edt-bench run: warning: Rerun bound to {bind}")

    def start(self) -> dict:
        """Start the server/viewer (spawn, serve) and the supervisor's own stream with the
        blueprint; returns the children's modes (they connect to the server)."""
        self.child_modes()  # validates the mode before anything starts
        if self.kind == "off":
            return self.child_modes()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.kind in ("spawn", "serve"):
            self._start_server()
        import rerun as rr

        from bench.loop.view.dashboard import blueprint

        preload()     # the SDK's lazy imports before the run (telemetry.rerun_stream.preload)
        self.rec = recording_stream(APP_ID, self.recording_id,
                                    batcher_config=rr.ChunkBatcherConfig(flush_tick=2.0))
        sinks = [rr.FileSink(str(self.run_dir / "bench.rrd"))]
        if self.server is not None:
            sinks.insert(0, rr.GrpcSink(self.server.grpc_url))
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        return self.child_modes()

    # ---- during the run --------------------------------------------------------------------
    def watch(self, recorder) -> None:
        """Log the recorder's bus-health counters (see ``BUS_POLL_S``) until :meth:`finish`."""
        if self.rec is None or recorder is None:
            return
        self._watcher = threading.Thread(target=self._watch, args=(recorder,),
                                         name="rerun-bus-health", daemon=True)
        self._watcher.start()

    def _watch(self, recorder) -> None:
        import rerun as rr

        shown: set[str] = set()  # detail series appear once non-zero, then stay
        send_styles(self.rec, {f"{g}/total": style((f"all {what}", color, 2.0), step=True)
                               for g, what, color in BUS_TOTALS})
        last: tuple = (None, -1e9)  # (counters, sim time) of the last sample logged
        while not self._watch_stop.wait(BUS_POLL_S):
            t_s = getattr(recorder, "sim_time_s", -1.0)
            if t_s is None or t_s < 0:
                continue
            try:
                counters = bus_counters(recorder)
            except RuntimeError:  # a dict changed size under us: next poll
                continue
            if counters == last[0] and t_s - last[1] < BUS_EVERY_SIM_S:
                continue
            last = (counters, t_s)
            self.rec.set_time("sim_time", duration=float(t_s))
            self.rec.set_time("wall_time", timestamp=time.time())
            for group, _, _ in BUS_TOTALS:
                mine = {k: v for k, v in counters.items() if k.startswith(group + "/")}
                self.rec.log(f"{group}/total", rr.Scalars(sum(mine.values())))
                for i, (path, value) in enumerate(sorted(mine.items())):
                    if value > 0 and path not in shown:
                        shown.add(path)
                        send_styles(self.rec, {path: style(
                            (path.rsplit("/", 1)[1], LANE_COLORS[i % len(LANE_COLORS)], 1.5),
                            step=True)})
                    if path in shown:
                        self.rec.log(path, rr.Scalars(value))

    # ---- the end ---------------------------------------------------------------------------
    def finish(self, interrupted: bool = False) -> dict | None:
        """Flush, join the parts into the recording; returns what the summary says.

        On an interrupt the server/viewer is stopped too (one Ctrl-C stops everything).
        """
        if self.rec is None:
            return None
        self._watch_stop.set()
        if self._watcher is not None:
            self._watcher.join(timeout=5.0)
        info = {"mode": self.mode, "recording_id": self.recording_id}
        for call in (lambda: self.rec.flush(timeout_sec=10.0), self.rec.disconnect):
            try:
                call()
            except Exception:  # noqa: BLE001 - a dead viewer must not lose the recording
                pass
        self._merge(info)
        if self.server is not None:
            info["server"] = self.server.describe()
            if self.url:
                info["url"] = self.url
            pages = self.server.pages
            if pages is not None and "file" in info:
                # The saved recording from the same page server: a viewer opened on it gets
                # the whole run in one download (faster than the proxy's replay).
                pages.add_recording(self.save_to, "run.rrd")
                self.saved_url = pages.recording_url(["run.rrd"])
                info["saved_url"] = self.saved_url
            if interrupted:
                self.close(viewer_too=True)
        return info

    def _merge(self, info: dict) -> None:
        parts = [self.run_dir / n for n in PARTS]
        try:
            optimize_rrd(parts, self.save_to)
        except (RerunServerError, OSError) as exc:
            info["error"] = str(exc)
            self.log(f"edt-bench run: warning: {exc}")
            return
        for p in parts:
            p.unlink(missing_ok=True)
        info["file"] = str(self.save_to)
        info["open_with"] = f"rerun {self.save_to}"
        info["web_view_with"] = f"edt-bench view {self.save_to}"
        self.log(f"edt-bench run: Rerun recording saved to {self.save_to}; open it with: "
                 f"rerun {self.save_to} (native) or edt-bench view {self.save_to} (web)")

    def serving(self) -> bool:
        """True while a web server of this run is up (serve mode keeps it after the run)."""
        return self.server is not None and self.server.kind == "web" and self.server.alive()

    def serve_until_interrupted(self) -> None:
        """serve: keep the recording available after the run, until Ctrl-C; then stop."""
        if not self.serving():
            return
        self.log(f"edt-bench run: still serving the run at {self.url}; Ctrl-C to stop")
        if self.saved_url:
            self.log(f"edt-bench run: the saved recording, faster to load: {self.saved_url}")
        try:
            while self.server.alive():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self, viewer_too: bool = False) -> None:
        """Stop the server child (the native viewer only with ``viewer_too``)."""
        if self.server is not None and (not self.server.detach or viewer_too):
            self.server.stop()
