"""The bench's MAVLink 2 ground link: signed telemetry out, parameters and commands in.

``edt-bench run`` opens it by default (``--mavlink off`` disables it): one UDP socket, bound
to 127.0.0.1 (the wildcard address only when the operator names a non-loopback ground station,
with a warning), sending to 127.0.0.1:14550 (the ground-station convention: QGroundControl and
MAVProxy listen there) and reading the replies on the same socket. pymavlink, dialect
``common``, MAVLink 2, system id 1, component 1 (autopilot).

* **Heartbeat** at 1 Hz of wall time (a thread of its own, whatever the simulation speed).
* **Telemetry** (:mod:`bench.loop.ground.mavlink_telemetry`): the frames the passive recorder accepted,
  as standard messages, at most every :data:`TELEMETRY_PERIOD_S` of wall time.
* **Parameters** (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE):
  ``EDT_GND_OVR``, ``EDT_MODE``, ``EDT_VT_TH``, ``EDT_P_TH`` (:mod:`protocols.ground_cmd`;
  all REAL32).
* **Commands**: ``MAV_CMD_DO_SET_RELAY`` (COMMAND_LONG) with relay 0 = the tether switch
  (param2 0 open, 1 closed) sets the ground override. Other commands: ACK UNSUPPORTED.

A parameter set or a command travels to ``edt-fsw`` as a ``GND_CMD`` CAN frame
(:class:`bench.loop.ground.node.GroundNode`); ``edt-fsw`` then answers with reason ``GROUND``.
The answers mean *applied by the flight software*, not *relayed*: the parameter table is the
one ``edt-fsw`` reports in its authenticated ``FSW_PARAMS`` frames (the resolved
configuration's until its first report), and

* PARAM_SET is answered with PARAM_VALUE once ``FSW_PARAMS`` shows the new value; when it
  does not within the node's bound (``CONFIRM_CYCLES`` of edt-fsw's cycles, or
  ``ANSWER_STEPS`` steps without a report: the ground node's docstring), with the value the
  flight software reports (the old one), counted as ``not_applied``;
* DO_SET_RELAY is answered ``COMMAND_ACK`` IN_PROGRESS once the ``GND_CMD`` frame is on the
  bus, then ACCEPTED once ``FSW_PARAMS`` shows the override, or FAILED (``not_applied``).

**Signing.** With a key (``--mavlink-key FILE``: 64 hex digits, mode 0600) every message out is
signed (pymavlink's MAVLink 2 signing, link id 0) and a message in is acted on only when its
signature is good (pymavlink checks the HMAC and the timestamp, so a replay fails); unsigned
ones are refused as ``unsigned``, wrongly signed or replayed ones as ``bad_signature``, and
nothing is answered. Without a key no command and no PARAM_SET is accepted at all
(``no_key``, answered with ACK DENIED / the unchanged PARAM_VALUE); reads are answered.
:meth:`MavlinkLink.stats` (``summary.json`` ``mavlink``) counts sent, received, accepted,
applied (of the accepted commands, those the flight software applied), ignored (heartbeats and
other messages that ask nothing) and rejected by reason (``not_applied``: accepted, relayed,
not applied).
"""
from __future__ import annotations

import ipaddress
import os
import select
import socket
import sys
import threading
import time

from protocols.ground_cmd import BY_ID, PARAMETERS, value_problem

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 14550
HEARTBEAT_PERIOD_S = 1.0
TELEMETRY_PERIOD_S = 0.1
#: Wake-up period of the link thread [s] (socket reads, queued commands).
TICK_S = 0.02
#: ``not_applied``: a command accepted from the ground station and relayed that the flight
#: software did not apply (its ``FSW_PARAMS`` did not show it within the node's bound).
REJECT_REASONS = ("unsigned", "bad_signature", "no_key", "bad_value", "unsupported",
                  "bad_data", "not_applied")
COMMANDS = ("PARAM_SET", "COMMAND_LONG", "COMMAND_INT")
READS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ")
RELAY_TETHER = 0


