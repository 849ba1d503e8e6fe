"""Scenarios: small TOML files that set up one closed-loop run.

One precedence, documented in ``docs/operator.md``:
**CLI flag > environment variable > scenario TOML > built-in defaults** (:data:`SCHEMA`).

Every key is declared once in :data:`SCHEMA` with its type, range, default and unit, so
validation errors point at the line of the offending key
(``error: my.toml line 12: environment.f107 must be in 60..300 (got -5)``) and unknown keys
are rejected with a suggestion (``did you mean 'f107'?``).
"""
from __future__ import annotations

import difflib
import json
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import BenchError
from bench.loop.plant_node.pacing import parse_speed, speed_label
from protocols import layers

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
#: The ``[faults]`` table: keys are the fault catalogue's names (bench/faults/spec.py), so it is
#: checked there, not by :data:`SCHEMA`; the resolved configuration holds it as a list.
FAULTS = "faults"
DEFAULT_SCENARIO = SCENARIO_DIR / "default.toml"


@dataclass(frozen=True)
class Key:
    """One scenario key: type, default, allowed range or choices, unit/help text."""

    type: type | tuple
    default: Any
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    help: str = ""


# section -> key -> Key. The default scenario (bench/scenarios/default.toml) is the paper's
# configuration at 650 km (Sec. II optimized system, Sec. IV orbit, Sec. V thresholds).
SCHEMA: dict[str, dict[str, Key]] = {
    "orbit": {
        "altitude_km": Key(float, 650.0, 150.0, 2000.0, help="initial circular altitude [km]"),
        "inclination_deg": Key(float, 65.0, 0.0, 180.0, help="inclination [deg]"),
        "raan_deg": Key(float, 0.0, -360.0, 360.0, help="right ascension of the node [deg]"),
        "arg_lat_deg": Key(float, 0.0, -360.0, 360.0, help="initial argument of latitude [deg]"),
        "epoch": Key(str, "2027-03-21T00:00:00", help="UTC epoch, ISO 8601"),
    },
    "libration": {
        "alpha_deg": Key(float, 2.0, -90.0, 90.0, help="initial in-plane angle [deg]"),
        "beta_deg": Key(float, 5.0, -90.0, 90.0, help="initial out-of-plane angle [deg]"),
        "alpha_rate_deg_s": Key(float, 0.0, -1.0, 1.0, help="initial in-plane rate [deg/s]"),
        "beta_rate_deg_s": Key(float, 0.0, -1.0, 1.0, help="initial out-of-plane rate [deg/s]"),
    },
    "environment": {
        "f107": Key(float, 150.0, 60.0, 300.0, help="solar flux F10.7 [sfu]"),
        "ionosphere": Key(str, "pyiri", choices=("pyiri", "constant"),
                          help="electron density model"),
        "ne_scale": Key(float, 1.0, 0.0, 100.0, help="factor on n_e"),
        "ne_constant_m3": Key(float, 5e11, 0.0, 1e14,
                              help="n_e of the 'constant' model [m^-3] (paper: 5e11)"),
        "igrf_degree": Key(int, 10, 1, 13, help="IGRF degree/order"),
    },
    "system": {
        "configuration": Key(str, "optimized", choices=("optimized", "basic"),
                             help="paper Sec. II configuration"),
        "strands": Key(int, 2, 1, 2, help="copper strands"),
        "cathode_drop_v": Key(float, 0.0, 0.0, 100.0, help="hollow-cathode voltage drop [V]"),
    },
    "sensors": {
        "tam_noise_nt": Key(float, 50.0, 0.0, 10000.0, help="TAM white noise, 1 sigma [nT]"),
        "tam_bias_nt": Key(float, 0.0, -10000.0, 10000.0, help="TAM bias, every axis [nT]"),
        "current_noise_a": Key(float, 1e-5, 0.0, 1.0, help="ammeter noise, 1 sigma [A]"),
        "seed": Key(int, 1, 0, 2**32 - 1, help="sensor noise RNG seed"),
    },
    "control": {
        "mode": Key(str, "passive", choices=("passive", "active", "open"),
                    help="flight-software switch law"),
        "v_tilde_threshold": Key(float, 0.1, 0.0, 10.0, help="open when V~ above this (Sec. V)"),
        "power_threshold_w": Key(float, 0.0, -1e3, 1e3, help="... and ED power above this [W]"),
    },
    "switch": {
        "watchdog_s": Key(float, 3.0, 0.5, 3600.0,
                          help="sim time without a command before fallback [s]"),
        "default_closed": Key(bool, True, help="fallback state of the switch (true = closed)"),
    },
    "run": {
        "duration_s": Key(float, 600.0, 1.0, 1e8, help="simulated duration [s]"),
        "speed": Key((str, int, float), "lockstep",
                     help="'lockstep', 1 (real time) or N (N x, paced)"),
        "step_s": Key(float, 1.0, 0.1, 10.0, help="sample period of the loop [s sim]"),
        "deadline_ms": Key(float, 100.0, 1.0, 10000.0,
                           help="command later than this after TAM emission = deadline miss [ms]"),
        "lockstep_timeout_s": Key(float, 2.0, 0.01, 60.0,
                                  help="wall wait for the command of one lock-step step [s]"),
        "startup_timeout_s": Key(float, 60.0, 1.0, 3600.0,
                                 help="wall wait for the flight software's first "
                                 "authenticated answer to step 0 [s] (--fsw-wait)"),
        "rt_priority": Key(int, 0, 0, 98,
                           help="SCHED_FIFO priority of the plant's loop thread and the flight "
                           "software's process (0: the normal scheduler; needs root or "
                           "CAP_SYS_NICE; bench.loop.realtime)"),
        "recorder_rcvbuf_bytes": Key(int, 4 * 1024 * 1024, 1024, 1 << 30,
                                     help="receive buffer the recorder asks the kernel for "
                                     "[bytes] (capped by net.core.rmem_max; smaller: it loses "
                                     "frames sooner when it falls behind a paced run)"),
    },
}

