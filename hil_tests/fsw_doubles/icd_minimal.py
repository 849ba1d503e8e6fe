#!/usr/bin/env python3
"""A minimal flight software written from docs/icd.md alone (Python's standard library only).

It answers every authenticated SIM_TIME with a signed EDT_SWITCH_CMD: switch closed, reason
MODE, and sends none of the optional frames; with --zero-estimate also an FSW_STATE_ANG of
alpha = beta = 0 and its FSW_AUTH each step (no estimator: the bench must still measure the
estimate error of what was sent). It imports nothing of the bench (no protocols/,
no python-can): a second, independent implementation of the contract, so a mistake made on
both sides of it by shared code cannot hide. Sections of the ICD are cited as "ICD n".

usage:
  icd_minimal.py [-i udp_host|socketcan] [-c CHANNEL] [--port P] [--key-file FILE]
                 [--step-s S] [--exit-after-idle S] [--sign-key-file FILE] [--zero-estimate]
Each option falls back to the bench's environment (ICD 3): EDT_BUS_INTERFACE,
EDT_BUS_CHANNEL, EDT_BUS_PORT, EDT_KEY_FILE, EDT_STEP_S. Exits 0 on SIGINT/SIGTERM or after S s of
silence, 2 on bad input.
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import select
import signal
import socket
import struct
import sys
import time

# ICD 4: the IDs this flight software uses.
ID_SWITCH_CMD, ID_SIM_TIME, ID_PLANT_AUTH = 0x040, 0x080, 0x118
ID_STATE_ANG, ID_FSW_AUTH = 0x200, 0x208
LINK_STATE_ANG = 0
LINK_SIM_TIME = 0
REASON_MODE = 0
UDP_MAGIC = b"EDT1"                       # ICD 2.2: the udp_host datagram header
UDP_HEADER = struct.Struct("<4sBBI")
CAN_FRAME = struct.Struct("=IB3x8s")      # struct can_frame (linux/can.h)


def crc8_j1850(data: bytes) -> int:
    """ICD 5.1: CRC-8 SAE-J1850, poly 0x1D, init 0xFF, xor-out 0xFF, no reflection."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def crc_ok(can_id: int, data: bytes) -> bool:
    return len(data) == 8 and crc8_j1850(bytes((can_id & 0xFF, can_id >> 8)) + data[:7]) == data[7]


def bits(data: bytes, start: int, length: int) -> int:
    """ICD 4: an Intel (little-endian) unsigned signal of the 8 data bytes."""
    return (int.from_bytes(data, "little") >> start) & ((1 << length) - 1)


class Bus:
    """udp_host (ICD 2.2) or SocketCAN (ICD 2.1): send and receive (id, 8 data bytes)."""

    def __init__(self, interface: str, channel: str, port: int):
        self.interface = interface
        if interface == "socketcan":
            self.rx = self.tx = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
            self.rx.bind((channel,))
            self.own = None
            return
        lo = socket.if_nametoindex("lo")
        mreqn = socket.inet_aton(channel) + socket.inet_aton("0.0.0.0") + struct.pack("@i", lo)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        self.tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, mreqn)
        self.tx.bind(("127.0.0.1", 0))
        self.own = self.tx.getsockname()
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.rx.bind((channel, port))
        self.rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreqn)
        self.dest = (channel, port)

    def recv(self, timeout_s: float):
        if not select.select([self.rx], [], [], timeout_s)[0]:
            return None
        if self.interface == "socketcan":
            can_id, dlc, data = CAN_FRAME.unpack(self.rx.recv(CAN_FRAME.size))
            if can_id & 0xE0000000 or dlc != 8:   # extended, remote, error: not ours
                return None
            return can_id, data
        datagram, sender = self.rx.recvfrom(128)
        if sender[:2] == self.own[:2] or len(datagram) != UDP_HEADER.size + 8:
            return None                             # our own datagram, or not a frame
        magic, flags, dlc, can_id = UDP_HEADER.unpack_from(datagram)
        if magic != UDP_MAGIC or flags or dlc != 8:
            return None
        return can_id, datagram[UDP_HEADER.size:]

    def send(self, can_id: int, data: bytes) -> None:
        if self.interface == "socketcan":
            self.tx.send(CAN_FRAME.pack(can_id, 8, data))
        else:
            self.tx.sendto(UDP_HEADER.pack(UDP_MAGIC, 0, 8, can_id) + data, self.dest)


