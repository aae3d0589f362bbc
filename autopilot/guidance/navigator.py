"""Navigator: mission items and flight modes -> one smooth flat-output reference (design §5).

Every control step :meth:`Navigator.update` returns a :class:`~autopilot.records.Reference`
whose x, y are continuous up to the 3rd derivative with a bounded 4th (continuous too,
except at a braking join, see :class:`~autopilot.guidance.trajectory.BrakeSegment`), as the
flatness controller of design §3.4 needs. Plans are queues of *legs*; a leg is one
:mod:`autopilot.guidance.trajectory` segment plus a completion rule:

* the segment's time is over, **and** the vehicle is inside the leg's acceptance radius
  of the segment's end (the reference waits at rest for a lagging vehicle instead of
  running away), **then** the hold time elapses (counted from arrival);
* a landing leg completes only on touchdown: vehicle altitude below
  ``touchdown_altitude_m``, |vertical speed| below ``touchdown_speed_mps`` for
  ``touchdown_time_s``, with the reference itself already near the ground. The
  reference stays at ground level; the commander disarms on :class:`TouchedDown`.

Mode switches (takeoff, land, rtl, hold, mission start, set_current) start from the
*current reference state*: a brake leg takes its position and 1st..4th derivatives to
rest, and the new plan continues from that rest point, so nothing steps. From ``idle``
(on the ground) with the reference at rest, a plan starts at the measured position.

Item semantics follow :mod:`autopilot.guidance.mission` (its docstring): NAV_LOITER_TURNS p3 > 0
turns clockwise seen from above (MAVLink), p3 < 0 counter-clockwise, so the paper's H.3
spiral x = 3 cos 0.4t, y = 3 sin 0.4t is p1 = 0.8, p3 = -3 centred at home. A spiral
starts on the circle at the vehicle's bearing from the centre (flying there first if the
vehicle is off the circle) and climbs linearly in the swept angle. Yaw parameters (p4)
are MAVLink headings in degrees (0 = north, clockwise); the reference uses the ENU yaw
psi = pi/2 - heading (design §1), reached by the shortest turn. psi_rad is kept
*continuous* (unwrapped) so it never steps at +-pi: the controller wraps its error.
Guided flight (docs/guided.md): :meth:`Navigator.goto` is a brake, a line and a hold (mode
HOLD, as PX4 reports a reposition); :meth:`Navigator.offboard` flies an :class:`OffboardSegment`
whose state is the :class:`~autopilot.guidance.setpoint_shaper.SetpointShaper`'s, started from
the reference state being flown and left through the usual brake leg, the heading taking over
the shaper's yaw (:meth:`Heading.take_over`), so entering and leaving offboard never step.
Events are drained with :meth:`Navigator.pop_events`; ItemReached is emitted for every
executed item, DO_CHANGE_SPEED included. A mission ends with MissionFinished, after
which the navigator holds (in the air) or idles (after a landing touchdown).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

from autopilot.guidance.mission import MIN_LOITER_RADIUS_M, Cmd, flight_items, item_position_enu
from autopilot.guidance.setpoint_shaper import Setpoint, SetpointShaper, ShaperLimits
from autopilot.guidance.trajectory import (
    AxisLimits,
    BrakeSegment,
    Heading,
    HoldSegment,
    LineSegment,
    MotionLimits,
    Sample,
    Segment,
    SpiralSegment,
)
from autopilot.param_registry import Binding, ParamSpec
from autopilot.records import MissionItem, Reference, Vec3
from marscoax_base.geo import GeoPoint

Converter = Callable[[MissionItem, GeoPoint], tuple[float, float, float]]


class FlightMode(StrEnum):
    """The vehicle's flight modes: what the navigator flies (design §5). Their wire encoding
    (PX4 custom modes in HEARTBEAT) is ``autopilot.services.vehicle_status``'s concern."""

    IDLE = "idle"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"
    OFFBOARD = "offboard"


