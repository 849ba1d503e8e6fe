"""Build the plant of a run (bench.plant.simulator.Plant) from a resolved scenario."""
from __future__ import annotations

import math
from datetime import datetime

from bench.errors import BenchError


def build_plant(cfg: dict, progress: bool = True):
    """``Plant(system, environment, initial, sensors, seed)`` for the scenario ``cfg``.

    The ionosphere grid (PyIRI) is built once per (date, F10.7) and cached under ``.cache/``
    (bench.plant.ionosphere); the first run of a new date takes tens of seconds.
    """
    from bench.plant import constants as C
    from bench.plant.simulator import Environment, InitialState, Plant, SystemParams
    from bench.wire_format import sensor_config

    o, lib, env, sysc, sen = (cfg["orbit"], cfg["libration"], cfg["environment"],
                              cfg["system"], cfg["sensors"])
    if sysc["configuration"] == "basic":
        system = SystemParams.from_masses("basic", C.M_SPACECRAFT_KG, C.M_BALLAST_KG,
                                          C.COPPER_LENGTH_M, 0.0, int(sysc["strands"]))
        system.cathode_drop_v = float(sysc["cathode_drop_v"])
    else:
        system = SystemParams.from_system(None, n_strands=int(sysc["strands"]),
                                          cathode_drop_v=float(sysc["cathode_drop_v"]))
    environment = Environment.build(
        epoch=datetime.fromisoformat(o["epoch"]), f107=float(env["f107"]),
        ionosphere=env["ionosphere"], ne_scale=float(env["ne_scale"]),
        ne_m3=float(env["ne_constant_m3"]), nmax=int(env["igrf_degree"]), progress=progress)
    initial = InitialState(
        alt_m=float(o["altitude_km"]) * 1e3, inc_rad=math.radians(o["inclination_deg"]),
        raan_rad=math.radians(o["raan_deg"]), arg_lat_rad=math.radians(o["arg_lat_deg"]),
        alpha_rad=math.radians(lib["alpha_deg"]), beta_rad=math.radians(lib["beta_deg"]),
        alpha_rate_rad_s=math.radians(lib["alpha_rate_deg_s"]),
        beta_rate_rad_s=math.radians(lib["beta_rate_deg_s"]))
    b = float(sen["tam_bias_nt"])
    sensors = sensor_config(tam_sigma_nt=float(sen["tam_noise_nt"]),
                            tam_sc_bias_nt=(b, b, b), tam_tet_bias_nt=(b, b, b),
                            current_sigma_a=float(sen["current_noise_a"]))
    try:
        sensors.validate()
    except BenchError as exc:
        raise BenchError(f"scenario [sensors]: {exc}") from None
    return Plant(system=system, environment=environment, initial=initial, sensors=sensors,
                 seed=int(sen["seed"]))
