"""A small seeded UDP fault-injection proxy: loss, duplication, reordering, fixed latency.

Sits between a client (the autopilot) and an upstream server (the simulator)::

    autopilot --UDP--> [listen 127.0.0.1:4560+N] proxy [upstream_bind] --UDP--> sim on --hil-port P
                                                                          (sim --autopilot upstream_bind)

Datagrams from any client go upstream; datagrams from upstream go back to the client heard
last. Each direction has its own :class:`FaultProfile` and its own seeded
``random.Random`` (so a run is reproducible up to the OS scheduling of arrivals).

Library use::

    with FaultProxy(("127.0.0.1", 4570), ("127.0.0.1", 5570), FaultProfile(loss_pct=5, seed=1)) as px:
        ...
    print(px.stats())

Command line (loopback only; stops on SIGINT/SIGTERM or after ``--duration-s``)::

    python -m tests.integration.fault_proxy --listen 127.0.0.1:4570 --upstream 127.0.0.1:5570 \\
        --loss-pct 5 --dup-pct 2 --reorder-pct 2 --latency-ms 20 --seed 1
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass, field

Addr = tuple[str, int]


@dataclass(frozen=True, slots=True)
class FaultProfile:
    """Faults applied to one direction. Percentages are per datagram, drawn independently.

    ``reorder_pct`` of the datagrams get ``reorder_delay_ms`` on top of ``latency_ms`` so
    that the ones behind them overtake (at 250 Hz, 10 ms = the next two frames).
    """

    loss_pct: float = 0.0
    dup_pct: float = 0.0
    reorder_pct: float = 0.0
    reorder_delay_ms: float = 10.0
    latency_ms: float = 0.0
    seed: int = 0

    def validate(self) -> None:
        for name in ("loss_pct", "dup_pct", "reorder_pct"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise ValueError(f"{name} must be within 0..100, got {v}")
        if self.latency_ms < 0 or self.reorder_delay_ms < 0:
            raise ValueError("delays must be >= 0")


@dataclass(slots=True)
class DirectionStats:
    received: int = 0
    sent: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    send_errors: int = 0


@dataclass(slots=True)
class _Direction:
    profile: FaultProfile
    rng: random.Random
    stats: DirectionStats = field(default_factory=DirectionStats)


class FaultProxy:
    """UDP proxy between ``listen`` (client side) and ``upstream``; see module docstring."""

    def __init__(self, listen: Addr, upstream: Addr, up: FaultProfile | None = None,
                 down: FaultProfile | None = None, upstream_bind: Addr | None = None) -> None:
        up = up or FaultProfile()
        down = down or up
        up.validate()
        down.validate()
        self.upstream = upstream
        # separate generators per direction so one direction's traffic does not shift the other's draws
        self._up = _Direction(up, random.Random(up.seed * 2 + 1))
        self._down = _Direction(down, random.Random(down.seed * 2 + 2))
        self.client_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client_sock.bind(listen)
        self.upstream_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a sim accepts HIL from one address only (its --autopilot): give it this one
        self.upstream_sock.bind(upstream_bind or (listen[0], 0))
        for s in (self.client_sock, self.upstream_sock):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.client: Addr | None = None
        self._queue: list[tuple[float, int, int, bytes]] = []  # (due, order, direction 0 up / 1 down, data)
        self._order = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def listen_addr(self) -> Addr:
        host, port = self.client_sock.getsockname()[:2]
        return (host, port)

    # ------------------------------------------------------------------ faults
    def _admit(self, d: _Direction, direction: int, data: bytes, now: float) -> None:
        p, rng, st = d.profile, d.rng, d.stats
        st.received += 1
        if rng.random() * 100.0 < p.loss_pct:
            st.dropped += 1
            return
        delay = p.latency_ms / 1e3
        if rng.random() * 100.0 < p.reorder_pct:
            delay += p.reorder_delay_ms / 1e3
            st.reordered += 1
        copies = 1
        if rng.random() * 100.0 < p.dup_pct:
            copies = 2
            st.duplicated += 1
        for _ in range(copies):
            self._order += 1
            heapq.heappush(self._queue, (now + delay, self._order, direction, data))

    def _flush(self, now: float) -> None:
        q = self._queue
        while q and q[0][0] <= now:
            _due, _o, direction, data = heapq.heappop(q)
            d = self._up if direction == 0 else self._down
            try:
                if direction == 0:
                    self.upstream_sock.sendto(data, self.upstream)
                elif self.client is not None:
                    self.client_sock.sendto(data, self.client)
                else:
                    continue
                d.stats.sent += 1
            except OSError:
                d.stats.send_errors += 1

    # -------------------------------------------------------------------- loop
    def serve(self, duration_s: float | None = None) -> None:
        """Forward until :meth:`stop` (or ``duration_s`` of wall time)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        socks = [self.client_sock, self.upstream_sock]
        while not self._stop.is_set():
            now = time.monotonic()
            if end is not None and now >= end:
                break
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - now))
            readable, _w, _x = select.select(socks, [], [], timeout)
            now = time.monotonic()
            for s in readable:
                while True:
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP port unreachable from a peer that went away
                        break
                    if s is self.client_sock:
                        self.client = (addr[0], addr[1])
                        self._admit(self._up, 0, data, now)
                    else:
                        self._admit(self._down, 1, data, now)
            self._flush(now)

    def start(self) -> FaultProxy:
        self._thread = threading.Thread(target=self.serve, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.client_sock.close()
        self.upstream_sock.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per direction: 'up' (client -> upstream) and 'down'."""
        return {"up": asdict(self._up.stats), "down": asdict(self._down.stats)}


def _hostport(text: str) -> Addr:
    host, _, port = text.rpartition(":")
    return (host or "127.0.0.1", int(port))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.integration.fault_proxy", description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=_hostport, required=True, help="client side HOST:PORT (e.g. 127.0.0.1:4570)")
    p.add_argument("--upstream", type=_hostport, required=True, help="server HOST:PORT (the sim's --hil-port)")
    p.add_argument("--loss-pct", type=float, default=0.0)
    p.add_argument("--dup-pct", type=float, default=0.0)
    p.add_argument("--reorder-pct", type=float, default=0.0)
    p.add_argument("--reorder-delay-ms", type=float, default=10.0)
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration-s", type=float, default=None, help="stop after this wall time")
    a = p.parse_args(argv)
    prof = FaultProfile(a.loss_pct, a.dup_pct, a.reorder_pct, a.reorder_delay_ms, a.latency_ms, a.seed)
    try:
        proxy = FaultProxy(a.listen, a.upstream, prof)
    except (OSError, ValueError) as exc:
        print(f"fault_proxy: error: {exc}", file=sys.stderr)
        return 2

    def _stop(_s: int, _f: object) -> None:
        proxy._stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"fault_proxy: {a.listen[0]}:{a.listen[1]} -> {a.upstream[0]}:{a.upstream[1]} {asdict(prof)}",
          flush=True)
    try:
        proxy.serve(a.duration_s)
    finally:
        print(f"fault_proxy: stats {json.dumps(proxy.stats())}", flush=True)
        proxy.client_sock.close()
        proxy.upstream_sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
