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


def test_instance_10_whose_api_port_is_the_gcs_port_is_told_and_reached_on_its_own_link() -> None:
    """14540 + 10 = 14550: the one instance of 0..99 whose API port is the shared GCS port."""
    from gcs_tools.client.connection import instance_url

    shared = [n for n in range(wire.MAX_INSTANCE + 1) if wire.shared_api_port_warning(n) is not None]
    assert shared == [wire.GCS_PORT - wire.API_BASE_PORT] == [10]
    assert "14550" in wire.shared_api_port_warning(10) and "system 11" in wire.shared_api_port_warning(10)
    assert AutopilotConfig(instance=10).targets == (("127.0.0.1", wire.GCS_PORT),)   # sent there once
    # the ground tools' default link to it is its own ground port, not the port every vehicle reaches
    assert instance_url(10) == f"udpout:127.0.0.1:{wire.ground_port(10)}"
    assert instance_url(11) == f"udpin:0.0.0.0:{wire.api_port(11)}"


def test_statustext_chunks_follow_the_spec() -> None:
    from marscoax_base.wire import STATUSTEXT_LEN, statustext_chunks

    assert statustext_chunks("hello") == [b"hello"]
    assert statustext_chunks("x" * 50) == [b"x" * 50]
    assert statustext_chunks("x" * 100) == [b"x" * 50, b"x" * 50, b""]   # the last chunk holds a NUL
    assert [len(c) for c in statustext_chunks("y" * 120)] == [50, 50, 20]
    assert len(statustext_chunks("z" * (STATUSTEXT_LEN * 300))) == 256     # chunk_seq is a uint8
    assert statustext_chunks("é") == [b"?"]
