"""The plant's Rerun telemetry: what the bench sees of the loop, step by step.

The plant process calls ``PlantTelemetry.log_step(row)`` once per step with the per-step
record of the loop (``bench.loop.plant_node.process``; only its keys are used here: truth, the
flight software's frames as received, switch, timing). ``log_step`` never waits: the row goes
on the bounded queue of a :class:`telemetry.rerun_stream.TelemetryWorker`, whose thread sends
each batch as columns (one chunk per entity and batch).

Entities (what the dashboard of :mod:`bench.loop.view.dashboard` plots), each with its names and
colours logged once as static ``SeriesLines`` (:func:`plant_styles`); an entity with several
series holds them as the instances of one ``Scalars`` (one chunk per batch for all):

- ``plant/truth/{alpha_deg,beta_deg,v_tilde}``, ``plant/{v_tilde,power}_threshold*``
- ``plant/error/angles_deg`` [α, β] and ``plant/error/rates_deg_s`` [α̇, β̇]: estimate (as
  received on the bus) minus truth, only while the estimate is valid
  (:func:`estimate_valid`); NaN otherwise, so the plot shows a gap.
- ``plant/electro/current_ma``; ``plant/switch`` [applied, commanded] and ``plant/watchdog``
  (0/1); ``plant/reason/<LABEL>``: one lane per REASON value of the DBC (labels from the
  codec), at height = the value while that reason is the one received, else a gap; a lane
  appears once its reason first occurs (:class:`telemetry.rerun_stream.Lanes`).
- ``plant/story/{estimate,fsw_answering,watchdog}``: the run's story as lanes of one timeline
  (:data:`STORY_LANES`: height while it holds, a gap otherwise): the estimate valid, a command
  of edt-fsw received for the step, the switch watchdog tripped; with ``plant/switch`` (0/1)
  and the supervisor's fault lane (``story/fault``, :mod:`bench.loop.results.narrator`) they are the
  dashboard's "whole run: the story".
- ``plant/orbit/alt_km``, ``plant/env/{n_e_1e11_m3,b_abs_ut}``, ``plant/timing`` [latency,
  lateness] in ms.
- ``scene/*``: the spacecraft at the origin of its orbital frame (x = r̂ zenith, y = ϑ̂ along
  track, z = ĥ orbit normal), the true tether direction τ = (cos β cos α, cos β sin α,
  −sin β) (Eq. 20, first row of R^TS), the estimated one while valid, the unit field
  direction b̂ and the F_ED direction, and the true tether tip as a point (the dashboard
  shows the tips of the last 10 minutes as a trail), all per step.

Timelines: ``sim_time`` (duration) and ``wall_time`` (timestamp).
"""
from __future__ import annotations

import math
import time

import numpy as np

from bench.errors import BenchError
from firmware_sim.angles import wrap_pi
from telemetry.rerun_stream import (ESTIMATE, GREEN, LANE_COLORS, LIMIT, PINK, TEAL, TRUTH,
                                    VIOLET, YELLOW, Lanes, TelemetryWorker, Times, send_scalars,
                                    send_styles, style)

DEG = 180.0 / math.pi
TETHER_LEN = 1.0        # the scene is in tether lengths (the spacecraft is a point)
SCENE_STYLE = (("scene/tether_true", TRUTH, 0.02), ("scene/tether_est", ESTIMATE, 0.012),
               ("scene/b_dir", GREEN, 0.01), ("scene/f_ed_dir", PINK, 0.01))


def reason_labels() -> dict[int, str]:
    """REASON value -> label of EDT_SWITCH_CMD, from the DBC (through the codec)."""
    from protocols.codec import Codec

    return dict(sorted(Codec().choices("EDT_SWITCH_CMD", "REASON").items()))


def tether_dir(alpha_rad, beta_rad) -> np.ndarray:
    """τ in the orbital frame (r̂, ϑ̂, ĥ) from the libration angles (Eq. 20), shape (n, 3)."""
    a = np.asarray(alpha_rad, float)
    b = np.asarray(beta_rad, float)
    return np.stack([np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), -np.sin(b)], axis=-1)


