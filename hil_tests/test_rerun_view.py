"""Rerun telemetry off the control path: the sink modes, the bounded queue that drops (never
blocks), what the plant and the FSW log (read back from a saved .rrd with Rerun's own reader,
rerun.chunk.RrdReader), and the dashboard's references to logged entities."""
import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bench.loop import dashboard, rerun_view
from bench.loop.rerun_session import bus_counters, default_mode
from firmware_sim import rerun_log
from telemetry import rerun_stream


def test_parse_mode():
    assert rerun_stream.parse_mode("off") == []
    assert rerun_stream.parse_mode("save:/x/y.rrd") == [("save", "/x/y.rrd")]
    assert rerun_stream.parse_mode("connect") == [("connect", rerun_stream.DEFAULT_GRPC_URL)]
    url = "rerun+http://127.0.0.1:5555/proxy"
    assert rerun_stream.parse_mode(f"connect:{url},save:p.rrd") == [("connect", url),
                                                                    ("save", "p.rrd")]
    assert rerun_stream.is_live(f"connect:{url},save:p.rrd")
    assert not rerun_stream.is_live("save:p.rrd")
    with pytest.raises(ValueError, match="save:FILE.rrd"):
        rerun_stream.parse_mode("save")
    with pytest.raises(ValueError, match="unknown Rerun mode"):
        rerun_stream.parse_mode("tv")
    with pytest.raises(ValueError, match="twice"):
        rerun_stream.parse_mode("save:a.rrd,save:b.rrd")
    assert rerun_log.start("off") is None


def test_default_mode_follows_the_display():
    assert default_mode({}) == "save"
    assert default_mode({"DISPLAY": ":0"}) == "spawn"
    assert default_mode({"WAYLAND_DISPLAY": "wayland-0"}) == "spawn"


def test_submit_never_blocks_and_counts_drops(tmp_path):
    release = threading.Event()

    def slow_handler(rec, items):
        release.wait(5.0)  # a stuck viewer/disk

    w = rerun_stream.TelemetryWorker(f"save:{tmp_path / 'x.rrd'}", None, slow_handler,
                                     queue_size=8, batch_s=0.01)
    time.sleep(0.05)
    t0 = time.perf_counter()
    for i in range(200):
        w.submit(i)
    dt = time.perf_counter() - t0
    release.set()
    w.close()
    # 200 submits against a full queue: no wait at all (budget 50 ± 0 ms for 200 calls, i.e.
    # 250 µs each, generous for a put_nowait on a loaded host).
    assert dt < 0.05
    # At most queue_size + one batch in the handler were kept; the rest are counted drops.
    assert w.dropped >= 200 - 8 - 8 - 1 and w.dropped + w.logged <= 200


def _row(k, converged=True):
    t = float(k)
    r = [7.0e6 * math.cos(1e-3 * t), 7.0e6 * math.sin(1e-3 * t), 0.0]
    v = [-7.5e3 * math.sin(1e-3 * t), 7.5e3 * math.cos(1e-3 * t), 0.0]
    return {"step": k, "t_s": t, "alpha_rad": 0.01, "beta_rad": 0.02, "v_tilde": 0.05,
            "est_alpha_rad": 0.011, "est_beta_rad": 0.019, "alpha_rate_rad_s": 0.0,
            "beta_rate_rad_s": 0.0, "est_alpha_rate_rad_s": 1e-5, "est_beta_rate_rad_s": 0.0,
            "est_diverged": 0.0, "est_converged": 1.0 if converged else 0.0,
            "current_a": 0.06, "switch_closed": 1, "watchdog": 0, "cmd_closed": 1,
            "cmd_reason": 1, "alt_m": 650e3,
            "n_e_m3": 5e11, "b_orb_nt": [1e4, 2e4, 3e4], "latency_ns": 1_500_000,
            "lateness_ns": 20_000, "r_eci_m": r, "v_eci_m_s": v, "u_eci": [1.0, 0.0, 0.0],
            "f_ed_n": [0.0, -5e-4, 0.0]}


