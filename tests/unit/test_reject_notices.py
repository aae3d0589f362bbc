"""The refused sender of a signing vehicle is told at once, yet a flood cannot amplify."""

from __future__ import annotations

from autopilot.mavlink.signing import RejectNotices


def test_a_refused_sender_is_told_at_once_then_at_most_every_period():
    n = RejectNotices(per_peer_period_s=5.0, max_per_s=2.0)
    a = ("127.0.0.1", 40000)
    assert n.should_tell(a, 100.0)
    assert not n.should_tell(a, 101.0) and not n.should_tell(a, 104.9)
    assert n.should_tell(a, 105.0)
    assert n.sent == 2


def test_a_second_sender_soon_after_is_told_once_the_global_gap_passed():
    n = RejectNotices(per_peer_period_s=5.0, max_per_s=2.0)
    assert n.should_tell(("127.0.0.1", 1), 10.0)
    assert not n.should_tell(("127.0.0.1", 2), 10.2)  # inside the 0.5 s global gap
    assert n.should_tell(("127.0.0.1", 2), 10.5)


def test_a_flood_of_fresh_addresses_gets_at_most_max_per_s_notices_and_bounded_memory():
    n = RejectNotices(per_peer_period_s=5.0, max_per_s=2.0, capacity=64)
    told = sum(n.should_tell(("10.0.0.1", port), 1000.0 + port * 1e-3) for port in range(10_000))  # 10 s
    assert 19 <= told <= 21
    assert n.suppressed == 10_000 - told
    assert len(n._told) <= 64
