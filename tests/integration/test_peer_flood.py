"""Issue 13 finding 1: a flood of valid HEARTBEATs from fresh source ports changes nothing.

Lockstep H.3 (20 s of sim, the real two processes) clean and under a flood of 2,500 unsigned
GCS HEARTBEATs per wall second, each from a new UDP source port (``benchmarks/peer_flood.py``
drives it and also measures the real-time case), with signing off and on. Asserted: the
IAE is bit-identical, the peer table stayed bounded (the flood churned through the
probationary slots), and a ground station connected before the flood — unsigned with
signing off, signed with signing on — kept receiving the vehicle's telemetry all along:
its HEARTBEAT (1 Hz on the wall clock) and ATTITUDE (wall-paced too) until the flight ended. In lockstep the
flight runs several times faster than real time, so the flight is long enough (20 sim s)
for a few wall-clock heartbeats during the flood.
On the old code the summary had no bounded table (every address became a peer:
``ground_peers`` missing), so this failed; the real-time flip the issue reports (2,145 late
periods, 177.9 deg tilt) is the benchmark's figure, not a timed test.
"""

from __future__ import annotations

import hashlib
import threading
import time

import pytest

from benchmarks.peer_flood import PASSPHRASE, fly
from gcs_tools.client.connection import connect
from tests.integration.harness import free_instances, processes

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]  # wall-clock timing: runs alone (tests/conftest.py)
RATE_HZ = 2500.0  # fresh ports per wall second: the lockstep flight lasts only 1-3 wall seconds
DURATION_S = 20.0


class Watcher(threading.Thread):
    """A ground station on udpout to the vehicle: sends its HEARTBEAT at 2 Hz, notes when the
    vehicle's HEARTBEATs arrive (wall s) and the sim time of each ATTITUDE (s)."""

    def __init__(self, inst: int, key: bytes | None) -> None:
        super().__init__(daemon=True)
        self.inst, self.key = inst, key
        self.arrivals: list[float] = []
        self.connected_at: float | None = None
        self.stopped_at: float | None = None
        self.attitude_t_s: list[float] = []
        self.attitude_wall: list[float] = []
        self.connected = threading.Event()
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._watch()
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.connected.set()

    def _watch(self) -> None:
        conn = connect(f"udpout:127.0.0.1:{18570 + self.inst}", 30.0, signing_key=self.key)
        self.connected_at = time.monotonic()
        self.connected.set()  # the vehicle's HEARTBEAT reached us: established before the flood
        next_hb = 0.0
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                    next_hb = now + 0.5
                m = conn.recv_match(type=["HEARTBEAT", "ATTITUDE"], blocking=True, timeout=0.1)
                if m is None or m.get_srcComponent() != 1:
                    continue
                if m.get_type() == "HEARTBEAT":
                    self.arrivals.append(time.monotonic())
                else:
                    self.attitude_t_s.append(m.time_boot_ms / 1e3)
                    self.attitude_wall.append(time.monotonic())
        finally:
            self.stopped_at = time.monotonic()
            conn.close()

    def start_and_wait(self) -> None:
        """Start; return once the vehicle answers this ground station (called before the flood)."""
        self.start()
        assert self.connected.wait(40.0), "the watcher never heard the vehicle"


@pytest.fixture(scope="module")
def inst() -> int:
    return free_instances(1)[0]


@pytest.mark.parametrize("signing", [False, True], ids=["signing-off", "signing-on"])
def test_lockstep_flood_of_fresh_ports_changes_nothing(tmp_path, inst, signing):
    for d in ("clean", "flood"):
        (tmp_path / d).mkdir()
    with processes(tmp_path / "clean") as procs:
        clean = fly(procs, inst, "clean", realtime=False, flood_hz=0.0, signing=signing, duration_s=DURATION_S)
    watcher = Watcher(inst, hashlib.sha256(PASSPHRASE.encode()).digest() if signing else None)
    try:
        with processes(tmp_path / "flood") as procs:
            flood = fly(procs, inst, "flood", realtime=False, flood_hz=RATE_HZ, signing=signing,
                        duration_s=DURATION_S, before_flood=watcher.start_and_wait)
    finally:
        watcher.stop.set()
        watcher.join(5.0)
    s0, s1 = clean["summary"], flood["summary"]
    print(f"flood: sent {flood['flood_sent']} over {flood['wall_s']:.2f} s wall, peers {s1.get('ground_peers')}")
    for key in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "flight_steps"):
        assert s1[key] == s0[key], key
    assert s1["controller_faults"] == 0 and s1["step_errors"] == 0
    peers = s1["ground_peers"]
    assert flood["flood_sent"] > 1000 and s1["ground_link"]["rx_messages"] > 1000, \
        (flood["flood_sent"], s1["ground_link"]["rx_messages"])
    assert peers["established"] + peers["probation"] <= 16
    assert peers["evicted"] > 500, peers
    assert peers["trusted"] == (1 if signing else 0)
    # the ground station connected before the flood never lost the vehicle's heartbeat
    assert watcher.error is None, watcher.error
    # HEARTBEAT at 1 Hz wall from its connection to the end of the flight: no gap of 2.5 s (the
    # flight may last only a few wall seconds, so the ends count as well)
    assert watcher.connected_at is not None and watcher.stopped_at is not None
    # (connect() consumed the first HEARTBEAT; a flood flight of under ~1 wall s after it may
    # bring none more, which is 1 Hz: the gap bound is the property, not a count. CI once saw 0.)
    arr = [watcher.connected_at, *watcher.arrivals, watcher.stopped_at]
    gaps = [b - a for a, b in zip(arr, arr[1:], strict=False)]
    assert max(gaps) < 2.5, gaps
    # ATTITUDE (paced on the wall clock) never stopped for it, up to the end of the flight
    att = watcher.attitude_t_s
    assert len(att) > 5 and att[-1] > DURATION_S - 2.0, (len(att), att[-1:])
    # (from the first one: the sim starts after the ground station connected and the flood began,
    # so the first ATTITUDE waits for its start-up, which a loaded machine makes long)
    wall = watcher.attitude_wall
    assert wall[0] - watcher.connected_at < 15.0, wall[0] - watcher.connected_at
    att_gaps = [b - a for a, b in zip(wall, wall[1:], strict=False)]
    assert max(att_gaps) < 1.0, att_gaps
