"""The take-off's ground-contact test (autopilot.control.ground_contact), on its own."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control.ground_contact import GroundContactConfig, TakeoffContact

G = 3.71


def _started(z0: float = 0.0, on_ground: bool = True, **kw: float) -> TakeoffContact:
    tc = TakeoffContact(GroundContactConfig(**kw))
    tc.start(z0, on_ground)
    return tc


def test_at_rest_on_the_legs_with_too_little_thrust_is_contact() -> None:
    tc = _started()
    assert tc.on_legs(0.0, 0.0, 0.0, 0.0, 0.9 * G, 0.0, 0.0)
    assert tc.contact_steps == 1


def test_thrust_that_lifts_the_vehicle_is_not_contact() -> None:
    tc = _started()
    assert not tc.on_legs(0.0, 0.0, 0.0, 0.0, 1.01 * G, 0.0, 0.0)
    # the same thrust tilted by 30 deg no longer lifts it
    assert tc.on_legs(0.0, 0.0, math.radians(30.0), 0.0, 1.01 * G, 0.0, 0.0)


def test_height_and_speed_bounds_scale_with_the_sources_uncertainty() -> None:
    tc = _started(sigma_k=2.0, floor=1e-3)
    # on the truth (sd 0) a centimetre up is in the air
    assert not tc.on_legs(0.01, 0.0, 0.0, 0.0, 0.5 * G, 0.0, 0.0)
    # with a 1 cm height sd it may be the legs; 2.5 cm is beyond 2 sd + floor
    assert tc.on_legs(0.01, 0.0, 0.0, 0.0, 0.5 * G, 0.01, 0.0)
    assert not tc.on_legs(0.025, 0.0, 0.0, 0.0, 0.5 * G, 0.01, 0.0)
    # moving vertically faster than 2 sd + floor: not resting
    assert not tc.on_legs(0.0, 0.05, 0.0, 0.0, 0.5 * G, 0.0, 0.02)
    assert tc.on_legs(0.0, 0.03, 0.0, 0.0, 0.5 * G, 0.0, 0.02)


def test_airborne_latches_for_the_flight_and_a_new_take_off_rearms() -> None:
    tc = _started(z0=1.5, airborne_m=0.2)   # height counted from the take-off point
    assert tc.on_legs(1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not tc.on_legs(1.71, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not tc.active
    assert not tc.on_legs(1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # back down: no longer tested
    tc.start(1.5, True)
    assert tc.on_legs(1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_a_flight_that_starts_in_the_air_or_disabled_is_never_tested() -> None:
    assert not _started(on_ground=False).on_legs(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not _started(enabled=False).on_legs(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@settings(max_examples=300, deadline=None)
@given(h=st.floats(-1.0, 5.0), vz=st.floats(-5.0, 5.0), phi=st.floats(-1.5, 1.5), theta=st.floats(-1.5, 1.5),
       u1=st.floats(0.0, 20.0), sd_z=st.floats(0.0, 1.0), sd_vz=st.floats(0.0, 1.0))
def test_contact_only_where_every_condition_holds(h, vz, phi, theta, u1, sd_z, sd_vz) -> None:
    """Over the valid inputs: contact iff within the bounds and the thrust cannot lift, and never
    once the vehicle was airborne."""
    c = GroundContactConfig()
    tc = _started()
    got = tc.on_legs(h, vz, phi, theta, u1, sd_z, sd_vz)
    if h > c.airborne_m:
        assert not got and not tc.active
        return
    expect = (h <= c.sigma_k * sd_z + c.floor and abs(vz) <= c.sigma_k * sd_vz + c.floor
              and u1 * math.cos(phi) * math.cos(theta) < G)
    assert got == expect


@pytest.mark.parametrize("bad", [math.nan])
def test_non_finite_inputs_are_not_contact(bad: float) -> None:
    tc = _started()
    assert not tc.on_legs(bad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not tc.on_legs(0.0, bad, 0.0, 0.0, 0.0, 0.0, 0.0)
