"""The autopilot's UDP MAVLink links: the only module that owns its sockets.

Two links (design §5): the HIL link to the simulator (UDP 127.0.0.1:4560+i) and the
ground link, bound to 127.0.0.1:18570+i, sending to the GCS port 14550 and the API port
14540+i and answering any peer that writes to it. Every datagram is parsed on its own;
rejected bytes are counted, never raised.
"""

from __future__ import annotations

import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from marscoax_base.mavlink_frames import decode_datagram
from marscoax_base.udp_poll import PollingReceiver

Addr = tuple[str, int]
Tap = Callable[[str, bytes], None]  # (direction 'rx'|'tx', raw frame)
SEQ_STREAMS_MAX = 256  # (sysid, compid) streams whose sequence numbers are followed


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
        if last is None and len(self._last_seq) >= SEQ_STREAMS_MAX:
            del self._last_seq[next(iter(self._last_seq))]  # bounded: the oldest stream is forgotten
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
    """To the simulator at 127.0.0.1:4560+i, from our configured HIL port (default 4660+i).

    The sim accepts HIL only from that address (design §5.1), and the socket is ``connect()``ed to
    the sim so the kernel drops datagrams from anyone else before they cost the process anything.
    """

    def __init__(self, sim_addr: Addr, sysid: int, compid: int, tap: Tap | None = None,
                 bind: Addr = ("127.0.0.1", 0)) -> None:
        super().__init__("HIL", bind, sysid, compid, tap)
        self.sim_addr = (socket.gethostbyname(sim_addr[0]), sim_addr[1])
        self.sock.connect(self.sim_addr)

    def send_raw(self, data: bytes, addr: Addr | None = None) -> None:
        try:
            self.sock.send(data)
        except OSError:
            self.stats.tx_errors += 1  # sim not (yet) listening: ICMP port unreachable

    def send(self, msg: Any) -> bytes:
        raw = msg.pack(self.mav)
        self.resend(raw)
        return raw

    def resend(self, raw: bytes) -> None:
        self.send_raw(raw)
        self.stats.tx_messages += 1
        if self.tap is not None:
            self.tap("tx", raw)