@dataclass(frozen=True, slots=True)
class NavigatorConfig:
    """Limits and thresholds of the reference (speeds m/s, accelerations m/s^2, jerks m/s^3)."""

    cruise_speed_mps: float = 1.0
    max_horizontal_speed_mps: float = 5.0
    max_horizontal_accel_mps2: float = 1.0
    max_horizontal_jerk_mps3: float = 2.0
    max_vertical_speed_mps: float = 1.0
    max_vertical_accel_mps2: float = 0.5
    max_vertical_jerk_mps3: float = 1.0
    max_horizontal_snap_mps4: float = 4.0
    max_vertical_snap_mps4: float = 2.0
    takeoff_speed_mps: float = 0.5
    land_speed_mps: float = 0.4
    acceptance_radius_m: float = 0.3
    loiter_radius_m: float = 2.0
    min_loiter_radius_m: float = MIN_LOITER_RADIUS_M
    circle_tolerance_m: float = 0.05
    rtl_altitude_m: float = 5.0
    max_yaw_rate_radps: float = 0.5
    max_yaw_accel_radps2: float = 0.5
    touchdown_altitude_m: float = 0.1
    touchdown_speed_mps: float = 0.1
    touchdown_time_s: float = 0.5
    max_tilt_deg: float = 65.0           # the envelope's MAX_TILT_DEG: offboard shaping (docs/guided.md §2)


_DEFAULT = NavigatorConfig()
_NOW = "at once: the leg being flown is re-timed (Navigator.set_config)"
# Parameters (docs/parameters.md), declared beside the config they drive.
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_SPEED", _DEFAULT.cruise_speed_mps, 0.05, 50.0, "m/s", "Default horizontal cruise speed",
              field="cruise_speed_mps", at_most="MIS_MAX_SPEED", effect=_NOW),
    ParamSpec("MIS_CLIMB_SPD", _DEFAULT.takeoff_speed_mps, 0.05, 10.0, "m/s",
              "Climb speed of takeoff and altitude changes", field="takeoff_speed_mps", effect=_NOW),
    ParamSpec("MIS_DESC_SPD", _DEFAULT.land_speed_mps, 0.05, 10.0, "m/s", "Descent speed of landing",
              field="land_speed_mps", effect=_NOW),
    ParamSpec("MIS_ACC_RAD", _DEFAULT.acceptance_radius_m, 0.01, 50.0, "m", "Waypoint acceptance radius",
              field="acceptance_radius_m", effect="at once (legs with an item radius keep theirs)"),
    ParamSpec("RTL_ALT", _DEFAULT.rtl_altitude_m, 0.5, 100.0, "m", "Return altitude above home",
              field="rtl_altitude_m", at_most="MIS_MAX_ALT",
              effect="at the next return to launch (one under way keeps its altitude)"),
)
BINDING = Binding.of(NavigatorConfig, PARAMS, also=(("MIS_MAX_SPEED", "max_horizontal_speed_mps"),
                                                    ("MAX_TILT_DEG", "max_tilt_deg")))


@dataclass(frozen=True, slots=True)
class ItemReached:
    seq: int
    t_s: float


@dataclass(frozen=True, slots=True)
class CurrentItemChanged:
    seq: int
    t_s: float


@dataclass(frozen=True, slots=True)
class ItemSkipped:
    """An item the navigator cannot fly (unknown command or frame); it moves on."""

    seq: int
    command: int
    t_s: float


@dataclass(frozen=True, slots=True)
class MissionFinished:
    t_s: float


@dataclass(frozen=True, slots=True)
class TouchedDown:
    t_s: float
    pos_enu_m: Vec3                      # where the landing leg ends (the planned touchdown)
    measured_enu_m: Vec3 | None = None   # where the vehicle is when it touched down


@dataclass(frozen=True, slots=True)
class ModeChanged:
    mode: FlightMode
    t_s: float


NavEvent = ItemReached | CurrentItemChanged | ItemSkipped | MissionFinished | TouchedDown | ModeChanged

_MOVING, _ACCEPT, _HOLDING = 0, 1, 2
# The configured speed a leg is planned with -> its NavigatorConfig field (Navigator.set_config).
_SPEED_FIELDS = {"cruise": "cruise_speed_mps", "climb": "takeoff_speed_mps", "descend": "land_speed_mps"}