def parse_target(text: str | None) -> tuple[str, int] | None:
    """``--mavlink`` value -> (host, port), or None for ``off``.

    Accepts ``off``, ``on``/empty (127.0.0.1:14550), ``ADDR:PORT`` and pymavlink's
    ``udpout:ADDR:PORT``. Raises ValueError with a message for anything else.
    """
    if text is None or text.strip() in ("", "on", "default"):
        return DEFAULT_HOST, DEFAULT_PORT
    text = text.strip()
    if text == "off":
        return None
    if text.startswith("udpout:"):
        text = text[len("udpout:"):]
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--mavlink {text!r}: expected off or ADDR:PORT (e.g. "
                         f"{DEFAULT_HOST}:{DEFAULT_PORT})")
    try:
        socket.inet_aton(socket.gethostbyname(host))
    except OSError:
        raise ValueError(f"--mavlink {text!r}: {host} is not an IPv4 address or a known "
                         f"host name") from None
    return host, int(port)


def resolve(target: str | None, key_file: str | None, environ=None):
    """The ground link's (host, port, key) from ``--mavlink``/``--mavlink-key`` (else
    ``EDT_MAVLINK``/``EDT_MAVLINK_KEY``), or None when off. Raises ValueError (bad input)."""
    from protocols import layers
    from protocols.secoc import KeyFileError, load_key_file

    environ = os.environ if environ is None else environ
    chosen = layers.values(layers.resolve([
        layers.Layer("cli", {"target": target, "key_file": key_file}),
        layers.env_layer(environ, {"target": "EDT_MAVLINK", "key_file": "EDT_MAVLINK_KEY"})]))
    addr = parse_target(chosen.get("target"))
    if addr is None:
        return None
    key_file = chosen.get("key_file")
    key = None
    if key_file:
        try:
            key = load_key_file(key_file)
        except KeyFileError as exc:
            raise ValueError(f"--mavlink-key: {exc}") from None
    return addr[0], addr[1], key


def is_loopback(host: str) -> bool:
    """True when ``host`` resolves to a loopback address."""
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def _mavutil():
    os.environ.setdefault("MAVLINK20", "1")   # pymavlink picks the wire version at set_dialect
    # and its import loads MAVLINK_DIALECT's module ("all", the largest, by default: 0.5 s of
    # the supervisor's start-up under TCG in the vcan VM) before common is set below
    os.environ.setdefault("MAVLINK_DIALECT", "common")
    from pymavlink import mavutil
    if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0" or \
            mavutil.current_dialect != "common":
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect("common")
    return mavutil


