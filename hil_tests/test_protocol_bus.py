"""Bus selection: the documented precedence, the default, and errors a person can act on."""
from __future__ import annotations

import argparse

import can
import pytest

from protocols.bus import BusOpenError, add_bus_arguments, open_bus, resolve_bus_config
from protocols.udp_host import DEFAULT_GROUP


@pytest.fixture
def parser():
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p


@pytest.fixture
def no_vcan(tmp_path):
    return tmp_path  # an empty /sys/class/net stand-in


@pytest.fixture
def with_vcan(tmp_path):
    (tmp_path / "vcan0").mkdir()
    return tmp_path


def resolve(args, env=None, files=None, net=None):
    return resolve_bus_config(args, environ=env or {}, file_config=files or {},
                              sys_class_net=net)


def test_default_without_vcan_is_the_host_only_udp_host(parser, no_vcan):
    cfg, why = resolve(parser.parse_args([]), net=no_vcan)
    assert cfg == {"interface": "udp_host", "channel": DEFAULT_GROUP,
                   "receive_own_messages": False}
    assert "udp_host" in why and "vcan0" in why and "host-only" in why
    assert why.count("\n") == 0


def test_default_with_vcan_is_socketcan(parser, with_vcan):
    cfg, why = resolve(parser.parse_args([]), net=with_vcan)
    assert (cfg["interface"], cfg["channel"]) == ("socketcan", "vcan0")
    assert "vcan0 exists" in why


def test_flag_beats_env_beats_file_beats_default(parser, with_vcan):
    env = {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "from-env"}
    files = {"interface": "udp_host", "channel": "239.1.2.3"}
    cfg, why = resolve(parser.parse_args(["-i", "virtual", "-c", "flag"]), env, files, with_vcan)
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "flag") and "command line" in why
    cfg, why = resolve(parser.parse_args([]), env, files, with_vcan)
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "from-env") and "CAN_INTERFACE" in why
    cfg, why = resolve(parser.parse_args([]), {}, files, with_vcan)
    assert (cfg["interface"], cfg["channel"]) == ("udp_host", "239.1.2.3")
    assert "can.rc" in why


def test_lower_level_channel_does_not_pair_with_higher_interface(parser, no_vcan):
    cfg, _ = resolve(parser.parse_args(["-i", "virtual"]), {"CAN_CHANNEL": "vcan7"}, None, no_vcan)
    assert cfg["channel"] == "edt-bench"   # virtual's default, not the env's socketcan name


def test_lone_channel_picks_the_interface(parser, no_vcan):
    assert resolve(parser.parse_args(["-c", "vcan1"]), net=no_vcan)[0]["interface"] == "socketcan"
    assert resolve(parser.parse_args(["-c", "239.9.9.9"]), net=no_vcan)[0]["interface"] == \
        "udp_host"


def test_bus_kwargs_pass_through(parser, no_vcan):
    cfg, why = resolve(parser.parse_args(["-i", "udp_host", "-c", "239.1.1.1",
                                          "--bus-kwargs", "port=45001"]), net=no_vcan)
    assert cfg["port"] == 45001 and "port 45001" in why


def test_spanning_hosts_is_an_opt_in_that_says_so(parser, no_vcan):
    """python-can's udp_multicast leaves the host: refused unless scope=lan says so; udp_host
    with scope=lan is allowed and its why-line says that it spans hosts."""
    with pytest.raises(BusOpenError, match="leave this host.*-i udp_host"):
        resolve(parser.parse_args(["-i", "udp_multicast", "-c", "239.1.1.1"]), net=no_vcan)
    with pytest.raises(BusOpenError, match="udp_multicast"):
        resolve(parser.parse_args([]), {"CAN_INTERFACE": "udp_multicast"}, None, no_vcan)
    cfg, why = resolve(parser.parse_args(["-i", "udp_multicast", "-c", "239.1.1.1",
                                          "--bus-kwargs", "scope=lan"]), net=no_vcan)
    assert cfg["interface"] == "udp_multicast" and "SPANS HOSTS" in why
    cfg, why = resolve(parser.parse_args(["-i", "udp_host", "--bus-kwargs", "scope=lan",
                                          "hop_limit=2"]), net=no_vcan)
    assert cfg["scope"] == "lan" and "SPANS HOSTS" in why and "hop limit 2" in why


