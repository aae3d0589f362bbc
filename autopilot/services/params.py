"""MAVLink parameter protocol over the stack's named parameters (docs/parameters.md).

`ParamStore` holds every parameter (name <= 16 chars, value as float, MAV_PARAM_TYPE REAL32 or
INT32) and speaks the parameter protocol as a pure state machine: ``handle(msg, now_s)``
answers PARAM_REQUEST_READ / PARAM_SET at once and queues PARAM_REQUEST_LIST, whose
PARAM_VALUEs ``tick(now_s)`` releases at ``list_rate_hz`` so a full list never floods the link.

Encoding. INT32 parameters travel **bytewise** (the int's 4 bytes in the float field), as the
spec's parameter page prescribes; the app must advertise
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (16) in AUTOPILOT_VERSION (telemetry's
DEFAULT_CAPABILITIES does). MAVSDK decodes bytewise for every non-ArduPilot autopilot. MAVProxy
decodes bytewise only for PX4 autopilots: for ours it *shows* an INT32 value as a tiny float
(1 -> 1.4e-45) but its ``param set NAME 2`` sends REAL32 2.0, which we accept (an integral REAL32
value for an INT32 parameter is read as a plain cast). REAL32 parameters have no such issue.

A refused PARAM_SET (unknown name, wrong type, NaN/inf, out of range, inconsistent with
another parameter) gets a STATUSTEXT, a PARAM_ERROR to the sender and — for a known name — the
unchanged PARAM_VALUE, as the spec requires. An accepted one is echoed with PARAM_VALUE and
reported through ``on_change(name, value)`` (only when the value really changed).

`apply_to_controller_config(base)` maps the gain parameters (Tables H2-H4) onto
``ControllerConfig`` with ``dataclasses.replace``, so a changed gain takes effect at the next
control step; fields whose parameter still equals the base value (to float32 precision) keep
the base's exact double, so an untouched store leaves the paper's numbers bit-identical.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.control.controller import PRESETS, ControllerConfig
from autopilot.services.commander import CommanderConfig
from autopilot.services.telemetry import TelemetryEncoder

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
NAME_MAX = 16


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter. ``field`` = ControllerConfig field it drives ('pos_l_lin[3]' for a tuple
    element); ``choices`` = the string values an INT32 enum stands for (index = value)."""

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    ptype: int = REAL32
    field: str | None = None
    choices: tuple[str, ...] = ()


def _c(name: str, field: str, lo: float, hi: float, unit: str, desc: str) -> ParamSpec:
    # Controller-mapped REAL32; the default comes from the ControllerConfig given to the store.
    return ParamSpec(name, math.nan, lo, hi, unit, desc, REAL32, field)


_POS = [_c(f"POS_L{i + 1}1", f"pos_l_lin[{i}]", 0.0, 1e6, "-",
           f"Position FESO linear gain l_{i + 1}1 (2.6, H2)") for i in range(5)]
_POS += [_c(f"POS_L{i + 1}2", f"pos_l_frac[{i}]", 0.0, 1e4, "-",
            f"Position FESO fractional gain l_{i + 1}2 (2.6, H2)") for i in range(5)]
_ALT = [_c(f"ALT_LZ{2 * i + 1}", f"alt_l_lin[{i}]", 0.0, 1e6, "-",
           f"Altitude FESO linear gain l_z{2 * i + 1} (E2, H3)") for i in range(3)]
_ALT += [_c(f"ALT_LZ{2 * i + 2}", f"alt_l_frac[{i}]", 0.0, 1e4, "-",
            f"Altitude FESO fractional gain l_z{2 * i + 2} (E2, H3)") for i in range(3)]

PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("CTRL_PRESET", 0, 0, len(PRESETS) - 1, "enum",
              "Controller preset; setting it loads all controller-mapped parameters from that preset "
              "(" + ", ".join(f"{i} {p}" for i, p in enumerate(PRESETS)) + ")", INT32, None, PRESETS),
    ParamSpec("OBS_KIND", 0, 0, 2, "enum", "Observer kind: 0 feso (paper), 1 leso, 2 neso (design §3.6)",
              INT32, "observer_kind", ("feso", "leso", "neso")),
    ParamSpec("OBS_SUBSTEPS", 1, 1, 20, "-", "Euler substeps per control step of the observers",
              INT32, "observer_substeps"),
    _c("OBS_NESO_DELTA", "neso_delta_m", 1e-6, 10.0, "m", "Linear zone half-width of the neso baseline"),
    *_POS,
    _c("POS_ALPHA", "pos_alpha", 0.01, 0.99, "-", "Position FESO exponent alpha (H2)"),
    _c("POS_C1", "c1", 0.0, 100.0, "1/s", "Position backstepping gain c_1 (2.5, H2)"),
    _c("POS_C2", "c2", 0.0, 100.0, "1/s", "Position backstepping gain c_2 (2.5, H2)"),
    _c("POS_C3", "c3", 0.0, 100.0, "1/s", "Position backstepping gain c_3 (2.5, H2)"),
    _c("POS_K5", "k5", 0.0, 100.0, "1/s", "Position sliding-surface gain k_5 (2.5, H2)"),
    _c("POS_KS", "k_s", 0.0, 100.0, "-", "Position switching gain k_s (2.5, H2)"),
    _c("POS_GAMMA", "gamma", 0.01, 0.99, "-", "Position switching exponent gamma (2.5, H2)"),
    *_ALT,
    _c("ALT_ALPHA", "alt_alpha", 0.01, 0.99, "-", "Altitude FESO exponent alpha_z (E2, H3)"),
    _c("ALT_C1", "c_z1", 0.0, 100.0, "1/s", "Altitude backstepping gain c_z1 (E4, H3)"),
    _c("ALT_KZ", "k_z_gain", 0.0, 100.0, "1/s", "Altitude gain k_z of E4 (a controller gain, not drag; H3)"),
    _c("ALT_KSZ", "k_sz", 0.0, 100.0, "-", "Altitude switching gain k_sz (E4, H3)"),
    _c("ALT_GAMMA", "gamma_z", 0.01, 0.99, "-", "Altitude switching exponent gamma_z (E4, H3)"),
    _c("YAW_C1", "c_psi1", 0.0, 100.0, "1/s", "Yaw backstepping gain c_psi1 (F1, H4)"),
    _c("YAW_C2", "c_psi2", 0.0, 100.0, "1/s", "Yaw backstepping gain c_psi2 (F1, H4)"),
    _c("YAW_KS", "k_s_psi", 0.0, 100.0, "-", "Yaw switching gain k_s_psi (F1, H4)"),
    _c("YAW_GAMMA", "gamma_psi", 0.01, 0.99, "-", "Yaw switching exponent gamma_psi (F1, H4)"),
    ParamSpec("TAU_OPT", 0, 0, 2, "enum",
              "tau_z derivative handling: 0 lumped, 1 numeric, 2 extension (design §3.3)",
              INT32, "tau_derivs", ("lumped", "numeric", "extension")),
    _c("TAU_WF", "tau_filter_omega_radps", 1.0, 1000.0, "rad/s",
       "tau_z filter natural frequency omega_f (2.4)"),
    _c("TAU_ZETA", "tau_filter_zeta", 0.1, 2.0, "-", "tau_z filter damping zeta (2.4)"),
    ParamSpec("CHAIN_SRC", 0, 0, 1, "enum",
              "Source of p2..p4: 0 feso, 1 truth (measured + model; design §3.4)",
              INT32, "chain_source", ("feso", "truth")),
    _c("MAX_TILT_DEG", "max_tilt_deg", 1.0, 89.0, "deg", "Tilt limit applied to the attitude command"),
    _c("U1_MIN", "u1_min_mps2", 0.0, 100.0, "m/s^2", "Minimum thrust per unit mass u1"),
    _c("U1_MAX", "u1_max_mps2", 0.1, 100.0, "m/s^2", "Maximum thrust per unit mass u1"),
    _c("U23_MAX", "u2u3_max_radps2", 0.1, 1e4, "rad/s^2", "Roll/pitch input limit |u2|, |u3|"),
    _c("U4_MAX", "u4_max_radps2", 0.1, 1e4, "rad/s^2", "Yaw input limit |u4|"),
    ParamSpec("CTRL_RATE_HZ", 250, 10, 2000, "Hz", "Control rate (read at start; HIL lockstep step)", INT32),
    ParamSpec("TEL_ATT_HZ", 10, 0, 100, "Hz", "Default ATTITUDE rate (0 = off; at start)"),
    ParamSpec("TEL_POS_HZ", 10, 0, 100, "Hz", "Default LOCAL_POSITION_NED / GLOBAL_POSITION_INT rate"),
    ParamSpec("TEL_HUD_HZ", 4, 0, 100, "Hz", "Default VFR_HUD rate"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.0, 0.1, 100.0, "m", "Takeoff altitude when a command gives none"),
    ParamSpec("MIS_MAX_ALT", 50.0, 1.0, 1000.0, "m", "Highest altitude above home a mission/command may ask"),
    ParamSpec("MIS_MAX_DIST", 500.0, 1.0, 10000.0, "m", "Farthest horizontal distance from home of an item"),
    ParamSpec("MIS_MAX_SPEED", 5.0, 0.1, 50.0, "m/s", "Highest horizontal speed a mission/command may ask"),
    ParamSpec("MIS_SPEED", 1.0, 0.05, 50.0, "m/s", "Default horizontal cruise speed"),
    ParamSpec("MIS_CLIMB_SPD", 0.5, 0.05, 10.0, "m/s", "Climb speed of takeoff and altitude changes"),
    ParamSpec("MIS_DESC_SPD", 0.4, 0.05, 10.0, "m/s", "Descent speed of landing"),
    ParamSpec("MIS_ACC_RAD", 0.3, 0.01, 50.0, "m", "Waypoint acceptance radius"),
    ParamSpec("RTL_ALT", 5.0, 0.5, 100.0, "m", "Return altitude above home"),
    ParamSpec("LND_DISARM_S", 2.0, 0.0, 60.0, "s", "Auto-disarm delay after touchdown (0 = never)"),
    ParamSpec("FS_HIL_TIMEOUT", 1.0, 0.05, 60.0, "s",
              "No HIL data for this long -> failsafe (sim link lost)"),
    ParamSpec("FS_GCS_TIMEOUT", 0.0, 0.0, 600.0, "s",
              "No GCS heartbeat for this long -> FS_GCS_ACTION (0 = off)"),
    ParamSpec("FS_GCS_ACTION", 2, 0, 3, "enum", "Ground-link loss action: 0 none, 1 hold, 2 rtl, 3 land",
              INT32, None, ("none", "hold", "rtl", "land")),
)

