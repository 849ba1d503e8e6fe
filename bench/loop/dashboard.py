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
whole run: Ṽ           whole run: altitude      whole run: estimation error [deg]
====================  =======================  ==========================================

Every plot has one unit; states (switch, watchdog, reason, filter health) are step-line
timelines with a fixed axis; estimates appear only while valid (gaps otherwise, see
:mod:`bench.loop.rerun_view` and :mod:`firmware_sim.rerun_log`). The upper plots show the
last ``RECENT_S`` of simulated time before the time cursor (which follows the data live and
sits at the end of a loaded recording); the bottom row shows the whole run.

:data:`PANELS` is the layout as data: the browser test (hil_tests/test_browser_view.py)
reads it to find each panel on a screenshot and the colours that must be there.
"""
from __future__ import annotations

from dataclasses import dataclass, field

RECENT_S = 600.0

TRUTH = (80, 200, 255)
ESTIMATE = (255, 150, 40)
LIMIT = (240, 60, 80)
GREEN = (110, 220, 90)
VIOLET = (190, 120, 255)
YELLOW = (250, 220, 60)
PINK = (255, 105, 200)
REASON_COLORS = (GREEN, YELLOW, PINK, VIOLET, LIMIT, TRUTH, ESTIMATE, (200, 200, 200))


@dataclass(frozen=True)
class Series:
    """One line of a panel: entity path, legend name, colour, width [ui points]."""

    path: str
    name: str
    color: tuple
    width: float = 1.5


@dataclass(frozen=True)
class Panel:
    """One view: title, series, y-axis range (None = automatic), step lines, time window."""

    key: str
    title: str
    series: tuple
    y_range: tuple | None = None
    step: bool = False
    whole_run: bool = False
    kind: str = "time_series"
    extra: dict = field(default_factory=dict)


def _estimate_column() -> tuple:
    sl = Series
    return (
        Panel("alpha", "α: true, estimated [deg]",
              (sl("plant/truth/alpha_deg", "true", TRUTH),
               sl("fsw/estimate/alpha_deg", "estimated", ESTIMATE))),
        Panel("beta", "β: true, estimated [deg]",
              (sl("plant/truth/beta_deg", "true", TRUTH),
               sl("fsw/estimate/beta_deg", "estimated", ESTIMATE))),
        Panel("err_angle", "estimate − truth: angles [deg]",
              (sl("plant/error/alpha_deg", "α", GREEN), sl("plant/error/beta_deg", "β", VIOLET))),
        Panel("err_rate", "estimate − truth: rates [deg/s]",
              (sl("plant/error/alpha_rate_deg_s", "α̇", GREEN),
               sl("plant/error/beta_rate_deg_s", "β̇", VIOLET))),
        Panel("nis", "NIS (99.9 % bound 16.3; axis clipped at 25)",
              (sl("fsw/nis", "NIS", YELLOW),), y_range=(0.0, 25.0)),
        Panel("health", "filter health (lane shown while true)",
              (sl("fsw/health/valid", "3 estimate valid", GREEN, 3.0),
               sl("fsw/health/diverged", "2 diverged", LIMIT, 3.0),
               sl("fsw/health/tam_sc_missing", "1 TAM_SC missing", YELLOW, 3.0),
               sl("fsw/health/tam_tet_missing", "0 TAM_TETHER missing", PINK, 3.0)),
              y_range=(-0.5, 3.5), step=True),
    )


def _law_column(reason_labels: dict[int, str]) -> tuple:
    sl = Series
    top = max(reason_labels, default=0)
    reasons = tuple(sl(f"plant/reason/{label}", f"{code} {label}",
                       REASON_COLORS[code % len(REASON_COLORS)], 3.0)
                    for code, label in sorted(reason_labels.items()))
    return (
        Panel("v_tilde", "Ṽ: true, estimated, threshold",
              (sl("plant/truth/v_tilde", "true", TRUTH), sl("fsw/v_tilde", "estimated", ESTIMATE),
               sl("plant/v_tilde_threshold", "threshold", LIMIT))),
        Panel("power", "ED power, FSW's estimate [W]",
              (sl("fsw/ed_power_w", "P_ED", GREEN), sl("plant/power_threshold_w", "threshold",
                                                       LIMIT))),
        Panel("current", "tether current [mA]", (sl("plant/electro/current_ma", "I", YELLOW),)),
        Panel("switch", "switch: 1 closed, 0 open",
              (sl("plant/switch/applied", "applied (EDT_HK)", TRUTH, 4.0),
               sl("plant/switch/commanded", "commanded", ESTIMATE, 1.5)),
              y_range=(-0.15, 1.15), step=True),
        Panel("reason", "reason of the command (EDT_SWITCH_CMD.REASON)", reasons,
              y_range=(-0.5, top + 0.5), step=True),
        Panel("watchdog", "switch watchdog: 1 tripped",
              (sl("plant/switch/watchdog", "watchdog", LIMIT, 2.5),),
              y_range=(-0.15, 1.15), step=True),
    )


def _bus_column() -> tuple:
    sl = Series
    return (
        Panel("scene", "tether, orbital frame (x zenith, y along track, z normal)",
              (sl("scene/tether_true", "true", TRUTH), sl("scene/tether_est", "estimated",
                                                          ESTIMATE),
               sl("scene/b_dir", "B", GREEN), sl("scene/f_ed_dir", "F_ED", PINK),
               sl("scene/tip", "tip, last 10 min", VIOLET)),
              kind="spatial3d"),
        Panel("integrity", "bus integrity: rejected frames (count)",
              (sl("bus/integrity", "", LIMIT),)),
        Panel("lost", "lost frames per frame name (count)", (sl("bus/lost", "", YELLOW),)),
        Panel("timing", "loop: latency, lateness [ms]",
              (sl("plant/timing/latency_ms", "TAM_SC → command applied", TRUTH),
               sl("plant/timing/lateness_ms", "emission lateness", ESTIMATE))),
    )


def _whole_run_row() -> tuple:
    sl = Series
    return (
        Panel("run_v_tilde", "whole run: Ṽ true, threshold",
              (sl("plant/truth/v_tilde", "true", TRUTH),
               sl("plant/v_tilde_threshold", "threshold", LIMIT)), whole_run=True),
        Panel("run_alt", "whole run: altitude [km]",
              (sl("plant/orbit/alt_km", "altitude", GREEN),), whole_run=True),
        Panel("run_err", "whole run: estimate − truth [deg]",
              (sl("plant/error/alpha_deg", "α", GREEN), sl("plant/error/beta_deg", "β", VIOLET)),
              whole_run=True),
    )


def layout(reason_labels: dict[int, str] | None = None) -> dict:
    """The dashboard as data: ``columns`` (list of panel tuples) and ``bottom`` (a row).

    Shares: the three upper columns are equal; inside a column every panel has the same
    height except the 3D scene (``SCENE_SHARE``); the upper block is ``UPPER_SHARE`` times
    as high as the bottom row.
    """
    if reason_labels is None:
        from bench.loop.rerun_view import reason_labels as labels_from_dbc
        reason_labels = labels_from_dbc()
    return {"columns": [_estimate_column(), _law_column(reason_labels), _bus_column()],
            "bottom": _whole_run_row()}


COLUMN_HEADS = ("Is the estimate converged and right?  (last 10 min)",
                "What is the law doing, and why?  (last 10 min)",
                "Is the bus healthy, is the loop on time?  (last 10 min)")
UPPER_SHARE = 4.0
SCENE_SHARE = 2.0
# The 3D camera (orbital frame, tether lengths): a three-quarter view from the orbit-normal
# side, zenith up, so α (in-plane) tilts the tether sideways and β (out of plane) in depth.
SCENE_EYE = [0.9, -1.1, 2.2]
SCENE_TARGET = [0.45, 0.0, 0.0]


def panel_share(panel: Panel) -> float:
    return SCENE_SHARE if panel.kind == "spatial3d" else 1.0


def _time_series(panel: Panel):
    import rerun as rr
    import rerun.blueprint as rrb

    overrides = {}
    for s in panel.series:
        if s.path.startswith("bus/"):
            continue  # counters: one line per counter, named by their entity (many, unknown)
        overrides[s.path] = rr.SeriesLines(colors=[s.color], names=[s.name], widths=[s.width],
                                           interpolation_mode="StepAfter" if panel.step
                                           else "Linear")
    contents = [s.path if not s.path.startswith("bus/") else f"{s.path}/**"
                for s in panel.series]
    kw = {}
    if panel.y_range is not None:
        kw["axis_y"] = rrb.ScalarAxis(range=panel.y_range, zoom_lock=False)
    if panel.whole_run:
        start, end = rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.infinite()
    else:
        start = rrb.TimeRangeBoundary.cursor_relative(seconds=-RECENT_S)
        end = rrb.TimeRangeBoundary.cursor_relative()
    kw["time_ranges"] = [rrb.VisibleTimeRange("sim_time", start=start, end=end)]
    kw["axis_x"] = rrb.TimeAxis(view_range=rr.TimeRange(start=start, end=end))
    legend = rrb.PlotLegend("LeftTop", visible=len(panel.series) > 1 or
                            panel.series[0].path.startswith("bus/"))
    return rrb.TimeSeriesView(name=panel.title, origin="/", contents=contents,
                              overrides=overrides, plot_legend=legend, **kw)


def _scene(panel: Panel):
    import rerun as rr
    import rerun.blueprint as rrb

    overrides = {"scene/tip": [rr.Points3D.from_fields(colors=[VIOLET], radii=[0.012]),
                               rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
                                   "sim_time",
                                   start=rrb.TimeRangeBoundary.cursor_relative(seconds=-RECENT_S),
                                   end=rrb.TimeRangeBoundary.cursor_relative())])]}
    radii = {"scene/tether_true": 0.02, "scene/tether_est": 0.012, "scene/b_dir": 0.01,
             "scene/f_ed_dir": 0.01}
    for s in panel.series:
        if s.path in radii:
            overrides[s.path] = rr.Arrows3D.from_fields(colors=[s.color], radii=[radii[s.path]],
                                                        labels=[s.name], show_labels=False)
    return rrb.Spatial3DView(
        name=panel.title, origin="/scene", contents=["/scene/**"], overrides=overrides,
        eye_controls=rrb.EyeControls3D(position=SCENE_EYE, look_target=SCENE_TARGET,
                                       eye_up=[1, 0, 0]),
        line_grid=False, background=rrb.Background(color=[20, 22, 28]))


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
    bottom = rrb.Horizontal(*[view_of(p) for p in lay["bottom"]])
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*columns), bottom, row_shares=[UPPER_SHARE, 1.0]),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
    )


def all_panels(reason_labels: dict[int, str] | None = None) -> list[Panel]:
    lay = layout(reason_labels)
    return [p for col in lay["columns"] for p in col] + list(lay["bottom"])
