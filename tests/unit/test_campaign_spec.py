"""Campaign specs: expansion is a pure function of the spec and the row id; bad specs are refused
before any flight with a message naming the key, and nothing is written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs_tools.research.campaign.flight import fly_row, judge
from gcs_tools.research.campaign.spec import PassCriteria, SpecError, load_spec, parse_spec

ROOT = Path(__file__).resolve().parents[2]


def _spec(**extra: object) -> dict[str, object]:
    base: dict[str, object] = {"experiment": "h3", "gust": "stochastic",
                               "axes": {"preset": {"values": ["paper", "tuned"]}, "seed": {"range": [0, 5]}}}
    base.update(extra)
    return base


def test_grid_order_first_axis_outermost() -> None:
    spec = parse_spec(_spec())
    rows = spec.rows()
    assert spec.n_flights() == 10
    assert [(r["preset"], r["seed"]) for r in rows[:6]] == [
        ("paper", 0), ("paper", 1), ("paper", 2), ("paper", 3), ("paper", 4), ("tuned", 0)]
    assert [r["row_id"] for r in rows] == list(range(10))


def test_random_draws_depend_only_on_row_id() -> None:
    spec = parse_spec({"experiment": "h3", "repeat": 50,
                       "axes": {"mass_scale": {"random": {"distribution": "normal", "mean": 1.0, "std": 0.1,
                                                          "seed": 3}}}})
    full = spec.rows()
    assert spec.rows(limit=7) == full[:7]
    assert spec.row(33) == full[33]
    masses = [r["mass_scale"] for r in full]
    assert len(set(masses)) == 50 and 0.8 < sum(masses) / 50 < 1.2


@pytest.mark.parametrize(("data", "key"), [
    ({"experiment": "h9"}, "experiment"),
    (_spec(axes={"wind": {"values": [1]}}), "axes.wind"),
    (_spec(axes={"seed": {"values": ["x"]}}), "axes.seed.values"),
    (_spec(axes={"seed": {"range": [5, 5]}}), "axes.seed.range"),
    (_spec(axes={"feso_scale": {"values": []}}), "axes.feso_scale.values"),
    (_spec(axes={"feso_scale": {"values": [0.0]}}), "axes.feso_scale.values"),
    (_spec(axes={"feso_scale": {"range": [1, 3]}}), "axes.feso_scale.range"),
    (_spec(axes={"mass_scale": {"random": {"distribution": "cauchy"}}}), "axes.mass_scale.random.distribution"),
    (_spec(axes={"mass_scale": {"random": {"distribution": "uniform", "low": 2, "high": 1}}}),
     "axes.mass_scale.random.high"),
    (_spec(preset="nope"), "preset"),
    (_spec(repeat=0), "repeat"),
    (_spec(bogus=1), "bogus"),
    (_spec(**{"pass": {"max_tilt": 3}}), "pass.max_tilt"),
    (_spec(max_flights=9), "max_flights"),
    ({"experiment": "h3", "gust": "paper", "axes": {"seed": {"range": [0, 3]}}}, "gust"),
])
def test_bad_specs_name_their_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(SpecError) as exc:
        parse_spec(data)
    assert exc.value.key == key


def test_shipped_specs_parse() -> None:
    sizes = {p.stem: load_spec(p).n_flights() for p in sorted((ROOT / "campaigns").glob("*.toml"))}
    assert sizes == {"dispersions": 500, "h3_stochastic_gusts": 2000, "h4_sensitivity": 150}


def test_cli_refuses_a_bad_spec_before_writing_anything(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('experiment = "h3"\n[axes.seed]\nrange = [3, 1]\n')
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "campaign", "run", str(bad), "--out", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "axes.seed.range" in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


def test_a_failing_flight_is_a_row_not_a_dead_campaign() -> None:
    spec = parse_spec({"experiment": "h3", "duration_s": 2.0, "controller_scale": 1.0,
                       "axes": {"feso_scale": {"values": [1.0]}}})
    row = dict(spec.row(0), preset="no-such-preset")  # what a corrupted row would carry
    res = fly_row(row)
    assert res["error"] and res["diverged"]
    ok, reason = judge(res, PassCriteria())
    assert not ok and reason.startswith("error: ValueError")


def test_nominal_row_is_the_paper_flight() -> None:
    """A nominal h3 row flies exactly `reproduce h3` (same cosim, same wire numerics), over 5 s."""
    from dataclasses import replace

    from autopilot.control.controller import ControllerConfig
    from autopilot.guidance.reference import H3Reference
    from gcs_tools.research.cosim import CosimConfig, run_cosim
    from gcs_tools.research.paper_experiments import WIRE

    spec = parse_spec({"experiment": "h3", "gust": "paper", "duration_s": 5.0,
                       "axes": {"preset": {"values": ["paper"]}}})
    res = fly_row(spec.row(0))
    want = run_cosim(replace(CosimConfig(controller=ControllerConfig.preset("paper"), **WIRE), duration_s=5.0),
                     H3Reference())
    assert res["iae_m_s"] == want.iae_m_s


@pytest.mark.slow
def test_h4_spec_at_the_papers_five_points_equals_reproduce_h4() -> None:
    from gcs_tools.research import paper_experiments as pe

    spec = load_spec(ROOT / "campaigns" / "h4_sensitivity.toml")
    rows = {(r["feso_scale"], r["controller_scale"]): r for r in spec.rows()
            if r["gust"] == "paper" and r["seed"] == 0}
    h4 = pe.h4("paper")
    for entry in h4["table_h5_feso"]:
        assert fly_row(rows[(entry["factor"], 1.0)])["iae_m_s"] == entry["iae_m_s"]
    for entry in h4["table_h6_controller"]:
        assert fly_row(rows[(1.0, entry["factor"])])["iae_m_s"] == entry["iae_m_s"]


def test_rows_differing_only_in_an_irrelevant_seed_share_one_flight() -> None:
    from gcs_tools.research.campaign.flight import effective_key

    spec = load_spec(ROOT / "campaigns" / "h4_sensitivity.toml")
    rows = spec.rows()
    keys = {effective_key(r) for r in rows}
    assert len(rows) == 150 and len(keys) == 25 + 75


def test_tasks_are_chunks_and_one_gust_table_serves_its_flights() -> None:
    """Dask tasks carry up to CHUNK_MAX flights, at least CHUNKS_PER_SLOT per worker thread; a
    worker computes a stochastic gust's table once for the flights under that gust."""
    import numpy as np

    from gcs_tools.research.campaign.runner import CHUNK_MAX, chunk_size
    from gcs_tools.research.cosim_compiled import gust_table
    from sitl.gusts import StochasticMarsGust

    assert chunk_size(10, 2) == 1 and chunk_size(100, 2) == 12 and chunk_size(1000, 2) == CHUNK_MAX
    assert chunk_size(1000, 0) == CHUNK_MAX and chunk_size(3, 8) == 1
    a = gust_table(StochasticMarsGust(seed=3), 2.0)
    assert gust_table(StochasticMarsGust(seed=3), 2.0) is a
    b = gust_table(StochasticMarsGust(seed=4), 2.0)
    assert b is not a and np.array_equal(a, StochasticMarsGust(seed=3).table(2.0), equal_nan=True)
