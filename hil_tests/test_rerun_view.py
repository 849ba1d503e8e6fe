"""Rerun telemetry off the control path: the sink modes, the bounded queue that drops (never
blocks), what the plant and the FSW log (read back from a saved .rrd with Rerun's own reader,
rerun.chunk.RrdReader), and the dashboard's references to logged entities."""
import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bench.loop.view import dashboard, rerun_view
from bench.loop.view.rerun_session import bus_counters, default_mode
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
    """From an .rrd file: entity -> temporal row count, entity -> array of its scalars (one
    row per sample, NaN kept), entity -> static columns (name -> values)."""
    from rerun.chunk import RrdReader

    rows, values, static = {}, {}, {}
    for chunk in RrdReader(path).stream():
        ent = chunk.entity_path
        batch = chunk.to_record_batch()
        if chunk.is_static:
            for c in batch.column_names:
                static.setdefault(ent, {})[c.rsplit(":", 1)[-1]] = batch.column(c).to_pylist()
            continue
        rows[ent] = rows.get(ent, 0) + chunk.num_rows
        for c in (c for c in batch.column_names if c.endswith("Scalars:scalars")):
            for cell in batch.column(c).to_pylist():
                if cell is not None:
                    values.setdefault(ent, []).append(np.asarray(cell, float).ravel())
    return rows, {k: np.squeeze(np.array(v)) for k, v in values.items()}, static


def test_plant_telemetry_saved_and_read_back(tmp_path):
    path = tmp_path / "plant.rrd"
    cfg = {"control": {"v_tilde_threshold": 0.1, "power_threshold_w": 0.0}}
    tel = rerun_view.PlantTelemetry.start(f"save:{path}", "test-recording", cfg)
    n = 300
    for k in range(n):
        tel.log_step(_row(k, converged=k >= 100))
    tel.close()
    assert tel.dropped == 0
    rows, values, static = _read(path)
    for ent in ("/plant/truth/alpha_deg", "/plant/truth/beta_deg", "/plant/truth/v_tilde",
                "/plant/v_tilde_threshold", "/plant/electro/current_ma", "/plant/switch",
                "/plant/watchdog", "/plant/orbit/alt_km", "/plant/env/n_e_1e11_m3",
                "/plant/env/b_abs_ut", "/plant/timing", "/plant/error/angles_deg",
                "/scene/tether_true", "/scene/tip", "/scene/b_dir",
                "/scene/f_ed_dir"):
        assert rows.get(ent) == n, (ent, rows.get(ent))
    assert "/scene/axes" in static
    # The error is estimate − truth in degrees, (0.011 − 0.01) rad for α, and only while the
    # estimate is valid (CONVERGED): NaN for the first 100 steps, so the plot has a gap.
    err = values["/plant/error/angles_deg"]
    assert err.shape == (n, 2) and np.isnan(err[:100]).all()
    assert err[100:, 0] == pytest.approx(math.degrees(0.001), rel=1e-9)
    assert err[100:, 1] == pytest.approx(math.degrees(-0.001), rel=1e-9)
    # Several series in one entity: [applied, commanded] of the switch, [latency, lateness].
    assert np.all(values["/plant/switch"] == 1.0)
    assert values["/plant/timing"][0] == pytest.approx([1.5, 0.02])
    # The reason lanes: an entity per REASON label, the received one (1) at its height; the
    # others never occurred, so they have no data (and take no legend line).
    labels = rerun_view.reason_labels()
    assert np.all(values[f"/plant/reason/{labels[1]}"] == 1.0)
    assert not any(f"/plant/reason/{lab}" in rows for c, lab in labels.items() if c != 1)
    # Names and colours travel with the data, once (static SeriesLines).
    assert static[f"/plant/reason/{labels[1]}"]["names"][0] == [f"1 {labels[1]}"]
    assert static["/plant/switch"]["interpolation_mode"][0] is not None


def test_reason_labels_come_from_the_dbc():
    from protocols.codec import load_database

    sig = load_database().get_message_by_name("EDT_SWITCH_CMD").get_signal_by_name("REASON")
    assert rerun_view.reason_labels() == {int(k): str(v) for k, v in sig.choices.items()}
    st = rerun_view.plant_styles(rerun_view.reason_labels())
    lanes = [st[f"plant/reason/{lab}"].names[0] for lab in rerun_view.reason_labels().values()]
    assert lanes == [f"{c} {lab}" for c, lab in rerun_view.reason_labels().items()]
    panel = next(p for p in dashboard.all_panels() if p.key == "reason")
    assert panel.y_range[1] == max(rerun_view.reason_labels()) + 0.5  # every lane on the axis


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
    rows, values, static = _read(path)
    est = values["/fsw/estimate/alpha_deg"]
    assert np.isnan(est[:10]).all() and est[10:] == pytest.approx(math.degrees(0.1))
    assert np.isnan(values["/fsw/v_tilde"][:10]).all()
    assert len(values["/fsw/nis"]) == 40  # not a function of the estimate: always shown
    # Health lanes: value = the lane's height while the state holds, a gap otherwise; a lane
    # whose state never held has no data.
    valid = values["/fsw/health/valid"]
    assert np.isnan(valid[:10]).all() and np.all(valid[10:] == rerun_log.LANE["valid"])
    tet = values["/fsw/health/tam_tet_missing"]
    assert np.all(tet[::2] == 0.0) and np.isnan(tet[1::2]).all()  # lane 0, every other cycle
    assert "/fsw/health/tam_sc_missing" not in rows
    assert set(static) >= {f"/{p}" for p in rerun_log.STYLES}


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
    # The recorder's integrity counters (bus_integrity's keys, per frame with a total): a
    # counter per key, the lost frames per frame name; per-observer copies and flags left out.
    rec2 = SimpleNamespace(integrity=lambda: {
        "foreign_frames": {"TAM_SC": 2, "EDT_HK": 0, "total": 2},
        "bad_mac": {"EDT_SWITCH_CMD": 1, "total": 1},
        "lost_frames": {"TAM_SC": 3, "SIM_TIME": 0, "total": 3},
        "by_observer": {"recorder": {"bad_mac": {"EDT_SWITCH_CMD": 1, "total": 1}}},
        "clean": False, "os_drops": 0})
    assert bus_counters(rec2) == {"bus/integrity/foreign_frames": 2.0,
                                  "bus/integrity/bad_mac": 1.0, "bus/integrity/os_drops": 0.0,
                                  "bus/lost/TAM_SC": 3.0, "bus/lost/SIM_TIME": 0.0}
    # With the recorder's receiver: the corrupted frames too (bus_integrity leaves them out).
    rx = SimpleNamespace(stats=lambda: {"rejects": {"bad_crc": 5, "bad_mac": 1}})
    out = bus_counters(SimpleNamespace(integrity=rec2.integrity, receiver=rx))
    assert out["bus/integrity/bad_crc"] == 5.0 and out["bus/integrity/bad_dlc"] == 0.0
    assert out["bus/integrity/bad_mac"] == 1.0     # from integrity(), not counted twice


