"""The operator's dashboard: the default Rerun blueprint of a closed-loop run.

It is laid out by the operator's questions, one column each, with the whole run underneath:

====================  =======================  ==========================================
is the estimate        what is the law doing    is the bus healthy, is the loop on time?
converged and right?   and why?
====================  =======================  ==========================================
α true / estimated     Ṽ true / estimated,      spacecraft and tether (orbital frame)
β true / estimated     threshold                bus integrity (rejected frames, count)
error α, β [deg]       ED power [W]             lost frames per frame name (count)
error rates [deg/s]    tether current [mA]      loop latency and lateness [ms]
NIS                    switch applied/commanded
filter health states   reason (DBC labels)
                       watchdog
--------------------  -----------------------  ------------------------------------------
whole run: the story (fault, estimate valid, edt-fsw answering, watchdog, switch), Ṽ,
altitude, estimation error [deg]
====================  =======================  ==========================================

Every plot has one unit; states (switch, watchdog, reason, filter health) are step-line
timelines with a fixed axis; estimates appear only while valid (gaps otherwise, see
:mod:`bench.loop.view.rerun_view` and :mod:`firmware_sim.rerun_log`). The upper plots show the
last ``RECENT_S`` of simulated time before the time cursor (which follows the data live and
sits at the end of a loaded recording); the bottom row shows the whole run.

:func:`layout` is the layout as data: the browser test (hil_tests/test_browser_view.py)
reads it to find each panel on a screenshot, and :func:`colors` for the colours that must be
there.
"""
from __future__ import annotations

from dataclasses import dataclass

RECENT_S = 600.0
COLUMN_HEADS = ("Is the estimate converged and right?  (last 10 min)",
                "What is the law doing, and why?  (last 10 min)",
                "Is the bus healthy, is the loop on time?  (last 10 min)")
UPPER_SHARE = 3.0
SCENE_SHARE = 2.0
# The story panel is as wide as two other whole-run panels; its axis starts STORY_LEAD_S before
# the run so that its legend (top left, ~a quarter of the panel) covers no data of an hour-long
# run: the cold start is at its left edge.
STORY_WIDTH = 2.0
STORY_LEAD_S = 1200.0
# The 3D camera (orbital frame, tether lengths): a three-quarter view from the orbit-normal
# side, zenith up, so α (in-plane) tilts the tether sideways and β (out of plane) in depth.
SCENE_EYE = [0.9, -1.1, 2.2]
SCENE_TARGET = [0.45, 0.0, 0.0]


@dataclass(frozen=True)
class Panel:
    """One view: key, title, entities, y-axis range (None = automatic), time window, kind.

    The series' names and colours are not here: each writer logs them with its data
    (:func:`bench.loop.view.rerun_view.plant_styles`, :data:`firmware_sim.rerun_log.STYLES`), which
    costs the viewer far less to load than blueprint overrides; :func:`colors` looks them up.
    """

    key: str
    title: str
    entities: tuple
    y_range: tuple | None = None
    whole_run: bool = False
    kind: str = "time_series"
    width: float = 1.0      # share of the bottom row's width
    lead_s: float = 0.0     # a whole-run axis starting this long before t = 0 (legend room)


def _estimate_column() -> tuple:
    return (
        Panel("alpha", "α: true, estimated [deg]",
              ("plant/truth/alpha_deg", "fsw/estimate/alpha_deg")),
        Panel("beta", "β: true, estimated [deg]",
              ("plant/truth/beta_deg", "fsw/estimate/beta_deg")),
        Panel("err_angle", "estimate − truth: angles [deg]", ("plant/error/angles_deg",)),
        Panel("err_rate", "estimate − truth: rates [deg/s]", ("plant/error/rates_deg_s",)),
        Panel("nis", "NIS (99.9 % bound 16.3; axis clipped at 25)", ("fsw/nis",),
              y_range=(0.0, 25.0)),
        Panel("health", "filter health (lane shown while true)",
              tuple(f"fsw/health/{n}" for n in ("valid", "diverged", "tam_sc_missing",
                                                 "tam_tet_missing")),
              y_range=(-0.5, 3.5)),
    )


def _law_column(reason_labels: dict[int, str]) -> tuple:
    top = max(reason_labels, default=0)
    return (
        Panel("v_tilde", "Ṽ: true, estimated, threshold",
              ("plant/truth/v_tilde", "fsw/v_tilde", "plant/v_tilde_threshold")),
        Panel("power", "ED power, FSW's estimate [W]",
              ("fsw/ed_power_w", "plant/power_threshold_w")),
        Panel("current", "tether current [mA]", ("plant/electro/current_ma",)),
        Panel("switch", "switch: 1 closed, 0 open", ("plant/switch",), y_range=(-0.15, 1.15)),
        Panel("reason", "reason of the command (EDT_SWITCH_CMD.REASON)",
              tuple(f"plant/reason/{label}" for _, label in sorted(reason_labels.items())),
              y_range=(-0.5, top + 0.5)),
        Panel("watchdog", "switch watchdog: 1 tripped", ("plant/watchdog",),
              y_range=(-0.15, 1.15)),
    )


def _bus_column() -> tuple:
    return (
        Panel("scene", "tether, orbital frame (x zenith, y along track, z normal)",
              ("scene/tether_true", "scene/tether_est", "scene/b_dir", "scene/f_ed_dir",
               "scene/tip", "scene/axes"), kind="spatial3d"),
        Panel("integrity", "bus integrity: rejected frames (count)", ("bus/integrity/**",)),
        Panel("lost", "lost frames per frame name (count)", ("bus/lost/**",)),
        Panel("timing", "loop: latency, lateness [ms]", ("plant/timing",)),
    )


