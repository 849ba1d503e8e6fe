"""The options several bench commands share, each declared once.

In the manner of python-can's ``add_bus_arguments`` (:func:`protocols.bus.add_bus_arguments`
for the bus, :func:`firmware_sim.options.add_fsw_arguments` for the flight software): each
``add_*`` function puts one option, or one group of options, on a parser or argument group,
with one flag, one type and one help text, so that ``--json`` or ``--f107`` means the same in
every command and its ``--help`` says so in the same words. A command names only what is its
own (``what`` a file holds, a default of its own); the sentence around it is this module's.

The options of a run's nodes that ``edt-fsw`` shares (``--key-file``, ``--rerun``) are in
:mod:`firmware_sim.options`: the flight software may not import ``bench``.

This module imports nothing heavy, so a command's ``--help`` stays quick.
"""
from __future__ import annotations

from datetime import date, datetime

from bench.errors import BenchError

#: The paper's constant electron density (Sec. II), m^-3.
NE_PAPER_M3 = 5e11


def add_json_argument(parser, what: str = "the result") -> None:
    """``--json``: ``what`` as one JSON object on stdout, nothing else there."""
    parser.add_argument("--json", action="store_true",
                        help=f"print {what} as one JSON object on stdout (progress and logs "
                        "go to stderr)")


def add_out_argument(parser, what: str, *, shown: str, default: str | None = None) -> None:
    """``--out DIR``: the folder the command writes ``what`` into; ``shown`` says what
    happens without it (its default, or that nothing is written)."""
    parser.add_argument("--out", metavar="DIR", default=default,
                        help=f"write {what} into DIR (default: {shown})")


def add_plot_argument(parser, what: str, *, folder: bool = False) -> None:
    """``--plot``: ``what`` as one PNG file, or as PNG files into a folder (``folder``)."""
    parser.add_argument("--plot", metavar="DIR" if folder else "FILE.png",
                        help=f"write {what} as " + ("PNG files into DIR" if folder
                                                    else "one PNG file"))


def add_seed_argument(parser, what: str, *, default: int | None = None,
                      shown: str | None = None) -> None:
    """``--seed N``: the seed of ``what`` (a whole number >= 0, :func:`check_seed`)."""
    shown = shown if shown is not None else f"{default}"
    parser.add_argument("--seed", type=int, default=default, metavar="N",
                        help=f"seed of {what}; the same seed, the same draws (default {shown})")


def check_seed(seed: int | None) -> None:
    """BenchError unless ``--seed`` is None or >= 0 (numpy's generators refuse < 0)."""
    if seed is not None and seed < 0:
        raise BenchError(f"--seed must be >= 0 (got {seed})")


def add_f107_argument(parser) -> None:
    """``--f107 SFU``: the solar flux of the ionosphere (checked by :func:`check_f107`)."""
    from bench.plant.constants import F107_DEFAULT
    from bench.plant.ionosphere_cache import F107_RANGE

    lo, hi = F107_RANGE
    parser.add_argument("--f107", type=float, default=F107_DEFAULT, metavar="SFU",
                        help=f"solar flux F10.7 in sfu, {lo:g}..{hi:g} (default "
                        f"{F107_DEFAULT:g}; the paper uses 78, 150 and 200)")


def check_f107(f107: float) -> None:
    """BenchError unless ``--f107`` is in the ionosphere model's range (PyIRI's)."""
    from bench.plant.ionosphere_cache import F107_RANGE

    lo, hi = F107_RANGE
    if not (lo <= f107 <= hi):
        raise BenchError(f"--f107 must be in {lo:g}..{hi:g} sfu (got {f107:g})")


