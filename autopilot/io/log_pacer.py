"""Lockstep pacing on the logger's acknowledgements: a lockstep flight's log is complete.

Why: in lockstep the simulation runs as fast as the CPUs allow, and the logger (decode, JSON,
MCAP) costs about as much CPU per frame as the sim and the autopilot together. On a busy
machine (the 10-vehicle soak, issue 7) one logger fell behind and dropped ~65 % of the batches.
Sim time does not care about wall time in lockstep, so the autopilot can afford to wait for
its logger; in real time it must not (the sim would fly stale commands), so pacing is only on
when the simulator says it runs lockstep (its HEARTBEAT, design §5).

Protocol: the autopilot publishes frame batches on ``marscoax/S/tap/mavlink`` with a per-key
``seq``; ``marscoax-logger`` publishes the seq of the last batch it has *written* on
``marscoax/S/logger/ack``. Before answering the next frame the control loop calls
:meth:`LogPacer.pace`: while more than ``window_batches`` batches are unacknowledged it waits
for acks, at most ``max_wait_s`` per call (well under the sim's 0.1 s resend timer, so a wait
never shows up as HIL loss). A logger that sends no ack progress for ``stall_s`` is declared
stalled and no longer waited for (the flight goes on, the log may lose data, the autopilot says
so) until its acks move again. No ack ever seen (no logger, or one without acks): no pacing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

SEQ_MOD = 1 << 32  # batch seq numbers are u32 on the wire


class LogPacer:
    """Flow control of the frame tap against the logger's acks (see the module docstring).

    ``on_ack`` is called from a Zenoh thread, ``pace`` from the control loop.
    """

    def __init__(self, window_batches: int = 25, max_wait_s: float = 0.02, stall_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if window_batches < 1 or max_wait_s <= 0 or stall_s <= 0:
            raise ValueError("window_batches >= 1, max_wait_s > 0 and stall_s > 0 required")
        self.window_batches = window_batches
        self.max_wait_s = max_wait_s
        self.stall_s = stall_s
        self._clock = clock
        self._cond = threading.Condition()
        self.acked: int | None = None
        self._last_progress = clock()
        self.stalled = False
        self.waits = 0          # pace() calls that waited
        self.wait_s = 0.0       # total time waited
        self.stalls = 0         # times the logger was given up on
        self.max_lag = 0        # largest lag seen by pace(), batches

    def on_ack(self, seq: int) -> None:
        """The logger has written frame batch ``seq``."""
        with self._cond:
            if seq != self.acked:
                self.acked = seq % SEQ_MOD
                self._last_progress = self._clock()
                self.stalled = False
                self._cond.notify_all()

    def lag(self, last_published: int | None) -> int:
        """Batches published but not acknowledged (0 when an ack is ahead: an older publisher)."""
        if self.acked is None or last_published is None:
            return 0
        d = (last_published - self.acked) % SEQ_MOD
        return 0 if d >= SEQ_MOD // 2 else d

    def pace(self, last_published: Callable[[], int | None]) -> bool:
        """Wait while the logger is more than the window behind; ``last_published()`` gives the
        seq of the last frame batch put on Zenoh. Returns True when this call declared a stall.
        """
        if self.acked is None or self.stalled:
            return False
        lag = self.lag(last_published())
        if lag > self.max_lag:
            self.max_lag = lag
        if lag <= self.window_batches:
            return False
        t0 = self._clock()
        deadline = t0 + self.max_wait_s
        with self._cond:
            while self.lag(last_published()) > self.window_batches:
                left = deadline - self._clock()
                if left <= 0:
                    break
                self._cond.wait(left)
            now = self._clock()
            self.waits += 1
            self.wait_s += now - t0
            if self.lag(last_published()) > self.window_batches and now - self._last_progress >= self.stall_s:
                self.stalled = True
                self.stalls += 1
                return True
        return False

    def stats(self) -> dict[str, float | int | bool | None]:
        return {"acked": self.acked, "waits": self.waits, "wait_s": round(self.wait_s, 3),
                "stalls": self.stalls, "stalled": self.stalled, "max_lag_batches": self.max_lag,
                "window_batches": self.window_batches}
