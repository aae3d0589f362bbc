"""The controller record of a real lockstep flight reaches ``marscoax log plot`` (issue 11).

Real processes: sim, autopilot (Zenoh on), marscoax-logger; then ``marscoax log plot`` on the
MCAP the logger wrote. Before the record layout had one home (marscoax_base.controller_record)
the log tools looked for ``dhat_*_mps2`` while the autopilot published ``px5_hat``, ``py5_hat``,
``z3_hat``: this test failed on that code (no disturbance figure, no estimate to plot).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from autopilot.guidance.reference import H3Reference
from gcs_tools.flightlog.log_tools import controller_series, plot_arrays
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from marscoax_base.controller_record import CONTROLLER_FIELDS, DISTURBANCE_ESTIMATE_FIELDS
from tests.integration.harness import free_instances, processes, wait_exit, wait_line

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
FLIGHT_S = 6.0


def test_log_plot_shows_the_disturbance_estimate_of_a_real_lockstep_flight(tmp_path: Path) -> None:
    (inst,) = free_instances(1)
    with processes() as procs:
        logger = procs.start("logger", ["-m", "gcs_tools.flightlog.logger", "--instance", str(inst), "--out",
                                        str(procs.workdir / "logs"), "--republish", "none"])
        sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1",
                                   "--gust", "paper", "--duration-s", f"{FLIGHT_S + 0.004}"])
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                       "--wait-logger-s", "20"])
        wait_line(procs, "autopilot", "logger linked", 30)
        assert wait_exit(sim, 120) == 0, procs.dump()
        os.killpg(ap.pid, signal.SIGTERM)
        assert wait_exit(ap, 30) == 0, procs.dump()
        os.killpg(logger.pid, signal.SIGTERM)
        assert wait_exit(logger, 60) == 0, procs.dump()
        (log,) = sorted((procs.workdir / "logs").glob("*.mcap"))
        out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "log", "plot", str(log), "--out",
                              str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
        with open(log, "rb") as f:
            summary = make_reader(f).get_summary()
        cols = controller_series(str(log))
    (chan,) = [c for c in summary.channels.values() if c.topic == "/controller"]
    assert tuple(chan.metadata["fields"].split(",")) == CONTROLLER_FIELDS
    assert summary.schemas[chan.schema_id].name == "marscoax_msgs/msg/Controller"
    assert (chan.message_encoding, summary.schemas[chan.schema_id].encoding) == ("cdr", "ros2msg")
    assert out.returncode == 0, out.stderr
    pngs = [Path(p) for p in out.stdout.split()]
    assert tmp_path / "disturbance.png" in pngs and (tmp_path / "disturbance.png").stat().st_size > 1000

    est = plot_arrays(cols)["dist_est"]
    assert est is not None and est.shape == (len(cols["t_us"]), 3)
    assert np.all(np.isfinite(est)) and np.all(np.max(np.abs(est), axis=0) > 0)
    # ... and it is the estimate the controller computed: the co-simulation of the same flight
    # (wire numerics) gives the same px5_hat, py5_hat, z3_hat at every logged step
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec,
                                duration_s=FLIGHT_S), H3Reference())
    n = min(len(est), len(cos.t_s))
    assert n >= 0.95 * FLIGHT_S * 250
    want = np.column_stack([cos.record(f) for f in DISTURBANCE_ESTIMATE_FIELDS])
    np.testing.assert_array_equal(est[:n], want[:n])
