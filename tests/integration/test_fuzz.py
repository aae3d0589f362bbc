"""Hostile datagrams on both links during a lockstep H.3 flight change nothing and are all counted.

The fuzzer and the accounting live in ``benchmarks/fuzz.py`` (the benchmark prints the same
figures at any volume). Every hostile datagram holds at most one frame, so it must show up as
exactly one count at its receiver (see docs/reliability.md, "Accounting"):

* sim HIL port and autopilot HIL port: connect()ed to their one peer, so the kernel drops
                       every hostile datagram: nothing is received, nothing counted
* autopilot ground:    rx_rejected == malformed received, rx_messages == valid received

"received" = sent - kernel drops of that socket (``/proc/net/udp``); the sender paces on the
receive queue so drops are normally 0. Lockstep makes the flight deterministic, so the IAE of
the fuzzed flight must equal the clean flight's exactly (the issue asks for 1 %).
"""

from __future__ import annotations

import pytest

from benchmarks.fuzz import CONNECTED, REPLAYS, account, build_hostile, fly, injected_actuators, traceback_free
from tests.integration.harness import free_instances, processes

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def clean_flight() -> dict:
    (inst,) = free_instances(1)
    with processes() as procs:
        out = fly(procs, inst, "clean")
    assert out["summary"]["flight_steps"] == 12500
    return out


def _check_flight_unchanged(clean: dict, fuzzed: dict) -> None:
    s0, s1 = clean["summary"], fuzzed["summary"]
    assert traceback_free(fuzzed["logs"]), "a traceback in a log"
    assert s1["flight_steps"] == s0["flight_steps"] == 12500
    assert s1["controller_faults"] == 0
    assert s1["sim_restarts"] == 0
    assert s1["iae_m_s"] == pytest.approx(s0["iae_m_s"], rel=0.01)
    # lockstep: the hostile traffic only costs wall time, so the numbers are bit-identical
    for key in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg"):
        assert s1[key] == s0[key], key


def _check_accounting(clean: dict, fuzzed: dict) -> dict:
    acc = account(clean, fuzzed)
    for target in CONNECTED:  # connect()ed: the kernel dropped them all before the process
        assert acc[target]["received"] == 0 and acc[target]["counted"] == 0, (target, acc[target])
    for target, a in acc.items():
        if target in CONNECTED:
            continue
        assert a["received"] == a["sent"] - max(0, a["kernel_drops"]), target
        assert a["kernel_drops"] >= 0, f"{target}: socket closed before the fuzzer finished"
        # every received hostile datagram is counted once (more is fine only if the kernel
        # dropped some and we cannot tell which kind)
        assert a["counted"] >= a["received"], (target, a)
        if a["kernel_drops"] == 0:
            assert a["rejected"] == a.get("sent_malformed", 0), (target, a)
    gnd = acc["ground"]
    if gnd["kernel_drops"] == 0:
        assert gnd["accepted"] == gnd.get("sent_valid", 0)
    return acc


def test_100k_hostile_datagrams_on_both_links_change_nothing(clean_flight: dict) -> None:
    (inst,) = free_instances(1)
    hostile = build_hostile(inst + 1, 100_000, seed=1)
    with processes() as procs:
        # at most 8x real time: the ground port takes ~64 datagrams per 5 ms, so its third of the
        # 100k needs ~2.6 s of flight; unpaced, a fast machine flew H.3 in 2.0 s (the same numbers)
        fuzzed = fly(procs, inst, "fuzz", hostile, max_speed=8.0)
    rep = fuzzed["send"]
    assert rep is not None and rep.complete, "the flight ended before the fuzzer sent everything"
    assert sum(rep.sent.values()) >= 100_000
    _check_flight_unchanged(clean_flight, fuzzed)
    acc = _check_accounting(clean_flight, fuzzed)
    print("fuzz accounting:", acc, "wall s:", fuzzed["wall_s"])


_KNOWN_BROKEN: dict[str, str] = {}  # fixed: HIL frames only from the sim's address; NaN truth dropped


@pytest.mark.parametrize("kind", [
    pytest.param(k, marks=pytest.mark.xfail(strict=True, reason=_KNOWN_BROKEN[k])) if k in _KNOWN_BROKEN else k
    for k in REPLAYS])
def test_right_sysid_frames_from_a_foreign_address(clean_flight: dict, kind: str) -> None:
    """Replays of the right sysid, sent from the fuzzer's own address (not the peer's)."""
    (inst,) = free_instances(1)
    hostile = build_hostile(inst + 1, 30_000, seed=2, replay=kind)
    with processes() as procs:
        # start after the flight is past the replayed time stamps (t < 0.2 s): truly old frames
        fuzzed = fly(procs, inst, f"replay-{kind}", hostile, settle_s=0.3)
    rep = fuzzed["send"]
    assert rep is not None and rep.complete
    _check_flight_unchanged(clean_flight, fuzzed)
    acc = _check_accounting(clean_flight, fuzzed)
    target = "sim" if kind.startswith("sim") else "ap_hil"
    assert acc[target]["sent_replay"] > 500
    # none of them reached the flight: no stale actuator counted, no HIL frame taken as ours
    assert fuzzed["summary"]["hil_stale_frames"] == 0 and fuzzed["summary"]["hil_bad_frames"] == 0


def test_actuators_injected_before_the_autopilot_starts(clean_flight: dict) -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        fuzzed = fly(procs, inst, "inject", early=injected_actuators(inst + 1), timeout_s=30)
    _check_flight_unchanged(clean_flight, fuzzed)
