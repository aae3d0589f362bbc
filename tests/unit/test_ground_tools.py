"""Issue 19's pure pieces: the one tilt, whole STATUSTEXTs, log outcomes, replay targets,
bundled missions, the demo's argument checks, the planned mission length, the progress lines,
and a no-answer error that quotes the vehicle."""

from __future__ import annotations

import argparse
import io
import math
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import pytest

from gcs_tools.client.connection import no_answer
from gcs_tools.client.mission_plan import planned_duration_s
from gcs_tools.client.plan_files import load_mission_file
from gcs_tools.client.progress import Progress
from gcs_tools.commands import demo
from gcs_tools.commands.missions import resolve_mission
from gcs_tools.flightlog.log_tools import flight_outcome, join_statustexts, parse_udp_target
from marscoax_base.frames import tilt_rad


def test_tilt_is_the_body_z_axis_from_up_not_the_larger_euler_angle():
    assert tilt_rad(0.0, 0.0) == 0.0
    assert tilt_rad(0.4, 0.0) == pytest.approx(0.4)
    assert tilt_rad(0.0, -0.4) == pytest.approx(0.4)
    # 45 deg roll and 45 deg pitch tilt the thrust axis by 60 deg, more than either angle
    assert math.degrees(tilt_rad(math.radians(45), math.radians(45))) == pytest.approx(60.0)


def test_multi_part_statustext_is_joined_whole():
    """`log summary` printed each 50-character chunk on its own line, splitting words."""
    text = "landed at E-10.20 N-3.12 (planned E-10.00 N-3.00): disarmed and the flight is over"
    chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
    bodies = [(1.0 + 0.001 * k, {"severity": 6, "text": c, "id": 7, "chunk_seq": k}) for k, c in enumerate(chunks)]
    bodies.insert(1, (1.0005, {"severity": 4, "text": "short one", "id": 0}))
    out = join_statustexts(iter(bodies))
    assert [t["text"] for t in out] == [text, "short one"]
    assert out[0]["t_s"] == 1.0


def test_flight_outcome_says_when_a_log_is_not_a_flight():
    assert flight_outcome([{"text": "armed"}]).startswith("NOT landed")
    assert flight_outcome([]).startswith("no flight")
    said = [{"text": "armed"}, {"text": "landed at E0.10 N0.00 (planned E0.00 N0.00): disarmed"},
            {"text": "mission complete"}]
    assert flight_outcome(said).startswith("mission complete, landed at E0.10")


def test_replay_targets_parse_or_fail_cleanly():
    """`--mavlink-out 127.0.0.1:14561` died with a ValueError traceback on main."""
    assert parse_udp_target("127.0.0.1:14561") == ("127.0.0.1", 14561)
    assert parse_udp_target("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_udp_target("udpout:localhost:14550") == ("localhost", 14550)
    for bad in ("127.0.0.1", "udp:host:port", "h:0", "h:70000", ":14550"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_udp_target(bad)


def test_bundled_missions_resolve_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MARSCOAX_MISSIONS", raising=False)
    p = resolve_mission("circle")
    assert p.name == "circle.plan" and p.is_file() and "gcs_tools" in p.parts
    assert resolve_mission("takeoff_spiral_cruise_land.waypoints").suffix == ".waypoints"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "circle.plan").write_text(p.read_text())
    monkeypatch.setenv("MARSCOAX_MISSIONS", str(mine))
    assert resolve_mission("circle") == mine / "circle.plan"
    with pytest.raises(Exception, match="MARSCOAX_MISSIONS"):
        resolve_mission("no_such_mission")


def _demo_args(**kw) -> argparse.Namespace:
    base = dict(instance=0, preset="paper", speed=None, realtime=False, paper=None, mission=None, timeout=600.0,
                jit_build=False)
    base.update(kw)
    return argparse.Namespace(**base)


@pytest.mark.parametrize("kw, words", [
    ({"instance": 200}, "0..99"),
    ({"preset": "nope"}, "paper, paper_h1, tuned"),
    ({"speed": 0.0}, "positive"),
    ({"speed": float("inf")}, "positive"),
    ({"speed": -1.0, "realtime": True}, "positive"),
    ({"paper": "h3", "mission": "circle"}, "one of --paper, --mission"),
    ({"foxglove": "localhost:port"}, "[HOST:]PORT"),
    ({"foxglove": "99999"}, "out of range"),
    ({"foxglove": "8765", "inprocess": True}, "not with --inprocess"),
    ({"speed": 2.0, "inprocess": True}, "not with --inprocess"),
])
def test_demo_checks_its_arguments(kw, words):
    problem = demo.check_args(_demo_args(**kw))
    assert problem is not None and words in problem


def test_a_listening_stack_makes_an_instance_busy_but_a_finished_flight_does_not():
    """Two demos in a row on one instance: the first flight's Zenoh connections linger in
    TIME_WAIT, and the check refused the second ("its Zenoh port TCP ... is in use")."""
    import socket

    from marscoax_base import wire

    inst = 93
    port = wire.zenoh_port(inst)
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", port))
    server.listen()
    assert "Zenoh port TCP" in (demo.busy_ports(inst) or "")
    client = socket.create_connection(("127.0.0.1", port))
    conn, _ = server.accept()
    conn.close()  # the server side closes first: its end of the connection goes to TIME_WAIT
    client.close()
    server.close()
    assert demo.busy_ports(inst) is None


def test_demo_with_a_bad_argument_starts_nothing(tmp_path):
    """`--instance 200` started every process and failed 20 s later on main."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "demo", "--instance", "200", "--logs",
                        str(tmp_path / "logs")], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and "0..99" in r.stderr
    assert not (tmp_path / "logs").exists()
    assert time.monotonic() - t0 < 30.0


def test_planned_mission_length_is_the_navigators():
    home, items = load_mission_file(resolve_mission("takeoff_spiral_cruise_land"))
    planned = planned_duration_s(items, home)
    assert planned is not None and 80.0 < planned < 110.0  # flights take ~95 s of sim time


def test_progress_prints_one_line_per_update_off_a_terminal():
    out = io.StringIO()
    bar = Progress(out)
    for done, current in ((0, 0), (1, 0), (1, 1), (1, 1), (2, 1), (2, 2)):
        bar.show(done / 4, f"reached {done}/4, at item {current}", key=done)
    assert len(out.getvalue().splitlines()) == 3


class _Conn:
    def __init__(self, texts):
        self.vehicle_texts = deque(texts)


def test_no_answer_quotes_the_vehicle():
    err = no_answer(_Conn([(6, "armed"), (4, "signing: rejected 3 unsigned/bad msgs"), (6, "mode IDLE")]),
                    "no COMMAND_ACK")
    assert "signing: rejected 3" in str(err)
    assert "--signing-key" in str(no_answer(_Conn([]), "no COMMAND_ACK"))


@pytest.mark.slow
def test_the_wheel_ships_the_missions(tmp_path):
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(root)], check=True, capture_output=True, timeout=300)
    import zipfile

    (wheel,) = tmp_path.glob("marscoax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for m in ("circle", "takeoff_spiral_cruise_land", "scout_survey", "airfield_hop"):
        assert f"gcs_tools/missions/{m}.plan" in names and f"gcs_tools/missions/{m}.waypoints" in names
