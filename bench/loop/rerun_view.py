"""The live view of a closed-loop run in Rerun 0.41: the plant's telemetry, the default
blueprint, and how the supervisor joins two processes into one recording.

One recording, two writers: the plant process and ``edt-fsw`` each open a
``RecordingStream`` with the same application id (``micro-edoard-bench``) and the same
recording id (a UUID the supervisor passes to both). Per ``--rerun`` mode:

- ``spawn``: the supervisor starts the native viewer (``rr.spawn``, gRPC on port 9876) and
  sends the blueprint; both processes ``connect_grpc`` to it; the viewer shows one recording.
- ``serve``: the supervisor hosts a gRPC proxy (``rr.serve_grpc``) and the web viewer
  (``rr.serve_web_viewer``) and prints the URL for a remote operator; both processes connect
  to the proxy.
- ``save:FILE.rrd``: a file cannot have two writers, so each process saves its own part
  (``plant.rrd``, ``fsw.rrd`` in the run folder), the supervisor saves the blueprint and the
  static scene (``bench.rrd``), and at the end merges the three with
  ``rerun rrd merge -o FILE.rrd`` (the CLI shipped with rerun-sdk). Open it with
  ``rerun FILE.rrd``.
- ``off``: nothing. With no ``$DISPLAY``/``$WAYLAND_DISPLAY`` the default is ``save`` into
  the run folder (``run.rrd``), otherwise ``spawn``.

The plant logs from a thread fed by a bounded queue (:class:`firmware_sim.rerun_log.
TelemetryWorker`): the control loop never waits on Rerun; drops are counted in the summary.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from firmware_sim.rerun_log import APP_ID, TelemetryWorker, send_scalars, set_times

R_EARTH_KM = 6378.137
TETHER_SCALE = 200.0         # the 2.4 km tether is drawn 200 x longer (480 km) in the 3D view
B_SCALE_KM_PER_NT = 0.02     # 50 000 nT -> a 1000 km arrow
F_SCALE_KM_PER_N = 1.0e6     # 1 mN -> a 1000 km arrow
TRACK_EVERY = 10             # orbit-track point every 10 steps ...
GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"   # rr.spawn / serve_grpc default port
TRACK_MAX = 1200             # ... the last 1200 of them (~3.3 h, two orbits at 650 km)

ENTITIES = ("plant/truth/alpha_deg", "plant/truth/beta_deg", "plant/error/alpha_deg",
            "plant/error/beta_deg", "plant/truth/v_tilde", "plant/v_tilde_threshold",
            "plant/electro/current_ma", "plant/electro/switch_closed", "plant/orbit/alt_km",
            "plant/env/n_e_1e11_m3", "plant/env/b_abs_ut", "plant/timing/latency_ms",
            "plant/timing/lateness_ms", "world/earth", "world/track", "world/spacecraft",
            "world/tether", "world/b", "world/f_ed")


def default_mode(environ=None) -> str:
    """``spawn`` with a display, else ``save`` (into the run folder)."""
    environ = os.environ if environ is None else environ
    return "spawn" if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY") else "save"


def blueprint():
    """The operator's default layout (see docs/operator.md, "The Rerun view")."""
    import rerun.blueprint as rrb

    ts = rrb.TimeSeriesView
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                ts(name="α true vs estimated [deg]",
                   contents=["plant/truth/alpha_deg", "fsw/estimate/alpha_deg"]),
                ts(name="β true vs estimated [deg]",
                   contents=["plant/truth/beta_deg", "fsw/estimate/beta_deg"]),
                ts(name="estimation error (FSW − truth) [deg, deg/s]",
                   contents=["plant/error/**"]),
                ts(name="Ṽ (true, estimated) and threshold",
                   contents=["plant/truth/v_tilde", "fsw/v_tilde", "plant/v_tilde_threshold"]),
            ),
            rrb.Vertical(
                ts(name="tether current [mA] and switch (1 = closed)",
                   contents=["plant/electro/**", "fsw/switch_cmd"]),
                ts(name="altitude [km]", contents=["plant/orbit/alt_km"]),
                ts(name="n_e [1e11 m⁻³] and |B| [µT]", contents=["plant/env/**"]),
                ts(name="loop latency and lateness [ms]", contents=["plant/timing/**"]),
            ),
            rrb.Spatial3DView(name="Earth, orbit, tether ×200, B and F_ED (ECI, km)",
                              origin="world"),
            column_shares=[2, 2, 3],
        ),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=False,
    )


def _orbital_rows(r, v):
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    rh = r / np.linalg.norm(r)
    h = np.cross(r, v)
    hh = h / np.linalg.norm(h)
    return np.vstack([rh, np.cross(hh, rh), hh])