# Environment variables (the layer between CLI flags and the scenario file).
ENV_VARS: dict[str, tuple[str, str]] = {
    "EDT_SPEED": ("run", "speed"),
    "EDT_DURATION_S": ("run", "duration_s"),
    "EDT_CONTROL_MODE": ("control", "mode"),
    "EDT_SEED": ("sensors", "seed"),
    "EDT_STARTUP_TIMEOUT_S": ("run", "startup_timeout_s"),
    "EDT_RT_PRIORITY": ("run", "rt_priority"),
}


def _key_line(text: str, section: str, key: str | None) -> int | None:
    """Line number (1-based) of ``key`` in ``[section]`` of a TOML text (or of the header)."""
    current = None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        m = re.match(r"^\[\s*([A-Za-z0-9_.-]+)\s*\]", line)
        if m:
            current = m.group(1)
            if key is None and current == section:
                return n
            continue
        if current == section and key is not None and re.match(
                rf"^{re.escape(key)}\s*=", line):
            return n
    return None


def _where(source: str, text: str | None, section: str, key: str | None) -> str:
    line = _key_line(text, section, key) if text else None
    return f"{source} line {line}" if line else source


_KIND = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}


def _coerce(section: str, name: str, spec: Key, value: Any, where: str) -> Any:
    label = f"{section}.{name}"
    types = spec.type if isinstance(spec.type, tuple) else (spec.type,)
    if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    kind = " or ".join(_KIND[t] for t in types)
    if isinstance(value, bool) and bool not in types:
        raise BenchError(f"{where}: {label} must be {kind} (got {value!r})")
    if not isinstance(value, types):
        raise BenchError(f"{where}: {label} must be {kind} (got {value!r})")
    if isinstance(value, float) and value != value:
        raise BenchError(f"{where}: {label} must be a number (got nan)")
    if spec.choices is not None and value not in spec.choices:
        raise BenchError(f"{where}: {label} must be one of "
                         f"{', '.join(repr(c) for c in spec.choices)} (got {value!r})")
    if (spec.lo is not None and isinstance(value, (int, float)) and not isinstance(value, bool)
            and not (spec.lo <= value <= spec.hi)):
        raise BenchError(f"{where}: {label} must be in {spec.lo:g}..{spec.hi:g} "
                         f"(got {value:g})")
    if section == "run" and name == "speed":
        try:
            value = speed_label(parse_speed(value))
        except BenchError as exc:
            raise BenchError(f"{where}: run.speed: {exc}") from None
    if section == "orbit" and name == "epoch":
        from datetime import datetime
        try:
            datetime.fromisoformat(value)
        except ValueError:
            raise BenchError(f"{where}: orbit.epoch must be ISO 8601 like "
                             f"2027-03-21T00:00:00 (got {value!r})") from None
    return value


