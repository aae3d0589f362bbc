"""Lockstep flights are logged completely even when the logger falls behind (issue 7).

Real processes: sim, autopilot (Zenoh on), marscoax-logger. The logger is frozen with SIGSTOP
mid-flight, which is what a logger starved of CPU looks like to the autopilot: no acks. In
lockstep the autopilot waits for it (bounded per step, so the sim never resends), and the log
has every controller sample from t = 0; a logger frozen longer than the stall limit is given up
on with a STATUSTEXT and the flight goes on; in real time the autopilot never waits.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time

import pytest

from autopilot.guidance.reference import H3Reference
from gcs_tools.flightlog.log_tools import summarize
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from tests.integration.harness import free_instances, processes, wait_exit, wait_line

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]  # wall-clock timing: runs alone (tests/conftest.py)
SIM_LINE = re.compile(r"stopped at t=([\d.]+)s frames=(\d+) resends=(\d+)")


def _start(procs, inst: int, *sim_args: str, ap_args: tuple[str, ...] = ()):
    logger = procs.start("logger", ["-m", "gcs_tools.flightlog.logger", "--instance", str(inst), "--out",
                                    str(procs.workdir / "logs"), "--republish", "none"])
    sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust", "paper",
                               *sim_args])
    summary = procs.workdir / "summary.json"
    ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                   "--summary", str(summary), "--wait-logger-s", "20", *ap_args])
    return logger, sim, ap, summary


def _freeze(p, seconds: float) -> None:
    os.kill(p.pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(p.pid, signal.SIGCONT)


def _wait_flying(procs, timeout_s: float = 30.0) -> None:
    wait_line(procs, "autopilot", "logger linked", timeout_s)
    time.sleep(0.5)  # a few sim seconds into H.3


def _close_logger(logger) -> None:
    os.killpg(logger.pid, signal.SIGTERM)
    assert wait_exit(logger, 60) == 0


def test_lockstep_waits_for_a_frozen_logger_and_the_log_is_complete() -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        logger, sim, ap, summary = _start(procs, inst, "--duration-s", "50.004", ap_args=("--exit-when-done",))
        _wait_flying(procs)
        _freeze(logger, 1.0)
        assert wait_exit(ap, 120) == 0, procs.dump()
        assert wait_exit(sim, 30) == 0, procs.dump()
        s = json.loads(summary.read_text())
        _close_logger(logger)
        sim_log = procs.log("sitl")
        (log,) = sorted((procs.workdir / "logs").glob("*.mcap"))
        info = summarize(str(log))
    pacing = s["log_pacing"]
    assert s["sim_lockstep"] is True
    assert pacing["wait_s"] >= 0.5, pacing      # it did wait for the frozen logger
    assert pacing["stalls"] == 0, pacing
    m = SIM_LINE.search(sim_log)
    assert m is not None and int(m.group(3)) == 0, sim_log  # waiting never cost a HIL resend
    # the log is complete: no lost batch and one controller sample per control step from t = 0
    assert sum(info["lost_batches"].values()) == 0, info["lost_batches"]
    assert info["controller_samples"] == s["control_steps"], (info["controller_samples"], s["control_steps"])
    assert info["start_s"] == 0.0
    # ... and it scores the flight exactly as the autopilot did
    assert info["iae_m_s"] == pytest.approx(s["iae_m_s"], rel=1e-12)


def test_a_logger_frozen_past_the_stall_limit_is_given_up_on_and_the_flight_goes_on() -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        logger, sim, ap, summary = _start(procs, inst, ap_args=("--exit-when-done",))
        _wait_flying(procs)
        _freeze(logger, 3.5)  # LogPacer.stall_s is 2 s
        assert wait_exit(ap, 120) == 0, procs.dump()
        s = json.loads(summary.read_text())
        ap_log = procs.log("autopilot")
        _close_logger(logger)
    assert s["log_pacing"]["stalls"] == 1, s["log_pacing"]
    assert "no longer waiting for it" in ap_log
    assert s["paper_done"] and s["flight_steps"] == 12500


def test_real_time_never_waits_for_the_logger() -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        logger, sim, ap, summary = _start(procs, inst, "--realtime", "--speed", "2", "--duration-s", "4")
        _wait_flying(procs)
        _freeze(logger, 1.0)
        assert wait_exit(sim, 30) == 0, procs.dump()
        os.killpg(ap.pid, signal.SIGTERM)
        assert wait_exit(ap, 30) == 0
        s = json.loads(summary.read_text())
        _close_logger(logger)
    assert s["sim_lockstep"] is False
    assert s["log_pacing"]["waits"] == 0, s["log_pacing"]
    assert s["control_steps"] >= 900  # 4 s at 250 Hz, flown on time


def test_a_killed_logger_is_not_waited_for() -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        logger, sim, ap, summary = _start(procs, inst, "--duration-s", "50.004", ap_args=("--exit-when-done",))
        _wait_flying(procs)
        os.killpg(logger.pid, signal.SIGKILL)  # its liveliness token goes with its TCP link
        assert wait_exit(ap, 120) == 0, procs.dump()
        s = json.loads(summary.read_text())
    assert s["paper_done"] and s["flight_steps"] == 12500
    assert s["log_pacing"]["stalls"] == 0, s["log_pacing"]  # never held 2 s for a dead logger
    # pacing changes timing only, never the numbers: the same IAE as the co-simulation, to the bit
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec, keep_records=False),
                    H3Reference())
    assert s["iae_m_s"] == cos.iae_m_s
