"""Which flight software a bench command flies: ``--fsw CMD``, ``--fsw external``, the default.

One definition for every command that puts a flight software on the bench bus (``edt-bench
run``, ``edt-bench verify``, ``edt-bench replay``): :func:`add_fsw_arguments` adds the flags,
:func:`from_args` turns them into an :class:`FswCommand`, whose :meth:`FswCommand.argv` and
:meth:`FswCommand.environment` are what the command spawns. docs/icd.md, "Running your flight
software", is the user's side of it.

``--fsw`` takes one of three forms:

``edt-fsw`` (the default)
    The bench's own flight software (``python -m firmware_sim.process``) with the side
    channels only it has (``--config RUN/fsw.toml``, ``--stats-file``, ``--nvm``, Rerun): the
    caller builds that command line (:func:`edt_fsw_argv`).
``CMD``
    Any program. CMD is split with :func:`shlex.split` (never run through a shell), and in each
    word the placeholders ``{interface}``, ``{channel}``, ``{port}`` and ``{batch}`` (udp_host
    only: 1 when the run's bus batches, docs/icd.md 2.2),
    ``{key_file}``, ``{run_dir}`` and ``{step_s}`` are replaced (``{{``/``}}`` are literal
    braces; any other ``{name}`` is refused, so that a typo cannot reach the program). The same values are in its
    environment as ``EDT_BUS_INTERFACE``, ``EDT_BUS_CHANNEL``, ``EDT_BUS_PORT``,
    ``EDT_BUS_BATCH``, ``EDT_KEY_FILE``, ``EDT_RUN_DIR`` and ``EDT_STEP_S``.
``external``
    Nothing is spawned: a flight software the user runs (a board on ``-i socketcan -c can0``, a
    process in another terminal) is waited for, up to ``--fsw-wait`` s, and must hold the key
    of ``--key-file``, provisioned out of band. Faults that kill or restart the flight software
    cannot apply (:meth:`FswCommand.refuse_process_faults`).
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from bench.errors import BenchError
from firmware_sim.options import add_key_file_argument

DEFAULT = "edt-fsw"
EXTERNAL = "external"
#: Placeholder -> environment variable (both carry the same value).
ENV_NAMES = {"interface": "EDT_BUS_INTERFACE", "channel": "EDT_BUS_CHANNEL",
             "port": "EDT_BUS_PORT", "key_file": "EDT_KEY_FILE", "run_dir": "EDT_RUN_DIR",
             "step_s": "EDT_STEP_S", "batch": "EDT_BUS_BATCH"}
PLACEHOLDERS = tuple(ENV_NAMES)
#: Faults that act on the flight-software process (bench.faults.process).
PROCESS_FAULTS = ("fsw_crash", "fsw_crash_restart", "fsw_hang")
_FIELD = re.compile(r"\{\{|\}\}|\{([^{}]*)\}|[{}]")

FSW_HELP = (
    "the flight software under test: edt-fsw (default, the bench's own), a command line CMD "
    "(split like a shell would, never run by one; {interface} {channel} {port} {key_file} "
    "{run_dir} {step_s} are replaced, and exported as EDT_BUS_INTERFACE, EDT_BUS_CHANNEL, "
    "EDT_BUS_PORT, EDT_KEY_FILE, EDT_RUN_DIR, EDT_STEP_S), or external (nothing started: a flight software you run "
    "yourself, e.g. a board on -i socketcan -c can0, with the key of --key-file). "
    "docs/icd.md says what it must do. Example: --fsw '.build/edt-fsw-c -i {interface} "
    "-c {channel} --key-file {key_file}'")
WAIT_HELP = (
    "how long the bench waits at start-up for the flight software's first authenticated "
    "answer [s wall] (default: the scenario's run.startup_timeout_s, 60 s)")
KEY_USE = ("the bench and the flight software under test sign with it; required with --fsw "
           "external (provision the same key to your flight software out of band)")


@dataclass(frozen=True)
class FswCommand:
    """The resolved ``--fsw`` (see the module docstring).

    Parameters
    ----------
    text : str
        ``--fsw`` as given.
    words : tuple of str
        CMD's words before substitution; empty for ``edt-fsw`` and ``external``.
    wait_s : float or None
        ``--fsw-wait`` [s wall]; None = the scenario's start-up timeout.
    key_file : Path or None
        ``--key-file``; None = a fresh key per run.
    """

    text: str = DEFAULT
    words: tuple[str, ...] = field(default_factory=tuple)
    wait_s: float | None = None
    key_file: Path | None = None

    @property
    def is_default(self) -> bool:
        """The bench's own ``edt-fsw`` (with its side channels)."""
        return self.text == DEFAULT

    @property
    def is_external(self) -> bool:
        """Nothing to spawn: the user runs the flight software."""
        return self.text == EXTERNAL

    def describe(self) -> str:
        """The flight software in a message: ``the flight software (edt-fsw)`` ..."""
        if self.is_default:
            return "the flight software (edt-fsw)"
        if self.is_external:
            return "the flight software (external)"
        return f"the flight software ({self.text})"

    def values(self, bus_cfg: dict, key_file: str | Path, run_dir: str | Path,
               step_s: float | None = None) -> dict:
        """The placeholders' values for a resolved bus (protocols.bus.resolve_bus_config);
        ``step_s`` (the step period, s of simulation time: a flight software rebuilds the full
        step from SIM_TIME_MS with it, docs/icd.md 6.1) when given."""
        from protocols.bus import default_channel

        interface = str(bus_cfg["interface"])
        channel = bus_cfg.get("channel") or default_channel(interface) or ""
        out = {"interface": interface, "channel": str(channel),
               "key_file": str(key_file), "run_dir": str(run_dir)}
        if interface == "udp_host":
            from protocols.udp_host import DEFAULT_PORT, yes_no
            out["port"] = str(int(bus_cfg.get("port", DEFAULT_PORT)))
            out["batch"] = str(int(yes_no("batch", bus_cfg.get("batch", 0))))
        if step_s is not None:
            out["step_s"] = f"{float(step_s):g}"
        return out

    def argv(self, values: dict) -> list[str]:
        """CMD's words with the placeholders replaced (BenchError for an unknown one)."""
        if self.is_default or self.is_external:
            raise BenchError(f"--fsw {self.text}: no command line to substitute")
        return [substitute(w, values) for w in self.words]

    def environment(self, values: dict) -> dict[str, str]:
        """``EDT_BUS_INTERFACE`` ... for the flight software's environment."""
        return {ENV_NAMES[k]: v for k, v in values.items() if k in ENV_NAMES}

    def refuse_process_faults(self, fault_names) -> None:
        """BenchError when a fault must act on a flight-software process the bench did not
        start (``external``)."""
        bad = sorted({n for n in fault_names if n in PROCESS_FAULTS})
        if self.is_external and bad:
            raise BenchError(f"fault {', '.join(bad)} kills, stops or restarts the flight "
                             f"software, but with --fsw external the bench did not start it "
                             f"and cannot; run it with --fsw CMD instead, or drop the fault")