def _read(path):
    """Entity path -> list of scalar values (NaN kept), and row counts, from an .rrd file."""
    from rerun.chunk import RrdReader

    rows, values = {}, {}
    for chunk in RrdReader(path).stream():
        ent = chunk.entity_path
        rows[ent] = rows.get(ent, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        cols = [c for c in batch.column_names if c.endswith("Scalars:scalars")]
        for c in cols:
            for cell in batch.column(c).to_pylist():
                if cell is not None:
                    values.setdefault(ent, []).extend(np.asarray(cell, float).ravel())
    return rows, values


def test_plant_telemetry_saved_and_read_back(tmp_path):
    path = tmp_path / "plant.rrd"
    cfg = {"control": {"v_tilde_threshold": 0.1, "power_threshold_w": 0.0}}
    tel = rerun_view.PlantTelemetry.start(f"save:{path}", "test-recording", cfg)
    n = 300
    for k in range(n):
        tel.log_step(_row(k, converged=k >= 100))
    tel.close()
    assert tel.dropped == 0
    rows, values = _read(path)
    for ent in ("/plant/truth/alpha_deg", "/plant/truth/beta_deg", "/plant/truth/v_tilde",
                "/plant/v_tilde_threshold", "/plant/electro/current_ma", "/plant/switch/applied",
                "/plant/switch/commanded", "/plant/switch/watchdog", "/plant/orbit/alt_km",
                "/plant/env/n_e_1e11_m3", "/plant/env/b_abs_ut", "/plant/timing/latency_ms",
                "/scene/tether_true", "/scene/tip", "/scene/b_dir", "/scene/f_ed_dir"):
        assert rows.get(ent) == n, (ent, rows.get(ent))
    assert rows.get("/scene/axes", 0) == 1
    # The error is estimate − truth in degrees, (0.011 − 0.01) rad, and only while the
    # estimate is valid (CONVERGED): NaN for the first 100 steps, so the plot has a gap.
    err = np.asarray(values["/plant/error/alpha_deg"])
    assert np.isnan(err[:100]).all()
    assert err[100:] == pytest.approx(math.degrees(0.001), rel=1e-9)
    # The reason lanes: the label of the received REASON (1 in _row) at its own height.
    labels = rerun_view.reason_labels()
    lane = np.asarray(values[f"/plant/reason/{labels[1]}"])
    assert np.all(lane == 1.0)
    assert f"/plant/reason/{labels[0]}" not in values  # never the reason: nothing drawn


def test_reason_labels_come_from_the_dbc():
    from protocols.codec import load_database

    sig = load_database().get_message_by_name("EDT_SWITCH_CMD").get_signal_by_name("REASON")
    assert rerun_view.reason_labels() == {int(k): str(v) for k, v in sig.choices.items()}
    panel = next(p for p in dashboard.all_panels() if p.key == "reason")
    assert [s.path.rsplit("/", 1)[1] for s in panel.series] == \
        list(rerun_view.reason_labels().values())


def test_tether_direction_matches_the_plant_attitude():
    """τ from (α, β) (Eq. 20, first row of R^TS) equals the plant's u_ECI in orbital axes."""
    from bench.plant.libration import angles_from_state

    rng = np.random.default_rng(3)
    r = np.array([7.0e6, 1.0e5, -2.0e5])
    v = np.array([-100.0, 7.4e3, 1.1e3])
    for _ in range(20):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        a, b, _, _ = angles_from_state(r, v, u, np.zeros(3))
        tau = rerun_view.tether_dir([a], [b])[0]
        assert tau == pytest.approx(rerun_view.orbital_rows([r], [v])[0] @ u, abs=1e-12)


def _result(k, valid):
    return SimpleNamespace(x_hat=np.array([0.1, 0.2, 1e-4, 2e-4]), v_tilde=0.05,
                           ed_power=1.5, nis=2.0, switch_closed=True, reason=3,
                           diverged=not valid, resets=0, tam_sc_missing=False,
                           tam_tet_missing=k % 2 == 0, healthy=valid, converged=valid)


def test_fsw_telemetry_shows_the_estimate_only_while_valid(tmp_path):
    path = tmp_path / "fsw.rrd"
    tel = rerun_log.start(f"save:{path}", "test-recording")
    for k in range(40):
        tel.log_cycle(float(k), k, _result(k, valid=k >= 10))
    tel.close()
    rows, values = _read(path)
    est = np.asarray(values["/fsw/estimate/alpha_deg"])
    assert np.isnan(est[:10]).all() and est[10:] == pytest.approx(math.degrees(0.1))
    assert np.isnan(values["/fsw/v_tilde"][:10]).all()
    assert len(values["/fsw/nis"]) == 40  # not a function of the estimate: always shown
    # Health lanes: value = the lane's height while the state holds, a gap otherwise.
    valid = np.asarray(values["/fsw/health/valid"])
    assert np.isnan(valid[:10]).all() and np.all(valid[10:] == rerun_log.LANE["valid"])
    assert np.nansum(values["/fsw/health/tam_tet_missing"]) == 0.0  # lane 0


def test_fsw_validity_falls_back_to_healthy():
    r = SimpleNamespace(healthy=True, diverged=False)
    assert rerun_log.estimate_valid(r)
    assert not rerun_log.estimate_valid(SimpleNamespace(healthy=True, diverged=True))
    assert not rerun_log.estimate_valid(SimpleNamespace(healthy=True, converged=False))


def test_bus_counters_fall_back_to_the_recorder_receiver():
    from protocols.codec import REJECT_REASONS, Codec
    from protocols.receiver import Receiver

    rec = SimpleNamespace(receiver=Receiver(Codec()))
    out = bus_counters(rec)
    # every reason and every frame has a series from the start (a flat 0 is information)
    assert {f"bus/integrity/{r}" for r in REJECT_REASONS} <= set(out)
    assert {f"bus/lost/{n}" for n in Codec().names} <= set(out)
    assert set(out.values()) == {0.0}
    rec2 = SimpleNamespace(integrity=lambda: {"foreign_frames": 2, "bad_mac": 1,
                                              "lost_frames": {"TAM_SC": 3}})
    assert bus_counters(rec2) == {"bus/integrity/foreign_frames": 2.0,
                                  "bus/integrity/bad_mac": 1.0, "bus/lost/lost_frames/TAM_SC": 3.0}


def test_dashboard_panels_point_at_logged_entities():
    """Every series of the dashboard is an entity the plant, the FSW or the supervisor logs."""
    plant = {f"plant/{e}" for e in (
        "truth/alpha_deg", "truth/beta_deg", "truth/v_tilde", "v_tilde_threshold",
        "power_threshold_w", "error/alpha_deg", "error/beta_deg", "error/alpha_rate_deg_s",
        "error/beta_rate_deg_s", "electro/current_ma", "switch/applied", "switch/commanded",
        "switch/watchdog", "orbit/alt_km", "timing/latency_ms", "timing/lateness_ms")}
    plant |= {f"plant/reason/{label}" for label in rerun_view.reason_labels().values()}
    scene = {f"scene/{e}" for e in ("tether_true", "tether_est", "b_dir", "f_ed_dir", "tip")}
    fsw = {f"fsw/estimate/{n}" for n in rerun_log.ESTIMATE_NAMES}
    fsw |= {f"fsw/{n}" for n in rerun_log.SCALARS}
    fsw |= {f"fsw/health/{n}" for n in rerun_log.HEALTH}
    known = plant | scene | fsw | {"bus/integrity", "bus/lost"}
    panels = dashboard.all_panels()
    assert len({p.key for p in panels}) == len(panels)
    for p in panels:
        for s in p.series:
            assert s.path in known, (p.key, s.path)
    dashboard.blueprint()  # builds with the SDK's own validation
