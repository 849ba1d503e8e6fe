"""Build or inspect the cached PyIRI electron-density grid n_e(UT, lat, lon, alt).

The deorbit and the loop interpolate n_e along the orbit from a daily PyIRI grid for one date
and F10.7. It is built once (a few seconds; progress on stderr) and cached as .npz in
.cache/ionosphere/ under the project ($EDT_CACHE_DIR/ionosphere/ if set), keyed by date,
F10.7, resolution and PyIRI version. This command builds it ahead of a run and prints its
size, build time and min / median / max (and cos-lat-weighted mean) n_e at 350 and 650 km.

Default resolution: UT 1 h, latitude 5°, longitude 10°, altitude 150-800 km every 10 km
(24 × 37 × 36 × 66 nodes, ~15 MB compressed). Densities in m^-3.

examples:
  edt-bench ionosphere --date 2026-01-01 --f107 150            build if missing, then show
  edt-bench ionosphere --date 2026-01-01 --f107 78 --build     rebuild even if cached
  edt-bench ionosphere --date 2026-01-01 --info --json         show only; never builds
"""
from __future__ import annotations

import json
import sys
import time

from bench import options as opt
from firmware_sim.options import FieldOption, add_field_arguments, given_fields

HELP = "build or show the cached PyIRI n_e grid (date, F10.7) used by the deorbit and the loop"

REPORT_ALTS_KM = (350.0, 650.0)


def _step(field: str, flag: str, unit: str, text: str) -> FieldOption:
    return FieldOption(field, flag, f"{text} (default {{default}})",
                       {"type": float, "metavar": unit}, show_default="{:g}".format)


#: The grid's resolution, part of the cache key: GridResolution field -> its option (the
#: defaults shown are GridResolution's own).
RESOLUTION = {o.field: o for o in (
    _step("ut_h", "--ut-step-h", "H", "UT step in hours, must divide 24"),
    _step("lat_deg", "--lat-step-deg", "DEG", "latitude step, must divide 180"),
    _step("lon_deg", "--lon-step-deg", "DEG", "longitude step, must divide 360"),
    _step("alt_km", "--alt-step-km", "KM", "altitude step"),
    _step("alt_min_km", "--alt-min-km", "KM", "lowest altitude; below it n_e is clamped"),
    _step("alt_max_km", "--alt-max-km", "KM", "highest altitude; above it n_e is clamped"),
)}


def add_arguments(parser) -> None:
    from bench.plant.ionosphere_cache import GridResolution

    opt.add_epoch_argument(parser, day_only=True)
    opt.add_f107_argument(parser)
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--build", action="store_true",
                      help="rebuild the grid even if it is cached")
    mode.add_argument("--info", action="store_true",
                      help="only show the cached grid; never build (exit 1 if not cached)")
    add_field_arguments(parser, RESOLUTION, GridResolution(), keep_defaults=True,
                        title="resolution (part of the cache key)", what="resolution option")
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="cache folder (default $EDT_CACHE_DIR/ionosphere or "
                        ".cache/ionosphere in the project)")
    opt.add_json_argument(parser, "the grid's figures")


def run(args) -> int:
    from pathlib import Path

    from bench.plant import ionosphere as io

    day = opt.parse_day(args.date)
    opt.check_f107(args.f107)
    res = io.GridResolution(**given_fields(args, RESOLUTION))
    res.axes()  # validates before anything is built
    path = io.cache_path(day, args.f107, res, args.cache_dir)
    if args.info and not path.exists():
        msg = (f"no cached grid for {day} F10.7={args.f107:g} at this resolution ({path}); "
               "run without --info to build it")
        if args.json:
            print(json.dumps({"date": day.isoformat(), "f107": args.f107, "cached": False,
                              "path": str(path)}))
        print(f"error: {msg}", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    data = io.load_grid(day, args.f107, cache_dir=args.cache_dir, resolution=res,
                        progress=True, rebuild=args.build)
    load_s = time.perf_counter() - t0
    ion = io.Ionosphere(io.MODE_GRID, 0.0, 1.0, data["log_ne"], data["ut_h"], data["lat_deg"],
                        data["lon_deg"], data["alt_km"])
    size_mb = Path(data["path"]).stat().st_size / 1e6 if Path(data["path"]).exists() else None
    out = {
        "date": day.isoformat(),
        "f107": float(args.f107),
        "pyiri_version": str(data["pyiri_version"]),
        "path": data["path"],
        "cached": True,
        "built_now": not data["from_cache"],
        "build_s": round(float(data["build_s"]), 3),
        "load_s": round(load_s, 3),
        "size_mb": None if size_mb is None else round(size_mb, 2),
        "shape_ut_lat_lon_alt": list(data["log_ne"].shape),
        "resolution": {"ut_h": res.ut_h, "lat_deg": res.lat_deg, "lon_deg": res.lon_deg,
                       "alt_km": res.alt_km, "alt_min_km": res.alt_min_km,
                       "alt_max_km": res.alt_max_km},
        "ne_m3": {f"{a:g}km": {k: float(f"{v:.4g}") for k, v in ion.stats_at(a).items()}
                  for a in REPORT_ALTS_KM},
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"PyIRI {out['pyiri_version']} n_e grid for {out['date']}, F10.7 = {out['f107']:g} sfu")
    print(f"  file   {out['path']} ({out['size_mb']} MB)")
    print(f"  nodes  UT x lat x lon x alt = {' x '.join(map(str, out['shape_ut_lat_lon_alt']))}"
          f"  ({res.ut_h:g} h, {res.lat_deg:g} deg, {res.lon_deg:g} deg, {res.alt_km:g} km; "
          f"{res.alt_min_km:g}-{res.alt_max_km:g} km)")
    print(f"  build  {out['build_s']} s" + ("  (built now)" if out["built_now"] else
                                            f"  (cached; loaded in {out['load_s']} s)"))
    for key, s in out["ne_m3"].items():
        print(f"  {key:>6}  n_e min {s['min']:.3g}  median {s['median']:.3g}  max {s['max']:.3g}"
              f"  area-mean {s['area_mean']:.3g} m^-3")
    return 0
