"""MAVLink parameter protocol over the vehicle's parameter registry (docs/parameters.md).

`ParamProtocol` speaks PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET as a pure state
machine over an :class:`~autopilot.param_registry.ParamRegistry` (which holds the values,
checks them and tells the consumers that subscribed): ``handle(msg, now_s)`` answers a read
or a set at once and queues a list, whose PARAM_VALUEs ``tick(now_s)`` releases at
``list_rate_hz`` so a full list never floods the link. Nothing here knows what a parameter
drives; each config module declares its own (``PARAMS`` beside its dataclass).

Encoding. INT32 parameters travel **bytewise** (the int's 4 bytes in the float field), as the
spec's parameter page prescribes; the vehicle advertises
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (16) in AUTOPILOT_VERSION (``CAPABILITIES``
below). MAVSDK decodes bytewise for every non-ArduPilot autopilot. MAVProxy decodes bytewise
only for PX4 autopilots: for ours it *shows* an INT32 value as a tiny float (1 -> 1.4e-45) but
its ``param set NAME 2`` sends REAL32 2.0, which we accept (an integral REAL32 value for an
INT32 parameter is read as a plain cast). REAL32 parameters have no such issue.

A refused PARAM_SET (unknown name, wrong type, NaN/inf, out of range, inconsistent with
another parameter, read-only) gets a STATUSTEXT, a PARAM_ERROR to the sender and — for a known
name — the unchanged PARAM_VALUE, as the spec requires. An accepted one is echoed with a
PARAM_VALUE for every parameter it changed (CTRL_PRESET changes many).
"""

from __future__ import annotations

import struct
from collections import deque
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.param_registry import INT32, NAME_MAX, REAL32, ParamRegistry
from autopilot.services.telemetry import TelemetryEncoder

__all__ = ["CAPABILITIES", "INT32", "REAL32", "ParamProtocol", "bytewise_to_value", "int_to_bytewise"]

# AUTOPILOT_VERSION bits this protocol makes true.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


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


class ParamProtocol:
    """The parameter protocol endpoint of one vehicle.

    Parameters
    ----------
    mav : this vehicle's pymavlink codec (srcSystem / srcComponent identify us).
    registry : the parameters served (their order is the PARAM_VALUE index).
    encoder : shared TelemetryEncoder for STATUSTEXT; a private one when omitted.
    list_rate_hz : PARAM_VALUE pacing of a full list (messages per second).
    """

    def __init__(self, mav: Any, registry: ParamRegistry, *, encoder: TelemetryEncoder | None = None,
                 list_rate_hz: float = 200.0) -> None:
        self.mav = mav
        self.registry = registry
        self.encoder = encoder or TelemetryEncoder(mav)
        self.list_period_s = 1.0 / list_rate_hz
        self._pending: deque[int] = deque()
        self._next_list_s = 0.0

    def __len__(self) -> int:
        return len(self.registry)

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
            self._pending = deque(range(len(self.registry)))  # a repeated request restarts the list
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
        """PARAM_VALUE of the parameter at ``index`` (also what the vehicle broadcasts when it
        changes a parameter itself)."""
        s = self.registry.specs[index]
        v = self.registry.value_at(index)
        wire = int_to_bytewise(int(v)) if s.ptype == INT32 else v
        return self.mav.param_value_encode(s.name.encode("ascii"), wire, s.ptype, len(self.registry), index)

    def _error(self, msg: Any, name: str, index: int, code: int, text: str) -> list[Any]:
        out = list(self.encoder.statustext(text, mavlink.MAV_SEVERITY_WARNING))
        out.append(self.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                               name.encode("ascii", errors="replace")[:NAME_MAX],
                                               index, code))
        return out

    def _read(self, msg: Any) -> list[Any]:
        name = str(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.registry):
                return self._error(msg, name, msg.param_index, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                                   f"Param index {msg.param_index} unknown")
            return [self.param_value(msg.param_index)]
        i = self.registry.lookup(name)
        if i is None:
            return self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"Param {name} unknown")
        return [self.param_value(i)]

    def _set(self, msg: Any) -> list[Any]:
        name = str(msg.param_id)
        i = self.registry.lookup(name)
        if i is None:
            return self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"Param {name} unknown")
        reg = self.registry
        spec = reg.specs[i]
        value = self._decode(msg.param_value, msg.param_type)
        code = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        changed: list[str] = []
        if value is None:
            why: str | None = f"Param {spec.name}: type {msg.param_type} not supported"
        elif spec.read_only:
            why, code = f"Param {spec.name} is read-only", mavlink.MAV_PARAM_ERROR_READ_ONLY
        else:
            why, changed = reg.set(spec.name, value)  # subscribers apply it before we echo
        if why is not None:
            return self._error(msg, spec.name, i, code, why) + [self.param_value(i)]
        return [self.param_value(reg.index(n)) for n in changed] if changed else [self.param_value(i)]

    @staticmethod
    def _decode(raw: float, ptype: int) -> float | None:
        if ptype == REAL32:
            return float(raw)  # for an INT32 parameter: MAVProxy's plain cast; _check wants it integral
        if ptype in (mavlink.MAV_PARAM_TYPE_REAL64, mavlink.MAV_PARAM_TYPE_INT64,
                     mavlink.MAV_PARAM_TYPE_UINT64):
            return None
        return bytewise_to_value(raw, ptype)

