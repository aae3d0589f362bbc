"""Ground-side mission client against the vehicle-side protocol over real UDP on loopback.

The vehicle here is a test harness: a thread with one UDP socket on an ephemeral port that
feeds datagrams to :class:`MissionProtocol`, ticks it, and sends heartbeats - not the
product's autopilot process.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.guidance.mission import MissionLimits
from autopilot.records import MissionItem
from autopilot.services.mission_protocol import MissionProtocol
from gcs_tools.client.connection import GcsError, add_connection_args, connect, instance_url, url_from_args
from gcs_tools.client.mission_client import ClientTiming, MissionClient
from gcs_tools.client.plan_files import load_mission_file
from gcs_tools.commands import mission_cli
from marscoax_base.geo import JEZERO_HOME, to_e7

MISSIONS_DIR = Path(__file__).resolve().parents[2] / "missions"
PLANS = sorted(MISSIONS_DIR.glob("*.plan"))
Rule = Callable[[mavlink2.MAVLink_message], bool]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UdpVehicle:
    """Loopback vehicle: MissionProtocol behind a UDP socket (drop rules simulate loss)."""

    def __init__(self, heartbeat_to: list[tuple[str, int]] | None = None, hb_type: int = 3,
                 hb_comp: int = 1) -> None:
        self.proto = MissionProtocol(1, 1, MissionLimits(), lambda: JEZERO_HOME)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, 1, hb_comp)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.hb_type = hb_type
        self.heartbeat_to = list(heartbeat_to or [])
        self.peers: set[tuple[str, int]] = set()
        self.drop_in: list[Rule] = []  # each rule drops the first message it matches, once
        self.drop_out: list[Rule] = []
        self.dropped: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> UdpVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def _drop(self, rules: list[Rule], msg) -> bool:
        for rule in rules:
            if rule(msg):
                rules.remove(rule)
                self.dropped.append(msg.get_type())
                return True
        return False

    def _send(self, msgs, addr) -> None:
        for m in msgs:
            if addr is not None and not self._drop(self.drop_out, m):
                self.sock.sendto(m.pack(self.mav), addr)

    def _loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                hb = self.mav.heartbeat_encode(self.hb_type, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4)
                for addr in set(self.heartbeat_to) | self.peers:
                    self._send([hb], addr)
                next_hb = now + 0.2
            peer = self.proto.peer
            self._send(self.proto.tick(now), peer)
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.peers.add(addr)
            for msg in self.parser.parse_buffer(data) or []:
                if self._drop(self.drop_in, msg):
                    continue
                if msg.get_type() == "COMMAND_LONG" and msg.command == 512 and msg.param1 == 242:
                    home = self.mav.home_position_encode(to_e7(JEZERO_HOME.lat_deg),
                                                         to_e7(JEZERO_HOME.lon_deg), 0,
                                                         0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                    self._send([home], addr)
                    continue
                self._send(self.proto.handle(msg, time.monotonic(), addr), addr)


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def key(item: MissionItem) -> tuple:
    d = dataclasses.asdict(item)
    d.pop("current")  # the vehicle reports its own current item on download
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else (f32(v) if isinstance(v, float) else v)
                 for v in d.values())


def keys(items) -> list[tuple]:
    return [key(it) for it in items]


@pytest.fixture()
def link():
    """(vehicle harness, connected pymavlink conn) using the product's default udpin style."""
    port = free_udp_port()
    with UdpVehicle(heartbeat_to=[("127.0.0.1", port)]) as vehicle:
        conn = connect(f"udpin:127.0.0.1:{port}", timeout_s=5.0)
        try:
            yield vehicle, conn
        finally:
            conn.close()


def test_connect_reports_missing_heartbeat() -> None:
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    t0 = time.monotonic()
    with pytest.raises(GcsError, match=re.escape(f"no heartbeat from {url} within 0.6 s")):
        connect(url, timeout_s=0.6)
    assert 0.5 < time.monotonic() - t0 < 3.0


