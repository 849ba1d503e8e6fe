"""One entry to the offline deorbit studies: :func:`run_deorbit` with ``engine=``.

- ``"passive"``: the current always on (paper Sec. IV, Figs. 4-5),
  :func:`bench.plant.deorbit.run_deorbit` at ``dt_s``;
- ``"compiled"``: the closed loop of Sec. V (Fig. 11) with the flight software's step on the
  simulated sensors, all compiled (:func:`bench.studies.active_deorbit.run_active_deorbit`);
- ``"python"``: the same closed loop with the ``Plant`` object stepped from Python and
  :class:`bench.studies.fsw_adapter.FswController` (``FlightSoftware.cycle``) deciding -- hours
  for a full run; the cross-check of the compiled engine.

Every engine returns a :class:`bench.plant.deorbit_stats.DeorbitResult` whose summary carries
``engine`` and, for the closed loops, the controller's figures (``switch_open_fraction``,
``fsw_reasons``, ``fsw_filter_resets``, ...), so callers print one shape.
"""
from __future__ import annotations

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant import deorbit as passive

ENGINES = ("passive", "compiled", "python")


# 14 keyword parameters: the plant's run options, the FSW's configuration and the engine's own;
# they are passed on to exactly one engine, so grouping them would only rename them.
def run_deorbit(engine: str = "passive", system=None, environment=None, initial=None, *,
                fsw=None, sensors=None, seed=0, dt_s=20.0, alt_end_m=C.ALT_END_M,
                decimate_s=60.0, max_days=400.0, progress=None, clock=None,
                field_per_stage=False):
    """Run one deorbit with the chosen engine (module doc).

    Parameters
    ----------
    engine : {"passive", "compiled", "python"}
    system, environment, initial, alt_end_m, decimate_s, max_days, progress, clock
        As :func:`bench.plant.deorbit.run_deorbit`.
    fsw : firmware_sim.config.FSWConfig or None
        The flight software's configuration of the closed loops (None:
        :func:`bench.studies.active_deorbit.fsw_config`).
    sensors, seed
        Sensor model and noise seed of the closed loops (both engines draw the same stream;
        None: ``bench.wire_format.sensor_config()``, the readings in the bus's format).
    dt_s : float
        RK4 step of the passive engine (the closed loops step at 1 s).
    field_per_stage : bool
        Compiled engine: evaluate the field at every RK4 stage, as the plant does.
    """
    if engine != "passive" and sensors is None:
        from bench.wire_format import sensor_config
        sensors = sensor_config()
    if engine == "passive":
        result = passive.run_deorbit(system, environment, initial, dt_s=dt_s,
                                     alt_end_m=alt_end_m, decimate_s=decimate_s,
                                     max_days=max_days, progress=progress, clock=clock)
    elif engine == "compiled":
        from bench.studies.active_deorbit import run_active_deorbit
        result = run_active_deorbit(system, environment, initial, fsw, sensors, seed,
                                    alt_end_m, decimate_s, max_days, progress, clock,
                                    field_per_stage)
    elif engine == "python":
        from bench.studies.active_deorbit import fsw_config
        from bench.studies.fsw_adapter import FswController
        ctl = FswController(fsw if fsw is not None else fsw_config())
        result = passive.run_deorbit(system, environment, initial, alt_end_m=alt_end_m,
                                     decimate_s=decimate_s, max_days=max_days,
                                     progress=progress, controller=ctl, sensors=sensors,
                                     seed=seed, clock=clock)
        result.summary.update(ctl.summary())
    else:
        raise BenchError(f"deorbit: engine must be one of {', '.join(ENGINES)} "
                         f"(got {engine!r})")
    result.summary["engine"] = engine
    return result