def add_epoch_argument(parser, *, day_only: bool = False) -> None:
    """``--epoch ISO`` (a UTC instant), or with ``day_only`` ``--date YYYY-MM-DD`` (a UTC
    day, that of the ionosphere grid); both default to the bench's run epoch."""
    from bench.plant.constants import EPOCH_DEFAULT_ISO

    if day_only:
        parser.add_argument("--date", default=EPOCH_DEFAULT_ISO[:10], metavar="YYYY-MM-DD",
                            help=f"UTC day of the ionosphere grid (default "
                            f"{EPOCH_DEFAULT_ISO[:10]}, the day of the default run epoch)")
    else:
        parser.add_argument("--epoch", default=EPOCH_DEFAULT_ISO, metavar="ISO",
                            help=f"UTC start, e.g. 2027-03-21T00:00:00; the ionosphere grid is "
                            f"its day's (default {EPOCH_DEFAULT_ISO})")


def parse_epoch(text: str) -> datetime:
    """``--epoch`` as a datetime (BenchError when it is not ISO 8601)."""
    try:
        return datetime.fromisoformat(text)
    except ValueError:
        raise BenchError(f"--epoch must be ISO 8601, e.g. 2027-03-21T00:00:00 "
                         f"(got {text!r})") from None


def parse_day(text: str) -> date:
    """``--date`` as a date (BenchError when it is not YYYY-MM-DD)."""
    try:
        return date.fromisoformat(text[:10])
    except ValueError:
        raise BenchError(f"--date must be YYYY-MM-DD, e.g. 2026-01-01 (got {text!r})") from None


def add_density_argument(parser, flag: str, use: str) -> None:
    """A constant electron density n_e (``flag``, e.g. ``--ne-m3``), used for ``use``."""
    parser.add_argument(flag, type=float, default=NE_PAPER_M3, metavar="M3",
                        help=f"constant electron density n_e, m^-3, {use} (default "
                        f"{NE_PAPER_M3:.0e}, the paper's Sec. II value)".replace("e+", "e"))


def add_cathode_argument(parser) -> None:
    """``--cathode-drop-v V``: the hollow cathode's voltage drop."""
    parser.add_argument("--cathode-drop-v", type=float, default=0.0, metavar="V",
                        help="hollow-cathode voltage drop, V (default 0: an ideal cathode, as "
                        "the paper's)")


def add_rk4_step_argument(parser, *, default_s: float, max_s: float, why: str) -> None:
    """``--dt-s S``: a fixed RK4 step, 0 < S <= ``max_s``; ``why`` justifies the default."""
    parser.add_argument("--dt-s", type=float, default=default_s, metavar="S",
                        help=f"RK4 step, s, 0 < S <= {max_s:g} (default {default_s:g}; {why})")


def add_loop_arguments(parser, scenario_target=None) -> None:
    """``--scenario``, ``--speed`` and ``--duration`` of a closed-loop run (``edt-bench run``
    and ``edt-bench plant``): flags over the scenario's ``[run]`` table (bench.loop.scenario).
    ``scenario_target`` takes ``--scenario`` instead of ``parser`` (e.g. a mutually exclusive
    group)."""
    from bench.loop.scenario import SCENARIO_DIR, SCHEMA

    run = SCHEMA["run"]
    built_in = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
    (scenario_target or parser).add_argument(
        "--scenario", metavar="FILE.toml",
        help=f"scenario file, or the name of a built-in one in bench/scenarios ({built_in}); "
        "default: default")
    parser.add_argument("--speed", metavar="lockstep|N",
                        help=f"lockstep (the plant waits for each step's command), 1 = real "
                        f"time, N = N x real time (paced) (default: the scenario's [run] speed, "
                        f"{run['speed'].default})")
    parser.add_argument("--duration", type=float, metavar="S",
                        help=f"simulated duration, s (default: the scenario's [run] "
                        f"duration_s, {run['duration_s'].default:g})")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run the plant's loop thread and the flight software under "
                        "SCHED_FIFO priority N (1-98; needs root or CAP_SYS_NICE): a waking "
                        "loop runs at once, not after another task's slice, which cuts the 1 Hz "
                        "latency's tail (default: the scenario's [run] rt_priority, 0 = the "
                        "normal scheduler; env EDT_RT_PRIORITY)")
