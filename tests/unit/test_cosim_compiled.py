"""The compiled flight (gcs_tools.research.cosim_compiled) against the Python one (cosim.run_cosim):
the same plant, controller and wire functions, compiled unchanged, give the same flight to the bit;
anything the compiled loop does not cover or meets (a fault, a non-finite value) is flown in Python.

The suite runs campaigns in Python (tests/conftest.py sets MARSCOAX_JIT=0); this module compiles
once (tens of seconds on a cold cache, ~1 s warm) and checks the compiled path explicitly.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("numba")

from autopilot.control.controller import ControllerConfig, control_step  # noqa: E402
from autopilot.guidance.reference import CircleReference, H3Reference  # noqa: E402
from gcs_tools.research import jit  # noqa: E402
from gcs_tools.research.campaign.flight import fly_row  # noqa: E402
from gcs_tools.research.campaign.spec import parse_spec  # noqa: E402
from gcs_tools.research.cosim import CosimConfig, run_cosim  # noqa: E402
from gcs_tools.research.cosim_compiled import flight_loop, run_compiled, unsupported  # noqa: E402
from gcs_tools.research.wire_codec import f32, wire_command_codec, wire_state_codec, wire_state_values  # noqa: E402
from marscoax_base.frames import wrap_pi  # noqa: E402
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust  # noqa: E402
from sitl.plant import rk4_core  # noqa: E402

P = ControllerConfig.preset
SCALARS = ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "max_abs_phi_deg", "max_abs_theta_deg",
           "u1_min_mps2", "u1_max_mps2", "fault_count", "saturated_steps", "final_state")
ARRAYS = ("t_s", "pos_enu_m", "vel_enu_mps", "ref_enu_m", "euler_rad", "u", "gust_enu_mps2", "lumped_w_true_enu_mps2")


def _cfg(controller: ControllerConfig, gust: object, duration_s: float = 8.0) -> CosimConfig:
    return CosimConfig(duration_s=duration_s, controller=controller, gust=gust, state_codec=wire_state_codec,
                       command_codec=wire_command_codec, keep_records=False)


def _assert_same(a: object, b: object) -> None:
    for f in SCALARS:
        assert getattr(a, f) == getattr(b, f), f
    for f in ARRAYS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


@pytest.mark.parametrize(("controller", "gust", "reference"), [
    (P("paper"), SinusoidalGust(), H3Reference()),
    (P("tuned"), StochasticMarsGust(seed=5), H3Reference()),
    (P("paper_h1"), NoGust(), CircleReference()),
    (replace(P("paper"), tau_derivs="extension", observer_kind="neso", observer_substeps=2), SinusoidalGust(),
     CircleReference()),
    (replace(P("paper"), chain_source="truth", tau_derivs="numeric", max_tilt_deg=20.0), StochasticMarsGust(seed=1),
     H3Reference()),
])
def test_compiled_flight_is_the_python_flight_bit_for_bit(controller: ControllerConfig, gust: object,
                                                          reference: object) -> None:
    cfg = _cfg(controller, gust)
    compiled = run_compiled(cfg, reference)  # type: ignore[arg-type]
    assert compiled is not None
    _assert_same(run_cosim(cfg, reference), compiled)  # type: ignore[arg-type]


def test_the_compiled_functions_are_the_same_code() -> None:
    """One implementation: the compiled plant and controller step run the very code objects the
    processes run in Python (jit.compiled rebinds globals, it does not restate anything)."""
    for fn in (rk4_core, control_step, wire_state_values, flight_loop):
        assert jit.compiled(fn).py_func.__code__ is fn.__code__


def test_a_faulting_flight_leaves_the_compiled_path_for_the_python_one() -> None:
    cfg = _cfg(replace(P("paper"), u1_max_mps2=5.0, u2u3_max_radps2=3.0), StochasticMarsGust(seed=3), 10.0)
    assert run_cosim(cfg, CircleReference()).fault_count > 0
    assert run_compiled(cfg, CircleReference()) is None
    # a shipped-spec row whose controller flags faults (h3_stochastic_gusts, preset paper, seed 82:
    # tau_z + g <= 0 on a step, which the controller counts and flies through) is the Python row
    spec = parse_spec({"experiment": "h3", "gust": "stochastic", "seed": 82,
                       "axes": {"preset": {"values": ["paper"]}}})
    a = fly_row(spec.row(0), compiled=False)
    b = fly_row(spec.row(0), compiled=True)
    assert not a.pop("compiled") and b.pop("compiled")
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b and a["fault_count"] > 0


def test_flights_the_loop_does_not_cover_are_refused() -> None:
    assert unsupported(_cfg(P("mission"), NoGust()), H3Reference()) is not None  # envelope on
    assert unsupported(replace(_cfg(P("paper"), NoGust()), keep_records=True), H3Reference()) is not None
    assert unsupported(replace(_cfg(P("paper"), NoGust()), state_codec=lambda s, t: s), H3Reference()) is not None
    assert unsupported(_cfg(P("paper"), NoGust()), H3Reference()) is None


def test_campaign_rows_compiled_equal_python_rows_with_dispersions() -> None:
    spec = parse_spec({"experiment": "h3", "gust": "stochastic", "duration_s": 6.0, "seed": 11,
                       "axes": {"mass_scale": {"values": [1.0, 1.15]}, "inertia_scale": {"values": [0.9]},
                                "drag_scale": {"values": [1.2]}, "feso_scale": {"values": [0.8]},
                                "controller_scale": {"values": [1.1]}}})
    for i in range(spec.n_flights()):
        a = fly_row(spec.row(i), compiled=False)
        b = fly_row(spec.row(i), compiled=True)
        assert not a.pop("compiled") and b.pop("compiled")
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b and a["error"] is None


def test_compiled_wire_and_remainder_stand_ins_are_exact() -> None:
    rng = random.Random(7)
    enc = jit.compiled(wire_state_values)
    for _ in range(2000):
        s = tuple(rng.uniform(-4.0, 4.0) * 10 ** rng.randint(-6, 3) for _ in range(12))
        assert enc(s) == wire_state_values(s)
    wrap = jit.compiled(wrap_pi)
    for x in [rng.uniform(-1e4, 1e4) for _ in range(2000)] + [math.pi, -math.pi, 3 * math.pi, 0.0, -0.0, 1e300]:
        assert wrap(x) == wrap_pi(x) and math.copysign(1.0, wrap(x)) == math.copysign(1.0, wrap_pi(x))
    cast = jit.compiled(f32)
    for x in (1e-46, 3.4028235e38, -2.5e-39, 0.1):
        assert cast(x) == f32(x)
    for x in (3.5e38, -1e39):
        with pytest.raises(OverflowError):
            f32(x)
        with pytest.raises(OverflowError):
            cast(x)
