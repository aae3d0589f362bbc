"""Issue 19 on the real stack: every ground command signs against a signing vehicle, a command
that gets no answer says what the vehicle said, ``fly`` exits non-zero after an RTL abort and
prints the demo's summary, and the logger's decoded ``mavlink/<MSG>`` keys reach another
process exactly where README says they do."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.harness import free_instances, interruptible, processes, wait_line

pytestmark = pytest.mark.slow
PASSPHRASE = "jezero-wright-field"


def _cli(*args: str, cwd: Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=cwd)


def _signing_stack(procs, inst: int, key: Path) -> None:
    procs.start("sitl", ["-m", "sitl", "--instance", str(inst)])
    procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh", "--signing-key", str(key)])
    wait_line(procs, "autopilot", "ground link on", 20.0)


def test_every_ground_command_signs_and_unsigned_ones_quote_the_vehicle(tmp_path):
    """On main no command took --signing-key; the unsigned ones failed with a bare 'no COMMAND_ACK'."""
    key = tmp_path / "key.txt"
    key.write_text(PASSPHRASE + "\n")
    (inst,) = free_instances(1)
    link = ["--connect", f"udpout:127.0.0.1:{18570 + inst}", "--timeout", "15"]
    signed = [*link, "--signing-key", str(key)]
    with processes(tmp_path) as procs:
        _signing_stack(procs, inst, key)
        time.sleep(1.5)  # sensors healthy, home set
        # unsigned: refused by silence, and the tool quotes the vehicle's reason
        r = _cli("arm", *link, cwd=tmp_path)
        assert r.returncode == 1 and "signing: rejected" in r.stderr, r.stderr
        r = _cli("param", "set", "POS_C1", "0.6", *link, cwd=tmp_path)
        assert r.returncode == 1 and "signing: rejected" in r.stderr, r.stderr
        # signed: every command works
        mission = Path(__file__).resolve().parents[2] / "missions" / "circle.plan"
        steps = [
            (("mission", "upload", str(mission)), "uploaded"),
            (("mission", "download", str(tmp_path / "down.plan")), "downloaded"),
            (("param", "set", "POS_C1", "0.6"), "POS_C1 = 0.6"),
            (("param", "get", "POS_C1"), "POS_C1 = 0.6"),
            (("param", "list",), "MAX_TILT_DEG"),
            (("mission", "clear"), "cleared"),
            (("arm",), "armed"),
            (("takeoff", "1.0"), "taking off"),
        ]
        for args, expect in steps:
            r = _cli(*args, *signed, cwd=tmp_path)
            assert r.returncode == 0 and expect in r.stdout, (args, r.stdout, r.stderr)
        wait_line(procs, "autopilot", "mode TAKEOFF", 10.0)
        time.sleep(2.0)  # airborne
        for args, expect, mode in ((("hold",), "holding", "mode HOLD"), (("rtl",), "returning", "mode RTL"),
                                   (("land",), "landing", "mode LAND")):
            r = _cli(*args, *signed, cwd=tmp_path)
            assert r.returncode == 0 and expect in r.stdout, (args, r.stdout, r.stderr)
            wait_line(procs, "autopilot", mode, 10.0)
        wait_line(procs, "autopilot", "landed at", 60.0)
        r = _cli("rtl", *signed, cwd=tmp_path)  # on the ground: refused with the vehicle's reason
        assert r.returncode == 1 and "RTL refused: not flying" in r.stderr, r.stderr


def test_fly_exits_non_zero_after_an_rtl_abort_and_summarises(tmp_path):
    """`marscoax fly` used to exit 0 whenever the vehicle landed, also after an RTL abort."""
    key = tmp_path / "key.txt"
    key.write_text(PASSPHRASE + "\n")
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        _signing_stack(procs, inst, key)
        fly = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "fly", "circle", "--json",
                                "--instance", str(inst), "--signing-key", str(key)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        try:
            wait_line(procs, "autopilot", "mode MISSION", 40.0)
            time.sleep(1.0)
            r = _cli("rtl", "--connect", f"udpout:127.0.0.1:{18570 + inst}", "--signing-key", str(key),
                     cwd=tmp_path)
            assert r.returncode == 0, r.stderr
            out, err = fly.communicate(timeout=240)
        finally:
            if fly.poll() is None:
                fly.kill()
    assert fly.returncode == 1, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["landed"] is True and s["completed"] is False
    assert s["items_reached"] < s["items_total"] and "complete" not in s["reason"]
    assert s["vehicle"].startswith(f"instance {inst} (sysid {inst + 1})")
    assert s["max_tilt_deg"] is not None and s["max_tilt_deg"] > 0
    assert s["planned_s"] is not None and s["mission_s"] is not None and s["mission_s"] > 0



def test_fly_ctrl_c_asks_the_vehicle_to_hold_and_says_so(tmp_path):
    """Ctrl-C (SIGINT) mid-mission: ``fly`` asks the vehicle to hold, prints the vehicle's answer,
    exits 130 with a summary that says it was interrupted, and the vehicle really holds. On main
    ``fly`` died with a KeyboardInterrupt traceback and left the vehicle flying its mission."""
    import signal

    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst)])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh"])
        wait_line(procs, "autopilot", "ground link on", 20.0)
        fly = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "fly", "circle", "--json",
                                "--instance", str(inst)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                               preexec_fn=interruptible)
        try:
            wait_line(procs, "autopilot", "mode MISSION", 40.0)
            time.sleep(1.0)
            fly.send_signal(signal.SIGINT)
            out, err = fly.communicate(timeout=60)
        finally:
            if fly.poll() is None:
                fly.kill()
        wait_line(procs, "autopilot", "mode HOLD", 10.0)
        log = procs.log("autopilot")
    assert fly.returncode == 130, err
    assert "interrupted: asked the vehicle to hold: MAV_RESULT_ACCEPTED" in err, err
    assert "Traceback" not in err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["completed"] is False and s["interrupted"] is True
    assert "mission complete" not in log

SUBSCRIBER = """
import json, sys, time, zenoh
ep, key, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
c = zenoh.Config()
for k, v in {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": [ep]},
             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}.items():
    c.insert_json5(k, json.dumps(v))
