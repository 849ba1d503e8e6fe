"""Which CAN bus the bench uses, and opening it with a one-line reason.

python-can's conventions throughout: ``-i/--interface``, ``-c/--channel`` (and the rest of
:func:`can.cli.add_bus_arguments`), the environment variables ``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG``, and python-can's configuration (the
``can.rc`` dict and the files ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc`` read by
:func:`can.util.load_file_config`).

Precedence, highest first (the first level naming an interface decides it; the channel and
other options come from that level or a higher one, so a stray CAN_CHANNEL cannot pair with
another level's interface)::

    1. command-line flags (-i, -c, --bus-kwargs ...) or keyword arguments to open_bus
    2. environment: CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG (JSON)
    3. python-can configuration: the can.rc dict, then its config files
    4. default: socketcan on vcan0 when /sys/class/net/vcan0 exists, else udp_host
       (protocols.udp_host: host-only multicast on loopback, group 239.255.69.84 port 43190).
       A channel given without any interface picks udp_host if it is an IP address, else
       socketcan.

(python-can's own ``load_config`` ranks ``can.rc`` above the environment; the bench ranks the
environment higher so that ``CAN_INTERFACE=... make test`` always wins over a stray file.)

No frame leaves the host unless the operator says so: ``udp_host`` is host-only unless opened
with ``scope=lan``, and python-can's ``udp_multicast`` (its receive socket binds the wildcard
address and its groups are routed onto the LAN) is refused unless ``scope=lan`` is given too.
Every ``why`` line names the bus's scope (:func:`bus_scope`).
"""
from __future__ import annotations

import argparse
import json
import random
import socket
from pathlib import Path
from typing import Any, Mapping

import can
import can.cli
import can.util

from protocols import layers

DEFAULT_SOCKETCAN_CHANNEL = "vcan0"
#: Receive buffer the bench's nodes ask for (enlarge_rcvbuf) [bytes].
RCVBUF_BYTES = 4 * 1024 * 1024
DEFAULT_VIRTUAL_CHANNEL = "edt-bench"
SYS_CLASS_NET = Path("/sys/class/net")

#: Keys of a namespace from :func:`can.cli.add_bus_arguments` that go to ``can.Bus``.
_NAMESPACE_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing",
                   "can_filters")

BUS_HELP = ("Default: socketcan on vcan0 if /sys/class/net/vcan0 exists, else udp_host "
            "(host-only multicast on loopback, 239.255.69.84 port 43190). Precedence: flags > "
            "CAN_INTERFACE/CAN_CHANNEL env > can.rc / ~/.canrc > default. Example: -i udp_host "
            "-c 239.255.10.20 --bus-kwargs port=45000. Spanning hosts is an opt-in: "
            "--bus-kwargs scope=lan [hop_limit=1]")

#: The opt-in that lets a UDP bus leave the host (``--bus-kwargs scope=lan``).
SPAN_HOSTS_KEY, SPAN_HOSTS_VALUE = "scope", "lan"


