"""gcs_tools.research.paper_experiments and `marscoax reproduce`."""

from __future__ import annotations

import json
import math
from dataclasses import fields

import pytest

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.guidance.reference import H3Reference
from gcs_tools.research import paper_experiments as pe
from gcs_tools.research.cosim import CosimConfig, run_cosim

H5_FIELDS = ("pos_l_lin", "pos_l_frac", "alt_l_lin", "alt_l_frac")


@pytest.mark.parametrize("factor", [0.6, 1.4])
def test_scale_feso_changes_exactly_the_table_h5_parameters(factor: float) -> None:
    base = ControllerConfig.preset("paper")
    scaled = pe.scale_feso(base, factor)
    for f in fields(ControllerConfig):
        old, new = getattr(base, f.name), getattr(scaled, f.name)
        if f.name in ("pos_l_lin", "alt_l_lin"):  # l_i1 ~ omega^i (bandwidth rule)
            assert new == pytest.approx(tuple(v * factor ** (i + 1) for i, v in enumerate(old)))
        elif f.name in ("pos_l_frac", "alt_l_frac"):
            assert new == pytest.approx(tuple(v * factor for v in old))
        else:
            assert new == old, f.name
    # printed l_41 = 2500 stays 4 omega^4, l_51 = omega^5 with omega = 5 factor
    w = 5.0 * factor
    assert scaled.pos_l_lin[3] == pytest.approx(4.0 * w ** 4)
    assert scaled.pos_l_lin[4] == pytest.approx(w ** 5)
    assert scaled.alt_l_lin == pytest.approx((5 * w, 10 * w ** 2, 10 * w ** 3))


@pytest.mark.parametrize("factor", [0.8, 1.2])
def test_scale_controller_changes_exactly_the_table_h6_parameters(factor: float) -> None:
    base = ControllerConfig.preset("paper")
    scaled = pe.scale_controller(base, factor)
    changed = {f.name for f in fields(ControllerConfig)
               if getattr(base, f.name) != getattr(scaled, f.name)}
    assert changed == {"c1", "c2", "c3", "k5", "k_s", "c_z1", "k_z_gain", "k_sz"}
    for name in changed:
        assert getattr(scaled, name) == pytest.approx(factor * getattr(base, name))


def test_h2_numbers_finite_and_feso_does_not_beat_linear_eso() -> None:
    for u in ("zero", "pd"):
        r = pe.h2(u, t_end_s=6.0, neso_sweep=False)
        obs = r["observers"]
        for o in obs.values():
            assert all(math.isfinite(v) and v >= 0 for v in o.values())
        # measured (robust to u, dt 1 ms): the fractional terms raise the steady error ~15 %
        assert obs["leso"]["rms_err_after_1s"] < obs["feso"]["rms_err_after_1s"]
        assert r["feso_beats_leso"] is False


def test_h2_input_cancels_from_the_error_dynamics() -> None:
    a = pe.h2("zero", t_end_s=5.0, neso_sweep=False)["observers"]
    b = pe.h2("sine", t_end_s=5.0, neso_sweep=False)["observers"]
    for k in a:
        assert b[k]["rms_err_after_1s"] == pytest.approx(a[k]["rms_err_after_1s"], rel=0.05)


def test_fly_flies_the_controller_it_is_given_with_wire_numerics() -> None:
    cfg = CosimConfig(duration_s=4.0, **pe.WIRE)
    ref = H3Reference()
    ours = pe.fly(FlatnessController, ref, cfg)
    exact = run_cosim(CosimConfig(duration_s=4.0), ref)
    wire = run_cosim(cfg, ref)
    assert ours["iae_m_s"] == wire.iae_m_s
    # float32 on the wire changes the numbers a little, never much
    assert ours["iae_m_s"] != exact.iae_m_s
    assert ours["iae_m_s"] == pytest.approx(exact.iae_m_s, rel=1e-3)
    pid = pe.fly(lambda _c: pe.PidFlatController(pe.PidConfig()), ref, cfg)
    assert math.isfinite(pid["iae_m_s"]) and pid["iae_m_s"] != ours["iae_m_s"]


def test_public_drops_private_entries() -> None:
    assert pe.public({"a": 1, "_b": 2, "c": {"_d": 3, "e": 4}}) == {"a": 1, "c": {"e": 4}}


def test_reproduce_h2_json(capsys: pytest.CaptureFixture[str]) -> None:
    from gcs_tools.cli import main

    assert main(["reproduce", "h2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"h2"}
    assert set(out["h2"]["observers"]) == {"feso", "leso", "neso"}


@pytest.mark.slow
def test_h3_and_pid_return_finite_numbers_with_paper_values() -> None:
    r = pe.h3("paper")
    assert r["paper_iae_m_s"] == 17.4885
    for k in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_abs_phi_deg",
              "max_abs_theta_deg", "u1_min_mps2", "u1_max_mps2"):
        assert math.isfinite(r[k])
    assert r["iae_m_s"] == pytest.approx(r["iae_x_m_s"] + r["iae_y_m_s"] + r["iae_z_m_s"])
    assert r["max_abs_phi_deg"] < 90 and r["max_abs_theta_deg"] < 90
    p = pe.pid("paper")
    for key in ("h3", "h5"):
        assert math.isfinite(p[key]["pid"]["iae_m_s"]) and p[key]["pid"]["iae_m_s"] > 0
    assert p["h3"]["proposed"]["iae_m_s"] == pytest.approx(r["iae_m_s"])


@pytest.mark.slow
def test_h4_reports_every_paper_row() -> None:
    r = pe.h4("paper")
    assert [row["factor"] for row in r["table_h5_feso"]] == [1.0, 0.6, 1.4]
    assert [row["factor"] for row in r["table_h6_controller"]] == [1.0, 0.8, 1.2]
    assert [row["paper_iae_m_s"] for row in r["table_h6_controller"]] == [17.4885, 30.9789, 15.1056]
    assert all(math.isfinite(row["iae_m_s"]) for row in r["table_h5_feso"] + r["table_h6_controller"])