def test_story_lanes_hold_their_height_only_while_their_state_holds():
    rows = [{"cmd_reason": 6, "watchdog": 0}, {"cmd_reason": -1, "watchdog": 1},
            {"cmd_reason": 3, "watchdog": 0}, {}]
    lanes = rerun_view.story_lanes(rows, np.array([False, False, True, False]))
    nan = math.nan
    np.testing.assert_array_equal(lanes["plant/story/estimate"], [nan, nan, 4.0, nan])
    np.testing.assert_array_equal(lanes["plant/story/fsw_answering"], [3.0, nan, 3.0, nan])
    np.testing.assert_array_equal(lanes["plant/story/watchdog"], [nan, 2.0, nan, nan])
    heights = [h for h, _, _ in rerun_view.STORY_LANES.values()]
    assert len(set(heights)) == len(heights) and min(heights) > 1.0   # above the 0/1 switch


def test_dashboard_panels_point_at_logged_entities():
    """Every entity of the dashboard is one the plant, the FSW or the supervisor logs, and
    every styled one has a colour per series."""
    plant = set(rerun_view.plant_styles(rerun_view.reason_labels()))
    plant |= {"plant/env/n_e_1e11_m3", "plant/env/b_abs_ut"}
    scene = {p for p, _, _ in rerun_view.SCENE_STYLE} | {"scene/tip", "scene/axes"}
    fsw = set(rerun_log.STYLES) | {f"fsw/{n}" for n in rerun_log.SCALARS}
    assert {f"fsw/health/{n}" for n in rerun_log.HEALTH} <= fsw
    from bench.loop.results.narrator import FAULT_PATH

    known = plant | scene | fsw | {"bus/integrity/**", "bus/lost/**", FAULT_PATH}
    panels = dashboard.all_panels()
    assert len({p.key for p in panels}) == len(panels)
    for p in panels:
        for e in p.entities:
            assert e in known, (p.key, e)
        if not any(e.startswith("bus/") for e in p.entities):
            assert dashboard.colors(p), p.key
    st = dashboard.styles()
    assert all(len(s.names) == len(s.colors) == len(s.widths) for s in st.values())
    dashboard.blueprint()  # builds with the SDK's own validation


def test_plant_validity_without_converged_follows_the_law():
    """Without CONVERGED in the row: on a bus whose FSW_HEALTH has CONVERGED the estimate
    arrives only while converged (valid = it arrived, not DIVERGED); on an older bus, not
    DIVERGED and the law's REASON is not its answer to an unusable estimate (WATCHDOG,
    ACQUIRING)."""
    labels = rerun_view.reason_labels()
    code = {v: k for k, v in labels.items()}
    nan = float("nan")
    rows = [{"est_diverged": 0.0, "cmd_reason": code["WATCHDOG"], "est_alpha_rad": 0.1},
            {"est_diverged": 0.0, "cmd_reason": code["POWER_POSITIVE"], "est_alpha_rad": 0.1},
            {"est_diverged": 1.0, "cmd_reason": code["POWER_POSITIVE"], "est_alpha_rad": 0.1},
            {"est_diverged": 0.0, "cmd_reason": code["POWER_POSITIVE"], "est_alpha_rad": nan},
            {"est_diverged": 0.0, "cmd_reason": code["POWER_POSITIVE"], "est_converged": 0.0},
            {"est_diverged": 0.0, "cmd_reason": code["WATCHDOG"], "est_converged": 1.0}]
    assert rerun_view.estimate_valid(rows, labels, converged_on_bus=False).tolist() == \
        [False, True, False, True, False, True]
    assert rerun_view.estimate_valid(rows, labels, converged_on_bus=True).tolist() == \
        [True, True, False, False, False, True]


@pytest.mark.parametrize("mode", ["bogus", "save:", "spawn:x", "connect:nohost",
                                  "save:a.rrd,save:b.rrd"])
def test_edt_fsw_bad_rerun_mode_is_a_usage_error(mode):
    """``python -m firmware_sim.process --rerun BAD``: ``error: ...`` and exit 2, before the
    key, the numba warm-up or the bus (no traceback)."""
    import subprocess
    import sys
    from pathlib import Path

    res = subprocess.run([sys.executable, "-m", "firmware_sim.process", "--rerun", mode],
                         capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("error: ") and "Traceback" not in res.stderr, res.stderr
    assert "rerun" in res.stderr.lower()