def orbital_rows(r_eci_m, v_eci_m_s) -> np.ndarray:
    """Rows (r̂, ϑ̂, ĥ) of the orbital frame in ECI for a batch, shape (n, 3, 3)."""
    r = np.asarray(r_eci_m, float)
    h = np.cross(r, np.asarray(v_eci_m_s, float))
    rh = r / np.linalg.norm(r, axis=-1, keepdims=True)
    hh = h / np.linalg.norm(h, axis=-1, keepdims=True)
    return np.stack([rh, np.cross(hh, rh), hh], axis=-2)


def _col(rows, key, scale=1.0) -> np.ndarray:
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        v = r.get(key)
        if v is not None:
            try:
                out[i] = float(v) * scale
            except (TypeError, ValueError):
                pass
    return out


def _vec(rows, key) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for i, r in enumerate(rows):
        v = r.get(key)
        if v is not None and np.size(v) == 3:
            out[i] = np.asarray(v, float)
    return out


#: The story lanes (:func:`story_lanes`): entity -> (height, legend, colour). The switch's
#: 0/1 and the fault lane (5, the supervisor's) share the panel, so these sit in between.
STORY_LANES = {"plant/story/estimate": (4.0, "4 estimate", GREEN),
               "plant/story/fsw_answering": (3.0, "3 edt-fsw answers", TEAL),
               "plant/story/watchdog": (2.0, "2 watchdog", LIMIT)}


def story_lanes(rows, valid: np.ndarray) -> dict[str, np.ndarray]:
    """Entity -> lane values (height while the state holds, NaN else) for a batch of rows."""
    held = {"plant/story/estimate": np.asarray(valid, bool).ravel(),
            "plant/story/fsw_answering": _col(rows, "cmd_reason") >= 0,
            "plant/story/watchdog": _col(rows, "watchdog") == 1}
    return {path: np.where(held[path], STORY_LANES[path][0], np.nan) for path in STORY_LANES}


# REASON labels that mean "the estimate is not usable": the law's answer to an unhealthy
# filter (WATCHDOG) and to one still converging (ACQUIRING, where the DBC has it).
NOT_VALID_REASONS = ("WATCHDOG", "ACQUIRING")


def dbc_has_converged() -> bool:
    """Does FSW_HEALTH carry CONVERGED (and the FSW send FSW_STATE_* only while converged)?"""
    from protocols.codec import Codec

    return any(sig.name == "CONVERGED" for sig in Codec().spec("FSW_HEALTH").signals)


def estimate_valid(rows, labels: dict[int, str] | None = None,
                   converged_on_bus: bool | None = None) -> np.ndarray:
    """Per row: is the estimate received with it valid?

    The row's ``est_converged`` (FSW_HEALTH CONVERGED) when it has one. Else, on a bus whose
    FSW_HEALTH has CONVERGED, the flight software sends its estimate only while converged:
    valid = an estimate arrived and DIVERGED = 0. On an older bus: DIVERGED = 0 and the
    command's REASON is not one of :data:`NOT_VALID_REASONS` (the law's own verdict on an
    unusable estimate).
    """
    conv = _col(rows, "est_converged")
    div = _col(rows, "est_diverged")
    ok = np.isfinite(div) & (div < 0.5)
    if converged_on_bus is None:
        converged_on_bus = dbc_has_converged()
    if converged_on_bus:
        fallback = ok & np.isfinite(_col(rows, "est_alpha_rad"))
    else:
        labels = reason_labels() if labels is None else labels
        bad = [code for code, label in labels.items() if label in NOT_VALID_REASONS]
        fallback = ok & ~np.isin(_col(rows, "cmd_reason"), bad)
    return np.where(np.isfinite(conv), conv > 0.5, fallback)


