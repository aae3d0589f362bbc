"""FlatnessController: presets, records, signs, bad input, set_config."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from autopilot.control import feso as fe
from autopilot.control.controller import (
    FAULT_NONFINITE_REF,
    FAULT_NONFINITE_STATE,
    FAULT_THRUST_NONPOSITIVE,
    FAULT_TILT_90,
    ControllerConfig,
    FlatnessController,
)
from autopilot.records import Reference, VehicleState
from marscoax_base.controller_record import ControllerRecord

HOVER = VehicleState(0.0, (3.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
HOLD = Reference.hold(0.0, (3.0, 0.0, 1.0))
DT = 1.0 / 250.0


def _ctrl(cfg: ControllerConfig | None = None) -> FlatnessController:
    c = FlatnessController(cfg or ControllerConfig.preset("paper"))
    c.reset(HOVER)
    return c


def _finite(u: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in u)


def test_presets() -> None:
    paper = ControllerConfig.preset("paper")
    assert paper.pos_l_lin == (25.0, 250.0, 1250.0, 2500.0, 3125.0)
    assert paper.pos_l_frac == (1.5, 2.5, 3.5, 4.5, 5.5) and paper.pos_alpha == 0.5
    assert (paper.c1, paper.c2, paper.c3, paper.k5, paper.k_s, paper.gamma) == (0.5, 1.0, 2.0, 5, 5, 0.6)
    assert (paper.c_z1, paper.k_z_gain, paper.k_sz, paper.gamma_z) == (2.0, 5, 2, 0.5)
    assert (paper.c_psi1, paper.c_psi2, paper.k_s_psi, paper.gamma_psi) == (0.5, 1.0, 0.1, 0.1)
    assert ControllerConfig.preset("paper_h1").pos_l_lin[3] == 3125.0
    tuned = ControllerConfig.preset("tuned")
    observer_fields = {"pos_l_lin", "pos_l_frac", "alt_l_lin", "alt_l_frac"}
    for name in ControllerConfig.__dataclass_fields__:
        if name not in observer_fields:
            assert getattr(tuned, name) == getattr(paper, name), name
    assert fe.is_hurwitz(tuned.pos_l_lin) and fe.is_hurwitz(tuned.alt_l_lin)
    with pytest.raises(ValueError):
        ControllerConfig(tau_derivs="magic")


def test_hover_hold_commands_hover() -> None:
    c = _ctrl()
    u = c.update(HOVER, HOLD, DT)
    assert u == pytest.approx((3.71, 0.0, 0.0, 0.0), abs=1e-12)
    rec = c.record
    assert rec.fault == 0.0 and rec.thrust_T_mps2 == pytest.approx(3.71)


def test_record_fields_are_fixed_and_consistent() -> None:
    c = _ctrl()
    c.update(HOVER, HOLD, DT)
    rec = c.record
    assert len(ControllerRecord.FIELDS) == len(rec.as_tuple()) == len(set(ControllerRecord.FIELDS))
    assert ControllerRecord.FIELDS[0] == "t_s" and ControllerRecord.FIELDS[-4:] == ("u1", "u2", "u3", "u4")
    assert list(rec.as_dict().values()) == list(rec.as_tuple())


def test_sign_conventions_east_and_north_errors() -> None:
    c = _ctrl()
    east = Reference.hold(0.0, (4.0, 0.0, 1.0))
    u = c.update(HOVER, east, DT)
    assert u[2] > 0.0 and abs(u[1]) < 1e-9  # pitch up (theta > 0) accelerates +x (A1)
    c = _ctrl()
    north = Reference.hold(0.0, (3.0, 1.0, 1.0))
    u = c.update(HOVER, north, DT)
    assert u[1] < 0.0 and abs(u[2]) < 1e-9  # negative roll accelerates +y
    c = _ctrl()
    up = Reference.hold(0.0, (3.0, 0.0, 2.0))
    assert c.update(HOVER, up, DT)[0] > 3.71


@pytest.mark.parametrize("state,code", [
    (replace(HOVER, pos_enu_m=(math.nan, 0.0, 1.0)), FAULT_NONFINITE_STATE),
    (replace(HOVER, euler_rate_radps=(0.0, math.inf, 0.0)), FAULT_NONFINITE_STATE),
    (replace(HOVER, euler_rad=(0.0, math.pi / 2, 0.0)), FAULT_TILT_90),
    (replace(HOVER, euler_rad=(-2.0, 0.0, 0.0)), FAULT_TILT_90),
])
def test_bad_state_gives_finite_safe_command(state: VehicleState, code: int) -> None:
    c = _ctrl()
    c.update(HOVER, HOLD, DT)
    xh = c.record.px1_hat
    u = c.update(state, HOLD, DT)
    assert _finite(u)
    assert c.record.fault == 1.0 and int(c.record.fault_code) & code
    assert c.fault_count == 1
    if code == FAULT_TILT_90:
        assert u[0] == ControllerConfig().u1_min_mps2 or u[0] > 0
    # the observers were not advanced with the bad sample
    c.update(HOVER, HOLD, DT)
    assert c.record.px1_hat == pytest.approx(xh, abs=1e-9)


def test_bad_reference_and_nonpositive_thrust() -> None:
    c = _ctrl()
    bad = Reference(0.0, (math.nan, 0, 0, 0, 0), (0, 0, 0, 0, 0), (1, 0, 0))
    u = c.update(HOVER, bad, DT)
    assert _finite(u) and int(c.record.fault_code) & FAULT_NONFINITE_REF
    c = _ctrl()
    dive = Reference(0.0, (3.0, 0, 0, 0, 0), (0, 0, 0, 0, 0), (1.0, 0.0, -50.0))
    u = c.update(HOVER, dive, DT)
    assert _finite(u) and u[0] == pytest.approx(ControllerConfig().u1_min_mps2)
    assert int(c.record.fault_code) & FAULT_THRUST_NONPOSITIVE and c.record.sat_u1 == 1.0


def test_saturation_limits_hold() -> None:
    cfg = replace(ControllerConfig(), u2u3_max_radps2=1.0, u1_max_mps2=4.0)
    c = _ctrl(cfg)
    far = Reference.hold(0.0, (30.0, -20.0, 9.0))
    u = c.update(HOVER, far, DT)
    assert abs(u[1]) <= 1.0 and abs(u[2]) <= 1.0 and u[0] <= 4.0
    assert c.record.sat_u2 == 1.0 or c.record.sat_u3 == 1.0


def test_set_config_keeps_observer_state() -> None:
    c = _ctrl()
    moving = VehicleState(0.0, (3.1, 0.05, 1.02), (0.2, -0.1, 0.05), (0.05, -0.03, 0.0), (0.1, 0.0, 0.0))
    for _ in range(10):
        c.update(moving, HOLD, DT)
    c.update(moving, HOLD, DT)
    before = (c.record.px2_hat, c.record.px5_hat, c.record.z3_hat)
    c2 = _ctrl()
    for _ in range(11):
        c2.update(moving, HOLD, DT)
    c.set_config(ControllerConfig.preset("tuned"))
    c.update(moving, HOLD, DT)
    c2.update(moving, HOLD, DT)
    # same estimates entering the step (recorded), different gains afterwards
    assert (c.record.px2_hat, c.record.px5_hat, c.record.z3_hat) == (
        c2.record.px2_hat, c2.record.px5_hat, c2.record.z3_hat)
    assert before != (c.record.px2_hat, c.record.px5_hat, c.record.z3_hat)
    c.update(moving, HOLD, DT)
    c2.update(moving, HOLD, DT)
    assert c.record.px5_hat != c2.record.px5_hat