def substitute(word: str, values: dict) -> str:
    """``word`` with ``{name}`` replaced by ``values[name]`` (``{{``, ``}}`` literal braces).

    Raises
    ------
    BenchError
        For a placeholder that is not one of :data:`PLACEHOLDERS` or has no value here
        (``{port}`` on SocketCAN), or an unmatched brace.
    """
    def one(m: re.Match) -> str:
        tok = m.group(0)
        if tok in ("{{", "}}"):
            return tok[0]
        name = m.group(1)
        if name is None:
            raise BenchError(f"--fsw: unmatched {tok!r} in {word!r} (write {tok * 2} for a "
                             f"literal brace)")
        if name not in PLACEHOLDERS:
            raise BenchError(f"--fsw: unknown placeholder {{{name}}} in {word!r} (known: "
                             + ", ".join("{" + p + "}" for p in PLACEHOLDERS) + ")")
        if name not in values:
            raise BenchError(f"--fsw: {{{name}}} has no value on this bus "
                             f"({values.get('interface', '?')})")
        return values[name]
    return _FIELD.sub(one, word)


def parse(text: str | None, wait_s: float | None = None,
          key_file: str | Path | None = None) -> FswCommand:
    """The :class:`FswCommand` of ``--fsw TEXT --fsw-wait S --key-file FILE``.

    Raises
    ------
    BenchError
        An empty or unsplittable CMD, a program that is not there, a wait that is not
        positive, ``external`` without a key file, or a key file that cannot be used.
    """
    text = DEFAULT if text is None else str(text).strip()
    if wait_s is not None and not (0.0 < float(wait_s) < float("inf")):
        raise BenchError(f"--fsw-wait must be a positive number of seconds (got {wait_s!r})")
    key = _check_key_file(key_file) if key_file else None
    if text in (DEFAULT, EXTERNAL):
        if text == EXTERNAL and key is None:
            raise BenchError("--fsw external needs --key-file FILE: the bench cannot hand its "
                             "key to a flight software it does not start (make one with "
                             "'python -m protocols.secoc new-key FILE' and provision it to "
                             "the flight software)")
        return FswCommand(text, (), wait_s, key)
    try:
        words = tuple(shlex.split(text))
    except ValueError as exc:
        raise BenchError(f"--fsw {text!r}: {exc}") from None
    if not words:
        raise BenchError("--fsw: empty command (edt-fsw, external or a command line)")
    for w in words:         # an unknown placeholder or a stray brace: refused before any set-up
        substitute(w, dict.fromkeys(PLACEHOLDERS, ""))
    _check_program(words[0])
    return FswCommand(text, words, wait_s, key)