seen = set()
with zenoh.open(c) as s:
    sub = s.declare_subscriber(key, lambda smp: seen.add(str(smp.key_expr)))
    time.sleep(seconds)
print(json.dumps(sorted(seen)))
"""


def test_logger_republished_mavlink_keys_reach_another_process(tmp_path):
    """README said any subscriber on the autopilot's endpoint sees mavlink/<MSG>; it does not
    (Zenoh peers do not forward): the keys reach a process connected to the logger's endpoint."""
    (inst,) = free_instances(1)
    sysid = inst + 1
    logger_ep = f"tcp/127.0.0.1:{7550 + inst}"
    with processes(tmp_path) as procs:
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst)])
        wait_line(procs, "autopilot", "ground link on", 20.0)
        procs.start("logger", ["-m", "gcs_tools.flightlog.logger", "--instance", str(inst), "--out",
                               str(tmp_path / "logs"), "--zenoh-listen", logger_ep])
        wait_line(procs, "logger", "->", 20.0)
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst)])
        script = tmp_path / "sub.py"
        script.write_text(SUBSCRIBER)
        env = dict(os.environ)
        via_logger = subprocess.Popen([sys.executable, str(script), logger_ep, f"marscoax/{sysid}/**", "6"],
                                      stdout=subprocess.PIPE, text=True, env=env)
        via_autopilot = subprocess.Popen([sys.executable, str(script), f"tcp/127.0.0.1:{7450 + inst}",
                                          f"marscoax/{sysid}/**", "6"], stdout=subprocess.PIPE, text=True, env=env)
        keys_logger = set(json.loads(via_logger.communicate(timeout=60)[0]))
        keys_autopilot = set(json.loads(via_autopilot.communicate(timeout=60)[0]))
    assert f"marscoax/{sysid}/mavlink/HEARTBEAT" in keys_logger, keys_logger
    from mcap.reader import make_reader

    (log,) = (tmp_path / "logs").glob("marscoax-sys*.mcap")
    with open(log, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert "MAX_TILT_DEG" in meta["parameters_at_start"] and "gains" in meta  # published at boot
    assert f"marscoax/{sysid}/pose" in keys_autopilot, keys_autopilot
    assert not any("/mavlink/" in k for k in keys_autopilot), keys_autopilot  # what README now says


def test_a_second_autopilot_on_a_busy_instance_says_so_without_a_traceback(tmp_path):
    """On main the second autopilot died with a raw zenoh.ZError traceback."""
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst)])
        wait_line(procs, "autopilot", "ground link on", 20.0)
        second = subprocess.run([sys.executable, "-m", "autopilot", "--instance", str(inst)], capture_output=True,
                                text=True, timeout=60, cwd=tmp_path)
    assert second.returncode == 1
    assert "Traceback" not in second.stderr and "another autopilot" in second.stderr, second.stderr