class OffboardSegment:
    """The offboard reference as a navigator segment (docs/guided.md §2): the shaper's state,
    never finished; leaving offboard brakes from it like from any other segment."""

    __slots__ = ("shaper",)
    duration_s = math.inf

    def __init__(self, shaper: SetpointShaper) -> None:
        self.shaper = shaper

    @property
    def end_pos(self) -> Vec3:
        return self.shaper.pos_enu_m

    def sample(self, t_s: float) -> Sample:
        return self.shaper.sample()  # type: ignore[return-value]


NavSegment = Segment | OffboardSegment


class _Leg:
    """One segment plus its completion rule (module docstring); ``seq`` = item it completes."""

    __slots__ = ("segment", "accept_radius_m", "hold_s", "land", "seq", "yaw_rad", "t0_s", "phase",
                 "until_s", "speed", "default_radius")

    def __init__(self, segment: NavSegment, accept_radius_m: float | None = None, hold_s: float = 0.0,
                 land: bool = False, seq: int | None = None, yaw_rad: float | None = None,
                 speed: str | None = None, default_radius: bool = False) -> None:
        self.segment = segment
        self.accept_radius_m = accept_radius_m
        self.speed = speed                    # the configured speed it was planned with (_SPEEDS)
        self.default_radius = default_radius  # accept_radius_m is the configured default
        self.hold_s = hold_s
        self.land = land
        self.seq = seq
        self.yaw_rad = yaw_rad
        self.t0_s = 0.0
        self.phase = _MOVING
        self.until_s = 0.0


def _nan_or(v: float, default: float) -> float:
    return default if math.isnan(v) else v