def _check_program(program: str) -> None:
    if "{" in program:
        return            # a placeholder in the program's own name: checked by Popen
    if os.sep in program:
        p = Path(program)
        if not p.is_file():
            raise BenchError(f"--fsw: {program}: no such file (build it first, or give its "
                             f"path)")
        if not os.access(p, os.X_OK):
            raise BenchError(f"--fsw: {program} is not executable (chmod +x {program})")
    elif shutil.which(program) is None:
        raise BenchError(f"--fsw: {program}: command not found on PATH")


def _check_key_file(path) -> Path:
    from protocols.secoc import KeyFileError, load_key_file

    try:
        load_key_file(path)
    except KeyFileError as exc:
        raise BenchError(f"--key-file: {exc}") from None
    return Path(path).resolve()


def add_fsw_arguments(parser, *, default: str = DEFAULT) -> None:
    """``--fsw``, ``--fsw-wait``, ``--key-file`` in a group of their own."""
    g = parser.add_argument_group("flight software under test (docs/icd.md)")
    g.add_argument("--fsw", default=default, metavar="edt-fsw|CMD|external", help=FSW_HELP)
    g.add_argument("--fsw-wait", type=float, metavar="S", help=WAIT_HELP)
    add_key_file_argument(g, KEY_USE, env=False, default="a fresh key per run")


def from_args(args) -> FswCommand:
    """The :class:`FswCommand` of a namespace parsed with :func:`add_fsw_arguments`."""
    return parse(getattr(args, "fsw", None), getattr(args, "fsw_wait", None),
                 getattr(args, "key_file", None))


def edt_fsw_argv(python: str, run_dir: Path, key_file: Path, step_s: float,
                 rerun: str = "off", recording_id: str | None = None) -> list[str]:
    """The default flight software's command line: ``edt-fsw`` with its side channels (the
    scenario's ``[fsw]`` table, its stats file, its NVM checkpoint, Rerun)."""
    run_dir = Path(run_dir)
    cmd = [python, "-m", "firmware_sim.process",
           "--config", str(run_dir / "fsw.toml"),
           "--stats-file", str(run_dir / "fsw_stats.json"),
           "--key-file", str(key_file),
           "--sim-period-s", f"{step_s:g}",
           # its checkpoint: a restarted edt-fsw resumes from it (firmware_sim.nvm)
           "--nvm", str(run_dir / "fsw_nvm.bin"),
           # The orphan safety net: gone with edt-bench run. Not an idle timeout: the plant
           # may be compiling its kernels for minutes before its first frame (issue 23).
           "--exit-with-parent"]
    if rerun != "off":
        cmd += ["--rerun", rerun, "--rerun-recording-id", str(recording_id)]
    return cmd