def plant_styles(labels: dict[int, str]) -> dict:
    """Entity path -> :class:`telemetry.rerun_stream.Style` of every series the plant logs."""
    lanes = {f"plant/reason/{label}": style((f"{code} {label}",
                                             LANE_COLORS[code % len(LANE_COLORS)], 3.0),
                                            step=True)
             for code, label in labels.items()}
    story = {path: style((label, color, 3.0), step=True)
             for path, (_, label, color) in STORY_LANES.items()}
    return {
        **lanes, **story,
        "plant/truth/alpha_deg": style(("true", TRUTH, 1.5)),
        "plant/truth/beta_deg": style(("true", TRUTH, 1.5)),
        "plant/truth/v_tilde": style(("true", TRUTH, 1.5)),
        "plant/v_tilde_threshold": style(("threshold", LIMIT, 1.5)),
        "plant/power_threshold_w": style(("threshold", LIMIT, 1.5)),
        "plant/error/angles_deg": style(("α", GREEN, 1.5), ("β", VIOLET, 1.5)),
        "plant/error/rates_deg_s": style(("α̇", GREEN, 1.5), ("β̇", VIOLET, 1.5)),
        "plant/electro/current_ma": style(("I", YELLOW, 1.5)),
        "plant/switch": style(("applied (EDT_HK)", TRUTH, 4.0), ("commanded", ESTIMATE, 1.5),
                              step=True),
        "plant/watchdog": style(("watchdog", LIMIT, 2.5), step=True),
        "plant/orbit/alt_km": style(("altitude", GREEN, 1.5)),
        "plant/timing": style(("TAM_SC → command applied", TRUTH, 1.5),
                              ("emission lateness", ESTIMATE, 1.5)),
    }