class Fsw:
    """The ICD's minimum: authenticate SIM_TIME by its PLANT_AUTH, answer it (ICD 6, 7)."""

    def __init__(self, key: bytes, step_s: float = 1.0, sign_key: bytes | None = None,
                 zero_estimate: bool = False):
        self.key = key
        self.zero_estimate = zero_estimate
        self.counters = {ID_STATE_ANG: 0, ID_FSW_AUTH: 0}   # 4-bit, per ID (ICD 5.2)
        self.step_ms = 1000.0 * step_s
        self.sign_key = key if sign_key is None else sign_key
        self.counter = 0                 # EDT_SWITCH_CMD's 8-bit rolling counter (ICD 5.2)
        self.held: list[bytes] = []      # SIM_TIME frames waiting for their PLANT_AUTH
        self.last_step = -1              # the full step of the last authenticated SIM_TIME
        self.answered = 0

    def full_step(self, frame: bytes) -> int | None:
        """ICD 6.1: k = SIM_TIME_MS / step, whose low 16 bits must be STEP (else None)."""
        k = round(bits(frame, 0, 36) / self.step_ms)
        return k if k & 0xFFFF == bits(frame, 36, 16) else None

    def on_frame(self, can_id: int, data: bytes) -> list:
        """The frames to send, [(id, data), ...] in order (ICD 6.2, 10)."""
        step = self.authenticated_step(can_id, data)
        if step is None:
            return []
        out = [(ID_SWITCH_CMD, self.switch_cmd(step, closed=True, reason=REASON_MODE))]
        if self.zero_estimate:
            ang = self.frame(ID_STATE_ANG, (step & 0xF) << 48)       # ALPHA = BETA = 0
            out += [ang, self.fsw_auth(LINK_STATE_ANG, *ang, step)]
        return out

    def frame(self, can_id: int, raw: int) -> tuple[int, bytes]:
        """A 4-bit-counter frame: the counter into bits 52..55, the CRC last (ICD 5)."""
        raw |= self.counters[can_id] << 52
        self.counters[can_id] = (self.counters[can_id] + 1) & 0xF
        data7 = raw.to_bytes(8, "little")[:7]
        return can_id, data7 + bytes((crc8_j1850(struct.pack("<H", can_id) + data7),))

    def fsw_auth(self, link: int, can_id: int, data: bytes, step: int) -> tuple[int, bytes]:
        """ICD 7.3: the PDU after an optional frame: LINK, STEP's low 8 bits, AUTHENTICATOR."""
        auth = self.pdu_authenticator(can_id, data, step)
        return self.frame(ID_FSW_AUTH, link | (step & 0xFF) << 4 | auth << 12)

    def authenticated_step(self, can_id: int, data: bytes) -> int | None:
        """The full step of a SIM_TIME its PLANT_AUTH just authenticated, else None."""
        if not crc_ok(can_id, data):
            return None
        if can_id == ID_SIM_TIME:
            self.held = (self.held + [data])[-4:]
            return None
        if can_id != ID_PLANT_AUTH or bits(data, 0, 4) != LINK_SIM_TIME:
            return None
        for frame in self.held:
            step = self.full_step(frame)
            fresh = step is not None and (step > self.last_step or step == self.last_step == 0)
            if fresh and bits(data, 4, 8) == step & 0xFF and \
                    bits(data, 12, 40) == self.pdu_authenticator(ID_SIM_TIME, frame, step):
                self.held.remove(frame)
                self.last_step = step
                return step
        return None

    def pdu_authenticator(self, can_id: int, data: bytes, step: int) -> int:
        """ICD 7.3: the first 40 bits of HMAC-SHA256 over label, ID, DLC, data, freshness."""
        msg = b"EDT-SecOC-PDU-1" + struct.pack("<HB", can_id, len(data)) + data + \
            struct.pack("<Q", step)
        return int.from_bytes(hmac.new(self.key, msg, hashlib.sha256).digest()[:5], "big")

    def switch_cmd(self, step: int, closed: bool, reason: int) -> bytes:
        """ICD 4 and 7.2: EDT_SWITCH_CMD's 8 bytes, its MAC over bytes 0..6 with the MAC 0."""
        raw = int(closed) | reason << 1 | (step & 0xFFFF) << 8 | self.counter << 48
        self.counter = (self.counter + 1) & 0xFF
        data7 = raw.to_bytes(8, "little")[:7]
        msg = b"EDT-SecOC-1" + struct.pack("<H", ID_SWITCH_CMD) + data7 + struct.pack("<Q", step)
        mac = int.from_bytes(hmac.new(self.sign_key, msg, hashlib.sha256).digest()[:3], "big")
        data7 = (raw | mac << 24).to_bytes(8, "little")[:7]
        return data7 + bytes((crc8_j1850(struct.pack("<H", ID_SWITCH_CMD) + data7),))