class PeerTable:
    """Bounded table of the ground peers that get our telemetry (design §8).

    Membership is a dict lookup (O(1)); the fan-out list is a cached tuple rebuilt only when
    the membership changes, and expired peers are swept at most once per ``sweep_period_s``,
    so one broadcast costs O(targets + capacity) sends whatever arrives. Rules:

    * the configured targets are not in the table: they are always sent to;
    * *trusted* peers (a valid signature, or ``--allow-unsigned``) have their own
      ``trusted_capacity`` slots and are never evicted by anyone (they leave only by expiry;
      a trusted newcomer finding the trusted slots full is not added);
    * other peers share ``capacity`` slots; a peer heard once is *probationary*, a second
      frame makes it *established*. A newcomer when the slots are full evicts the least
      recently heard probationary peer; when every slot is established it is not added
      (a flood of one-frame senders churns among itself and never displaces a ground
      station that has sent twice, the configured targets or a trusted peer). An evicted
      probationary address is remembered (the last ``seen_capacity`` of them, O(1)), so a
      ground station whose first frame was pushed out by a flood is established by its
      second one — a flood of fresh addresses never repeats one;
    * a peer silent for ``expiry_s`` leaves.
    """

    def __init__(self, capacity: int = 16, trusted_capacity: int = 16, expiry_s: float = 10.0,
                 sweep_period_s: float = 1.0, seen_capacity: int = 4096) -> None:
        self.capacity = capacity
        self.seen_capacity = seen_capacity
        self.trusted_capacity = trusted_capacity
        self.expiry_s = expiry_s
        self.sweep_period_s = sweep_period_s
        # addr -> last heard (monotonic s); insertion order = least recently heard first
        self._trusted: OrderedDict[Addr, float] = OrderedDict()
        self._established: OrderedDict[Addr, float] = OrderedDict()
        self._probation: OrderedDict[Addr, float] = OrderedDict()
        self._seen: OrderedDict[Addr, None] = OrderedDict()  # evicted probationary addresses
        self._cache: tuple[Addr, ...] | None = ()
        self._next_sweep = 0.0
        self.evicted = 0       # probationary peers pushed out by newcomers
        self.refused = 0       # newcomers not added (slots full of established / trusted peers)

    def __len__(self) -> int:
        return len(self._trusted) + len(self._established) + len(self._probation)

    def __contains__(self, addr: object) -> bool:
        return addr in self._trusted or addr in self._established or addr in self._probation

    def heard(self, addr: Addr, now_s: float, trusted: bool = False) -> None:
        """``addr`` sent a valid frame at ``now_s`` (``trusted``: signed or allow-listed)."""
        if trusted:
            if addr in self._trusted:
                self._trusted[addr] = now_s
                self._trusted.move_to_end(addr)
                return
            self._forget(addr)
            if len(self._trusted) >= self.trusted_capacity:
                self.sweep(now_s, force=True)
                if len(self._trusted) >= self.trusted_capacity:
                    self.refused += 1
                    return
            self._trusted[addr] = now_s
            self._cache = None
            return
        if addr in self._trusted:
            self._trusted[addr] = now_s  # a trusted peer's unsigned frames (reads) keep it alive
            self._trusted.move_to_end(addr)
            return
        if addr in self._established:
            self._established[addr] = now_s
            self._established.move_to_end(addr)
            return
        if addr in self._probation:
            del self._probation[addr]
            self._established[addr] = now_s  # membership unchanged: the cache stays valid
            return
        if len(self._established) + len(self._probation) >= self.capacity:
            self.sweep(now_s, force=True)
        if len(self._established) + len(self._probation) >= self.capacity:
            if not self._probation:
                self.refused += 1
                return
            gone, _ = self._probation.popitem(last=False)
            self.evicted += 1
            self._seen[gone] = None
            if len(self._seen) > self.seen_capacity:
                self._seen.popitem(last=False)
        if self._seen.pop(addr, 0) is None:  # heard before, pushed out by a flood: its second frame
            self._established[addr] = now_s
        else:
            self._probation[addr] = now_s
        self._cache = None

    def _forget(self, addr: Addr) -> None:
        if self._established.pop(addr, None) is not None or self._probation.pop(addr, None) is not None:
            self._cache = None

    def sweep(self, now_s: float, force: bool = False) -> None:
        """Drop the peers silent for longer than ``expiry_s`` (oldest first: stops at the first fresh)."""
        if not force and now_s < self._next_sweep:
            return
        self._next_sweep = now_s + self.sweep_period_s
        for table in (self._trusted, self._established, self._probation):
            while table:
                addr, t = next(iter(table.items()))
                if now_s - t <= self.expiry_s:
                    break
                del table[addr]
                self._cache = None

    def peers(self, now_s: float) -> tuple[Addr, ...]:
        """The current peers (trusted first), cached between membership changes."""
        self.sweep(now_s)
        if self._cache is None:
            self._cache = (*self._trusted, *self._established, *self._probation)
        return self._cache

    def counts(self) -> dict[str, int]:
        return {"trusted": len(self._trusted), "established": len(self._established),
                "probation": len(self._probation), "evicted": self.evicted, "refused": self.refused}


class GroundLink(UdpMavlink):
    """Bound to 127.0.0.1:18570+i; broadcasts to fixed targets plus the peers of a bounded
    :class:`PeerTable` (every address that sent a valid frame recently, within its rules)."""

    PEER_EXPIRY_S = 10.0

    def __init__(self, bind: Addr, targets: list[Addr], sysid: int, compid: int, tap: Tap | None = None,
                 codec: Any = None, before_decode: Callable[[Addr], None] | None = None,
                 peers: PeerTable | None = None) -> None:
        super().__init__("ground", bind, sysid, compid, tap, codec, before_decode)
        self.targets = tuple(dict.fromkeys(targets))
        self._target_set = frozenset(self.targets)
        self.peers = peers if peers is not None else PeerTable(expiry_s=self.PEER_EXPIRY_S)
        self._dest: tuple[tuple[Addr, ...], tuple[Addr, ...]] = ((), self.targets)

    def heard(self, addr: Addr, trusted: bool = False, now_s: float | None = None) -> None:
        if addr in self._target_set:
            return  # configured targets always get everything: no slot needed
        self.peers.heard(addr, time.monotonic() if now_s is None else now_s, trusted)

    def destinations(self, now_s: float | None = None) -> tuple[Addr, ...]:
        """Targets then peers; the same tuple object until the peer set changes."""
        peers = self.peers.peers(time.monotonic() if now_s is None else now_s)
        if peers is not self._dest[0]:
            self._dest = (peers, self.targets + peers)
        return self._dest[1]

    def send(self, msg: Any, to: Addr | None = None) -> bytes:
        raw = msg.pack(self.mav)
        for addr in ((to,) if to is not None else self.destinations()):
            self.send_raw(raw, addr)
        self.stats.tx_messages += 1
        if self.tap is not None:
            self.tap("tx", raw)
        return raw