def test_connect_ignores_ground_station_heartbeats() -> None:
    port = free_udp_port()
    with UdpVehicle(heartbeat_to=[("127.0.0.1", port)], hb_type=6, hb_comp=190):
        with pytest.raises(GcsError, match="no heartbeat"):
            connect(f"udpin:127.0.0.1:{port}", timeout_s=0.8)


def test_udpout_connect_makes_itself_known() -> None:
    with UdpVehicle() as vehicle:  # no heartbeat target: it learns ours
        conn = connect(f"udpout:127.0.0.1:{vehicle.port}", timeout_s=5.0)
        try:
            assert (conn.target_system, conn.target_component) == (1, 1)
        finally:
            conn.close()


def test_connection_args() -> None:
    parser = argparse.ArgumentParser()
    add_connection_args(parser)
    assert url_from_args(parser.parse_args([])) == "udpin:0.0.0.0:14540"
    assert url_from_args(parser.parse_args(["--instance", "2"])) == instance_url(2) == "udpin:0.0.0.0:14542"
    assert url_from_args(parser.parse_args(["--connect", "udpout:1.2.3.4:5"])) == "udpout:1.2.3.4:5"


@pytest.mark.parametrize("plan", PLANS, ids=[p.stem for p in PLANS])
def test_upload_download_clear_every_mission(link, plan: Path) -> None:
    vehicle, conn = link
    _, items = load_mission_file(plan)
    client = MissionClient(conn)
    client.upload(items)
    assert keys(vehicle.proto.items) == keys(items)
    assert keys(client.download()) == keys(items)
    assert client.set_current(2) == 2 and vehicle.proto.current_seq == 2
    client.clear()
    assert vehicle.proto.items == [] and client.download() == []


def test_rejection_names_the_mav_mission_result(link) -> None:
    vehicle, conn = link
    _, items = load_mission_file(MISSIONS_DIR / "circle.plan")
    before = vehicle.proto.items
    items[2] = dataclasses.replace(items[2], z=99.0)
    with pytest.raises(GcsError, match=r"MAV_MISSION_INVALID_PARAM7 \(.*item 2"):
        MissionClient(conn).upload(items)
    assert vehicle.proto.items == before


def test_upload_and_download_survive_packet_loss(link) -> None:
    vehicle, conn = link
    _, items = load_mission_file(MISSIONS_DIR / "takeoff_spiral_cruise_land.plan")
    n = len(items)
    vehicle.drop_in += [lambda m: m.get_type() == "MISSION_COUNT",
                        lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 3,
                        lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == n - 1]
    vehicle.drop_out += [lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 7,
                         lambda m: m.get_type() == "MISSION_ACK"]
    client = MissionClient(conn, timing=ClientTiming(ack_timeout_s=0.5))
    client.upload(items)
    assert keys(vehicle.proto.items) == keys(items)
    assert sorted(vehicle.dropped) == sorted(["MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM_INT",
                                              "MISSION_REQUEST_INT", "MISSION_ACK"])
    assert vehicle.proto.counters.request_retries >= 2 and vehicle.proto.counters.uploads_ok == 1
    vehicle.drop_out += [lambda m: m.get_type() == "MISSION_COUNT",
                         lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 5]
    assert keys(client.download()) == keys(items)
    assert not vehicle.drop_out


def test_download_gives_up_with_cancel_when_the_vehicle_goes_quiet(link) -> None:
    vehicle, conn = link
    vehicle.drop_in += [(lambda m: m.get_type() == "MISSION_REQUEST_LIST") for _ in range(3)]
    client = MissionClient(conn, timing=ClientTiming(ack_timeout_s=0.1, max_retries=2))
    with pytest.raises(GcsError, match="timed out waiting for mission count after 2 retries"):
        client.download()


