"""The lockstep sim resends a frame at most once per ``resend_s``, however much arrives meanwhile.

Fails on the code before issue 12: ``_lockstep_wait`` resent whenever ``now - sent >= resend_s``
after any received datagram, and that stays true once the answer is late, so every junk
datagram triggered a resend (a flood became a resend storm that buried the real answers).
"""

from __future__ import annotations

import io
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from sitl.sim_config import SimConfig  # noqa: E402
from sitl.sim_process import SimProcess  # noqa: E402

pytestmark = pytest.mark.exclusive  # counts resends per wall second: runs alone (tests/conftest.py)


def test_resends_are_rate_limited_under_junk_from_the_peer_address() -> None:
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    resend_s = 0.05
    sim = SimProcess(SimConfig(bind_port=0, autopilot_port=peer.getsockname()[1], resend_s=resend_s,
                               autopilot_timeout_s=100.0), log=io.StringIO())
    sim_addr = sim.sock.getsockname()
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.sendto(mav.heartbeat_encode(2, 8, 0, 7, 4).pack(mav), sim_addr)  # the handshake
    bad = bytearray(mav.heartbeat_encode(2, 8, 0, 7, 4).pack(mav))
    bad[-1] ^= 0xFF  # a CRC error: junk from the peer's own address (what connect() lets through)
    n = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        peer.sendto(bytes(bad), sim_addr)
        n += 1
    wall_s = time.monotonic() - t0
    time.sleep(0.05)
    sim.stop = True
    th.join(5.0)
    peer.close()
    c = sim.counters
    assert sim.peer is not None and c.frames_sent == 1
    assert c.rx_rejected > 1000 and n > 1000  # the junk did arrive
    assert 1 <= c.resends <= (wall_s + 0.1) / resend_s + 1, (c.resends, n)
    assert sim.world.t_us == 0  # nobody answered: sim time never moved