def load_key(path: str) -> bytes:
    """ICD 8: 64 hex digits (32 bytes) in a file only its owner may read."""
    if os.stat(path).st_mode & 0o077:
        raise ValueError(f"key file {path} can be read by others")
    key = bytes.fromhex(open(path).read().strip())
    if len(key) != 32:
        raise ValueError(f"key file {path} must hold 64 hex digits")
    return key


def main(argv=None) -> int:
    env = os.environ.get
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-i", "--interface", default=env("EDT_BUS_INTERFACE", "udp_host"))
    ap.add_argument("-c", "--channel", default=env("EDT_BUS_CHANNEL"))
    ap.add_argument("--port", type=int, default=int(env("EDT_BUS_PORT", "43190")))
    ap.add_argument("--key-file", default=env("EDT_KEY_FILE"))
    ap.add_argument("--step-s", type=float, default=float(env("EDT_STEP_S", "1")))
    ap.add_argument("--exit-after-idle", type=float, default=300.0, metavar="S")
    ap.add_argument("--sign-key-file", help="a test hook: sign the commands with this key "
                    "instead (a flight software with a bad MAC; the bench must say so)")
    ap.add_argument("--zero-estimate", action="store_true", help="also send FSW_STATE_ANG "
                    "(alpha = beta = 0) and its FSW_AUTH every step")
    args = ap.parse_args(argv)
    channel = args.channel or ("vcan0" if args.interface == "socketcan" else "239.255.69.84")
    try:
        if args.interface not in ("udp_host", "socketcan"):
            raise ValueError(f"interface {args.interface} (udp_host or socketcan)")
        if not args.key_file:
            raise ValueError("no key file (--key-file or EDT_KEY_FILE)")
        sign_key = load_key(args.sign_key_file) if args.sign_key_file else None
        if not args.step_s > 0:
            raise ValueError(f"--step-s must be > 0 (got {args.step_s})")
        fsw = Fsw(load_key(args.key_file), args.step_s, sign_key, args.zero_estimate)
        bus = Bus(args.interface, channel, args.port)
    except (OSError, ValueError) as exc:
        print(f"error: icd_minimal: {exc}", file=sys.stderr)
        return 2
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    print(f"icd_minimal: {args.interface} {channel}, answering SIM_TIME", file=sys.stderr,
          flush=True)
    last_rx = time.monotonic()
    while not stop and time.monotonic() - last_rx < args.exit_after_idle:
        try:
            got = bus.recv(0.1)
        except InterruptedError:
            continue
        if got is None:
            continue
        last_rx = time.monotonic()
        answer = fsw.on_frame(*got)
        for frame in answer:
            bus.send(*frame)
        fsw.answered += bool(answer)
    print(f"icd_minimal: answered {fsw.answered} SIM_TIME frames", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