def test_udp_host_refuses_a_hop_limit_without_the_opt_in():
    with pytest.raises(BusOpenError, match="scope=lan hop_limit=1"):
        open_bus({"interface": "udp_host", "channel": "239.255.1.2", "port": 45999,
                  "hop_limit": 1})


def test_unknown_interface_is_a_clear_error(no_vcan):
    with pytest.raises(BusOpenError, match="unknown CAN interface 'nope'.*python-can knows"):
        resolve({"interface": "nope"}, net=no_vcan)


def test_missing_socketcan_channel_says_how_to_create_it():
    with pytest.raises(BusOpenError, match="ip link add dev vcan-missing type vcan"):
        open_bus({"interface": "socketcan", "channel": "vcan-missing"})


def test_open_virtual_bus_round_trip():
    a, why = open_bus({"interface": "virtual", "channel": "test-protocol-bus"})
    b, _ = open_bus({"interface": "virtual", "channel": "test-protocol-bus"})
    try:
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(8)))
        assert b.recv(1.0).arbitration_id == 0x101
        assert "virtual on test-protocol-bus" in why
    finally:
        a.shutdown()
        b.shutdown()


def test_listen_reports_an_unopenable_bus_and_exits_2():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "protocols.listen", "-i", "socketcan", "-c",
                          "vcan-missing"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith("error: socketcan interface 'vcan-missing' does not exist")


def _own(parser, argv, net, env=None):
    return resolve_bus_config(parser.parse_args(argv), environ=env or {}, file_config={},
                              sys_class_net=net, own="run")


def test_a_run_of_its_own_gets_a_fresh_udp_host_group_and_port(parser, no_vcan):
    """Nothing names the bus: each run (or replay) gets a host-only group and port of its own,
    so that two runs on one host never hear each other's frames (each counted the other's as
    forged: bad_mac 1496 and 1560 for two default 120 s runs side by side before)."""
    from protocols.udp_host import DEFAULT_PORT
    (a, why), (b, _) = _own(parser, [], no_vcan), _own(parser, [], no_vcan)
    assert a["interface"] == "udp_host" and a["receive_own_messages"] is False
    assert a["channel"] != DEFAULT_GROUP and a["channel"].startswith("239.255.")
    assert 40000 <= a["port"] <= 59999 and a["port"] != DEFAULT_PORT
    assert (a["channel"], a["port"]) != (b["channel"], b["port"])
    assert "of this run's own" in why and f"port {a['port']}" in why and "host-only" in why


@pytest.mark.parametrize("argv, env, expect", [
    (["-i", "udp_host", "-c", "239.255.1.2"], None, ("239.255.1.2", None)),
    (["-i", "udp_host", "--bus-kwargs", "port=45001"], None, (DEFAULT_GROUP, 45001)),
    ([], {"CAN_INTERFACE": "udp_host", "CAN_CHANNEL": "239.255.3.4"}, ("239.255.3.4", None)),
    ([], {"CAN_CONFIG": '{"interface": "udp_host", "port": 45002}'}, (DEFAULT_GROUP, 45002)),
])
def test_a_named_group_or_port_is_kept(parser, no_vcan, argv, env, expect):
    cfg, why = _own(parser, argv, no_vcan, env)
    assert (cfg["channel"], cfg.get("port")) == expect and "own" not in why


def test_socketcan_keeps_its_channel(parser, with_vcan):
    cfg, _ = _own(parser, [], with_vcan)
    assert (cfg["interface"], cfg["channel"]) == ("socketcan", "vcan0")


def test_without_own_the_shared_default_stays(parser, no_vcan):
    cfg, _ = resolve(parser.parse_args([]), net=no_vcan)        # own=None: --fsw external
    assert cfg["channel"] == DEFAULT_GROUP and "port" not in cfg
