"""The lockstep pacer (sitl/lockstep_pace.py): at most one frame per slot on average, no burst
after a pause, catch-up after a short delay."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.lockstep_pace import LockstepPace


def _send_all(pace: LockstepPace, n: int, step_cost_s: float, t0: float = 100.0) -> list[float]:
    """Wall times at which ``n`` frames leave when each step costs ``step_cost_s`` and the caller
    waits exactly as long as ``claim`` says."""
    now, sent = t0, []
    for _ in range(n):
        while (left := pace.claim(now)) > 0:
            now += left
        sent.append(now)
        now += step_cost_s
    return sent


def test_a_fast_pair_is_held_to_the_pace() -> None:
    sent = _send_all(LockstepPace(0.004 / 10), 2500, step_cost_s=0.0001)   # 10 s of sim at 10x
    assert sent[-1] - sent[0] == pytest.approx(2499 * 0.0004)


def test_a_slow_pair_is_not_slowed_further() -> None:
    sent = _send_all(LockstepPace(0.0004), 1000, step_cost_s=0.001)
    assert sent[-1] - sent[0] == pytest.approx(999 * 0.001)


def test_no_burst_after_a_pause() -> None:
    pace = LockstepPace(0.001, max_lag_s=0.1)
    assert pace.claim(0.0) <= 0
    assert pace.claim(5.0) <= 0           # five seconds later (sim time was held on the ground)
    assert pace.claim(5.0) == pytest.approx(0.001)   # ... the next slot is one period on, not now


@settings(max_examples=200, deadline=None)
@given(period=st.floats(1e-5, 0.05), costs=st.lists(st.floats(0.0, 0.2), min_size=2, max_size=300),
       lag=st.floats(0.0, 0.5))
def test_never_faster_than_the_pace_over_any_stretch(period: float, costs: list[float], lag: float) -> None:
    """Over any run of frames, frames i..j take at least (j - i) periods minus the catch-up the lag
    allows: the pace is an upper bound on the average speed, whatever the step costs."""
    pace = LockstepPace(period, max_lag_s=lag)
    now, sent = 0.0, []
    for c in costs:
        while (left := pace.claim(now)) > 0:
            now += left
        sent.append(now)
        now += c
    for i in range(len(sent)):
        for j in range(i + 1, len(sent)):
            assert sent[j] - sent[i] >= (j - i) * period - lag - 1e-9