class BusOpenError(RuntimeError):
    """The bus could not be opened; the message says what to do about it."""


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's bus options (``-i``, ``-c``, ``-b``, ``--bus-kwargs`` ...) to ``parser``.

    The group's description states the bench's default and the precedence.
    """
    title = f"bus arguments ({prefix})" if prefix else "bus arguments"
    can.cli.add_bus_arguments(parser, prefix=prefix, group_title=title)
    for group in parser._action_groups:  # python-can creates the group; give it a description
        if group.title == title:
            group.description = BUS_HELP


def _looks_like_ip(channel: str) -> bool:
    import ipaddress

    try:
        ipaddress.ip_address(channel)
    except ValueError:
        return False
    return True


def interface_exists(channel: str, sys_class_net: Path = SYS_CLASS_NET) -> bool:
    """True when a network interface ``channel`` (e.g. vcan0) exists on this host."""
    return (Path(sys_class_net) / channel).exists()


def default_channel(interface: str) -> str | None:
    """The channel used when only the interface is known."""
    if interface == "socketcan":
        return DEFAULT_SOCKETCAN_CHANNEL
    if interface == "udp_host":
        from protocols.udp_host import DEFAULT_GROUP
        return DEFAULT_GROUP
    if interface == "virtual":
        return DEFAULT_VIRTUAL_CHANNEL
    return None


def own_udp_host(rng: random.Random | None = None) -> dict[str, Any]:
    """A fresh udp_host group and port: 239.255.X.Y (X, Y random, never the default group)
    and a port in 40000..59999 (not the default); two of them collide once in ~10^9."""
    from protocols.udp_host import DEFAULT_GROUP, DEFAULT_PORT
    rng = rng or random.SystemRandom()
    while True:
        group = f"239.255.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        port = rng.randint(40000, 59999)
        if group != DEFAULT_GROUP and port != DEFAULT_PORT:
            return {"channel": group, "port": port}


def _from_namespace(args: argparse.Namespace | Mapping[str, Any] | None) -> dict[str, Any]:
    if args is None:
        return {}
    raw = dict(args) if isinstance(args, Mapping) else vars(args)
    config: dict[str, Any] = {}
    for key in _NAMESPACE_KEYS:
        if raw.get(key) is not None:
            config[key] = raw[key]
    config.update(raw.get("bus_kwargs") or {})
    if isinstance(args, Mapping):  # keyword arguments: everything else goes to can.Bus too
        config.update({k: v for k, v in raw.items()
                       if k not in _NAMESPACE_KEYS and k != "bus_kwargs" and v is not None})
    if "bustype" in config:
        config.setdefault("interface", config.pop("bustype"))
    return config


def resolve_bus_config(args: argparse.Namespace | Mapping[str, Any] | None = None, *,
                       environ: Mapping[str, str] | None = None,
                       file_config: Mapping[str, Any] | None = None,
                       sys_class_net: Path = SYS_CLASS_NET,
                       own: str | None = None) -> tuple[dict[str, Any], str]:
    """Resolve the bus configuration by the documented precedence, without opening it.

    Parameters
    ----------
    args : argparse.Namespace or mapping, optional
        Parsed flags of :func:`add_bus_arguments`, or ``can.Bus`` keyword arguments.
    environ, file_config, sys_class_net
        Injected for tests; default the process environment, python-can's ``can.rc`` plus
        its config files, and ``/sys/class/net``.
    own : str, optional
        Who wants a bus of its own (``"run"``, ``"replay"``): when it comes out as ``udp_host``
        with neither a channel nor a port named at any level, a fresh group and port
        (:func:`own_udp_host`) instead of the shared default, so that two runs on one host
        never hear each other (each would count the other's frames as forged: bad_mac). A
        process that must find the bus by itself (``--fsw external``) passes None.

    Returns
    -------
    (dict, str)
        ``can.Bus`` keyword arguments, and a one-line reason naming the bus and its source.
    """
    levels = _levels(args, environ, file_config)
    interface, source, level = _choose_interface(levels, sys_class_net)
    config: dict[str, Any] = {"interface": interface}
    # Other keys (channel, bitrate, port ...) from the interface's level or higher ones.
    others = layers.resolve(layers.Layer(name, cfg) for name, cfg in levels[:level + 1])
    for key, (value, _source) in others.items():
        if key != "interface":
            config[key] = can.util.cast_from_string(value) if isinstance(value, str) \
                and key != "channel" else value
    if interface == "udp_host" and interface not in can.VALID_INTERFACES:
        raise BusOpenError("python-can does not know the bench's udp_host interface: the "
                           "package's can.interface entry point is not installed; run 'make "
                           "venv' (or pip install -e .) in the checkout")
    if interface not in can.VALID_INTERFACES:
        raise BusOpenError(f"unknown CAN interface {interface!r} (from {source}); python-can "
                           f"knows: {', '.join(sorted(can.VALID_INTERFACES))}")
    named = bool(config.get("channel")) or "port" in config
    if not config.get("channel"):
        chan = default_channel(interface)
        if chan is not None:
            config["channel"] = chan
    if own and interface == "udp_host" and not named:
        config.update(own_udp_host())
        source = f"a group and port of this {own}'s own: nothing named one"
    if interface == "udp_multicast":
        _check_udp_multicast_opt_in(config, source)
    if interface in ("udp_multicast", "udp_host"):
        config["receive_own_messages"] = False
    where = config.get("channel")
    extra = f" port {config['port']}" if "port" in config else ""
    why = f"bus: {interface} on {where}{extra}, {bus_scope(config)} ({source})"
    return config, why


def _levels(args, environ, file_config) -> list[tuple[str, dict[str, Any]]]:
    """The three configured levels, highest first: (where from, options)."""
    flags = _from_namespace(args)
    if environ is None:
        env_cfg = can.util.load_environment_config()
    else:
        env_cfg = json.loads(environ.get("CAN_CONFIG", "{}") or "{}")
        for key, var in (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL"),
                         ("bitrate", "CAN_BITRATE")):
            if environ.get(var):
                env_cfg[key] = environ[var]
    if file_config is None:
        file_cfg = dict(can.util.load_file_config())
        file_cfg.update({k: v for k, v in dict(can.rc).items() if v is not None})
    else:
        file_cfg = dict(file_config)
    for cfg in (env_cfg, file_cfg):
        if "bustype" in cfg:
            cfg.setdefault("interface", cfg.pop("bustype"))
    return [("from the command line", flags), ("from CAN_INTERFACE/CAN_CONFIG", env_cfg),
            ("from python-can's can.rc / config files", file_cfg)]


def _choose_interface(levels, sys_class_net: Path) -> tuple[str, str, int]:
    """(interface, where it came from, the index of its level; the last one for defaults)."""
    for i, (name, cfg) in enumerate(levels):
        if cfg.get("interface"):
            return str(cfg["interface"]), name, i
    last = len(levels) - 1
    lone_channel = next((cfg["channel"] for _n, cfg in levels if cfg.get("channel")), None)
    if lone_channel is not None:
        # A channel without an interface: an IP (multicast) address means udp_host, a name
        # (vcan1, can0) means socketcan.
        interface = "udp_host" if _looks_like_ip(str(lone_channel)) else "socketcan"
        return interface, f"default: channel {lone_channel!r} given without an interface", last
    if interface_exists(DEFAULT_SOCKETCAN_CHANNEL, sys_class_net):
        return "socketcan", f"default: {DEFAULT_SOCKETCAN_CHANNEL} exists", last
    return "udp_host", (f"default: no {DEFAULT_SOCKETCAN_CHANNEL} on this host "
                        f"({Path(sys_class_net) / DEFAULT_SOCKETCAN_CHANNEL} missing)"), last


def _check_udp_multicast_opt_in(config: dict[str, Any], source: str) -> None:
    """python-can's udp_multicast always spans hosts: allowed only with ``scope=lan``."""
    if config.get(SPAN_HOSTS_KEY) == SPAN_HOSTS_VALUE and config.get("channel"):
        return
    raise BusOpenError(
        f"udp_multicast (from {source}) is python-can's multicast bus: its frames leave this "
        f"host and it reads datagrams from any host (wildcard bind). Use -i udp_host (host-only, "
        f"the default without vcan0), or, to span hosts on purpose, -i udp_multicast -c GROUP "
        f"--bus-kwargs {SPAN_HOSTS_KEY}={SPAN_HOSTS_VALUE} (or -i udp_host --bus-kwargs "
        f"{SPAN_HOSTS_KEY}={SPAN_HOSTS_VALUE})")


def bus_scope(config: Mapping[str, Any]) -> str:
    """Where the frames of a resolved bus configuration can go, in a few words."""
    interface = config.get("interface")
    if interface == "udp_host":
        if config.get(SPAN_HOSTS_KEY, "host") == SPAN_HOSTS_VALUE:
            return (f"SPANS HOSTS (scope=lan, hop limit {config.get('hop_limit', 1)}): frames "
                    f"leave this host and any host of the network can send to this bench")
        return "host-only (loopback, hop limit 0, datagrams from other hosts refused)"
    if interface == "udp_multicast":
        return (f"SPANS HOSTS (python-can udp_multicast, hop limit {config.get('hop_limit', 1)}):"
                f" frames leave this host and any host can send to this bench")
    if interface == "virtual":
        return "in-process only"
    if interface == "socketcan":
        return "the CAN device's own reach (vcan: this host's kernel only)"
    return "scope as the interface defines it"


def open_bus(args: argparse.Namespace | Mapping[str, Any] | None = None, **kwargs: Any
             ) -> tuple[can.BusABC, str]:
    """Open the bench bus; return it with a one-line human reason for the choice.

    Parameters
    ----------
    args : argparse.Namespace or mapping, optional
        Flags from :func:`add_bus_arguments`, or ``can.Bus`` keyword arguments.
    **kwargs
        Extra ``can.Bus`` keyword arguments (override ``args``).

    Raises
    ------
    BusOpenError
        With an actionable message (e.g. how to create vcan0, or which option to change).
    """
    if kwargs:
        args = {**_from_namespace(args), **kwargs}
    config, why = resolve_bus_config(args)
    interface, channel = config["interface"], config.get("channel")
    if interface == "socketcan" and channel and not interface_exists(str(channel)):
        raise BusOpenError(
            f"socketcan interface {channel!r} does not exist on this host ({why}). Create it "
            f"with 'sudo modprobe vcan && sudo ip link add dev {channel} type vcan && "
            f"sudo ip link set up {channel}', or choose another bus, e.g. -i udp_multicast")
    if interface == "udp_multicast":
        config.pop(SPAN_HOSTS_KEY, None)  # the bench's opt-in word, not python-can's
    try:
        if interface == "socketcan":     # python-can's, with the drop count per frame
            from protocols.socketcan_rx import SocketcanBus
            bus = SocketcanBus(**{k: v for k, v in config.items() if k != "interface"})
        else:
            bus = can.Bus(**config)
    except ImportError as exc:
        raise BusOpenError(f"cannot open {interface} bus: {exc}; for udp_multicast install "
                           f"python-can[multicast] (msgpack)") from exc
    except Exception as exc:  # noqa: BLE001 - backends raise anything; turn it into advice
        raise BusOpenError(f"cannot open {interface} bus on {channel!r}: "
                           f"{type(exc).__name__}: {exc} ({why})") from exc
    return bus, why


def enlarge_rcvbuf(bus, size: int = RCVBUF_BYTES) -> int | None:
    """Ask the kernel for a larger receive buffer on the bus's socket; returns what it gave.

    A passive reader that is descheduled for a moment on a loaded host must not lose frames:
    the default buffer (~200 kB, a few hundred datagrams with their kernel overhead) fills
    in ~0.2 s of lock-step traffic. Capped by ``net.core.rmem_max``; None if the bus has no
    socket (virtual bus).
    """
    try:
        fd = bus.fileno()
    except (AttributeError, NotImplementedError, OSError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        dup = socket.socket(fileno=socket.dup(fd))
    except OSError:
        return None
    try:
        dup.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return dup.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None
    finally:
        dup.close()


def os_drops(bus) -> int | None:
    """Frames the kernel dropped from the bus's full receive queue so far (None: unknown).

    udp_host counts them itself (``SO_RXQ_OVFL``); for another socket bus (SocketCAN) the
    socket's ``SO_MEMINFO`` drop counter is read; the virtual bus has no socket.
    """
    fn = getattr(bus, "os_drops", None)
    if callable(fn):
        return fn()
    from protocols.udp_host import socket_drops

    try:
        fd = bus.fileno()
    except (AttributeError, NotImplementedError, OSError):
        return None
    return socket_drops(fd) if isinstance(fd, int) and fd >= 0 else None


def rx_drops(bus) -> int | None:
    """Frames the kernel dropped *before the last frame received* (None: unknown).

    The count an observer judges by: each frame carries the socket's drop count when it was
    queued (``SO_RXQ_OVFL``: :mod:`protocols.udp_host`, :mod:`protocols.socketcan_rx`), so a
    change between two frames places the loss between them. :func:`os_drops` (the count now)
    is ahead of the reader by whatever is still queued. A socket bus without the stamps falls
    back to :func:`os_drops`.
    """
    fn = getattr(bus, "rx_drops", None)
    return fn() if callable(fn) else os_drops(bus)


def config_to_json(config: Mapping[str, Any]) -> str:
    """Serialise a resolved bus config for a child process (raises BusOpenError if it can't)."""
    try:
        return json.dumps(dict(config))
    except TypeError as exc:
        raise BusOpenError(f"this bus configuration cannot be passed to a second process "
                           f"({exc}); use plain -i/-c/--bus-kwargs options") from exc


def send_many(bus, msgs) -> list[tuple[can.Message, Exception]]:
    """Send ``msgs`` in order, in as few datagrams as the bus allows (udp_host: batches,
    :meth:`protocols.udp_host.HostUdpBus.send_batch`; any other bus: one ``send`` each);
    returns the messages that failed, with the error (a send error is never raised)."""
    batch = getattr(bus, "send_batch", None)
    if callable(batch):
        return batch(msgs)
    failed = []
    for msg in msgs:
        try:
            bus.send(msg)
        except (can.CanError, OSError) as exc:
            failed.append((msg, exc))
    return failed
