"""Receiving from a UDP socket with a short busy-poll before sleeping (both lockstep ends use it).

In lockstep the answer to a datagram comes back within ~100 µs, but waking a process that
sleeps in recvfrom (an idle vCPU here) costs ~70 µs on its own. Polling without sleeping for
up to ``spin_s`` first — yielding the core to any runnable process on every miss — makes the
round trip a few µs when the machine has a free core, and costs nothing when it has not.
"""

from __future__ import annotations

import os
import socket
import time

Addr = tuple[str, int]


class PollingReceiver:
    """``recvfrom`` on one socket with a timeout and an optional spin phase."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._timeout_s: float | None = None

    def _set_timeout(self, timeout_s: float) -> None:
        if timeout_s != self._timeout_s:  # settimeout is cheap but not free: skip repeats
            self.sock.settimeout(timeout_s if timeout_s > 0 else 0.0)
            self._timeout_s = timeout_s

    def recvfrom(self, timeout_s: float, spin_s: float = 0.0) -> tuple[bytes, Addr] | None:
        """One datagram and its sender, or None after ``timeout_s`` (0: poll once)."""
        sock = self.sock
        try:
            if spin_s > 0.0:
                self._set_timeout(0.0)
                end = time.perf_counter() + spin_s
                while True:
                    try:
                        data, addr = sock.recvfrom(65535)
                        break
                    except BlockingIOError:
                        os.sched_yield()
                        if time.perf_counter() >= end:
                            self._set_timeout(timeout_s)
                            data, addr = sock.recvfrom(65535)
                            break
            else:
                self._set_timeout(timeout_s)
                data, addr = sock.recvfrom(65535)
        except (BlockingIOError, TimeoutError):
            return None
        except OSError:
            return None
        return data, (addr[0], addr[1])