class MavlinkLink:
    """The ground link (see the module docstring); a thread from :meth:`start` to :meth:`close`.

    Parameters
    ----------
    host, port : str, int
        Where the ground station listens.
    key : bytes, optional
        32-byte MAVLink signing key; None: unsigned telemetry and no command accepted.
    ground : bench.loop.ground.node.GroundNode, optional
        The CAN side; None: parameters read-only, commands refused (``unsupported``).
    step_s : float
        The plant's step [s] (the step number of a SIM_TIME from its time).
    system_id : int
        MAVLink system id of the bench (1, the vehicle convention).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 key: bytes | None = None, ground=None, step_s: float = 1.0, log=None,
                 system_id: int = 1, parameters: dict | None = None):
        mavutil = _mavutil()
        self.m = mavutil.mavlink
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.host, self.port, self.key = host, int(port), key
        self.ground = ground
        self.step_s = float(step_s)
        self.system_id = system_id
        # the node's table (edt-fsw's FSW_PARAMS as the node verifies them), or a read-only one
        self.parameters = ground.parameters if ground is not None else dict(parameters or {})
        self.conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=system_id,
                                               source_component=1, dialect="common")
        self.bind_host = DEFAULT_HOST if is_loopback(host) else "0.0.0.0"
        self.conn.port.bind((self.bind_host, 0))
        # pymavlink would switch the link to MAVLink 1 (unsigned) on a first datagram that
        # starts with 0xFE: a downgrade anyone could trigger. The link stays MAVLink 2.
        self.conn.first_byte = False
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=0,
                                    allow_unsigned_callback=lambda _mav, _msgid: True)
        self.counts = {"sent": 0, "received": 0, "accepted": 0, "applied": 0, "ignored": 0,
                       "send_errors": 0, "rejected": dict.fromkeys(REJECT_REASONS, 0)}
        self._snapshot = None             # (sim_time_s, latest) from the recorder
        self._snap_lock = threading.Lock()
        self._step = -1
        self._last_text = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self.error: str | None = None
        where = f"{self.bind_host}:{self.conn.port.getsockname()[1]}"
        self.log(f"edt-bench run: MAVLink 2 ground link to {host}:{port} (socket {where}), "
                 f"{'signed' if key else 'UNSIGNED, no command accepted'}")

    # ---- the recorder's side -----------------------------------------------------------------
    def update(self, sim_time_s: float, latest: dict) -> None:
        """A new accepted SIM_TIME and the latest frames (called by the recorder; never blocks)."""
        with self._snap_lock:
            self._snapshot = (float(sim_time_s), dict(latest))
            self._step = int(round(sim_time_s / self.step_s))

    # ---- the thread ----------------------------------------------------------------------------
    def start(self) -> "MavlinkLink":
        self._thread.start()
        return self

    def _run(self) -> None:
        next_hb = next_tm = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = max(next_hb + HEARTBEAT_PERIOD_S, now)
                    self._heartbeat()
                if now >= next_tm:
                    next_tm = now + TELEMETRY_PERIOD_S
                    self._telemetry()
                if self.ground is not None:
                    with self._snap_lock:
                        step = self._step
                    self.ground.service(step)
                select.select([self.conn.port], [], [], TICK_S)
                self._read()
        except Exception as exc:  # noqa: BLE001 - reported in the summary, the run goes on
            self.error = f"{type(exc).__name__}: {exc}"
            self.log(f"edt-bench run: MAVLink link stopped: {self.error}")

    def _send(self, msg) -> None:
        try:
            self.conn.mav.send(msg)
            self.counts["sent"] += 1
        except OSError:
            self.counts["send_errors"] += 1

    def _heartbeat(self) -> None:
        m = self.m
        mode = int(self.parameters.get("EDT_MODE", 0))
        self._send(self.conn.mav.heartbeat_encode(
            m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_GENERIC, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            mode, m.MAV_STATE_ACTIVE))

    def _telemetry(self) -> None:
        from bench.loop.ground import mavlink_telemetry as tm

        with self._snap_lock:
            snap, self._snapshot = self._snapshot, None
        if snap is None:
            return
        for msg in tm.messages(self.conn.mav, *snap):
            self._send(msg)
        text = tm.decision_text(snap[1])
        if text is not None and text != self._last_text:
            self._last_text = text
            self._send(self.conn.mav.statustext_encode(self.m.MAV_SEVERITY_INFO,
                                                        text.encode()[:50]))

    def _read(self) -> None:
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return
            self.counts["received"] += 1
            self._handle(msg)

    # ---- incoming --------------------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.counts["rejected"][reason] += 1

    def _verdict(self, msg) -> str | None:
        """Why the message is refused before looking at it (None: it may be acted on)."""
        if msg.get_type() == "BAD_DATA":
            return "bad_data"
        if self.key is not None:
            if not msg.get_header().incompat_flags & self.m.MAVLINK_IFLAG_SIGNED:
                return "unsigned"
            if not msg.get_signed():
                return "bad_signature"
        return None

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        why = self._verdict(msg)
        if why is not None:
            self._reject(why)
            return
        if kind not in COMMANDS + READS or \
                getattr(msg, "target_system", 0) not in (0, self.system_id):
            self.counts["ignored"] += 1    # a heartbeat, a stream request, another system's
            return
        if kind in COMMANDS and self.key is None:
            self._reject("no_key")
            self._refuse(msg, self.m.MAV_RESULT_DENIED)
            return
        handler = {"PARAM_REQUEST_LIST": self._param_list, "PARAM_REQUEST_READ": self._param_read,
                   "PARAM_SET": self._param_set}.get(kind, self._command)
        handler(msg)

    def _refuse(self, msg, result: int) -> None:
        """The answer to a refused command: ACK (commands) or the unchanged PARAM_VALUE."""
        if msg.get_type() == "PARAM_SET":
            name = _text(msg.param_id)
            if name in BY_ID:
                self._param_value(name)
        else:
            self._ack(msg.command, result, msg)

    def _ack(self, command: int, result: int, msg) -> None:
        self._send(self.conn.mav.command_ack_encode(command, result, 0, 0,
                                                    msg.get_srcSystem(), msg.get_srcComponent()))

    def _param_value(self, name: str) -> None:
        index = next(i for i, p in enumerate(PARAMETERS) if p.mavlink_id == name)
        self._send(self.conn.mav.param_value_encode(
            name.encode(), float(self.parameters[name]), self.m.MAV_PARAM_TYPE_REAL32,
            len(PARAMETERS), index))

    def _param_list(self, msg) -> None:
        self.counts["accepted"] += 1
        for p in PARAMETERS:
            self._param_value(p.mavlink_id)

    def _param_read(self, msg) -> None:
        index = int(msg.param_index)
        name = PARAMETERS[index].mavlink_id if 0 <= index < len(PARAMETERS) else \
            _text(msg.param_id)
        if name not in BY_ID:
            self._reject("bad_value")
            return
        self.counts["accepted"] += 1
        self._param_value(name)

    def _param_set(self, msg) -> None:
        name, value = _text(msg.param_id), float(msg.param_value)
        param = BY_ID.get(name)
        if param is None or value_problem(param, value) is not None or self.ground is None:
            self._reject("bad_value" if self.ground is not None else "unsupported")
            if param is not None:
                self._param_value(name)
            return
        self.counts["accepted"] += 1
        self.ground.submit(name, value, lambda ok, _v, n=name: self._param_answer(n, ok))

    def _settled(self, applied: bool) -> None:
        """Count a relayed command's outcome (the flight software's FSW_PARAMS)."""
        if applied:
            self.counts["applied"] += 1
        else:
            self._reject("not_applied")

    def _param_answer(self, name: str, applied: bool) -> None:
        self._settled(applied)
        self._param_value(name)        # the flight software's value: new, or still the old

    def _command(self, msg) -> None:
        m = self.m
        if msg.get_type() != "COMMAND_LONG" or msg.command != m.MAV_CMD_DO_SET_RELAY or \
                self.ground is None:
            self._reject("unsupported")
            self._ack(msg.command, m.MAV_RESULT_UNSUPPORTED, msg)
            return
        if int(msg.param1) != RELAY_TETHER or msg.param2 not in (0.0, 1.0):
            self._reject("bad_value")
            self._ack(msg.command, m.MAV_RESULT_DENIED, msg)
            return
        self.counts["accepted"] += 1

        def done(applied, _value, cmd=msg.command, src=msg):
            self._settled(applied)
            self._param_value("EDT_GND_OVR")
            self._ack(cmd, m.MAV_RESULT_ACCEPTED if applied else m.MAV_RESULT_FAILED, src)
        self.ground.submit("EDT_GND_OVR", float(msg.param2), done,
                           relayed=lambda cmd=msg.command, src=msg:
                           self._ack(cmd, m.MAV_RESULT_IN_PROGRESS, src))

    # ---- results -------------------------------------------------------------------------------
    def stats(self) -> dict:
        """``summary.json``'s ``mavlink`` (counts as of now)."""
        out = {"target": f"{self.host}:{self.port}", "bound": self.bind_host,
               "signed": self.key is not None, **self.counts,
               "rejected": dict(self.counts["rejected"]), "error": self.error}
        out["rejected"]["total"] = sum(self.counts["rejected"].values())
        if self.ground is not None:
            out["gnd_node"] = self.ground.stats()
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=2.0)
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass
        if self.ground is not None:
            self.ground.close()


def _text(value) -> str:
    return (value.decode(errors="replace") if isinstance(value, bytes) else str(value)) \
        .rstrip("\x00")