# (a, b): a must not exceed b.
_ORDER = (("U1_MIN", "U1_MAX"), ("MIS_TAKEOFF_ALT", "MIS_MAX_ALT"), ("MIS_SPEED", "MIS_MAX_SPEED"),
          ("RTL_ALT", "MIS_MAX_ALT"))
# parameter -> navigator.NavigatorConfig field
_NAVIGATOR_FIELDS = (("MIS_SPEED", "cruise_speed_mps"), ("MIS_MAX_SPEED", "max_horizontal_speed_mps"),
                     ("MIS_CLIMB_SPD", "takeoff_speed_mps"), ("MIS_DESC_SPD", "land_speed_mps"),
                     ("MIS_ACC_RAD", "acceptance_radius_m"), ("RTL_ALT", "rtl_altitude_m"))
_FIELD_RE = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


def f32(x: float) -> float:
    """x rounded to IEEE single precision (what a PARAM_VALUE carries)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def int_to_bytewise(v: int) -> float:
    """INT32 value -> the float whose 4 bytes are the int's (PARAM_ENCODE_BYTEWISE)."""
    return float(struct.unpack("<f", struct.pack("<i", int(v)))[0])


def bytewise_to_value(raw: float, ptype: int) -> float | None:
    """Decode a bytewise-encoded param_value of type ``ptype`` (None for 64-bit types)."""
    b = struct.pack("<f", raw)
    fmt = {mavlink.MAV_PARAM_TYPE_INT32: ("<i", 4), mavlink.MAV_PARAM_TYPE_UINT32: ("<I", 4),
           mavlink.MAV_PARAM_TYPE_INT16: ("<h", 2), mavlink.MAV_PARAM_TYPE_UINT16: ("<H", 2),
           mavlink.MAV_PARAM_TYPE_INT8: ("<b", 1), mavlink.MAV_PARAM_TYPE_UINT8: ("<B", 1)}.get(ptype)
    if ptype == REAL32:
        return raw
    if fmt is None:
        return None
    return float(struct.unpack(fmt[0], b[:fmt[1]])[0])


