"""Issue 13 finding 2: every mission the validator accepts is flyable (Hypothesis).

Random missions (every supported command and frame, parameters drawn with their edge values:
0, tiny, negative, NaN, the limits) are kept when :func:`validate_mission` accepts them, then
flown in process through the real :class:`Navigator` by a vehicle that follows the reference:
no exception, every reference sample finite, from the mission's start and from every item
(the ``set_current`` / ``MISSION_START first`` entry). On the old code this failed at once
with ``ValueError: radius must be positive`` (a NAV_LOITER_TURNS radius like 1e-17 m or 0.04 m
was accepted, then ``_spiral_legs`` built a zero-radius circle).
"""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.guidance.mission import Cmd, Frame, MissionLimits, item_at_enu, validate_mission
from autopilot.guidance.navigator import FlightMode, Navigator, NavigatorConfig
from autopilot.records import MissionItem
from marscoax_base.geo import JEZERO_HOME

LIMITS = MissionLimits(max_alt_m=25.0, max_distance_m=40.0)
EDGE = st.sampled_from([0.0, 1e-300, 1e-17, 0.04, 0.3, 0.49, 0.5, 0.5000001, 1.0, 3.0, 49.9, 50.0,
                        -1e-17, -0.04, -0.5, -3.0, -50.0, math.nan, -1.0, -2.0, 2.0, 20.0])
PARAM = st.one_of(EDGE, st.floats(-60.0, 60.0, allow_nan=False))
POS = st.tuples(st.floats(-25.0, 25.0), st.floats(-25.0, 25.0), st.floats(0.0, 25.0))
POS_FRAMES = [Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT_INT, Frame.LOCAL_NED,
              Frame.GLOBAL_TERRAIN_ALT]


@st.composite
def items(draw, seq: int) -> MissionItem:
    cmd = draw(st.one_of(st.just(Cmd.NAV_LOITER_TURNS), st.sampled_from(list(Cmd))))  # spirals twice as often
    params = (draw(PARAM), draw(PARAM), draw(PARAM), draw(PARAM))
    if cmd == Cmd.NAV_LOITER_TURNS and draw(st.booleans()):  # mostly in range: turns 0..3, any radius
        params = (draw(st.floats(1e-6, 3.0)), params[1], params[2], draw(st.sampled_from([0.0, math.nan])))
    if cmd in (Cmd.NAV_RETURN_TO_LAUNCH, Cmd.NAV_DELAY, Cmd.DO_CHANGE_SPEED):
        return MissionItem(seq=seq, frame=int(Frame.MISSION), command=int(cmd), param1=params[0],
                           param2=params[1], param3=params[2], param4=params[3])
    frame = draw(st.sampled_from(POS_FRAMES))
    pos = draw(POS)
    if cmd in (Cmd.NAV_TAKEOFF, Cmd.NAV_LAND) and draw(st.booleans()) and frame != Frame.LOCAL_NED:
        z = pos[2] + (JEZERO_HOME.alt_m if frame == Frame.GLOBAL else 0.0)
        return MissionItem(seq=seq, frame=int(frame), command=int(cmd), param1=params[0], param2=params[1],
                           param3=params[2], param4=params[3], x=0, y=0, z=z)   # "here"
    return item_at_enu(seq, cmd, pos, JEZERO_HOME, params, frame=frame)


@st.composite
def missions(draw) -> list[MissionItem]:
    n = draw(st.integers(1, 4))
    return [draw(items(i)) for i in range(n)]


def _fly(nav: Navigator, t0_s: float, pos: tuple[float, float, float], steps: int, dt_s: float) -> float:
    t = t0_s
    for _ in range(steps):
        t += dt_s
        ref = nav.update(t, pos, (0.0, 0.0, 0.0))
        vals = ref.x_m + ref.y_m + ref.z_m + ref.psi_rad
        assert all(math.isfinite(v) for v in vals), ref
        pos = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
        nav.pop_events()
        if nav.mode in (FlightMode.HOLD, FlightMode.IDLE) and t - t0_s > 1.0:
            break
    return t


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                   HealthCheck.too_slow])
@given(mission=missions(), start=POS)
def test_every_validator_accepted_mission_flies_through_the_navigator(mission, start):
    res = validate_mission(mission, LIMITS, JEZERO_HOME)
    if not res.ok:
        return  # refused with a MAV_MISSION_RESULT: nothing to fly
    nav = Navigator(NavigatorConfig(), JEZERO_HOME)
    nav.start_mission(mission, 0.0, start)
    _fly(nav, 0.0, start, 2500, 0.1)
    for item in mission:  # entering at every item, from wherever the vehicle is
        nav = Navigator(NavigatorConfig(), JEZERO_HOME)
        nav.takeoff(start[2] + 1.0, 0.0, start)
        nav.start_mission(mission, 0.5, start, start_seq=item.seq)
        _fly(nav, 0.5, start, 40, 0.1)
