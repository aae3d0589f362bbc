"""The processes' compiled hot path (docs/design.md §4.1): the period loop the SITL compiles is
``advance`` to the bit, its twin and the controller step's twin are the Python functions to the bit,
and ``HotPath`` falls back to Python wherever the twin's answer could differ."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marscoax_base.airframe import AirframeParams
from marscoax_base.jit import HotPath
from sitl.ground import GroundParams
from sitl.gusts import SinusoidalGust
from sitl.plant import hover_state
from sitl.simulator import (
    World,
    advance,
    advance_sine,
    finite_period,
    sample_period_args,
    sine_period,
)

finite = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(z0=st.floats(min_value=-0.05, max_value=0.3), vz=st.floats(min_value=-3.0, max_value=1.0),
       u1=st.floats(min_value=0.0, max_value=8.0), torques=st.tuples(finite, finite, finite),
       first=st.integers(min_value=0, max_value=200_000), n=st.integers(min_value=1, max_value=8),
       ground=st.booleans(), amp=st.tuples(finite, finite, finite), seed=st.integers(0, 2**32 - 1))
def test_the_period_loop_is_advance_bit_for_bit(z0: float, vz: float, u1: float, torques: tuple[float, ...],
                                                first: int, n: int, ground: bool, amp: tuple[float, ...],
                                                seed: int) -> None:
    """Near and on the ground too: the loop stops at a contact, the ground is applied, it goes on."""
    rng = random.Random(seed)
    state = [rng.uniform(-2, 2), rng.uniform(-2, 2), z0, rng.uniform(-1, 1), rng.uniform(-1, 1), vz,
             rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3), rng.uniform(-1, 1),
             rng.uniform(-1, 1), rng.uniform(-1, 1)]
    gust = SinusoidalGust(amp_enu_mps2=amp, freq_enu_radps=(0.6, 0.5, 0.4))
    params = AirframeParams()
    gp = GroundParams() if ground else None
    u = (u1, *torques)
    want = advance(list(state), u, first, n, 1000, params, gust, gp)
    got = advance_sine(list(state), u, first, n, 1000, params, gust, gp, sine_period)
    assert got == want


@pytest.fixture(scope="module")
def jit_on() -> None:
    pytest.importorskip("numba")
    mp = pytest.MonkeyPatch()
    mp.setenv("MARSCOAX_JIT", "1")
    yield
    mp.undo()


def test_the_compiled_period_is_the_python_one(jit_on: None) -> None:
    world = World(hover_state((3.0, 0.0, 1.0)), AirframeParams(), SinusoidalGust())
    hp = HotPath(sine_period, finite_period)
    hp.start(*sample_period_args(world))
    assert hp.wait(300), hp.status
    rng = random.Random(7)
    params = AirframeParams()
    for _ in range(300):
        state = [rng.uniform(-3, 3) for _ in range(12)]
        state[2] = rng.uniform(-0.05, 0.2)
        u = (rng.uniform(0, 8), rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1))
        first = rng.randrange(0, 10**6)
        gust = SinusoidalGust()
        for gp in (None, GroundParams()):
            want = advance(list(state), u, first, 4, 1000, params, gust, gp)
            assert advance_sine(list(state), u, first, 4, 1000, params, gust, gp, hp) == want
    assert hp.compiled_calls > 600 and hp.python_calls == 0


def _sqrt_of(x: float) -> float:
    return math.sqrt(x)  # CPython raises on x < 0; numba returns NaN


def test_hot_path_falls_back_where_the_twin_could_differ(jit_on: None) -> None:
    hp = HotPath(_sqrt_of, math.isfinite)
    assert hp(4.0) == 2.0 and hp.status == "python"   # before start: Python
    hp.start(9.0)
    assert hp.wait(120), hp.status
    assert hp(16.0) == 4.0 and hp.compiled_calls == 1
    with pytest.raises(ValueError):   # the twin's NaN is not kept: Python decides, and raises
        hp(-1.0)
    assert hp.python_calls == 1
    assert hp(25) == 5.0   # an int: numba's safe int -> float conversion, the twin answers
    assert hp.compiled_calls == 2
    with pytest.raises(TypeError):   # a type the twin cannot take: Python runs it (and raises)
        hp("25")
    assert hp.python_calls == 2
    assert len(hp._twin.signatures) == 1  # type: ignore[union-attr]   # nothing compiled on the caller
    rep = hp.report()
    assert rep["status"] == "compiled" and rep["ready_at_call"] == 2 and rep["calls"] == 5


def test_hot_path_is_off_without_the_compiler(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MARSCOAX_JIT", "0")
    hp = HotPath(_sqrt_of, math.isfinite)
    hp.start(1.0)
    assert hp.status == "off" and not hp.wait(0.1)
    assert hp(9.0) == 3.0 and hp.compiled_calls == 0


def test_the_norm_stand_in_is_cpythons_hypot(jit_on: None) -> None:
    """Compiled code takes norm2 as CPython's own hypot algorithm, not the libm's (which differs
    in the last bit on ~0.3 % of inputs): equal over the whole double range, zeros, subnormals,
    infinities and NaN included."""
    import numpy as np

    from marscoax_base import jit
    from marscoax_base.numeric import norm2

    twin = jit.compiled(norm2)
    rng = np.random.default_rng(3)
    pairs = rng.standard_normal((100_000, 2)) * np.exp(rng.uniform(-700.0, 700.0, (100_000, 2)))
    edge = [0.0, -0.0, 5e-324, 1e-310, 2.2250738585072014e-308, 1.0, 1.7e308, math.inf, -math.inf, math.nan]
    cases = pairs.tolist() + [[a, b] for a in edge for b in edge]
    for x, y in cases:
        want = math.hypot(x, y)
        got = twin(x, y)
        assert got == want or (math.isnan(got) and math.isnan(want)), (x, y, got, want)


def test_the_controller_twin_is_the_controller(jit_on: None) -> None:
    """control_step's twin through FlatnessController, 'mission' preset (the envelope on, with
    its norms), over the H.3 reference under the paper's gust: command and record to the bit."""
    from autopilot.control.controller import ControllerConfig, FlatnessController, control_step, usable_step
    from autopilot.guidance.reference import H3Reference
    from autopilot.records import VehicleState

    cfg = ControllerConfig.preset("mission")
    assert cfg.envelope == "on"
    ctrls = FlatnessController(cfg), FlatnessController(cfg)
    hp = HotPath(control_step, usable_step)
    ctrls[1].step_fn = hp
    hp.start(*ctrls[1].sample_step_args(0.004))
    assert hp.wait(300), hp.status
    worlds = [World(hover_state((3.0, 0.0, 1.0)), AirframeParams(), SinusoidalGust()) for _ in range(2)]
    ref = H3Reference()

    def state(w: World) -> VehicleState:
        s = w.state
        return VehicleState(t_s=w.t_us / 1e6, pos_enu_m=tuple(s[0:3]), vel_enu_mps=tuple(s[3:6]),
                            euler_rad=tuple(s[6:9]), euler_rate_radps=tuple(s[9:12]))

    for c, w in zip(ctrls, worlds, strict=True):
        c.reset(state(w))
    for k in range(12500):
        r = ref.sample(k / 250)
        us = [c.update(state(w), r, 0.004) for c, w in zip(ctrls, worlds, strict=True)]
        assert us[0] == us[1], k
        assert ctrls[0].record == ctrls[1].record, k
        for w, u in zip(worlds, us, strict=True):
            w.step(u, 4000, 1000)
    assert hp.compiled_calls == 12500 and hp.python_calls == 0
    assert ctrls[1].envelope_steps > 0 and ctrls[0].envelope_steps == ctrls[1].envelope_steps