def defaults() -> dict[str, Any]:
    """The built-in defaults of every key (and no injected fault)."""
    out: dict[str, Any] = {s: {k: spec.default for k, spec in keys.items()}
                           for s, keys in SCHEMA.items()}
    out[FAULTS] = []
    return out


def validate(data: dict, source: str = "scenario", text: str | None = None) -> dict:
    """Check a parsed scenario (dict of tables) against :data:`SCHEMA`; return it coerced.

    Raises
    ------
    BenchError
        Naming the file, the line and the key, with the allowed range or a suggestion.
    """
    out: dict[str, Any] = {}
    for section, table in data.items():
        if section == FAULTS:
            out[FAULTS] = _faults(table, source, text)
            continue
        if section not in SCHEMA:
            hint = difflib.get_close_matches(section, SCHEMA, n=1)
            sugg = f"; did you mean [{hint[0]}]?" if hint else ""
            raise BenchError(f"{_where(source, text, section, None)}: unknown table "
                             f"[{section}]{sugg} (tables: {', '.join([*SCHEMA, FAULTS])})")
        if not isinstance(table, dict):
            raise BenchError(f"{source}: {section} must be a table [{section}]")
        out[section] = {}
        for name, value in table.items():
            where = _where(source, text, section, name)
            if name not in SCHEMA[section]:
                hint = difflib.get_close_matches(name, SCHEMA[section], n=1)
                sugg = f"; did you mean {hint[0]!r}?" if hint else ""
                raise BenchError(f"{where}: unknown key {section}.{name}{sugg} "
                                 f"(keys: {', '.join(SCHEMA[section])})")
            out[section][name] = _coerce(section, name, SCHEMA[section][name], value, where)
    return out