def test_mission_cli_upload_and_download(tmp_path: Path) -> None:
    from gcs_tools.cli import main

    src = MISSIONS_DIR / "scout_survey.waypoints"
    with UdpVehicle() as vehicle:
        url = f"udpout:127.0.0.1:{vehicle.port}"
        assert main(["mission", "upload", str(src), "--connect", url, "--timeout", "5"]) == 0
        _, items = load_mission_file(src)
        assert keys(vehicle.proto.items) == keys(items)
        out = tmp_path / "back.plan"
        assert main(["mission", "download", str(out), "--connect", url, "--timeout", "5"]) == 0
        home, back = load_mission_file(out)
        assert keys(back) == keys(items)
        assert home.lat_deg == pytest.approx(JEZERO_HOME.lat_deg, abs=1e-7)
        assert main(["mission", "clear", "--connect", url, "--timeout", "5"]) == 0
        assert vehicle.proto.items == []


def test_mission_cli_usage_errors(tmp_path: Path, capsys) -> None:
    parser = argparse.ArgumentParser()
    mission_cli.configure(parser)
    assert mission_cli.run(parser.parse_args(["upload"])) == 2
    missing = parser.parse_args(["upload", str(tmp_path / "nope.plan"), "--timeout", "0.2"])
    assert mission_cli.run(missing) == 1
    assert "nope.plan" in capsys.readouterr().err


def _wait(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_mavproxy_wp_load_sends_the_home_line_and_wp_list_reads_it_back(tmp_path: Path) -> None:
    """MAVProxy (a real peer, design §9): ``wp load`` uploads WPL line 0 as seq 0."""
    import shutil
    import subprocess
    import sys

    exe = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.skip("mavproxy.py not installed")
    port = free_udp_port()
    src = MISSIONS_DIR / "takeoff_spiral_cruise_land.waypoints"
    _, items = load_mission_file(src)
    with UdpVehicle(heartbeat_to=[("127.0.0.1", port)]) as vehicle:
        proc = subprocess.Popen([exe, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
        try:
            assert _wait(lambda: bool(vehicle.peers), 20.0)
            time.sleep(1.0)  # let MAVProxy see a heartbeat and pick its target
            proc.stdin.write(f"wp load {src}\n")
            proc.stdin.flush()
            assert _wait(lambda: vehicle.proto.counters.uploads_ok == 1, 20.0)
            proc.stdin.write("wp list\n")
            proc.stdin.flush()
            assert _wait(lambda: vehicle.proto.counters.items_served >= len(items) + 1, 20.0)
        finally:
            proc.terminate()
            try:
                out, _ = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
        stored = vehicle.proto.items
        assert len(stored) == len(items) + 1, out
        assert (stored[0].seq, stored[0].frame, stored[0].command, stored[0].current) == (0, 0, 16, 1)
        assert vehicle.proto.current_seq == 1  # the home line is skipped
        for got, want in zip(stored[1:], items, strict=True):
            assert (got.command, got.frame) == (want.command, want.frame)
            # MAVProxy converts degrees to degE7 by truncation: off by at most one unit
            assert abs(got.x - want.x) <= 1 and abs(got.y - want.y) <= 1
        assert "ACCEPTED" in out and f"Saved {len(items) + 1} waypoints" in out


@pytest.mark.slow
def test_mavsdk_mission_raw_imports_our_plan_and_round_trips_it() -> None:
    """MAVSDK (a real peer): its QGC importer reads our .plan; MissionRaw uploads/downloads it."""
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    plan = MISSIONS_DIR / "takeoff_spiral_cruise_land.plan"
    _, items = load_mission_file(plan)
    port = free_udp_port()
    with UdpVehicle(heartbeat_to=[("127.0.0.1", port)]) as vehicle:
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = sdk.first_autopilot(5.0)
            assert system is not None
            raw = MissionRaw(system)
            imported = raw.import_qgroundcontrol_mission(str(plan)).mission_items
            assert [(m.command, m.frame, m.x, m.y) for m in imported] == [
                (it.command, it.frame, it.x, it.y) for it in items]
            raw.upload_mission(imported)
            assert keys(vehicle.proto.items) == keys(items)
            back = raw.download_mission()
            assert [(m.seq, m.command, m.x, m.y, m.param3) for m in back] == [
                (it.seq, it.command, it.x, it.y, it.param3) for it in items]
            raw.clear_mission()
            assert vehicle.proto.items == []
        finally:
            sdk.destroy()
