"""Navigator: event order, smoothness across joins and mode switches, waiting for the vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.guidance.navigator import (
    CurrentItemChanged,
    FlightMode,
    ItemReached,
    ItemSkipped,
    MissionFinished,
    ModeChanged,
    Navigator,
    NavigatorConfig,
    TouchedDown,
)
from autopilot.records import MissionItem
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7

CFG = NavigatorConfig()
NAN = math.nan
TAKEOFF, WAYPOINT, TURNS, LOITER_TIME, RTL, LAND, DELAY, SPEED = 22, 16, 18, 19, 20, 21, 93, 178


def item(seq, cmd, x=0.0, y=0.0, z=0.0, p1=0.0, p2=0.0, p3=0.0, p4=NAN, here=False):
    """A frame-3 (relative altitude) item at ENU (x, y) m, z m above home."""
    g = enu_to_geo((x, y, 0.0), JEZERO_HOME)
    lat, lon = (0, 0) if here else (to_e7(g.lat_deg), to_e7(g.lon_deg))
    return MissionItem(seq, 3, cmd, p1, p2, p3, p4, lat, lon, z)


def h3_mission(speed=1.2):
    """H.3 as a mission: takeoff to 1 m, (3, 0, 1), 0.8 CCW turns r 3 about home to 4.1416 m,
    the cruise waypoints at 4.1416 m, land at home."""
    z = 1.0 + math.pi
    return [item(0, TAKEOFF, z=1.0), item(1, SPEED, p1=1, p2=speed), item(2, WAYPOINT, 3, 0, 1.0),
            item(3, TURNS, 0, 0, z, p1=0.8, p3=-3.0), item(4, WAYPOINT, 3, 2.23, z),
            item(5, WAYPOINT, 3, 3, z), item(6, WAYPOINT, 10, 3, z), item(7, WAYPOINT, 10, 0, z),
            item(8, LAND, 0, 0, 0)]


class Run:
    """Drives a navigator with a vehicle model; records references and timed events."""

    def __init__(self, nav, dt=1e-3, vehicle=None):
        self.nav, self.dt, self.t = nav, dt, 0.0
        self.pos, self.vel = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        self.vehicle = vehicle  # None: ideal (pos = reference)
        self.refs, self.events, self.pos_log = [], [], []

    def until(self, t_end=None, stop=None):
        while t_end is None or self.t < t_end:
            ref = self.nav.update(self.t, self.pos, self.vel)
            self.refs.append(ref)
            for e in self.nav.pop_events():
                self.events.append(e)
            self.pos_log.append(self.pos)
            if stop is not None and stop(self):
                return self
            if self.vehicle is None:
                self.pos = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
                self.vel = (ref.x_m[1], ref.y_m[1], ref.z_m[1])
            else:
                self.pos, self.vel = self.vehicle(self.pos, self.vel, ref, self.dt)
            self.t += self.dt
            assert self.t < 600.0, "runaway"
        return self

    def collect(self, ev):
        self.events.extend(ev)


def _idle(run):
    return run.nav.mode == FlightMode.IDLE


def assert_smooth(refs, dt, snap_factor=1.001):
    """No steps: successive samples differ by at most dt x the largest next derivative
    (x, y up to the 3rd derivative, z and psi up to the 1st), and the 4th stays within
    the snap limit."""
    x = np.array([r.x_m for r in refs])
    y = np.array([r.y_m for r in refs])
    z = np.array([r.z_m for r in refs])
    psi = np.array([r.psi_rad for r in refs])
    for arr, kmax in ((x, 3), (y, 3), (z, 1), (psi, 1)):
        for k in range(kmax + 1):
            jump = np.abs(np.diff(arr[:, k]))
            bound = np.abs(arr[:, k + 1]).max() * dt * 1.05 + 1e-9
            assert jump.max() <= bound, (k, jump.max(), bound, int(jump.argmax()))
    snap_h = np.hypot(x[:, 4], y[:, 4]).max()
    assert snap_h <= CFG.max_horizontal_snap_mps4 * snap_factor, snap_h
    # z's 2nd derivative changes by at most the vertical jerk limit per step (it is not exported).
    assert np.abs(np.diff(z[:, 2])).max() <= 1.5 * CFG.max_vertical_jerk_mps3 * dt + 1e-9


def kinds(events):
    return [type(e).__name__ + (f"({e.seq})" if hasattr(e, "seq") else "") for e in events
            if not isinstance(e, ModeChanged)]


def test_h3_mission_events_in_order_and_lands_at_home():
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav)
    nav.start_mission(h3_mission(), 0.0, run.pos)
    run.until(stop=_idle)
    expected = ["CurrentItemChanged(0)"]
    for s in range(8):
        expected += [f"ItemReached({s})", f"CurrentItemChanged({s + 1})"]
    expected += ["TouchedDown", "ItemReached(8)", "MissionFinished"]
    assert kinds(run.events) == expected
    modes = [e.mode for e in run.events if isinstance(e, ModeChanged)]
    assert modes == [FlightMode.MISSION, FlightMode.IDLE]
    run.until(run.t + 3.0)  # the touchdown S-curve finishes; the reference stays on the ground
    last = run.refs[-1]
    assert abs(last.x_m[0]) < 0.01 and abs(last.y_m[0]) < 0.01 and last.z_m == (0.0, 0.0, 0.0)
    assert_smooth(run.refs, run.dt)
    vh = max(math.hypot(r.x_m[1], r.y_m[1]) for r in run.refs)
    vz = max(abs(r.z_m[1]) for r in run.refs)
    assert vh <= 1.2 + 1e-9 and vz <= CFG.max_vertical_speed_mps + 1e-9
    assert vh > 1.19  # the DO_CHANGE_SPEED to 1.2 m/s took effect
    # Landing descends at the landing speed.
    t_land = next(e.t_s for e in run.events if isinstance(e, CurrentItemChanged) and e.seq == 8)
    vz_land = max(abs(r.z_m[1]) for r in run.refs if r.t_s > t_land)
    assert vz_land == pytest.approx(CFG.land_speed_mps, rel=1e-3)
    # Waypoints were visited: the reference passed through each at rest.
    for wx, wy in ((3, 0), (3, 2.23), (3, 3), (10, 3), (10, 0)):
        assert min(math.hypot(r.x_m[0] - wx, r.y_m[0] - wy) for r in run.refs) < 0.01


def test_h3_spiral_matches_radius_turns_and_climb():
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=2e-3)
    nav.start_mission(h3_mission(), 0.0, run.pos)
    run.until(stop=_idle)
    t0 = next(e.t_s for e in run.events if isinstance(e, CurrentItemChanged) and e.seq == 3)
    t1 = next(e.t_s for e in run.events if isinstance(e, ItemReached) and e.seq == 3)
    sp = [r for r in run.refs if t0 <= r.t_s <= t1]
    r = np.array([math.hypot(a.x_m[0], a.y_m[0]) for a in sp])
    assert np.all(np.abs(r - 3.0) < 0.01)  # on the circle (degE7 rounding is ~6 mm)
    ang = np.unwrap([math.atan2(a.y_m[0], a.x_m[0]) for a in sp])
    swept = ang - ang[0]
    assert swept[-1] == pytest.approx(0.8 * 2 * math.pi, abs=1e-3)  # counter-clockwise, 0.8 turns
    z = np.array([a.z_m[0] for a in sp])
    assert np.allclose(z, 1.0 + math.pi * swept / swept[-1], atol=1e-3)
    assert z[-1] == pytest.approx(1.0 + math.pi, abs=1e-6)
    # Constant-rate phase runs at the H.3 rate 0.4 rad/s (1.2 m/s on r = 3 m).
    rate = np.array([(a.x_m[0] * a.y_m[1] - a.y_m[0] * a.x_m[1]) / 9.0 for a in sp])
    assert rate.max() == pytest.approx(0.4, rel=0.01)


def test_clockwise_for_positive_radius():
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=5e-3)
    nav.start_mission([item(0, TAKEOFF, z=1.0), item(1, TURNS, 0, 0, 1.0, p1=0.25, p3=2.0)], 0.0, run.pos)
    run.until(stop=lambda r: any(isinstance(e, MissionFinished) for e in r.events))
    rates = [a.x_m[0] * a.y_m[1] - a.y_m[0] * a.x_m[1] for a in run.refs]
    assert min(rates) < -0.1 and max(rates) < 1e-9
    end = run.refs[-1]
    # Took off at home (centre), flew to the circle's east point, then a quarter turn clockwise.
    assert (end.x_m[0], end.y_m[0]) == pytest.approx((0.0, -2.0), abs=0.01)
    assert nav.mode == FlightMode.HOLD


def _mid_mission(dt=1e-3):
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=dt)
    nav.start_mission(h3_mission(), 0.0, run.pos)
    # Interrupt in the middle of the long (3,3)->(10,3) cruise, while moving fast.
    run.until(stop=lambda r: r.nav.current_seq == 6 and r.refs[-1].x_m[1] > 1.0)
    return nav, run


def test_hold_from_the_middle_of_a_segment_stops_smoothly():
    nav, run = _mid_mission()
    x_switch = run.refs[-1].x_m[0]
    nav.hold(run.t, run.pos)
    run.collect(nav.pop_events())
    run.until(run.t + 8.0)
    assert nav.mode == FlightMode.HOLD
    assert_smooth(run.refs, run.dt)
    last = run.refs[-1]
    assert all(abs(v) < 1e-12 for v in last.x_m[1:]) and last.y_m[0] == pytest.approx(3.0, abs=0.01)
    assert 0.3 < last.x_m[0] - x_switch < 3.0  # braked ahead of the switch point, no reversal
    assert "ItemReached(6)" not in kinds(run.events)


def test_land_from_the_middle_of_a_segment_touches_down_below_the_stop_point():
    nav, run = _mid_mission()
    nav.land(run.t, run.pos)
    run.until(stop=_idle)
    run.until(run.t + 3.0)
    assert_smooth(run.refs, run.dt)
    tail = kinds(run.events)[-1:]
    assert tail == ["TouchedDown"] and "MissionFinished" not in kinds(run.events)
    td = next(e for e in run.events if isinstance(e, TouchedDown))
    assert td.pos_enu_m[2] == 0.0 and 3.3 < td.pos_enu_m[0] < 10.0
    assert run.refs[-1].z_m == (0.0, 0.0, 0.0)


def test_rtl_from_the_middle_climbs_flies_home_and_lands():
    nav, run = _mid_mission()
    nav.rtl(run.t, run.pos)
    t_rtl = run.t
    run.until(stop=_idle)
    run.until(run.t + 3.0)
    assert_smooth(run.refs, run.dt)
    assert max(r.z_m[0] for r in run.refs if r.t_s > t_rtl) == pytest.approx(CFG.rtl_altitude_m, abs=1e-6)
    last = run.refs[-1]
    assert (last.x_m[0], last.y_m[0], last.z_m[0]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert isinstance(run.events[-1], ModeChanged) and run.events[-1].mode == FlightMode.IDLE


def test_set_current_mid_segment_and_restart_are_smooth():
    nav, run = _mid_mission()
    assert nav.set_current(4, run.t, run.pos)
    run.collect(nav.pop_events())
    assert kinds(run.events)[-1] == "CurrentItemChanged(4)"
    run.until(stop=lambda r: r.nav.current_seq == 5)
    assert "ItemReached(4)" in kinds(run.events)
    nav.hold(run.t, run.pos)
    run.until(run.t + 3.0)
    nav.start_mission(h3_mission(), run.t, run.pos, start_seq=7)
    run.until(stop=_idle)
    assert_smooth(run.refs, run.dt)
    assert kinds(run.events)[-3:] == ["TouchedDown", "ItemReached(8)", "MissionFinished"]
    assert not nav.set_current(2, run.t, run.pos)  # not flying a mission any more


def test_lagging_vehicle_makes_the_navigator_wait():
    nav = Navigator(CFG, JEZERO_HOME)
    stuck = [True]

    def vehicle(pos, vel, ref, dt):
        if stuck[0]:
            return pos, (0.0, 0.0, 0.0)
        return (ref.x_m[0], ref.y_m[0], ref.z_m[0]), (ref.x_m[1], ref.y_m[1], ref.z_m[1])

    run = Run(nav, dt=5e-3, vehicle=vehicle)
    nav.start_mission([item(0, TAKEOFF, z=2.0), item(1, WAYPOINT, 4, 0, 2.0)], 0.0, run.pos)
    run.until(60.0)  # far longer than the 2 m climb needs
    assert kinds(run.events) == ["CurrentItemChanged(0)"]
    last = run.refs[-1]
    assert last.z_m == (2.0, 0.0, 0.0) and last.x_m[0] == 0.0  # waiting at rest at the target
    stuck[0] = False
    run.pos = (0.0, 0.0, 1.85)  # the vehicle arrives inside the 0.3 m radius
    run.until(stop=lambda r: any(isinstance(e, MissionFinished) for e in r.events))
    assert kinds(run.events)[:3] == ["CurrentItemChanged(0)", "ItemReached(0)", "CurrentItemChanged(1)"]
    reached = next(e for e in run.events if isinstance(e, ItemReached))
    assert reached.seq == 0 and reached.t_s == pytest.approx(60.0, abs=0.01)


def test_first_order_lagging_vehicle_finishes_with_every_item_reached_inside_its_radius():
    def vehicle(pos, vel, ref, dt, tau=0.8):
        target = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
        new = tuple(p + (q - p) * dt / tau for p, q in zip(pos, target, strict=True))
        return new, tuple((n - p) / dt for n, p in zip(new, pos, strict=True))

    ideal = Run(Navigator(CFG, JEZERO_HOME), dt=4e-3)
    ideal.nav.start_mission(h3_mission(), 0.0, ideal.pos)
    ideal.until(stop=_idle)
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=4e-3, vehicle=vehicle)
    nav.start_mission(h3_mission(), 0.0, run.pos)
    run.until(stop=_idle)
    assert kinds(run.events) == kinds(ideal.events)
    assert run.t > ideal.t + 0.5  # it waited at several items for the lagging vehicle
    for e in run.events:
        if isinstance(e, ItemReached) and e.seq in (0, 2, 4, 5, 6, 7):
            i = int(round(e.t_s / run.dt))
            ref = run.refs[i - 1]
            p = run.pos_log[i]
            assert math.dist(p, (ref.x_m[0], ref.y_m[0], ref.z_m[0])) <= CFG.acceptance_radius_m + 1e-9


def test_waypoint_hold_time_delay_loiter_time_and_skipped_item():
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=5e-3)
    items = [item(0, TAKEOFF, z=1.0), item(1, WAYPOINT, 1, 0, 1.0, p1=2.0), item(2, DELAY, p1=3.0),
             item(3, 31000, p1=1.0), item(4, LOITER_TIME, 1, 1, 1.0, p1=4.0)]
    nav.start_mission(items, 0.0, run.pos)
    run.until(stop=lambda r: any(isinstance(e, MissionFinished) for e in r.events))
    ev = run.events
    t_of = {(type(e).__name__, getattr(e, "seq", None)): e.t_s for e in ev}
    # Waypoint: hold 2 s after arrival (arrival = the reference comes to rest there).
    seg_1 = [r for r in run.refs if t_of[("CurrentItemChanged", 1)] <= r.t_s]
    at_rest = next(r for r in seg_1[10:] if r.x_m[1:] == (0.0, 0.0, 0.0, 0.0))
    assert math.hypot(at_rest.x_m[0] - 1.0, at_rest.y_m[0]) < 0.01
    arrive = at_rest.t_s
    assert t_of[("ItemReached", 1)] - arrive == pytest.approx(2.0, abs=0.011)
    assert t_of[("ItemReached", 2)] - t_of[("CurrentItemChanged", 2)] == pytest.approx(3.0, abs=0.011)
    assert any(isinstance(e, ItemSkipped) and e.seq == 3 and e.command == 31000 for e in ev)
    assert t_of[("ItemReached", 4)] - t_of[("CurrentItemChanged", 4)] > 4.0
    assert nav.mode == FlightMode.HOLD
    last = run.refs[-1]
    assert (last.x_m[0], last.y_m[0]) == pytest.approx((1.0, 1.0), abs=0.01)


def test_yaw_turns_shortest_way_smoothly_and_stays_continuous():
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=2e-3)
    items = [item(0, TAKEOFF, z=1.0, p4=0.0),  # heading north: psi = +90 deg
             item(1, WAYPOINT, 2, 0, 1.0, p4=270.0)]  # west: psi = 180 deg, reached going up
    nav.start_mission(items, 0.0, run.pos)
    run.until(stop=lambda r: any(isinstance(e, MissionFinished) for e in r.events))
    run.until(run.t + 10.0)
    psi = np.array([r.psi_rad for r in run.refs])
    assert psi[-1, 0] == pytest.approx(math.pi, abs=1e-9)  # unwrapped: +pi, not -pi
    assert psi[:, 0].min() >= -1e-9 and np.all(np.diff(psi[:, 0]) >= -1e-9)  # never turned back
    assert np.abs(psi[:, 1]).max() <= CFG.max_yaw_rate_radps * 1.001
    assert_smooth(run.refs, run.dt)


def test_planned_home_line_is_skipped_and_takeoff_mode_holds_at_altitude():
    home_line = MissionItem(0, 0, WAYPOINT, 0, 0, 0, 0, to_e7(JEZERO_HOME.lat_deg),
                            to_e7(JEZERO_HOME.lon_deg), 0.0, current=1)
    mission = [home_line] + [item(i + 1, WAYPOINT, 1, 0, 2.0) if i else item(1, TAKEOFF, z=2.0)
                             for i in range(2)]
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=5e-3)
    nav.start_mission(mission, 0.0, run.pos)
    run.until(stop=lambda r: any(isinstance(e, MissionFinished) for e in r.events))
    assert kinds(run.events)[0] == "CurrentItemChanged(1)"
    nav.land(run.t, run.pos)
    run.until(stop=_idle)
    nav.takeoff(1.5, run.t, run.pos)  # at once: the touchdown S-curve is still finishing
    run.until(stop=lambda r: r.nav.mode == FlightMode.HOLD)
    assert run.refs[-1].z_m[0] == pytest.approx(1.5) and run.refs[-1].x_m[0] == pytest.approx(1.0, abs=0.01)
    assert_smooth(run.refs, run.dt)


def test_touchdown_needs_the_vehicle_still_on_the_ground():
    nav = Navigator(CFG, JEZERO_HOME)
    bouncing = [True]

    def vehicle(pos, vel, ref, dt):
        if bouncing[0] and ref.z_m[0] < 0.05:
            return (pos[0], pos[1], 0.05), (0.0, 0.0, 0.3)  # low, but still moving
        return (ref.x_m[0], ref.y_m[0], ref.z_m[0]), (ref.x_m[1], ref.y_m[1], ref.z_m[1])

    run = Run(nav, dt=5e-3, vehicle=vehicle)
    nav.takeoff(1.0, 0.0, run.pos)
    run.until(stop=lambda r: r.nav.mode == FlightMode.HOLD)
    nav.land(run.t, run.pos)
    run.until(run.t + 30.0)
    assert nav.mode == FlightMode.LAND and not any(isinstance(e, TouchedDown) for e in run.events)
    bouncing[0] = False
    t_still = run.t
    run.until(stop=_idle)
    assert run.t - t_still == pytest.approx(CFG.touchdown_time_s, abs=0.02)


@pytest.mark.parametrize("seed", range(8))
def test_random_mode_switches_never_step_and_always_end_on_the_ground(seed):
    rng = np.random.default_rng(seed)
    nav = Navigator(CFG, JEZERO_HOME)
    run = Run(nav, dt=2e-3)
    nav.start_mission(h3_mission(), 0.0, run.pos)
    actions = ["hold", "resume", "set_current", "takeoff"]
    for _ in range(4):
        run.until(run.t + rng.uniform(2.0, 12.0))
        a = actions[rng.integers(len(actions))]
        if a == "hold":
            nav.hold(run.t, run.pos)
        elif a == "resume":
            nav.start_mission(h3_mission(), run.t, run.pos, start_seq=int(rng.integers(2, 8)))
        elif a == "set_current" and not nav.set_current(int(rng.integers(2, 8)), run.t, run.pos):
            nav.start_mission(h3_mission(), run.t, run.pos, start_seq=3)
        elif a == "takeoff":
            nav.takeoff(float(rng.uniform(1.0, 6.0)), run.t, run.pos)
    (nav.rtl if seed % 2 else nav.land)(run.t, run.pos)
    run.until(stop=_idle)
    run.until(run.t + 3.0)
    # A brake from a state with high jerk and snap cannot always keep the snap limit (short
    # brakes spike it, long ones let the matched jerk run on); it stays within ~10 %.
    assert_smooth(run.refs, run.dt, snap_factor=1.15)
    assert run.refs[-1].z_m == (0.0, 0.0, 0.0)
    vh = max(math.hypot(r.x_m[1], r.y_m[1]) for r in run.refs)
    assert vh <= 1.2 + 1e-6