class Navigator:
    """Turns mission items and mode commands into a smooth :class:`Reference` (design §5)."""

    def __init__(self, config: NavigatorConfig, home: GeoPoint,
                 converter: Converter = item_position_enu) -> None:
        self.config = config
        self.home = home
        self._convert = converter
        self._mode = FlightMode.IDLE
        self._leg: _Leg | None = None
        self._legs: deque[_Leg] = deque()
        self._items: tuple[MissionItem, ...] = ()
        self._index = -1
        self._cruise_mps = config.cruise_speed_mps
        self._vspeed_mps = config.max_vertical_speed_mps
        self._events: list[NavEvent] = []
        self._touch_since: float | None = None
        self._heading = Heading(AxisLimits(config.max_yaw_rate_radps, config.max_yaw_accel_radps2, 1.0))
        self._shaper: SetpointShaper | None = None   # set while in OFFBOARD
        self._shaper_t_s = 0.0

    # ----------------------------------------------------------------- public API
    @property
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def current_seq(self) -> int | None:
        """MAVLink seq of the mission item being flown (None outside a mission)."""
        if self._mode != FlightMode.MISSION or not 0 <= self._index < len(self._items):
            return None
        return self._items[self._index].seq

    @property
    def cruise_speed_mps(self) -> float:
        return self._cruise_mps

    def pop_events(self) -> list[NavEvent]:
        ev, self._events = self._events, []
        return ev

    def set_speed(self, mps: float) -> None:
        """Horizontal cruise speed for legs planned from now on (clamped to the maximum), and at
        once for offboard position setpoints (docs/guided.md §2)."""
        if mps > 0.0:
            self._cruise_mps = min(mps, self.config.max_horizontal_speed_mps)
            if self._shaper is not None:
                self._shaper.set_limits(self.shaper_limits())

    def set_config(self, config: NavigatorConfig, t_s: float) -> None:
        """New limits (a parameter change, docs/parameters.md), effective at once: a new cruise
        speed replaces the current one (whatever set it, the latest change wins, as
        ArduPilot's WPNAV_SPEED does); the straight leg being flown is re-timed from the
        reference's current state (:meth:`LineSegment.retimed`: no stop, continuous to snap)
        and the queued legs re-planned, for the cruise, climb and descent speeds and the
        horizontal maximum; legs using the default acceptance radius get the new one. Kept:
        a spiral or brake under way, a move too near its end to re-time (both finish at the
        old speed), and the RTL altitude of a return already planned (the next return uses it)."""
        old, self.config = self.config, config
        if config.cruise_speed_mps != old.cruise_speed_mps:
            self._cruise_mps = config.cruise_speed_mps
        self._cruise_mps = min(self._cruise_mps, config.max_horizontal_speed_mps)
        kinds = {k for k, f in _SPEED_FIELDS.items() if getattr(config, f) != getattr(old, f)}
        if config.max_horizontal_speed_mps != old.max_horizontal_speed_mps:
            kinds.add("cruise")
        radius = config.acceptance_radius_m != old.acceptance_radius_m
        if self._shaper is not None:
            self._shaper.set_limits(self.shaper_limits())
        for i, leg in enumerate((self._leg, *self._legs)):
            if leg is None:
                continue
            if radius and leg.default_radius:
                leg.accept_radius_m = config.acceptance_radius_m
            seg = leg.segment
            if leg.speed not in kinds or not isinstance(seg, LineSegment):
                continue
            lim = self._speed_limits(leg.speed)
            if i > 0:
                leg.segment = LineSegment(seg.start_pos, seg.end_pos, lim)
            elif leg.phase == _MOVING:
                new = seg.retimed(t_s - leg.t0_s, lim)
                if new is not None:
                    leg.segment, leg.t0_s = new, t_s

    def shaper_limits(self) -> ShaperLimits:
        """The offboard shaper's limits from this config (docs/guided.md §2)."""
        c = self.config
        return ShaperLimits.of(self._cruise_mps, c.max_horizontal_speed_mps, c.max_horizontal_accel_mps2,
                               c.max_vertical_speed_mps, c.max_vertical_accel_mps2, c.max_yaw_rate_radps,
                               c.max_yaw_accel_radps2, c.max_tilt_deg)

    def offboard(self, t_s: float, pos_enu_m: Vec3, setpoint: Setpoint | None = None) -> None:
        """Fly shaped setpoints (docs/guided.md): the shaper starts from the reference state
        being flown (continuous), holding it until ``setpoint`` or :meth:`set_setpoint`."""
        if self._mode == FlightMode.OFFBOARD and self._shaper is not None:
            if setpoint is not None:
                self._shaper.set_target(setpoint)
            return
        leg = self._leg
        if leg is None or (self._mode == FlightMode.IDLE and t_s - leg.t0_s >= leg.segment.duration_s):
            x5, y5, z5 = ((pos_enu_m[0], 0.0, 0.0, 0.0, 0.0), (pos_enu_m[1], 0.0, 0.0, 0.0, 0.0),
                          (pos_enu_m[2], 0.0, 0.0, 0.0, 0.0))
        else:
            x5, y5, z5 = leg.segment.sample(t_s - leg.t0_s)
        psi = self._heading.sample(t_s)
        shaper = SetpointShaper(self.shaper_limits(), x5, y5, z5[:3], psi[:3])
        if setpoint is not None:
            shaper.set_target(setpoint)
        self._shaper = shaper
        self._shaper_t_s = t_s
        self._begin(FlightMode.OFFBOARD, [_Leg(OffboardSegment(shaper))], t_s)

    def set_setpoint(self, setpoint: Setpoint) -> bool:
        """A new offboard setpoint (False, ignored, outside OFFBOARD)."""
        if self._mode != FlightMode.OFFBOARD or self._shaper is None:
            return False
        self._shaper.set_target(setpoint)
        return True

    @property
    def shaper(self) -> SetpointShaper | None:
        """The offboard shaper while in OFFBOARD (its target is the raw setpoint)."""
        return self._shaper if self._mode == FlightMode.OFFBOARD else None

    def start_mission(self, items: Sequence[MissionItem], t_s: float, pos_enu_m: Vec3,
                      start_seq: int = 0) -> None:
        """Fly ``items`` (a planned-home line is dropped) from the first item whose
        seq >= ``start_seq``; emits CurrentItemChanged at once. Resets the mission speeds
        (DO_CHANGE_SPEED, :meth:`set_speed`) to the configured cruise speed."""
        self._items = tuple(flight_items(items))
        self._cruise_mps = self.config.cruise_speed_mps
        self._vspeed_mps = self.config.max_vertical_speed_mps
        idx = next((i for i, it in enumerate(self._items) if it.seq >= start_seq), len(self._items))
        self._go_to_item(idx, t_s, pos_enu_m)

    def set_current(self, seq: int, t_s: float, pos_enu_m: Vec3) -> bool:
        """Jump to item ``seq`` while flying a mission; False (and no change) otherwise."""
        idx = next((i for i, it in enumerate(self._items) if it.seq == seq), None)
        if self._mode != FlightMode.MISSION or idx is None:
            return False
        self._go_to_item(idx, t_s, pos_enu_m)
        return True

    def takeoff(self, alt_m: float, t_s: float, pos_enu_m: Vec3) -> None:
        """Climb vertically to ``alt_m`` above home (no climb if already higher), then hold."""
        brake, start = self._stop(t_s, pos_enu_m)
        legs = [brake]
        if alt_m > start[2]:
            legs.append(self._climb_leg(start, alt_m, self.config.takeoff_speed_mps, "climb"))
        self._begin(FlightMode.TAKEOFF, legs, t_s)

    def land(self, t_s: float, pos_enu_m: Vec3) -> None:
        """Stop, then descend where the reference stopped and touch down."""
        brake, start = self._stop(t_s, pos_enu_m)
        self._begin(FlightMode.LAND, [brake, self._descend_leg(start, None)], t_s)

    def rtl(self, t_s: float, pos_enu_m: Vec3) -> None:
        """Stop, climb to the RTL altitude if lower, fly home, land."""
        brake, start = self._stop(t_s, pos_enu_m)
        self._begin(FlightMode.RTL, [brake, *self._rtl_legs(start, None)], t_s)

    def goto(self, target_enu_m: Vec3, t_s: float, pos_enu_m: Vec3, speed_mps: float | None = None,
             yaw_rad: float | None = None) -> None:
        """Go-to (DO_REPOSITION, docs/guided.md §4): stop, fly straight to ``target_enu_m`` at
        ``speed_mps`` (None: the cruise speed; at most the horizontal maximum), turn to
        ``yaw_rad`` on the way, then hold there. The mode is HOLD throughout (PX4 reports a
        reposition as AUTO.LOITER); a mission being flown is paused at its current item."""
        brake, start = self._stop(t_s, pos_enu_m)
        c = self.config
        h = self._cruise_mps if speed_mps is None else min(speed_mps, c.max_horizontal_speed_mps)
        seg = LineSegment(start, target_enu_m, self._limits(h, self._vspeed_mps))
        self._begin(FlightMode.HOLD, [brake, _Leg(seg, None, yaw_rad=yaw_rad)], t_s)

    def hold(self, t_s: float, pos_enu_m: Vec3) -> None:
        """Stop smoothly and hold where the reference came to rest."""
        brake, _ = self._stop(t_s, pos_enu_m)
        self._begin(FlightMode.HOLD, [brake], t_s)

    def update(self, t_s: float, pos_enu_m: Vec3, vel_enu_mps: Vec3) -> Reference:
        """Advance the plan with the vehicle's position/velocity and sample the reference."""
        if self._leg is None:
            self._leg = _Leg(HoldSegment(pos_enu_m))
            self._leg.t0_s = t_s
        shaper = self._shaper if self._mode == FlightMode.OFFBOARD else None
        if shaper is not None:
            shaper.step(t_s - self._shaper_t_s)
            self._shaper_t_s = t_s
        elif self._mode != FlightMode.IDLE:
            self._advance(t_s, pos_enu_m, vel_enu_mps)
        leg = self._leg
        x, y, z = leg.segment.sample(t_s - leg.t0_s)
        psi = shaper.yaw_state() if shaper is not None else self._heading.sample(t_s)
        return Reference(t_s, x, y, (z[0], z[1], z[2]), (psi[0], psi[1], psi[2]))

    # ------------------------------------------------------------ plan execution
    def _advance(self, t: float, pos: Vec3, vel: Vec3) -> None:
        for _ in range(1000):  # bounded: each pass either returns or starts a new leg
            leg = self._leg
            assert leg is not None
            if leg.land and self._touchdown(t, pos, vel, leg):
                return
            if leg.phase == _MOVING:
                if t - leg.t0_s < leg.segment.duration_s:
                    return
                leg.phase = _ACCEPT
            if leg.phase == _ACCEPT:
                r = leg.accept_radius_m
                if r is not None:
                    e = leg.segment.end_pos
                    if math.dist(pos, e) > r:
                        return
                leg.phase = _HOLDING
                leg.until_s = t + leg.hold_s
            if t < leg.until_s or leg.land:
                return
            self._finish_leg(t)

    def _finish_leg(self, t: float) -> None:
        leg = self._leg
        assert leg is not None
        if leg.seq is not None:
            self._events.append(ItemReached(leg.seq, t))
        if self._legs:
            self._start_leg(self._legs.popleft(), t)
            return
        end = leg.segment.end_pos
        if self._mode == FlightMode.MISSION:
            legs = self._enter_items(self._index + 1, end, t)
            if legs:
                self._legs.extend(legs[1:])
                self._start_leg(legs[0], t)
                return
        self._set_mode(FlightMode.HOLD, t)
        self._start_leg(_Leg(HoldSegment(end)), t)

    def _touchdown(self, t: float, pos: Vec3, vel: Vec3, leg: _Leg) -> bool:
        c = self.config
        ref_z = leg.segment.sample(t - leg.t0_s)[2][0]
        if not (pos[2] < c.touchdown_altitude_m and abs(vel[2]) < c.touchdown_speed_mps
                and ref_z < c.touchdown_altitude_m):
            self._touch_since = None
            return False
        if self._touch_since is None:
            self._touch_since = t
        if t - self._touch_since < c.touchdown_time_s:
            return False
        self._touch_since = None
        e = leg.segment.end_pos
        self._events.append(TouchedDown(t, (e[0], e[1], e[2]), (pos[0], pos[1], pos[2])))
        if leg.seq is not None:
            self._events.append(ItemReached(leg.seq, t))
        if self._mode == FlightMode.MISSION:
            self._events.append(MissionFinished(t))
        self._legs.clear()
        self._set_mode(FlightMode.IDLE, t)
        # Keep the descent segment: it may still be finishing its S-curve to rest on the
        # ground; swapping in a hold now would step the velocity.
        leg.land = False
        return True

    def _start_leg(self, leg: _Leg, t: float) -> None:
        leg.t0_s = t
        leg.phase = _MOVING
        self._leg = leg
        if leg.yaw_rad is not None:
            self._heading.turn_to(leg.yaw_rad, t)

    def _begin(self, mode: FlightMode, legs: list[_Leg], t: float) -> None:
        self._legs = deque(legs[1:])
        self._touch_since = None
        self._set_mode(mode, t)
        self._start_leg(legs[0], t)

    def _set_mode(self, mode: FlightMode, t: float) -> None:
        if mode != self._mode:
            self._mode = mode
            self._events.append(ModeChanged(mode, t))

    def _stop(self, t: float, pos: Vec3) -> tuple[_Leg, Vec3]:
        """Brake leg from the current reference state, or rest at ``pos`` when idle with
        the reference at rest (on the ground the measured position is the truth)."""
        leg = self._leg
        if self._shaper is not None:  # leaving offboard: the heading continues from the shaper's yaw
            self._heading.take_over(self._shaper.yaw_state(), t)
            self._shaper = None
        if leg is None or (self._mode == FlightMode.IDLE and t - leg.t0_s >= leg.segment.duration_s):
            seg: Segment = HoldSegment(pos, 0.0)
        else:
            seg = BrakeSegment(leg.segment.sample(t - leg.t0_s), self._limits())
        return _Leg(seg), seg.end_pos

    def _go_to_item(self, idx: int, t: float, pos: Vec3) -> None:
        brake, start = self._stop(t, pos)
        was_idle = self._mode == FlightMode.IDLE
        self._set_mode(FlightMode.MISSION, t)
        legs = self._enter_items(idx, start, t)
        if legs is None:
            self._begin(FlightMode.IDLE if was_idle else FlightMode.HOLD, [brake], t)
            return
        self._begin(FlightMode.MISSION, [brake, *legs], t)

    def _enter_items(self, idx: int, start: Vec3, t: float) -> list[_Leg] | None:
        """Legs of the first flyable item from ``idx`` on (instant items are executed and
        reported on the way); None with MissionFinished when the list is exhausted."""
        while idx < len(self._items):
            item = self._items[idx]
            self._index = idx
            self._events.append(CurrentItemChanged(item.seq, t))
            legs = self._expand(item, start)
            if legs is None:
                self._events.append(ItemSkipped(item.seq, item.command, t))
            elif legs:
                return legs
            else:
                self._events.append(ItemReached(item.seq, t))
            idx += 1
        self._index = len(self._items)
        self._events.append(MissionFinished(t))
        return None

    # -------------------------------------------------------------- item -> legs
    def _expand(self, item: MissionItem, start: Vec3) -> list[_Leg] | None:
        """Legs flying ``item`` from the rest point ``start``; [] = done at once, None = unsupported."""
        c, cmd = self.config, item.command
        p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
        if cmd == Cmd.DO_CHANGE_SPEED:
            self._change_speed(int(_nan_or(p1, 1.0)), p2)
            return []
        if cmd == Cmd.NAV_DELAY:
            return [_Leg(HoldSegment(start, max(_nan_or(p1, 0.0), 0.0)), seq=item.seq)]
        if cmd == Cmd.NAV_RETURN_TO_LAUNCH:
            return self._rtl_legs(start, item.seq)
        try:
            ex, ny, up = self._convert(item, self.home)
        except (ValueError, KeyError):
            return None
        here_xy = math.isnan(ex) or math.isnan(ny)
        tx, ty = (start[0], start[1]) if here_xy else (ex, ny)
        tz = _nan_or(up, start[2])
        # p4 is a yaw only for these three (LOITER_* use it for xtrack).
        has_yaw = cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_TAKEOFF, Cmd.NAV_LAND) and not math.isnan(p4)
        yaw = math.pi / 2.0 - math.radians(p4) if has_yaw else None
        if cmd == Cmd.NAV_TAKEOFF:
            if math.isnan(up):
                return None
            legs = []
            if tz > start[2]:
                legs.append(self._climb_leg(start, tz, c.takeoff_speed_mps, "climb"))
            else:
                legs.append(_Leg(HoldSegment(start, 0.0)))
            legs[-1].seq, legs[-1].yaw_rad = item.seq, yaw
            return legs
        if cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME):
            own_radius = cmd == Cmd.NAV_WAYPOINT and not math.isnan(p2) and p2 > 0.0
            radius = p2 if own_radius else c.acceptance_radius_m
            hold = max(_nan_or(p1, 0.0), 0.0)
            seg = LineSegment(start, (tx, ty, tz), self._speed_limits("cruise"))
            return [_Leg(seg, radius, hold, seq=item.seq, yaw_rad=yaw, speed="cruise",
                         default_radius=not own_radius)]
        if cmd == Cmd.NAV_LOITER_TURNS:
            return self._spiral_legs(item, start, (tx, ty), tz, p1, p3)
        if cmd == Cmd.NAV_LAND:
            legs = []
            if math.hypot(tx - start[0], ty - start[1]) > 1e-6:
                seg = LineSegment(start, (tx, ty, start[2]), self._speed_limits("cruise"))
                legs.append(_Leg(seg, c.acceptance_radius_m, speed="cruise", default_radius=True))
                start = seg.end_pos
            land = self._descend_leg(start, item.seq)
            land.yaw_rad = yaw
            return [*legs, land]
        return None

    def _spiral_legs(self, item: MissionItem, start: Vec3, centre: tuple[float, float], z1: float,
                     turns: float, radius_signed: float) -> list[_Leg]:
        c = self.config
        r = abs(radius_signed) if (math.isfinite(radius_signed) and radius_signed != 0.0) \
            else c.loiter_radius_m
        r = max(r, c.min_loiter_radius_m)  # never a degenerate circle (the validator refuses smaller)
        # MAVLink: positive radius = clockwise seen from above = negative ENU angle.
        sense = -1.0 if (math.isnan(radius_signed) or radius_signed >= 0.0) else 1.0
        dx, dy = start[0] - centre[0], start[1] - centre[1]
        d = math.hypot(dx, dy)
        ang = math.atan2(dy, dx) if d > 1e-6 else 0.0
        entry = (centre[0] + r * math.cos(ang), centre[1] + r * math.sin(ang), start[2])
        legs = []
        lim = self._limits(self._cruise_mps, self._vspeed_mps)
        if abs(d - r) > c.circle_tolerance_m or d < c.min_loiter_radius_m:
            approach = LineSegment(start, entry, lim)
            legs.append(_Leg(approach, c.acceptance_radius_m, speed="cruise", default_radius=True))
        else:
            entry = start  # already on the circle (within tolerance): no step to the exact circle
            ang = math.atan2(dy, dx)
        sweep = 2.0 * math.pi * max(_nan_or(turns, 0.0), 0.0)
        if sweep > 1e-9:
            r_eff = math.hypot(entry[0] - centre[0], entry[1] - centre[1])
            seg: Segment = SpiralSegment(centre, r_eff, ang, sense * sweep, entry[2], z1, lim)
        else:
            seg = LineSegment(entry, (entry[0], entry[1], z1), lim)
        legs.append(_Leg(seg, c.acceptance_radius_m, seq=item.seq, speed="cruise", default_radius=True))
        return legs

    def _rtl_legs(self, start: Vec3, seq: int | None) -> list[_Leg]:
        c = self.config
        legs = []
        if start[2] < c.rtl_altitude_m:
            legs.append(self._climb_leg(start, c.rtl_altitude_m, self._vspeed_mps))
            start = legs[-1].segment.end_pos
        if math.hypot(start[0], start[1]) > 1e-6:
            seg = LineSegment(start, (0.0, 0.0, start[2]), self._speed_limits("cruise"))
            legs.append(_Leg(seg, c.acceptance_radius_m, speed="cruise", default_radius=True))
            start = seg.end_pos
        legs.append(self._descend_leg(start, seq))
        return legs

    def _climb_leg(self, start: Vec3, alt_m: float, speed_mps: float, speed: str | None = None) -> _Leg:
        seg = LineSegment(start, (start[0], start[1], alt_m), self._limits(v_mps=speed_mps))
        return _Leg(seg, self.config.acceptance_radius_m, speed=speed, default_radius=True)

    def _descend_leg(self, start: Vec3, seq: int | None) -> _Leg:
        seg = LineSegment(start, (start[0], start[1], 0.0), self._speed_limits("descend"))
        return _Leg(seg, None, land=True, seq=seq, speed="descend")

    def _speed_limits(self, speed: str | None) -> MotionLimits:
        """Limits of a leg planned with the configured ``speed`` (_SPEED_FIELDS)."""
        c = self.config
        if speed == "climb":
            return self._limits(v_mps=c.takeoff_speed_mps)
        if speed == "descend":
            return self._limits(v_mps=c.land_speed_mps)
        return self._limits(self._cruise_mps, self._vspeed_mps)

    def _change_speed(self, speed_type: int, mps: float) -> None:
        c = self.config
        vertical = speed_type in (2, 3)
        if math.isnan(mps) or mps == -1.0:
            return
        if mps == -2.0:
            mps = c.max_vertical_speed_mps if vertical else c.cruise_speed_mps
        if mps <= 0.0:
            return
        if vertical:
            self._vspeed_mps = min(mps, c.max_vertical_speed_mps)
        else:
            self.set_speed(mps)

    def _limits(self, h_mps: float | None = None, v_mps: float | None = None) -> MotionLimits:
        c = self.config
        h = c.max_horizontal_speed_mps if h_mps is None else min(h_mps, c.max_horizontal_speed_mps)
        v = c.max_vertical_speed_mps if v_mps is None else min(v_mps, c.max_vertical_speed_mps)
        return MotionLimits(AxisLimits(h, c.max_horizontal_accel_mps2, c.max_horizontal_jerk_mps3,
                                       c.max_horizontal_snap_mps4),
                            AxisLimits(v, c.max_vertical_accel_mps2, c.max_vertical_jerk_mps3,
                                       c.max_vertical_snap_mps4))
