"""The autopilot's UDP MAVLink links: the only module that owns its sockets.

Two links (design §5): the HIL link to the simulator (UDP 127.0.0.1:4560+i) and the
ground link, bound to 127.0.0.1:18570+i, sending to the GCS port 14550 and the API port
14540+i and answering any peer that writes to it. Every datagram is parsed on its own;
rejected bytes are counted, never raised.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from marscoax_base.mavlink_frames import decode_datagram
from marscoax_base.udp_poll import PollingReceiver

Addr = tuple[str, int]
Tap = Callable[[str, bytes], None]  # (direction 'rx'|'tx', raw frame)


class LinkError(RuntimeError):
    """A link could not be set up (names the port)."""


@dataclass(slots=True)
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_rejected: int = 0      # bad framing / CRC / length / signature
    rx_foreign: int = 0       # valid frames we ignore (wrong target system, ...)
    rx_seq_gaps: int = 0      # packets missing according to MAVLink sequence numbers
    tx_messages: int = 0
    tx_errors: int = 0
    last_rx_wall_s: float = -1.0
    _last_seq: dict[tuple[int, int], int] = field(default_factory=dict)

    def note_seq(self, msg: Any) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if gap < 128:  # larger "gaps" are reordering or duplicates, not loss
                self.rx_seq_gaps += gap
        self._last_seq[key] = seq


class UdpMavlink:
    """A UDP socket with a MAVLink 2 codec of our system/component."""

    def __init__(self, name: str, bind: Addr, sysid: int, compid: int, tap: Tap | None = None,
                 codec: Any = None, before_decode: Callable[[Addr], None] | None = None) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{name} link: cannot bind UDP {bind[0]}:{bind[1]}: {exc}") from exc
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setblocking(False)
        self._rx = PollingReceiver(self.sock)
        # A signing codec (autopilot.mavlink.signing) both signs what we send and checks what we get.
        self.mav = codec if codec is not None else mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = codec if codec is not None else mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.before_decode = before_decode
        self.stats = LinkStats()
        self.tap = tap

    @property
    def local_addr(self) -> Addr:
        host, port = self.sock.getsockname()[:2]
        return (host, port)

    def pack(self, msg: Any) -> bytes:
        return msg.pack(self.mav)

    def send_raw(self, data: bytes, addr: Addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.stats.tx_errors += 1

    def recv(self, timeout_s: float, spin_s: float = 0.0) -> tuple[list[Any], list[bytes], Addr] | None:
        """One datagram decoded (None when nothing arrived within ``timeout_s``); ``spin_s``:
        poll that long before sleeping (marscoax_base.udp_poll)."""
        got = self._rx.recvfrom(timeout_s, spin_s)
        if got is None:
            return None
        data, addr = got
        st = self.stats
        st.rx_datagrams += 1
        st.last_rx_wall_s = time.monotonic()
        if self.before_decode is not None:
            self.before_decode(addr)
        msgs, raws, bad = decode_datagram(self.parser, data)
        st.rx_rejected += bad
        st.rx_messages += len(msgs)
        if self.tap is not None:
            for raw in raws:
                self.tap("rx", raw)
        return msgs, raws, addr

    def close(self) -> None:
        self.sock.close()


class HilLink(UdpMavlink):
    """To the simulator at 127.0.0.1:4560+i, from an ephemeral local port."""

    def __init__(self, sim_addr: Addr, sysid: int, compid: int, tap: Tap | None = None) -> None:
        super().__init__("HIL", ("127.0.0.1", 0), sysid, compid, tap)
        self.sim_addr = sim_addr

    def send(self, msg: Any) -> bytes:
        raw = msg.pack(self.mav)
        self.send_raw(raw, self.sim_addr)
        self.stats.tx_messages += 1
        if self.tap is not None:
            self.tap("tx", raw)
        return raw

    def resend(self, raw: bytes) -> None:
        self.send_raw(raw, self.sim_addr)
        self.stats.tx_messages += 1
        if self.tap is not None:
            self.tap("tx", raw)


class GroundLink(UdpMavlink):
    """Bound to 127.0.0.1:18570+i; broadcasts to fixed targets plus every peer heard recently."""

    PEER_EXPIRY_S = 10.0

    def __init__(self, bind: Addr, targets: list[Addr], sysid: int, compid: int, tap: Tap | None = None,
                 codec: Any = None, before_decode: Callable[[Addr], None] | None = None) -> None:
        super().__init__("ground", bind, sysid, compid, tap, codec, before_decode)
        self.targets = list(targets)
        self.peers: dict[Addr, float] = {}

    def heard(self, addr: Addr) -> None:
        self.peers[addr] = time.monotonic()

    def destinations(self) -> list[Addr]:
        now = time.monotonic()
        for a in [a for a, t in self.peers.items() if now - t > self.PEER_EXPIRY_S]:
            del self.peers[a]
        out = list(self.targets)
        out.extend(a for a in self.peers if a not in out)
        return out

    def send(self, msg: Any, to: Addr | None = None) -> bytes:
        raw = msg.pack(self.mav)
        for addr in ([to] if to is not None else self.destinations()):
            self.send_raw(raw, addr)
        self.stats.tx_messages += 1
        if self.tap is not None:
            self.tap("tx", raw)
        return raw