class _PlantHandler:
    def __init__(self, v_tilde_threshold: float):
        self.v_th = float(v_tilde_threshold)
        self.track: list[list[float]] = []
        self.static_done = False

    def __call__(self, rec, rows: list) -> None:
        import rerun as rr

        if not self.static_done:
            rec.log("world/earth", rr.Ellipsoids3D(half_sizes=[[R_EARTH_KM] * 3],
                                                   colors=[[40, 90, 160]],
                                                   fill_mode="solid"), static=True)
            self.static_done = True
        nan = float("nan")
        t_s = [r.get("t_s", nan) for r in rows]
        wall = [r.get("_wall_ns", 0) for r in rows]
        steps = [int(r.get("step", 0)) for r in rows]
        deg = 180.0 / math.pi

        def col(key, scale=1.0, fn=None):
            out = []
            for r in rows:
                v = fn(r) if fn else r.get(key)
                out.append(nan if v is None else float(v) * scale)
            return out

        def err(r, st, rate):
            sfx = "_rate_rad_s" if rate else "_rad"
            e, t = r.get(f"est_{st}{sfx}"), r.get(f"{st}{sfx}")
            if e is None or t is None:
                return None
            d = e - t
            return d if rate else (d + math.pi) % (2 * math.pi) - math.pi

        def pos(key):
            return lambda r: r[key] if r.get(key) is not None and r[key] >= 0 else None

        series = {
            "plant/truth/alpha_deg": col("alpha_rad", deg),
            "plant/truth/beta_deg": col("beta_rad", deg),
            "plant/truth/v_tilde": col("v_tilde"),
            "plant/v_tilde_threshold": [self.v_th] * len(rows),
            "plant/error/alpha_deg": col(None, deg, lambda r: err(r, "alpha", False)),
            "plant/error/beta_deg": col(None, deg, lambda r: err(r, "beta", False)),
            "plant/error/alpha_rate_deg_s": col(None, deg, lambda r: err(r, "alpha", True)),
            "plant/error/beta_rate_deg_s": col(None, deg, lambda r: err(r, "beta", True)),
            "plant/electro/current_ma": col("current_a", 1e3),
            "plant/electro/switch_closed": col("switch_closed"),
            "plant/electro/watchdog": col("watchdog"),
            "plant/orbit/alt_km": col("alt_m", 1e-3),
            "plant/env/n_e_1e11_m3": col("n_e_m3", 1e-11),
            "plant/env/b_abs_ut": col(None, 1e-3, lambda r: float(np.linalg.norm(r["b_orb_nt"]))
                                      if r.get("b_orb_nt") is not None else None),
            "plant/timing/latency_ms": col(None, 1e-6, pos("latency_ns")),
            "plant/timing/lateness_ms": col(None, 1e-6, pos("lateness_ns")),
        }
        for path, values in series.items():
            send_scalars(rec, path, t_s, wall, steps, values)
        for r in rows:
            if r.get("r_eci_m") is not None and int(r.get("step", 0)) % TRACK_EVERY == 0:
                self.track.append((np.asarray(r["r_eci_m"], float) * 1e-3).tolist())
        del self.track[:-TRACK_MAX]
        self._log_scene(rec, rows[-1])

    def _log_scene(self, rec, row: dict) -> None:
        """The 3D scene at the batch's last step (the live view refreshes ~5 times a second)."""
        import rerun as rr

        r, v, u = row.get("r_eci_m"), row.get("v_eci_m_s"), row.get("u_eci")
        if r is None or v is None:
            return
        set_times(rec, row.get("t_s", 0.0), row.get("_wall_ns", time.time_ns()))
        rec.set_time("step", sequence=int(row.get("step", 0)))
        r_km = np.asarray(r, float) * 1e-3
        rec.log("world/spacecraft", rr.Points3D([r_km], radii=[60.0], colors=[[255, 200, 0]]))
        if len(self.track) > 1:
            rec.log("world/track", rr.LineStrips3D([self.track], colors=[[200, 200, 200]]))
        if u is not None:
            rec.log("world/tether", rr.Arrows3D(origins=[r_km],
                                                vectors=[np.asarray(u) * 2.4 * TETHER_SCALE],
                                                colors=[[255, 120, 0]]))
        b = row.get("b_orb_nt")
        if b is not None:
            b_eci = _orbital_rows(r, v).T @ np.asarray(b, float)
            rec.log("world/b", rr.Arrows3D(origins=[r_km], vectors=[b_eci * B_SCALE_KM_PER_NT],
                                           colors=[[80, 220, 80]]))
        f = row.get("f_ed_n")
        if f is not None:
            rec.log("world/f_ed", rr.Arrows3D(origins=[r_km],
                                              vectors=[np.asarray(f) * F_SCALE_KM_PER_N],
                                              colors=[[230, 60, 60]]))


class PlantTelemetry:
    """The plant's Rerun logger: ``log_step(row)`` (non-blocking), ``close()``."""

    def __init__(self, worker: TelemetryWorker):
        self.worker = worker

    @classmethod
    def start(cls, mode: str, recording_id: str | None, cfg: dict) -> "PlantTelemetry":
        try:
            handler = _PlantHandler(cfg["control"]["v_tilde_threshold"])
            return cls(TelemetryWorker(mode, recording_id, handler))
        except ValueError as exc:
            raise BenchError(str(exc)) from None

    @property
    def dropped(self) -> int:
        return self.worker.dropped

    def log_step(self, row: dict) -> None:
        row["_wall_ns"] = time.time_ns()
        self.worker.submit(row)

    def close(self) -> None:
        self.worker.close()


