"""Lockstep missions reproducible to the last digit, flown in process too, and a link no flood jams.

* Determinism: a MAVSDK-driven flight of the demo mission, armed and started after random
  delays, gives the in-process flight's IAE to the last bit (two ``marscoax demo`` runs:
  test_demo.py). Before the hold (design §5.2) the mission started
  at whatever sim time the ground's arm + start arrived (five demo runs gave IAE 20.51 .. 22.59
  m*s); now sim time stands still while the vehicle waits on the ground.
* Equivalence: every mission in missions/ flown by ``gcs_tools.research.mission_cosim`` in one
  process gives the IAE of the two-process lockstep flight bit for bit: the demo mission flown by
  MAVSDK, the others by ``fly_mission`` over MAVLink.
* Flood: hostile datagrams from before the processes start until the flight ends (see
  ``test_flood_from_before_startup_changes_nothing``).
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from tests.integration.harness import free_instances, processes, wait_exit, wait_line, wait_until

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.plan"))
DEMO_PLAN = ROOT / "missions" / "takeoff_spiral_cruise_land.plan"
FLIGHT_KEYS = ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "flight_steps",
               "u1_min_mps2", "u1_max_mps2", "final_pos_enu_m")


def _sigterm_summary(procs, ap, path: Path) -> dict:
    os.killpg(ap.pid, signal.SIGTERM)
    assert wait_exit(ap, 10) == 0
    return json.loads(path.read_text())


def _mavsdk_flight(tag: str) -> dict:
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    (inst,) = free_instances(1)
    with processes() as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--gust", "paper"])
        summary = procs.workdir / f"summary-{tag}.json"
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                       "--summary", str(summary)])
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpin://0.0.0.0:{14540 + inst}")
            system = sdk.first_autopilot(15.0)
            assert system is not None
            raw = MissionRaw(system)
            raw.upload_mission(raw.import_qgroundcontrol_mission(str(DEMO_PLAN)).mission_items)
            telem = Telemetry(system)
            wait_until(lambda: telem.health().is_armable, 15.0, "is_armable")
            time.sleep(random.uniform(0.0, 2.0))  # the ground's timing must not matter
            Action(system).arm()
            time.sleep(random.uniform(0.0, 2.0))
            raw.start_mission()
            wait_until(lambda: telem.in_air(), 30.0, "in air")
            wait_until(lambda: not telem.armed(), 300.0, "disarm after landing")
        finally:
            sdk.destroy()
        return _sigterm_summary(procs, ap, summary)


def test_mavsdk_mission_with_random_ground_timing_equals_the_inprocess_flight() -> None:
    """The MAVSDK flight arms and starts after random delays; the in-process flight has none.
    Equal to the last bit, the ground's timing does not matter. (Two runs of one command line
    are compared by test_demo.py's demo-twice test; a second MAVSDK flight here cost ~30 s of
    CI for the same property.)"""
    from gcs_tools.research.mission_cosim import fly_mission_file

    a = _mavsdk_flight("a")
    inproc = fly_mission_file(DEMO_PLAN).summary
    assert a["touchdowns"] == 1
    for key in FLIGHT_KEYS:
        assert a[key] == inproc[key], key


# the demo mission's two-process flight is the MAVSDK test's (a == in process)
OTHER_MISSIONS = [p for p in MISSIONS if p != DEMO_PLAN]


def test_every_mission_is_covered() -> None:
    assert DEMO_PLAN in MISSIONS and len(OTHER_MISSIONS) == len(MISSIONS) - 1 >= 2


@pytest.mark.parametrize("plan", OTHER_MISSIONS, ids=[p.stem for p in OTHER_MISSIONS])
def test_mission_inprocess_equals_two_process_lockstep(plan: Path) -> None:
    from gcs_tools.client.connection import connect, instance_url
    from gcs_tools.client.plan_files import load_mission_file
    from gcs_tools.commands.fly import fly_mission
    from gcs_tools.research.mission_cosim import fly_mission_inprocess

    _home, items = load_mission_file(plan)
    (inst,) = free_instances(1)
    with processes() as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--gust", "paper"])
        summary = procs.workdir / "summary.json"
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                       "--summary", str(summary)])
        conn = connect(instance_url(inst), 20.0)
        try:
            res = fly_mission(conn, items, progress=False, timeout_s=400.0)
        finally:
            conn.close()
        assert res.landed, res.reason
        two = _sigterm_summary(procs, ap, summary)
    one = fly_mission_inprocess(items, instance=inst).summary
    print(f"{plan.stem}: IAE two-process {two['iae_m_s']!r} in-process {one['iae_m_s']!r}")
    assert two["flight_steps"] > 1000
    for key in FLIGHT_KEYS:
        assert one[key] == two[key], key


# ------------------------------------------------------------------- the flood
def _hostile(sysid: int, rng: random.Random) -> list[bytes]:
    from pymavlink.dialects.v20 import common as mavlink2

    out: list[bytes] = []
    imp = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)     # the autopilot's ids
    sim = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=200)   # the sim's ids
    for i in range(400):
        kind = i % 8
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(1, 280)))
        elif kind in (1, 2):  # MAVLink v2 / v1 frames with a broken CRC
            f = bytearray(imp.heartbeat_encode(6, 8, 0, 0, 4).pack(imp))
            if kind == 2:
                f = bytearray(b"\xfe\x09" + f[2:3] + bytes([sysid, 1, 0]) + bytes(9) + b"\x00\x00")
            f[-1] ^= 0xFF
            out.append(bytes(f))
        elif kind in (3, 4):  # well-formed actuators of the right system and component (an impostor)
            out.append(bytes(imp.hil_actuator_controls_encode(
                0 if kind == 3 else 4000 * rng.randrange(20), [1e3, 0.0, 0.0, 0.0] + [0.0] * 12, 128, 1).pack(imp)))
        elif kind == 5:
            out.append(bytes(imp.heartbeat_encode(2, 8, 0, rng.randrange(1 << 32), 4).pack(imp)))
        elif kind == 6:  # a forged sim frame for the autopilot
            out.append(bytes(sim.odometry_encode(4000 * rng.randrange(20), 1, 1, 0.0, 0.0, 1.0, [1, 0, 0, 0],
                                                 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] * 21,
                                                 [math.nan] * 21, 0, 0, 0).pack(sim)))
        else:
            out.append(bytes(imp.command_long_encode(sysid, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(imp)))
    return out


class Flood:
    """One loopback socket sending as fast as it can, round robin to ``targets``."""

    def __init__(self, targets: list[tuple[str, int]], datagrams: list[bytes]) -> None:
        self.targets, self.datagrams = targets, datagrams
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.wall_s = 0.0

    def _run(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        t0 = time.monotonic()
        n = len(self.datagrams)
        i = 0
        while not self._stop.is_set():
            for addr in self.targets:
                try:
                    s.sendto(self.datagrams[i % n], addr)
                    self.sent += 1
                except OSError:
                    pass  # ICMP port unreachable (target not up yet / connected elsewhere)
            i += 1
        self.wall_s = time.monotonic() - t0
        s.close()

    def __enter__(self) -> Flood:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)

    @property
    def rate_hz(self) -> float:
        return self.sent / self.wall_s if self.wall_s > 0 else 0.0


FLOOD_FLIGHT_S = 10.0  # the first 10 s of H.3 (a flooded flight is slow on a loaded 2-core machine)


def test_flood_from_before_startup_changes_nothing() -> None:
    """A flood on the sim's HIL port, the autopilot's HIL port and its ground port, started before
    either process and kept up until the flight ends, leaves the lockstep H.3 flight (first 10 s)
    bit-identical to the in-process co-simulation (which equals the clean two-process flight,
    test_sitl_equivalence.py).

    Fails on the code before issue 12: the sim's resend condition stayed true once an answer was
    late, so every hostile datagram triggered another resend (``resends=35760`` at t = 0.016 s),
    and the first right-sysid HIL_ACTUATOR_CONTROLS (kind 3 here) made the flooder the sim's peer,
    which the "switch only after silence" rule then kept forever (sim time stuck at 0.004 s).
    Now the sim accepts only the autopilot's configured address (4660+N) and both HIL sockets are
    connect()ed, so the kernel drops the flood before either process sees it.
    """
    from autopilot.guidance.reference import H3Reference
    from gcs_tools.research.cosim import CosimConfig, run_cosim
    from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec

    (inst,) = free_instances(1)
    targets = [("127.0.0.1", 4560 + inst), ("127.0.0.1", 4660 + inst), ("127.0.0.1", 18570 + inst)]
    with processes() as procs, Flood(targets, _hostile(inst + 1, random.Random(12))) as flood:
        time.sleep(0.5)  # the flood runs before anything is up
        sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1",
                                   "--gust", "paper", "--duration-s", str(FLOOD_FLIGHT_S + 0.004)])
        wait_line(procs, "sitl", "listening on UDP", 20)
        time.sleep(0.5)  # ... and while the sim waits for its autopilot
        summary = procs.workdir / "summary.json"
        t0 = time.monotonic()
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                       "--no-zenoh", "--summary", str(summary)])
        assert wait_exit(sim, 300) == 0
        wall_s = time.monotonic() - t0
        s = _sigterm_summary(procs, ap, summary)
        sim_log = procs.log("sitl")
    print(f"flood: {flood.sent} datagrams in {flood.wall_s:.1f} s ({flood.rate_hz:.0f}/s over 3 targets); "
          f"flight wall {wall_s:.1f} s; {sim_log.strip().splitlines()[-1]}")
    assert flood.rate_hz > 3000
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec,
                                duration_s=FLOOD_FLIGHT_S + 0.004), H3Reference())
    assert s["flight_steps"] == round(FLOOD_FLIGHT_S * 250) + 1
    assert s["iae_m_s"] == cos.iae_m_s and s["iae_x_m_s"] == cos.iae_x_m_s
    assert f"autopilot connected from 127.0.0.1:{4660 + inst}" in sim_log
    stopped = sim_log.split("stopped at t=")[1]
    counters = dict(kv.split("=") for kv in stopped.split()[1:])
    assert counters["peer_changes"] == "0"
    assert int(counters["resends"]) <= wall_s / 0.1 + 5  # at most one per resend_s
    # The kernel dropped every forged sim frame once the socket was connected; bind() and
    # connect() are one call apart, and a flood already running can land a datagram or two in
    # that gap (CI saw 1 of ~240,000 sent to this port): those are read, counted and dropped.
    assert s["hil_link"]["rx_foreign"] <= 2
