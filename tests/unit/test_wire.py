"""marscoax_base.wire: the one home of ports, ids and lockstep bits (design §1, §5)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.ap_config import AutopilotConfig
from marscoax_base import wire
from sitl.sim_config import SimConfig


def test_ports_and_ids_are_the_published_ones() -> None:
    # user-facing contract: these numbers must never change (PX4's port families)
    assert (wire.hil_port(3), wire.ground_port(3), wire.api_port(3), wire.zenoh_port(3)) == (
        4563, 18573, 14543, 7453)
    assert wire.GCS_PORT == 14550 and wire.sysid_of(0) == 1


def test_ids_and_flags_match_mavlink() -> None:
    assert wire.AUTOPILOT_COMPONENT_ID == mavlink2.MAV_COMP_ID_AUTOPILOT1
    assert wire.GCS_COMPONENT_ID == mavlink2.MAV_COMP_ID_MISSIONPLANNER
    assert wire.ACTUATOR_ARMED_FLAG == mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert wire.SIM_COMPONENT_ID not in (wire.AUTOPILOT_COMPONENT_ID, wire.GCS_COMPONENT_ID)


def test_both_processes_derive_their_addresses_from_the_wire_contract() -> None:
    sim, ap = SimConfig(instance=7), AutopilotConfig(instance=7)
    assert sim.hil_port == ap.sim_addr[1] == wire.hil_port(7)
    assert sim.sysid == ap.sysid == wire.sysid_of(7)
    assert ap.ground_addr == ("127.0.0.1", wire.ground_port(7))
    assert ap.targets == (("127.0.0.1", wire.GCS_PORT), ("127.0.0.1", wire.api_port(7)))