def rerun_cli() -> str | None:
    """The ``rerun`` executable next to this Python (rerun-sdk installs it), or on PATH."""
    cand = Path(sys.executable).with_name("rerun")
    if cand.exists():
        return str(cand)
    return shutil.which("rerun")


def merge_rrd(parts: list[Path], out: Path) -> None:
    """``rerun rrd merge -o OUT parts...`` (raises BenchError with the CLI's message)."""
    exe = rerun_cli()
    if exe is None:
        raise BenchError("cannot merge the Rerun parts: the 'rerun' CLI (rerun-sdk) is not "
                         "installed")
    have = [str(p) for p in parts if Path(p).exists() and Path(p).stat().st_size > 0]
    if not have:
        raise BenchError("no Rerun parts were written (did the processes start?)")
    res = subprocess.run([exe, "rrd", "merge", "-o", str(out), *have], capture_output=True,
                         text=True, timeout=120)
    if res.returncode != 0:
        raise BenchError(f"rerun rrd merge failed ({res.returncode}): {res.stderr.strip()[-400:]}")


class SupervisorView:
    """The supervisor's side of the live view: sinks, blueprint, merge (see module doc)."""

    def __init__(self, mode: str | None, recording_id: str, run_dir: Path, log=None):
        self.mode = (mode or default_mode()).strip()
        self.recording_id = recording_id
        self.run_dir = Path(run_dir)
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.rec = None
        self.save_to: Path | None = None
        self.url: str | None = None

    def child_modes(self) -> dict:
        """The ``--rerun`` mode of each child (``plant``, ``fsw``); cheap, no Rerun import."""
        kind, _, arg = self.mode.partition(":")
        kind = kind.lower()
        if kind == "off":
            return {"plant": "off", "fsw": "off"}
        if kind == "save":
            self.save_to = Path(arg) if arg else self.run_dir / "run.rrd"
            if not self.save_to.is_absolute():
                self.save_to = Path.cwd() / self.save_to
            return {"plant": f"save:{self.run_dir / 'plant.rrd'}",
                    "fsw": f"save:{self.run_dir / 'fsw.rrd'}"}
        if kind in ("spawn", "serve"):
            url = GRPC_URL
            return {"plant": f"connect:{url}", "fsw": f"connect:{url}"}
        raise BenchError(f"--rerun must be spawn, serve, save[:FILE.rrd] or off (got "
                         f"{self.mode!r})")

    def start(self) -> dict:
        """Open the supervisor's own sink (viewer, server or bench.rrd) with the blueprint.

        In ``spawn``/``serve`` mode call this before starting the children (they connect to
        it); in ``save`` mode it can run while they start.
        """
        modes = self.child_modes()
        kind = self.mode.partition(":")[0].lower()
        if kind == "off":
            return modes
        import rerun as rr

        self.rec = rr.RecordingStream(APP_ID, recording_id=self.recording_id)
        if kind == "save":
            self.rec.save(str(self.run_dir / "bench.rrd"), default_blueprint=blueprint())
        elif kind == "spawn":
            self.rec.spawn(default_blueprint=blueprint())
            self.log(f"edt-bench run: Rerun viewer spawned; streaming to {GRPC_URL}")
        elif kind == "serve":
            url = self.rec.serve_grpc(default_blueprint=blueprint())
            rr.serve_web_viewer(connect_to=url, open_browser=False)
            self.url = url
            self.log(f"edt-bench run: Rerun web viewer at http://localhost:9090/?url={url} "
                     f"(gRPC {url}); open it in a browser, or 'rerun --connect {url}'")
        self._log_static()
        return modes

    def _log_static(self) -> None:
        import rerun as rr
        self.rec.log("world/earth", rr.Ellipsoids3D(half_sizes=[[R_EARTH_KM] * 3],
                                                    colors=[[40, 90, 160]], fill_mode="solid"),
                     static=True)

    def finish(self) -> dict | None:
        """Flush; in save mode merge the parts. Returns what the summary should say."""
        if self.rec is None:
            return None
        info = {"mode": self.mode, "recording_id": self.recording_id}
        try:
            self.rec.flush(timeout_sec=10.0)
        except Exception:  # noqa: BLE001
            pass
        if self.save_to is not None:
            try:
                self.rec.disconnect()
            except Exception:  # noqa: BLE001
                pass
            parts = [self.run_dir / n for n in ("bench.rrd", "plant.rrd", "fsw.rrd")]
            try:
                merge_rrd(parts, self.save_to)
                info["file"] = str(self.save_to)
                info["open_with"] = f"rerun {self.save_to}"
                self.log(f"edt-bench run: Rerun recording saved to {self.save_to}; open it "
                         f"with: rerun {self.save_to}")
            except BenchError as exc:
                info["error"] = str(exc)
                self.log(f"edt-bench run: warning: {exc}")
        if self.url:
            info["url"] = self.url
        return info