def _whole_run_row() -> tuple:
    from bench.loop.results.narrator import FAULT_PATH
    from bench.loop.view.rerun_view import STORY_LANES

    return (
        Panel("run_story", "whole run: the story (switch 1 closed, 0 open)",
              (FAULT_PATH, *STORY_LANES, "plant/switch"), y_range=(-0.3, 5.6),
              whole_run=True, width=STORY_WIDTH, lead_s=STORY_LEAD_S),
        Panel("run_v_tilde", "whole run: Ṽ true, threshold",
              ("plant/truth/v_tilde", "plant/v_tilde_threshold"), whole_run=True),
        Panel("run_alt", "whole run: altitude [km]", ("plant/orbit/alt_km",), whole_run=True),
        Panel("run_err", "whole run: estimate − truth [deg]", ("plant/error/angles_deg",),
              whole_run=True),
    )


def layout(reason_labels: dict[int, str] | None = None) -> dict:
    """The dashboard as data: ``columns`` (three tuples of panels) and ``bottom`` (a row).

    Shares: the three upper columns are equal; inside a column every panel has the same
    height except the 3D scene (``SCENE_SHARE``); the upper block is ``UPPER_SHARE`` times
    as high as the bottom row.
    """
    if reason_labels is None:
        from bench.loop.view.rerun_view import reason_labels as labels_from_dbc
        reason_labels = labels_from_dbc()
    return {"columns": [_estimate_column(), _law_column(reason_labels), _bus_column()],
            "bottom": _whole_run_row()}


def all_panels(reason_labels: dict[int, str] | None = None) -> list[Panel]:
    lay = layout(reason_labels)
    return [p for col in lay["columns"] for p in col] + list(lay["bottom"])


def panel_share(panel: Panel) -> float:
    return SCENE_SHARE if panel.kind == "spatial3d" else 1.0


def styles(reason_labels: dict[int, str] | None = None) -> dict:
    """Entity path -> Style of every styled series (plant and FSW; the bus's are dynamic)."""
    from bench.loop.view.rerun_view import SCENE_STYLE, plant_styles, reason_labels as labels_of
    from firmware_sim.rerun_log import STYLES
    from telemetry.rerun_stream import style

    out = dict(plant_styles(reason_labels if reason_labels is not None else labels_of()))
    from bench.loop.results.narrator import FAULT_PATH, fault_style

    out.update(STYLES)
    out[FAULT_PATH] = fault_style()
    out.update({path: style(("", color, radius)) for path, color, radius in SCENE_STYLE})
    return out


def colors(panel: Panel, reason_labels: dict[int, str] | None = None) -> list[tuple]:
    """The colours a panel's data is drawn in; empty for the bus counters, which are styled
    at run time (the lane colours in turn) and, all at 0 on a healthy bus, overlap into a
    blend of them."""
    st = styles(reason_labels)
    return [c for e in panel.entities if e in st for c in st[e].colors]


def _window(panel: Panel) -> dict:
    """The x axis (and, for the recent window, the data queried: the legend then lists
    only what has data in the window)."""
    import rerun as rr
    import rerun.blueprint as rrb

    if panel.whole_run:
        start = rrb.TimeRangeBoundary.absolute(seconds=-panel.lead_s) if panel.lead_s else \
            rrb.TimeRangeBoundary.infinite()
        end = rrb.TimeRangeBoundary.infinite()
        return {"axis_x": rrb.TimeAxis(view_range=rr.TimeRange(start=start, end=end))}
    start = rrb.TimeRangeBoundary.cursor_relative(seconds=-RECENT_S)
    end = rrb.TimeRangeBoundary.cursor_relative()
    return {"axis_x": rrb.TimeAxis(view_range=rr.TimeRange(start=start, end=end)),
            "time_ranges": [rrb.VisibleTimeRange("sim_time", start=start, end=end)]}


def _time_series(panel: Panel):
    import rerun.blueprint as rrb

    kw = _window(panel)
    if panel.y_range is not None:
        kw["axis_y"] = rrb.ScalarAxis(range=panel.y_range, zoom_lock=False)
    # Only the properties that differ from Rerun's defaults (each is a blueprint entity).
    return rrb.TimeSeriesView(name=panel.title, origin="/", contents=list(panel.entities),
                              **kw)


def _scene(panel: Panel):
    import rerun.blueprint as rrb

    trail = rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
        "sim_time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-RECENT_S),
        end=rrb.TimeRangeBoundary.cursor_relative())])
    return rrb.Spatial3DView(
        name=panel.title, origin="/scene", contents=["/scene/**"],
        overrides={"scene/tip": [trail]},
        eye_controls=rrb.EyeControls3D(position=SCENE_EYE, look_target=SCENE_TARGET,
                                       eye_up=[1, 0, 0]),
        line_grid=False)


def view_of(panel: Panel):
    return _scene(panel) if panel.kind == "spatial3d" else _time_series(panel)


def blueprint(reason_labels: dict[int, str] | None = None):
    """The operator's default layout (see the module docstring and docs/operator.md)."""
    import rerun.blueprint as rrb

    lay = layout(reason_labels)
    # A one-tab container per column: its tab is the column's header (the question).
    columns = [rrb.Tabs(rrb.Vertical(*[view_of(p) for p in col],
                                     row_shares=[panel_share(p) for p in col], name=head))
               for col, head in zip(lay["columns"], COLUMN_HEADS)]
    bottom = rrb.Horizontal(*[view_of(p) for p in lay["bottom"]],
                            column_shares=[p.width for p in lay["bottom"]])
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*columns), bottom, row_shares=[UPPER_SHARE, 1.0]),
        # Following: the cursor at the end of the data, live and in a loaded recording.
        rrb.TimePanel(timeline="sim_time", state="collapsed", play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
    )
