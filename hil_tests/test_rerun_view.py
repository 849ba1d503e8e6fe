"""Rerun telemetry off the control path: bounded queue that drops (never blocks), the
blueprint, and a saved .rrd read back with Rerun's own reader (rerun.chunk.RrdReader)."""
import math
import threading
import time

import numpy as np
import pytest

from bench.loop import rerun_view
from firmware_sim import rerun_log


def test_parse_mode():
    assert rerun_log.parse_mode("off") == ("off", None)
    assert rerun_log.parse_mode("save:/x/y.rrd") == ("save", "/x/y.rrd")
    assert rerun_log.parse_mode("connect") == ("connect", rerun_log.DEFAULT_GRPC_URL)
    with pytest.raises(ValueError, match="save:FILE.rrd"):
        rerun_log.parse_mode("save")
    with pytest.raises(ValueError, match="unknown Rerun mode"):
        rerun_log.parse_mode("tv")
    assert rerun_log.start("off") is None


def test_default_mode_follows_the_display():
    assert rerun_view.default_mode({}) == "save"
    assert rerun_view.default_mode({"DISPLAY": ":0"}) == "spawn"
    assert rerun_view.default_mode({"WAYLAND_DISPLAY": "wayland-0"}) == "spawn"


def test_submit_never_blocks_and_counts_drops(tmp_path):
    release = threading.Event()

    def slow_handler(rec, items):
        release.wait(5.0)  # a stuck viewer/disk

    w = rerun_log.TelemetryWorker(f"save:{tmp_path / 'x.rrd'}", None, slow_handler,
                                  queue_size=8)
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


def _row(k):
    t = float(k)
    r = [7.0e6 * math.cos(1e-3 * t), 7.0e6 * math.sin(1e-3 * t), 0.0]
    v = [-7.5e3 * math.sin(1e-3 * t), 7.5e3 * math.cos(1e-3 * t), 0.0]
    return {"step": k, "t_s": t, "alpha_rad": 0.01, "beta_rad": 0.02, "v_tilde": 0.05,
            "est_alpha_rad": 0.011, "est_beta_rad": 0.019, "alpha_rate_rad_s": 0.0,
            "beta_rate_rad_s": 0.0, "est_alpha_rate_rad_s": 1e-5, "est_beta_rate_rad_s": 0.0,
            "current_a": 0.06, "switch_closed": 1, "watchdog": 0, "alt_m": 650e3,
            "n_e_m3": 5e11, "b_orb_nt": [1e4, 2e4, 3e4], "latency_ns": 1_500_000,
            "lateness_ns": 20_000, "r_eci_m": r, "v_eci_m_s": v, "u_eci": [1.0, 0.0, 0.0],
            "f_ed_n": [0.0, -5e-4, 0.0]}


def test_plant_telemetry_saved_and_read_back(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "plant.rrd"
    cfg = {"control": {"v_tilde_threshold": 0.1}}
    tel = rerun_view.PlantTelemetry.start(f"save:{path}", "test-recording", cfg)
    n = 300
    for k in range(n):
        tel.log_step(_row(k))
    tel.close()
    assert tel.dropped == 0
    rows, values = {}, {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/plant/error/alpha_deg":
            values.setdefault("err", []).append(chunk.to_record_batch())
    for ent in ("/plant/truth/alpha_deg", "/plant/truth/beta_deg", "/plant/error/alpha_deg",
                "/plant/truth/v_tilde", "/plant/v_tilde_threshold", "/plant/electro/current_ma",
                "/plant/orbit/alt_km", "/plant/env/n_e_1e11_m3", "/plant/env/b_abs_ut",
                "/plant/timing/latency_ms"):
        assert rows.get(ent) == n, (ent, rows.get(ent))
    # 3D scene: one sample per batch (>= 1), the track every TRACK_EVERY steps.
    for ent in ("/world/earth", "/world/tether", "/world/b", "/world/f_ed", "/world/track"):
        assert rows.get(ent, 0) >= 1, ent
    # The logged error is the estimate minus the truth, in degrees: (0.011 - 0.01) rad.
    batch = values["err"][0]
    col = [c for c in batch.column_names if "scalars" in c.lower()][0]
    first = np.asarray(batch.column(col).to_pylist()[0]).ravel()[0]
    assert first == pytest.approx(math.degrees(0.001), rel=1e-9)


def _views(container):
    for item in container.contents:
        if hasattr(item, "origin"):
            yield item
        else:
            yield from _views(item)


def test_blueprint_views_point_at_logged_entities():
    """Every time-series view names entities the plant or the FSW actually log."""
    bp = rerun_view.blueprint()
    views = list(_views(bp.root_container))
    names = " | ".join(str(v.name) for v in views)
    for needle in ("α true vs estimated", "β true vs estimated", "estimation error", "Ṽ",
                   "tether current", "altitude", "n_e", "latency", "Earth"):
        assert needle in names, (needle, names)
    fsw_entities = {"fsw/estimate/alpha_deg", "fsw/estimate/beta_deg", "fsw/v_tilde",
                    "fsw/switch_cmd"}
    known = set(rerun_view.ENTITIES) | fsw_entities
    for v in views:
        contents = v.contents if isinstance(v.contents, list) else [v.contents]
        for c in contents:
            c = str(c).replace("$origin", str(v.origin).strip("/"))
            if c.endswith("/**"):
                assert any(e.startswith(c[:-3]) for e in known), (v.name, c)
            elif c.startswith(("plant/", "fsw/")):
                assert c in known, (v.name, c)
