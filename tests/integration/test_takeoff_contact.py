"""Take-off in the paper's gusts on the estimate: no run-away after a gust tips the vehicle back
onto its legs (autopilot.control.ground_contact, design §3.9).

Sensor seeds 1 and 16 of the demo mission ran away at take-off on the estimate (IAE 232 and
516 m s, tens of metres off the reference, README "Navigation"): a gust tipped the vehicle at
~43 deg back onto its legs half a second into the climb, the legs levelled it, the observers
learnt the ground's reaction as a disturbance, and the vehicle lifted off again with torques of
80-200 rad/s^2. In process (the two-process flight's IAE bit for bit: test_lockstep_repro.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from autopilot.control.ground_contact import GroundContactConfig
from gcs_tools.research.mission_cosim import fly_mission_file

pytestmark = pytest.mark.slow
DEMO_PLAN = Path(__file__).resolve().parents[2] / "missions" / "takeoff_spiral_cruise_land.plan"


def _fly(seed: int, **kw):
    return fly_mission_file(DEMO_PLAN, seed=seed, state_source="estimate", **kw).summary


@pytest.mark.parametrize("seed", [1, 16])
def test_gust_tipped_take_off_flies_the_mission(seed: int) -> None:
    s = _fly(seed)
    assert s["ground_contact_steps"] > 0           # the legs held it at some step of the climb
    assert s["iae_m_s"] < 20.0, s["iae_m_s"]       # the median of seeds 0-17 is ~9 m s
    assert s["max_tilt_deg"] < 66.0                # the envelope's 65 deg, not a flip
    assert s["touchdowns"] == 1
    x, y, _z = s["final_pos_enu_m"]
    assert math.hypot(x, y) < 0.5                  # the mission lands at home


def test_without_the_rule_the_same_take_off_runs_away() -> None:
    """The rule is what removes the run-away (if this starts failing, the run-away has gone by
    other means: re-measure the seeds and revisit the rule and README "Navigation")."""
    s = _fly(1, ground_contact=GroundContactConfig(enabled=False))
    assert s["ground_contact_steps"] == 0
    assert s["iae_m_s"] > 100.0, s["iae_m_s"]