class _PlantHandler:
    """Turns a batch of step rows into columns (see the module docstring)."""

    def __init__(self, v_tilde_threshold: float, power_threshold_w: float):
        self.v_th = float(v_tilde_threshold)
        self.p_th = float(power_threshold_w)
        self.labels = reason_labels()
        self.converged_on_bus = dbc_has_converged()
        self.lanes = Lanes()
        self.static_done = False

    def _static(self, rec) -> None:
        import rerun as rr

        send_styles(rec, plant_styles(self.labels))
        rec.log("scene/axes", rr.Arrows3D(
            vectors=[[1.3, 0, 0], [0, 1.3, 0], [0, 0, 1.3]], colors=[[150, 150, 150]] * 3,
            radii=0.006), static=True)
        for path, color, radius in SCENE_STYLE:
            rec.log(path, rr.Arrows3D.from_fields(colors=[color], radii=[radius]), static=True)
        rec.log("scene/tip", rr.Points3D.from_fields(colors=[VIOLET], radii=[0.012]),
                static=True)
        self.static_done = True

    def __call__(self, rec, rows: list) -> None:
        if not self.static_done:
            self._static(rec)
        times = Times(_col(rows, "t_s"), [r.get("_wall_ns", 0) for r in rows],
                      [int(r.get("step", 0)) for r in rows])
        for path, values, keep_nan in self._series(rows):
            send_scalars(rec, path, times, values, keep_nan=keep_nan)
        reason = _col(rows, "cmd_reason")
        for code, label in self.labels.items():
            self.lanes.send(rec, f"plant/reason/{label}", times,
                            np.where(reason == code, float(code), np.nan))
        valid = estimate_valid(rows, self.labels, self.converged_on_bus)
        for path, values in story_lanes(rows, valid).items():
            self.lanes.send(rec, path, times, values)
        self._scene(rec, rows, times)

    def _series(self, rows):
        valid = estimate_valid(rows, self.labels, self.converged_on_bus)[:, None]
        n = len(rows)
        yield "plant/truth/alpha_deg", _col(rows, "alpha_rad", DEG), False
        yield "plant/truth/beta_deg", _col(rows, "beta_rad", DEG), False
        yield "plant/truth/v_tilde", _col(rows, "v_tilde"), False
        yield "plant/v_tilde_threshold", np.full(n, self.v_th), False
        yield "plant/power_threshold_w", np.full(n, self.p_th), False
        ang = np.stack([wrap_pi(_col(rows, f"est_{st}_rad") - _col(rows, f"{st}_rad")) * DEG
                        for st in ("alpha", "beta")], axis=1)
        yield "plant/error/angles_deg", np.where(valid, ang, np.nan), True
        rate = np.stack([(_col(rows, f"est_{st}_rate_rad_s") - _col(rows, f"{st}_rate_rad_s"))
                         * DEG for st in ("alpha", "beta")], axis=1)
        yield "plant/error/rates_deg_s", np.where(valid, rate, np.nan), True
        yield "plant/electro/current_ma", _col(rows, "current_a", 1e3), False
        cmd = _col(rows, "cmd_closed")
        yield "plant/switch", np.stack([_col(rows, "switch_closed"),
                                        np.where(cmd >= 0, cmd, np.nan)], axis=1), False
        yield "plant/watchdog", _col(rows, "watchdog"), False
        yield "plant/orbit/alt_km", _col(rows, "alt_m", 1e-3), False
        yield "plant/env/n_e_1e11_m3", _col(rows, "n_e_m3", 1e-11), False
        yield "plant/env/b_abs_ut", np.linalg.norm(_vec(rows, "b_orb_nt"), axis=1) * 1e-3, False
        ns = np.stack([_col(rows, "latency_ns"), _col(rows, "lateness_ns")], axis=1)
        yield "plant/timing", np.where(ns >= 0, ns * 1e-6, np.nan), True  # a miss: a gap

    def _scene(self, rec, rows, times: Times) -> None:
        import rerun as rr

        alpha, beta = _col(rows, "alpha_rad"), _col(rows, "beta_rad")
        ok = np.isfinite(alpha) & np.isfinite(beta)
        if not ok.any():
            return
        tau = tether_dir(alpha, beta) * TETHER_LEN
        rec.send_columns("scene/tether_true", indexes=times.columns(ok),
                         columns=rr.Arrows3D.columns(vectors=tau[ok]))
        ea, eb = _col(rows, "est_alpha_rad"), _col(rows, "est_beta_rad")
        est_ok = estimate_valid(rows, self.labels, self.converged_on_bus) & np.isfinite(ea) & \
            np.isfinite(eb)
        if est_ok.any():
            rec.send_columns("scene/tether_est", indexes=times.columns(est_ok),
                             columns=rr.Arrows3D.columns(vectors=tether_dir(ea, eb)[est_ok]))
        b = _vec(rows, "b_orb_nt")
        bn = np.linalg.norm(b, axis=1, keepdims=True)
        b_ok = ok & np.isfinite(bn[:, 0]) & (bn[:, 0] > 0)
        if b_ok.any():
            rec.send_columns("scene/b_dir", indexes=times.columns(b_ok),
                             columns=rr.Arrows3D.columns(vectors=0.8 * (b / bn)[b_ok]))
        self._force(rec, rows, times, ok)
        rec.send_columns("scene/tip", indexes=times.columns(ok),
                         columns=rr.Points3D.columns(positions=tau[ok]))

    @staticmethod
    def _force(rec, rows, times: Times, ok) -> None:
        """F_ED (ECI in the row) as a direction in the orbital frame; absent when no current."""
        import rerun as rr

        f, r, v = _vec(rows, "f_ed_n"), _vec(rows, "r_eci_m"), _vec(rows, "v_eci_m_s")
        fn = np.linalg.norm(f, axis=1)
        f_ok = ok & np.isfinite(fn) & (fn > 0) & np.all(np.isfinite(r), axis=1) & \
            np.all(np.isfinite(v), axis=1)
        if not f_ok.any():
            return
        f_orb = np.einsum("nij,nj->ni", orbital_rows(r[f_ok], v[f_ok]), f[f_ok])
        f_orb /= np.linalg.norm(f_orb, axis=1, keepdims=True)
        rec.send_columns("scene/f_ed_dir", indexes=times.columns(f_ok),
                         columns=rr.Arrows3D.columns(vectors=0.6 * f_orb))


class PlantTelemetry:
    """The plant's Rerun logger: ``log_step(row)`` (non-blocking), ``close()``."""

    def __init__(self, worker: TelemetryWorker):
        self.worker = worker

    @classmethod
    def start(cls, mode: str, recording_id: str | None, cfg: dict) -> "PlantTelemetry":
        try:
            c = cfg["control"]
            handler = _PlantHandler(c["v_tilde_threshold"], c.get("power_threshold_w", 0.0))
            return cls(TelemetryWorker(mode, recording_id, handler))
        except (ValueError, RuntimeError) as exc:
            raise BenchError(str(exc)) from None

    @property
    def dropped(self) -> int:
        return self.worker.dropped

    def log_step(self, row: dict) -> None:
        row["_wall_ns"] = time.time_ns()
        self.worker.submit(row)

    def close(self) -> None:
        self.worker.close()