def _get_field(cfg: Any, path: str) -> Any:
    m = _FIELD_RE.match(path)
    assert m is not None, path
    value = getattr(cfg, m.group(1))
    return value if m.group(2) is None else value[int(m.group(2))]


class ParamStore:
    """The vehicle's parameters and their protocol endpoint.

    Parameters
    ----------
    mav : this vehicle's pymavlink codec (srcSystem / srcComponent identify us).
    controller_config : gives the defaults of the controller-mapped parameters.
    preset : name of that config's preset (the CTRL_PRESET default), one of controller.PRESETS.
    encoder : shared TelemetryEncoder for STATUSTEXT; a private one when omitted.
    on_change : ``callback(name, value)`` after each accepted change.
    list_rate_hz : PARAM_VALUE pacing of a full list (messages per second).
    """

    def __init__(self, mav: Any, controller_config: ControllerConfig | None = None, *, preset: str = "paper",
                 encoder: TelemetryEncoder | None = None,
                 on_change: Callable[[str, float], None] | None = None,
                 list_rate_hz: float = 200.0, specs: Sequence[ParamSpec] = PARAM_SPECS) -> None:
        self.mav = mav
        self.encoder = encoder or TelemetryEncoder(mav)
        self.on_change = on_change
        self.list_period_s = 1.0 / list_rate_hz
        self.specs = tuple(specs)
        for s in self.specs:
            if len(s.name) > NAME_MAX:
                raise ValueError(f"parameter name {s.name!r} longer than {NAME_MAX}")
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self._values: list[float] = [self._default(s, controller_config or ControllerConfig(), preset)
                                     for s in self.specs]
        self._pending: deque[int] = deque()
        self._next_list_s = 0.0

    @staticmethod
    def _default(s: ParamSpec, cfg: ControllerConfig, preset: str) -> float:
        if s.name == "CTRL_PRESET":
            return float(PRESETS.index(preset))
        if s.field is None:
            return float(s.default)
        v = _get_field(cfg, s.field)
        return float(s.choices.index(v)) if s.choices else float(v)

    # ------------------------------------------------------------------ local access
    def __len__(self) -> int:
        return len(self.specs)

    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def spec(self, name: str) -> ParamSpec:
        return self.specs[self._index[name]]

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def set(self, name: str, value: float) -> str | None:
        """Set locally with the same checks as PARAM_SET; returns the refusal reason or None.
        Does not call ``on_change`` (the caller knows what it changed)."""
        i = self._index.get(name)
        if i is None:
            return f"Param {name} unknown"
        why = self._check(i, value)
        if why is None:
            self._store(i, value)
        return why

    # ------------------------------------------------------------------ protocol
    def handle(self, msg: Any, now_s: float) -> list[Any]:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (others: [])."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return []
        if msg.target_system not in (0, self.mav.srcSystem) or \
                msg.target_component not in (0, self.mav.srcComponent):
            return []
        if kind == "PARAM_REQUEST_LIST":
            self._pending = deque(range(len(self.specs)))  # a repeated request restarts the list
            self._next_list_s = now_s
            return self.tick(now_s)
        if kind == "PARAM_REQUEST_READ":
            return self._read(msg)
        return self._set(msg)

    def tick(self, now_s: float, max_burst: int = 8) -> list[Any]:
        """PARAM_VALUEs of a running list that are due (at most ``max_burst`` per call)."""
        out: list[Any] = []
        while self._pending and now_s >= self._next_list_s and len(out) < max_burst:
            out.append(self.param_value(self._pending.popleft()))
            self._next_list_s += self.list_period_s
        if self._next_list_s < now_s - self.list_period_s:
            self._next_list_s = now_s  # do not bank a burst after a pause
        return out

    @property
    def listing(self) -> bool:
        return bool(self._pending)

    def param_value(self, index: int) -> Any:
        s = self.specs[index]
        v = self._values[index]
        wire = int_to_bytewise(int(v)) if s.ptype == INT32 else v
        return self.mav.param_value_encode(s.name.encode("ascii"), wire, s.ptype, len(self.specs), index)

    def _error(self, msg: Any, name: str, index: int, code: int, text: str) -> list[Any]:
        out = list(self.encoder.statustext(text, mavlink.MAV_SEVERITY_WARNING))
        out.append(self.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                               name.encode("ascii", errors="replace")[:NAME_MAX],
                                               index, code))
        return out

    def _lookup(self, name: str) -> int | None:
        i = self._index.get(name)
        return i if i is not None else self._index.get(name.upper())

    def _read(self, msg: Any) -> list[Any]:
        name = str(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.specs):
                return self._error(msg, name, msg.param_index, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                                   f"Param index {msg.param_index} unknown")
            return [self.param_value(msg.param_index)]
        i = self._lookup(name)
        if i is None:
            return self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"Param {name} unknown")
        return [self.param_value(i)]

    def _set(self, msg: Any) -> list[Any]:
        name = str(msg.param_id)
        i = self._lookup(name)
        if i is None:
            return self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"Param {name} unknown")
        spec = self.specs[i]
        value = self._decode(spec, msg.param_value, msg.param_type)
        if value is None:
            why: str | None = f"Param {spec.name}: type {msg.param_type} not supported"
        else:
            why = self._check(i, value)
        if why is not None:
            out = self._error(msg, spec.name, i, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, why)
            return out + [self.param_value(i)]
        assert value is not None
        changed = self._store(i, value)
        out = [self.param_value(j) for j in changed] if changed else [self.param_value(i)]
        if self.on_change is not None:
            for j in changed:
                self.on_change(self.specs[j].name, self._values[j])
        return out

    @staticmethod
    def _decode(spec: ParamSpec, raw: float, ptype: int) -> float | None:
        if ptype == REAL32:
            return float(raw)  # for an INT32 parameter: MAVProxy's plain cast; _check wants it integral
        if ptype in (mavlink.MAV_PARAM_TYPE_REAL64, mavlink.MAV_PARAM_TYPE_INT64,
                     mavlink.MAV_PARAM_TYPE_UINT64):
            return None
        return bytewise_to_value(raw, ptype)

    def _check(self, i: int, value: float) -> str | None:
        s = self.specs[i]
        if not math.isfinite(value):
            return f"Param {s.name}: {value} not finite"
        if s.ptype == INT32 and value != int(value):
            return f"Param {s.name}: {value:g} not an integer"
        v = f32(value) if s.ptype == REAL32 else value
        if not s.min <= v <= s.max:
            return f"Param {s.name}: {value:g} not in [{s.min:g}, {s.max:g}]"
        for a, b in _ORDER:
            if s.name in (a, b):
                va = v if s.name == a else self.get(a)
                vb = v if s.name == b else self.get(b)
                if va > vb:
                    other = b if s.name == a else a
                    return f"Param {s.name}: must be {'<=' if s.name == a else '>='} {other}"
        return None

    def _store(self, i: int, value: float) -> list[int]:
        """Store a checked value; returns the indices whose value changed."""
        s = self.specs[i]
        new = float(int(value)) if s.ptype == INT32 else f32(value)
        changed: list[int] = []
        if self._values[i] != new:
            self._values[i] = new
            changed.append(i)
        if s.name == "CTRL_PRESET" and changed:
            changed += self.load_controller_config(ControllerConfig.preset(PRESETS[int(new)]))
        return changed

    # ------------------------------------------------------------------ mapping to configs
    def load_controller_config(self, cfg: ControllerConfig) -> list[int]:
        """Copy every controller-mapped field of ``cfg`` into the store; returns changed indices."""
        changed = []
        for j, s in enumerate(self.specs):
            if s.field is None:
                continue
            v = _get_field(cfg, s.field)
            new = float(s.choices.index(v)) if s.choices else float(v)
            if f32(self._values[j]) != f32(new):
                self._values[j] = new
                changed.append(j)
        return changed

    def apply_to_controller_config(self, base: ControllerConfig) -> ControllerConfig:
        """``base`` with every mapped field replaced by its parameter (see module docstring)."""
        changes: dict[str, Any] = {}
        for s, v in zip(self.specs, self._values, strict=True):
            if s.field is None:
                continue
            m = _FIELD_RE.match(s.field)
            assert m is not None
            attr, idx = m.group(1), m.group(2)
            current = changes.get(attr, getattr(base, attr))
            old = current if idx is None else current[int(idx)]
            if s.choices:
                new: Any = s.choices[int(v)]
            elif isinstance(old, int) and not isinstance(old, bool):
                new = int(v)
            else:
                new = old if f32(float(old)) == f32(v) else v
            if new == old:
                continue
            if idx is None:
                changes[attr] = new
            else:
                seq = list(current)
                seq[int(idx)] = new
                changes[attr] = tuple(seq)
        return dataclasses.replace(base, **changes) if changes else base

    def apply_to_commander_config(self, base: CommanderConfig) -> CommanderConfig:
        return dataclasses.replace(base, default_takeoff_alt_m=self.get("MIS_TAKEOFF_ALT"),
                                   max_alt_m=self.get("MIS_MAX_ALT"), max_speed_mps=self.get("MIS_MAX_SPEED"))

    def apply_to_navigator_config(self, base: Any) -> Any:
        """``base`` (navigator.NavigatorConfig) with the MIS_* / RTL_ALT speeds and distances
        replaced; fields the base does not have are skipped."""
        names = {f.name for f in dataclasses.fields(base)}
        changes = {f: self.get(p) for p, f in _NAVIGATOR_FIELDS if f in names}
        return dataclasses.replace(base, **changes)

    def stream_defaults_s(self, base: dict[int, float]) -> dict[int, float]:
        """StreamScheduler defaults with TEL_*_HZ applied (rate 0 -> interval 0 = off)."""
        out = dict(base)
        for name, ids in (("TEL_ATT_HZ", (mavlink.MAVLINK_MSG_ID_ATTITUDE,)),
                          ("TEL_POS_HZ", (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                          mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)),
                          ("TEL_HUD_HZ", (mavlink.MAVLINK_MSG_ID_VFR_HUD,))):
            hz = self.get(name)
            for mid in ids:
                out[mid] = 1.0 / hz if hz > 0 else 0.0
        return out

    def markdown_table(self) -> str:
        """The reference table of docs/parameters.md (defaults of this store)."""
        rows = ["| Name | Type | Default | Range | Unit | Meaning |", "|---|---|---|---|---|---|"]
        for s, v in zip(self.specs, self._values, strict=True):
            t = "INT32" if s.ptype == INT32 else "REAL32"
            maps = f" -> `ControllerConfig.{s.field}`" if s.field else ""
            rows.append(f"| `{s.name}` | {t} | {v:g} | {s.min:g} .. {s.max:g} | {s.unit} | "
                        f"{s.description}{maps} |")
        return "\n".join(rows)