def load_file(path: str | Path) -> dict:
    """Read and validate one scenario file (only the keys it sets)."""
    p = Path(path)
    if not p.is_file():
        alt = SCENARIO_DIR / p.name
        alt2 = SCENARIO_DIR / f"{p.name}.toml"
        for cand in (alt, alt2):
            if cand.is_file():
                p = cand
                break
        else:
            have = ", ".join(sorted(f.stem for f in SCENARIO_DIR.glob("*.toml")))
            raise BenchError(f"scenario file {path} not found (built-in scenarios: {have})")
    text = _read_text(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BenchError(f"{p}: not valid TOML: {exc}") from None
    return validate(data, source=str(p), text=text)


def _faults(table, source: str, text: str | None) -> list[dict]:
    """The ``[faults]`` table (or a resolved list) as injections (bench.faults.spec)."""
    from bench.faults import spec

    if isinstance(table, list):
        return [inj.as_json() for inj in spec.from_json(table)]
    return [inj.as_json() for inj in
            spec.from_table(table, lambda key: _where(source, text, FAULTS, key))]


def _read_text(p: Path) -> str:
    """The file as UTF-8 text (BenchError naming the first undecodable byte)."""
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise BenchError(f"cannot read the scenario file {p}: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise BenchError(f"{p} line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                         f"offset {exc.start}); save the scenario as UTF-8") from None


def _merge(base: dict, layer: dict) -> dict:
    """``layer`` over ``base`` key by key; injected faults add up (scenario, then CLI)."""
    out = {s: (list(v) if s == FAULTS else dict(v)) for s, v in base.items()}
    for s, table in layer.items():
        if s == FAULTS:
            out[FAULTS] = out.get(FAULTS, []) + list(table)
        else:
            out.setdefault(s, {}).update(table)
    return out


def _from_env(var: str, raw: str, section: str, name: str, spec: Key) -> Any:
    """An environment variable's text as its key's type (a number, an integer; any other
    key keeps the text, :func:`_coerce` checks it)."""
    if spec.type not in (float, int):
        return raw
    try:
        return spec.type(raw)
    except ValueError:
        raise BenchError(f"environment {var}={raw!r}: {section}.{name} must be "
                         f"{_KIND[spec.type]}") from None


def env_layer(environ: dict | None = None) -> dict:
    """The environment-variable layer (:data:`ENV_VARS`, read by protocols.layers, the one
    configuration order's), validated."""
    environ = os.environ if environ is None else environ
    variables = {key: var for var, key in ENV_VARS.items()}
    layer: dict[str, dict[str, Any]] = {}
    for (section, name), raw in layers.env_layer(environ, variables).values.items():
        spec, var = SCHEMA[section][name], variables[section, name]
        value = _from_env(var, raw, section, name, spec)
        layer.setdefault(section, {})[name] = _coerce(section, name, spec, value,
                                                      f"environment {var}")
    return layer


def resolve(scenario: str | Path | None = None, cli: dict | None = None,
            environ: dict | None = None, faults: list[str] | None = None) -> dict:
    """Resolve the run configuration: CLI > environment > scenario > defaults.

    Parameters
    ----------
    scenario : path or None
        Scenario file; None means ``bench/scenarios/default.toml``.
    cli : dict
        ``{"section.key": value}`` for flags the user gave (None values are ignored).
    environ : dict
        Environment (default ``os.environ``).
    faults : list of str
        ``--fault NAME[@T_S][:DURATION_S]`` values; injected in addition to the scenario's.

    Returns
    -------
    dict
        ``{section: {key: value}}`` with every key of :data:`SCHEMA`, plus
        ``_meta = {"scenario": path, "sources": {"section.key": "cli"|"env"|"scenario"|"default"}}``.
    """
    path = Path(scenario) if scenario is not None else DEFAULT_SCENARIO
    file_layer = load_file(path)
    env = env_layer(environ)
    cli_layer: dict[str, dict[str, Any]] = {}
    for dotted, value in (cli or {}).items():
        if value is None:
            continue
        section, name = dotted.split(".", 1)
        cli_layer.setdefault(section, {})[name] = _coerce(
            section, name, SCHEMA[section][name], value, "command line")
    if faults:
        from bench.faults.spec import parse_cli
        cli_layer[FAULTS] = [parse_cli(text).as_json() for text in faults]
    # the one order (protocols.layers): cli > env > scenario > default, key by key; injected
    # faults add up instead (the scenario's, then the command line's)
    stack = [("cli", cli_layer), ("env", env), ("scenario", file_layer), ("default", defaults())]
    cfg: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for section, keys in SCHEMA.items():
        chosen = layers.resolve((layers.Layer(label, layer.get(section, {}))
                                 for label, layer in stack), keys)
        cfg[section] = {k: chosen[k][0] if k in chosen else spec.default
                        for k, spec in keys.items()}
        sources.update({f"{section}.{k}": chosen[k][1] if k in chosen else "default"
                        for k in keys})
    cfg[FAULTS] = [f for _label, layer in reversed(stack) for f in layer.get(FAULTS, [])]
    sources[FAULTS] = "+".join(label for label, layer in reversed(stack)
                               if FAULTS in layer and label != "default") or "default"
    _cross_check(cfg, str(path))
    cfg["_meta"] = {"scenario": str(path.resolve() if path.is_file() else path),
                    "sources": sources}
    return cfg


def _cross_check(cfg: dict, source: str) -> None:
    end_s = cfg["run"]["duration_s"]
    for f in cfg[FAULTS]:
        if f["at_s"] >= end_s:
            raise BenchError(f"{f['source'] or source}: faults.{f['name']} starts at "
                             f"{f['at_s']:g} s, at or after the end of the run (run.duration_s "
                             f"= {end_s:g} s): it would never act")
    if cfg["run"]["step_s"] > cfg["switch"]["watchdog_s"]:
        raise BenchError(f"{source}: switch.watchdog_s ({cfg['switch']['watchdog_s']:g} s) must "
                         f"be at least run.step_s ({cfg['run']['step_s']:g} s)")


def dump_json(cfg: dict, path: str | Path) -> None:
    """Write the resolved configuration (the run folder's ``config.json``)."""
    Path(path).write_text(json.dumps(cfg, indent=2, sort_keys=False) + "\n")


def load_resolved(path: str | Path) -> dict:
    """Read a ``config.json`` written by :func:`dump_json` (the plant process's input)."""
    try:
        cfg = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchError(f"cannot read the resolved configuration {path}: {exc}") from None
    extra = {k: cfg.pop(k) for k in list(cfg) if k.startswith("_")}  # _meta, _bus, _rerun
    out = _merge(defaults(), validate(cfg, source=str(path)))
    out.update(extra)
    return out
