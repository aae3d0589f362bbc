"""Several vehicles side by side (PX4-style port offsets): three lockstep pairs fly H.3 at once,
each on its own ports and system id, and each gives the single-vehicle numbers bit for bit."""

from __future__ import annotations

import json

import pytest

from gcs_tools.research import paper_experiments as pe
from tests.integration.harness import free_instances, processes, wait_exit

pytestmark = pytest.mark.slow


def test_three_instances_fly_at_once_without_crosstalk():
    instances = free_instances(3)
    expected = pe.h3()["iae_m_s"]
    with processes() as procs:
        aps = {}
        for i in instances:
            procs.start(f"sitl-{i}", ["-m", "sitl", "--instance", str(i), "--initial-pos", "3,0,1", "--gust", "paper"])
            aps[i] = procs.start(f"autopilot-{i}", ["-m", "autopilot", "--instance", str(i), "--paper", "h3",
                                                    "--exit-when-done", "--no-zenoh",
                                                    "--summary", str(procs.workdir / f"s{i}.json")])
        for p in aps.values():
            assert wait_exit(p, 180) == 0
        for i in instances:
            s = json.loads((procs.workdir / f"s{i}.json").read_text())
            assert s["sysid"] == i + 1
            assert s["flight_steps"] == 12500
            assert s["iae_m_s"] == expected
            assert s["hil_link"]["rx_foreign"] == 0 and s["hil_link"]["rx_rejected"] == 0
            assert "autopilot connected from 127.0.0.1" in procs.log(f"sitl-{i}")
