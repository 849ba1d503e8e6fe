"""The flight software's command-line options, declared once.

``edt-fsw`` and every bench command that builds a flight software (``edt-bench montecarlo``,
``edt-bench deorbit --control active``) declare its options here, in the manner of
python-can's ``add_bus_arguments``: :func:`add_fsw_arguments` puts the named
:class:`~firmware_sim.config.FSWConfig` fields on a parser, with one flag, one type and one
help text each, and the default shown from ``FSWConfig`` itself, so that no command can
advertise a default the flight software does not have. :func:`fsw_overrides` reads the
given values back as FSWConfig fields, ready for :func:`firmware_sim.config.load_config`'s
``overrides`` (``edt-fsw``: flags > environment > file > defaults) or for ``FSWConfig(**...)``.

A command may:
- declare only some fields (``fields=``), in its own argument group (``title=``);
- give a field a default of its own (``defaults=``: ``deorbit`` steps the EKF at 0.1 s, not
  the paper's 0.005 s, to fly 121 days); its ``--help`` then shows that default;
- say where a default comes from when it is not FSWConfig's (``shown=``: a study's law mode
  is its scenario's);
- spell a flag its own way (``flags=``: ``deorbit``'s ``--fsw-step-s`` beside the plant's
  ``--dt-s``), and prefix every help text (``help_prefix=``, e.g. "with --control active: ").

Without a command default an option's argparse default is None: "not given", so the
configuration order can tell a flag from a default.

The machinery is not the flight software's alone: :func:`add_field_arguments` and
:func:`given_fields` declare and read back the options of any configuration dataclass from a
table of :class:`FieldOption` (``edt-bench montecarlo``: MonteCarloConfig's; ``edt-bench
ionosphere``: GridResolution's), each shown with the dataclass's own default.

This module is in ``firmware_sim`` (the flight software may not import ``bench``) and imports
nothing of the flight algorithms, so a command's ``--help`` stays quick.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

from firmware_sim.config import FSWConfig


@dataclass(frozen=True)
class FieldOption:
    """One option that sets a field of a configuration dataclass (FSWConfig here; a bench
    command's own, e.g. MonteCarloConfig) and how it is spelled."""
    field: str
    flag: str
    help: str                               # "{default}" is replaced by the default shown
    kwargs: Mapping[str, Any] = field(default_factory=dict)   # type, choices, metavar
    to_field: Callable[[Any], Any] | None = None   # the flag's value -> the field's
    show_default: Callable[[Any], str] = str       # the field's default -> --help's text


#: The flight software's options are field options of FSWConfig.
FswOption = FieldOption


def _safe_state(closed: bool) -> str:
    return "closed" if closed else "open"


OPTIONS: tuple[FswOption, ...] = (
    FswOption("mode", "--mode", "switch mode: passive = always closed, active = the Sec. V "
              "law, open = always open (default {default})",
              {"choices": ("passive", "active", "open")}),
    FswOption("v_tilde_threshold", "--v-tilde-threshold", "open only when the estimated "
              "Vtilde (Eq. 18'') exceeds V and the ED power is positive (default {default})",
              {"type": float, "metavar": "V"}),
    FswOption("power_threshold_w", "--power-threshold-w", "... and the ED power M_ED.omega "
              "exceeds W watts (default {default})", {"type": float, "metavar": "W"}),
    FswOption("step_s", "--step-s", "the EKF's RK4 propagation step, s (default {default}; "
              "the paper's is 0.005 s, 200 substeps per 1 s cycle)",
              {"type": float, "metavar": "S"}),
    FswOption("orbit_alt_m", "--orbit-alt-m", "circular-orbit altitude for omega0, m "
              "(default {default})", {"type": float, "metavar": "M"}, show_default="{:g}".format),
    FswOption("phi", "--phi", "EKF covariance transition: paper = I + F dt (Eq. 33), substep "
              "= product over the RK4 substeps (default {default})",
              {"choices": ("paper", "substep")}),
    FswOption("q", "--q", "EKF process noise, Q = q I per sample (default {default}, the "
              "paper's)", {"type": float, "metavar": "Q"}, show_default="{:g}".format),
    FswOption("update_iterations", "--update-iterations", "EKF measurement update: 1 = the "
              "paper's (default {default}), N > 1 = iterated EKF with up to N "
              "re-linearisations (converges from larger initial angles; docs/estimator.md)",
              {"type": int, "metavar": "N"}),
    FswOption("estimator", "--estimator", "cold start: robust = branch hypotheses selected "
              "by likelihood, paper = the paper's x0 = 0, (P0-)^-1 = 1e-8 I (Sec. V) (default "
              "{default})", {"choices": ("robust", "paper")}),
    FswOption("safe_closed", "--safe-state", "switch state while the estimator is unhealthy "
              "(default {default})", {"choices": ("closed", "open")},
              to_field=lambda v: v == "closed", show_default=_safe_state),
    FswOption("nvm_file", "--nvm", "checkpoint file (non-volatile memory, firmware_sim.nvm): "
              "the state is written every cycle and, after a restart, a recent matching "
              "checkpoint that passes the NIS gate is resumed (warm restart); TOML [fsw] "
              "nvm_file, env EDT_FSW_NVM_FILE; default: none, cold start",
              {"metavar": "FILE"}),
)
BY_FIELD = {o.field: o for o in OPTIONS}
_DEFAULTS = FSWConfig()


def add_field_arguments(parser, options: Mapping[str, FieldOption], source: Any,
                        fields: Iterable[str] | None = None, *,
                        defaults: Mapping[str, Any] | None = None,
                        flags: Mapping[str, str] | None = None, title: str | None = None,
                        help_prefix: str = "", shown: Mapping[str, str] | None = None,
                        keep_defaults: bool = False, what: str = "option") -> None:
    """Declare the options ``fields`` (names of ``options``, field -> :class:`FieldOption`;
    default: all) on ``parser``, in a group ``title`` if given, each shown with its default
    taken from ``source`` (a configuration instance), so no help text restates a default.

    ``defaults``, ``flags``, ``help_prefix`` and ``shown`` as in the module docstring. Each
    option's ``dest`` is its field. Its argparse default is None ("not given", so a lower
    configuration layer can apply), or with ``keep_defaults`` the default shown."""
    defaults = dict(defaults or {})
    flags = dict(flags or {})
    shown = dict(shown or {})
    names = list(options) if fields is None else list(fields)
    unknown = sorted(set(names) - set(options)) + sorted(set(defaults) - set(names)) \
        + sorted(set(flags) - set(names)) + sorted(set(shown) - set(names))
    if unknown:
        raise ValueError(f"no {what} for {unknown} (known: {sorted(options)})")
    target = parser.add_argument_group(title) if title else parser
    for name in names:
        opt = options[name]
        value = defaults.get(name, getattr(source, name))
        text = help_prefix + opt.help.format(default=shown.get(name) or opt.show_default(value))
        target.add_argument(flags.get(name, opt.flag), dest=name, help=text,
                            default=value if keep_defaults else defaults.get(name),
                            **opt.kwargs)


def given_fields(args: argparse.Namespace, options: Mapping[str, FieldOption],
                 fields: Iterable[str] | None = None) -> dict:
    """Field -> value of each option of ``options`` given on ``args`` (declared by
    :func:`add_field_arguments`, not None), converted by its ``to_field``."""
    out = {}
    for name in (options if fields is None else fields):
        value = getattr(args, name, None)
        if value is not None:
            opt = options[name]
            out[name] = opt.to_field(value) if opt.to_field else value
    return out


def add_fsw_arguments(parser: argparse.ArgumentParser, fields: Iterable[str] | None = None, *,
                      defaults: Mapping[str, Any] | None = None,
                      flags: Mapping[str, str] | None = None, title: str | None = None,
                      help_prefix: str = "", shown: Mapping[str, str] | None = None) -> None:
    """Declare the flight software's options ``fields`` (FSWConfig names; default: all of
    :data:`OPTIONS`) on ``parser``, in a group ``title`` if given. See the module docstring
    for ``defaults``, ``flags`` and ``help_prefix``; ``shown`` names a default that comes
    from elsewhere (e.g. ``{"mode": "the scenario's"}``). Each option's ``dest`` is its field."""
    add_field_arguments(parser, BY_FIELD, _DEFAULTS, fields, defaults=defaults, flags=flags,
                        title=title, help_prefix=help_prefix, shown=shown,
                        what="flight-software option")


def fsw_overrides(args: argparse.Namespace, fields: Iterable[str] | None = None) -> dict:
    """FSWConfig field -> value of each flight-software option given on ``args`` (declared
    by :func:`add_fsw_arguments` and not None), ready for ``FSWConfig(**...)`` or
    ``load_config(overrides=...)``; an option not given is absent, so FSWConfig's default or
    a lower configuration layer applies."""
    return given_fields(args, BY_FIELD, fields)


# The options every process of a run declares, edt-fsw's and the bench's nodes' alike (the
# plant, edt-bench inject): here, because the flight software may not import ``bench``.

def add_key_file_argument(parser, use: str, *, env: bool = True,
                          default: str | None = None) -> None:
    """``--key-file FILE``: the run's key (protocols.secoc), which the process uses for
    ``use``; with ``env`` the default is ``$EDT_KEY_FILE`` (as edt-bench run exports it);
    ``default`` says what it is otherwise (e.g. a fresh key per run)."""
    from protocols.secoc import KEY_BYTES

    default = f"default {default}" if default else \
        "default $EDT_KEY_FILE" if env else "default none"
    parser.add_argument("--key-file", metavar="FILE",
                        help=f"the run's key file ({2 * KEY_BYTES} hex digits, mode 0600; make "
                        f"one with python -m protocols.secoc new-key FILE): {use} ({default})")


def add_rerun_arguments(parser, who: str) -> None:
    """``--rerun MODE`` and ``--rerun-recording-id ID``: the Rerun telemetry of ``who``
    (the modes of telemetry.rerun_stream.parse_mode), in the run's shared recording."""
    from telemetry.rerun_stream import MODES_HELP

    parser.add_argument("--rerun", default="off", metavar="MODE",
                        help=f"Rerun telemetry of {who}: {MODES_HELP} (default off)")
    parser.add_argument("--rerun-recording-id", metavar="ID",
                        help="join the run's shared Rerun recording with this id (edt-bench "
                        "run passes the same one to each process)")
