"""A long-lived logger does not grow with the number of autopilot processes it has followed.

Regression of the soak finding (issue 7): with Zenoh's shared memory on, every sending process
moved its >3 KiB batches through its own 16 MiB SHM pool and the logger kept each pool mapped
for life: +19 MiB per autopilot process, 2.4 GiB after 120 flights. Here four producer
processes in a row (each a real ZenohBridge in the autopilot's own Zenoh configuration) feed one
real logger; its RSS may not grow by more than a fraction of one pool, and every frame is logged
(one file per producer process: ``--min-file-s 0``, as each producer lives for less than the
default 10 s a file must be old before a restart rotates it).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_tools.flightlog.log_tools import summarize
from tests.integration.harness import free_instances, wait_exit

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
FRAMES = 6000

PRODUCER = r"""
import argparse, sys, time
from pymavlink.dialects.v20 import common as m
from autopilot.io.zenoh_bridge import ZenohBridge
from autopilot.io.zenoh_config import add_zenoh_args, config_from_args
p = argparse.ArgumentParser(); add_zenoh_args(p); args = p.parse_args([])
inst = int(sys.argv[1]); n = int(sys.argv[2])
bridge = ZenohBridge(inst + 1, config_from_args(args, inst)).start()
assert bridge.wait_for_token("logger", 20.0), "no logger"
mav = m.MAVLink(None, inst + 1, 1)
for k in range(n):  # ~60-byte frames, ~170 per 20 ms batch: batches of ~10 KiB, above the SHM threshold
    msg = m.MAVLink_hil_actuator_controls_message(k * 4000, [3.71] + [0.0] * 15, 128, 1)
    bridge.tap(k * 4000, "hil", "tx", msg.pack(mav))
    if k % 170 == 169:
        time.sleep(0.02)
time.sleep(0.3)
bridge.close()
"""


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_logger_rss_stays_flat_across_autopilot_processes(tmp_path) -> None:
    (inst,) = free_instances(1)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    logger = subprocess.Popen([sys.executable, "-m", "gcs_tools.flightlog.logger", "--instance", str(inst), "--out",
                               str(tmp_path), "--republish", "none",
                               "--min-file-s", "0"], cwd=REPO, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    rss = []
    try:
        for _ in range(4):
            r = subprocess.run([sys.executable, "-c", PRODUCER, str(inst), str(FRAMES)], cwd=REPO, env=env,
                               capture_output=True, text=True, timeout=60)
            assert r.returncode == 0, r.stderr
            time.sleep(0.5)
            rss.append(rss_mib(logger.pid))
    finally:
        os.killpg(logger.pid, signal.SIGTERM)
        rc = wait_exit(logger, 30)
    out = logger.stdout.read()
    assert rc == 0, out
    # after the first producer (imports, writer, first link), three more may not add a pool each
    assert rss[-1] - rss[0] < 8.0, rss
    logs = sorted(tmp_path.glob("*.mcap"))
    assert len(logs) == 4, logs  # one file per producer process (each restarts the batch seq)
    for log in logs:
        info = summarize(str(log))
        assert info["messages_per_channel"]["/mavlink/hil/tx/raw"] == FRAMES
        assert sum(info["lost_batches"].values()) == 0
