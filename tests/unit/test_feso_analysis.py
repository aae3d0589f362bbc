"""Convergence analysis of the FESO gains (gcs_tools.research.feso_analysis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.feso import (
    TABLE_H2_ALPHA,
    TABLE_H2_L_FRAC,
    TABLE_H2_L_LIN,
    TABLE_H3_L_FRAC,
    TABLE_H3_L_LIN,
    h1_position_gains,
)
from gcs_tools.research import feso_analysis as fa


def test_routh_count_agrees_with_numpy_roots() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        deg = int(rng.integers(2, 7))
        coeffs = [1.0, *rng.uniform(-2.0, 5.0, deg)]
        rhp = int(np.sum(np.roots(coeffs).real > 0))
        if np.min(np.abs(np.roots(coeffs).real)) < 1e-6:
            continue  # marginal cases are outside Routh's strict count
        assert fa.rhp_root_count(coeffs) == rhp


@pytest.mark.parametrize("alpha", [0.3, 0.5, 0.8, 1.0])
def test_describing_function_matches_quadrature(alpha: float) -> None:
    th = np.linspace(0.0, 2.0 * math.pi, 200_001)
    amp = 0.37
    y = np.sign(np.sin(th)) * np.abs(amp * np.sin(th)) ** alpha
    n_num = np.trapezoid(y * np.sin(th), th) / (math.pi * amp)
    assert n_num == pytest.approx(fa.describing_function_coefficient(alpha) * amp ** (alpha - 1),
                                  rel=1e-4)


def test_paper_gains_linear_part_hurwitz_but_position_limit_polynomial_is_not() -> None:
    assert fa.is_hurwitz([1.0, *TABLE_H2_L_LIN])
    assert fa.is_hurwitz([1.0, *TABLE_H3_L_LIN])
    assert fa.rhp_root_count(TABLE_H2_L_FRAC) == 2
    assert fa.is_hurwitz(TABLE_H3_L_FRAC)
    k = fa.critical_gain(TABLE_H2_L_LIN, TABLE_H2_L_FRAC)
    assert k is not None
    assert fa.is_hurwitz(fa.loop_polynomial(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, 0.99 * k))
    assert not fa.is_hurwitz(fa.loop_polynomial(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, 1.01 * k))
    assert fa.critical_gain(TABLE_H3_L_LIN, TABLE_H3_L_FRAC) is None


def test_harmonic_balance_predicts_the_simulated_limit_cycle() -> None:
    (cycle,) = fa.harmonic_balance(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, TABLE_H2_ALPHA)
    sim = fa.simulate_error(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, TABLE_H2_ALPHA, dt_s=0.001,
                            t_end_s=40.0)
    # the FFT bin width over the 10 s window is 0.63 rad/s
    assert sim["e1_dominant_omega_radps"] == pytest.approx(cycle.omega_radps, abs=0.65)
    assert sim["e1_ss_max"] == pytest.approx(cycle.e1_amplitude, rel=0.25)
    assert sim["e_last_ss_max"] == pytest.approx(cycle.e_last_amplitude, rel=0.25)
    # and it is a continuous-time property, not discretisation chatter
    fine = fa.simulate_error(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, TABLE_H2_ALPHA, dt_s=0.001,
                             substeps=10, t_end_s=40.0)
    assert fine["e_last_ss_max"] == pytest.approx(sim["e_last_ss_max"], rel=0.1)


def test_linear_eso_and_a_proportional_feso_settle_to_zero() -> None:
    lin = h1_position_gains(5.0)
    frac = [0.06 * v for v in lin]
    assert fa.unstable_gain_band(lin, frac) is None
    leso = fa.simulate_error(lin, frac, 0.5, dt_s=0.004, t_end_s=20.0, kind="leso")
    feso = fa.simulate_error(lin, frac, 0.5, dt_s=0.001, substeps=10, t_end_s=20.0)
    assert leso["e_last_ss_max"] < 1e-6
    assert feso["e_last_ss_max"] < 1e-4
    paper = fa.simulate_error(TABLE_H2_L_LIN, TABLE_H2_L_FRAC, 0.5, dt_s=0.004, t_end_s=20.0)
    assert paper["e_last_ss_max"] > 100 * feso["e_last_ss_max"]


def test_h1_rule_with_paper_fractional_gains_still_unstable_band() -> None:
    band = fa.unstable_gain_band(h1_position_gains(5.0), TABLE_H2_L_FRAC)
    assert band is not None and band[1] == pytest.approx(1e8)
