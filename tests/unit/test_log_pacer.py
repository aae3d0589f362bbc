"""LogPacer: the lockstep autopilot waits for its logger's acks, bounded, and gives up on a stall."""

from __future__ import annotations

import threading
import time

import pytest

from autopilot.io.log_pacer import SEQ_MOD, LogPacer


def test_no_ack_ever_seen_means_no_pacing() -> None:
    p = LogPacer(window_batches=2, max_wait_s=0.5)
    t0 = time.monotonic()
    assert p.pace(lambda: 1000) is False
    assert time.monotonic() - t0 < 0.05
    assert p.waits == 0


def test_within_the_window_does_not_wait() -> None:
    p = LogPacer(window_batches=5, max_wait_s=0.5)
    p.on_ack(10)
    assert p.pace(lambda: 15) is False
    assert p.waits == 0 and p.max_lag == 5


def test_waits_until_the_ack_catches_up() -> None:
    p = LogPacer(window_batches=2, max_wait_s=1.0, stall_s=5.0)
    p.on_ack(0)
    threading.Timer(0.1, p.on_ack, args=(8,)).start()
    t0 = time.monotonic()
    assert p.pace(lambda: 10) is False
    waited = time.monotonic() - t0
    assert 0.08 <= waited < 0.6
    assert p.waits == 1 and p.wait_s == pytest.approx(waited, abs=0.02) and not p.stalled


def test_wait_is_bounded_per_call_without_declaring_a_stall_early() -> None:
    p = LogPacer(window_batches=1, max_wait_s=0.05, stall_s=10.0)
    p.on_ack(0)
    t0 = time.monotonic()
    assert p.pace(lambda: 50) is False
    assert 0.04 <= time.monotonic() - t0 < 0.3
    assert not p.stalled and p.stalls == 0


class SteppingClock:
    """A clock that moves ``step`` on every read (so a wait on it always ends)."""

    def __init__(self, step: float = 0.005) -> None:
        self.t = 0.0
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def test_stall_is_declared_once_then_no_waits_until_acks_move() -> None:
    now = SteppingClock()
    p = LogPacer(window_batches=1, max_wait_s=0.01, stall_s=1.0, clock=now)
    p.on_ack(0)
    now.t = 2.0  # no ack progress for 2 s
    assert p.pace(lambda: 50) is True
    assert p.stalled and p.stalls == 1
    assert p.pace(lambda: 60) is False  # stalled: no more waiting, no second report
    assert p.waits == 1
    p.on_ack(30)  # the logger moves again: pacing resumes
    assert not p.stalled
    p.pace(lambda: 60)
    assert p.waits == 2 and p.stalls == 1


def test_a_repeated_ack_is_not_progress() -> None:
    now = SteppingClock()
    p = LogPacer(window_batches=1, max_wait_s=0.01, stall_s=1.0, clock=now)
    p.on_ack(3)
    now.t = 1.5
    p.on_ack(3)
    assert p.pace(lambda: 40) is True


def test_lag_wraps_with_the_u32_sequence_and_ignores_acks_ahead() -> None:
    p = LogPacer()
    p.on_ack(SEQ_MOD - 3)
    assert p.lag(2) == 5
    p.on_ack(100)
    assert p.lag(40) == 0  # an ack ahead of us (an older autopilot's stream): nothing to wait for
    assert p.lag(None) == 0


@pytest.mark.parametrize("kwargs", [{"window_batches": 0}, {"max_wait_s": 0.0}, {"stall_s": -1.0}])
def test_rejects_nonsense_settings(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        LogPacer(**kwargs)