def _in_fresh_process(script: str, cache: object) -> dict:
    """Run ``script`` in a new interpreter with compiling on, its numba cache under ``cache`` and
    none of this process's numba settings; the JSON object its last line prints."""
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "MARSCOAX_JIT": "1", "MARSCOAX_NUMBA_CACHE": str(cache)}
    env.pop("NUMBA_OPT", None)
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


_TWO_ROOTS = """
import json, sys, threading
import numba  # imported first, as a test or a campaign may: numba then sees NUMBA_OPT change
from marscoax_base.frames import wrap_pi
from marscoax_base.jit import HotPath, cache_dir
from marscoax_base.numeric import clamp_int
paths = [HotPath(wrap_pi, lambda r: True), HotPath(clamp_int, lambda r: True)]
paths[0].start(4.0)
paths[1].start(2.6, 0, 5)
ok = [p.wait(120) for p in paths]
print(json.dumps({"ok": ok, "dirs": [str(cache_dir(wrap_pi)), str(cache_dir(clamp_int))],
                  "hits": [sum(p._twin.stats.cache_hits.values()) for p in paths]}))
"""


def test_each_compiled_root_caches_where_a_process_of_its_own_finds_it(tmp_path, jit_on: None) -> None:
    """Two roots built at once in one process (as a test or the benchmark builds the plant's and the
    controller's twins) each land in their own root's cache directory, nothing in the source tree,
    so a process compiling one of them (the SITL, the autopilot) loads it instead of compiling."""
    from pathlib import Path

    first, second = (_in_fresh_process(_TWO_ROOTS, tmp_path) for _ in range(2))
    assert first["ok"] == [True, True] and second["ok"] == [True, True]
    assert first["dirs"][0] != first["dirs"][1]
    for d, name in zip(first["dirs"], ("frames.wrap_pi", "numeric.clamp_int"), strict=True):
        assert list(Path(d).rglob(f"{name}-*.nbi")), (d, sorted(p.name for p in Path(d).rglob("*")))
    assert first["hits"] == [0, 0] and second["hits"] == [1, 1]   # compiled once, then loaded
    import marscoax_base

    tree = Path(marscoax_base.__file__).parent / "__pycache__"
    assert not list(tree.glob("frames.wrap_pi-*.nbi")) and not list(tree.glob("numeric.clamp_int-*.nbi"))


_LOAD_ONLY = """
import json
from marscoax_base.jit import HotPath, built_marker
from marscoax_base.numeric import clamp_int
out = {}
for name, build in (("cold_load_only", False), ("build", True), ("load_only", False)):
    p = HotPath(clamp_int, lambda r: True)
    if build:
        p.start(2.6, 0, 5)
        p.wait(300)
    else:
        p.load(2.6, 0, 5)
    out[name] = {"status": p.status, "answer": p(2.6, 0, 5), "compiled_calls": p.compiled_calls,
                 "marker": built_marker(clamp_int).exists()}
print(json.dumps(out))
"""


def test_a_process_that_may_not_build_only_loads_what_was_built(tmp_path, jit_on: None) -> None:
    """``load`` (the processes without --jit-build): nothing in the cache leaves ``fn``
    serving, never a compile on the flight's time; once a build left its marker, the twin serves."""
    out = _in_fresh_process(_LOAD_ONLY, tmp_path)
    assert out["cold_load_only"] == {"status": "not built", "answer": 3, "compiled_calls": 0, "marker": False}
    assert out["build"] == {"status": "compiled", "answer": 3, "compiled_calls": 1, "marker": True}
    assert out["load_only"] == {"status": "compiled", "answer": 3, "compiled_calls": 1, "marker": True}
