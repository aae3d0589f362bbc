"""Named parameters: declarations, values, checks and subscribers (design §6, docs/parameters.md).

Each config module declares the parameters of the dataclass it owns beside that dataclass, as
ArduPilot's ``var_info`` tables and PX4's module YAML do: a ``PARAMS`` tuple of `ParamSpec`
and a `Binding` from parameter names to the dataclass's fields. `ParamRegistry` holds the
values of one vehicle and tells its subscribers after every accepted change, so a consumer
rebuilds its config with ``binding.apply(base, registry)`` the moment a ground station sets
a value. The MAVLink PARAM_* protocol over a registry is
:mod:`autopilot.services.params`; nothing here knows the wire.

Pure (stdlib only). Values are floats; an INT32 parameter holds an integral float, a REAL32
parameter that was set holds the float32 the wire carries, one never set holds its default's
exact double (so an untouched registry leaves e.g. the paper's gains bit-identical).
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

REAL32 = 9   # MAV_PARAM_TYPE_REAL32 (checked against pymavlink by tests/contract/test_params.py)
INT32 = 6    # MAV_PARAM_TYPE_INT32
NAME_MAX = 16
AT_ONCE = "at once"

_FIELD_RE = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


def f32(x: float) -> float:
    """x rounded to IEEE single precision (what a PARAM_VALUE carries)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter as a ground station sees it, plus where and when it acts.

    ``field``: the field of the config it is declared beside ('pos_l_lin[3]' = a tuple
    element); ``choices``: the strings an INT32 enum stands for (index = value);
    ``at_most``: another parameter this one must not exceed; ``read_only``: the vehicle sets
    it (``ParamRegistry.set(..., owner=True)``), a ground station cannot; ``effect``: when a
    change takes effect (docs/parameters.md); ``loads``: value -> other parameters that
    setting this one sets too (CTRL_PRESET loads a preset's gains).
    """

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    ptype: int = REAL32
    field: str | None = None
    choices: tuple[str, ...] = ()
    at_most: str | None = None
    read_only: bool = False
    effect: str = AT_ONCE
    loads: Callable[[int], Mapping[str, float]] | None = dataclasses.field(default=None, compare=False)


def field_value(cfg: Any, path: str) -> Any:
    """The value of field ``path`` ('attr' or 'attr[i]') of ``cfg``."""
    m = _FIELD_RE.match(path)
    if m is None:
        raise ValueError(f"bad field path {path!r}")
    value = getattr(cfg, m.group(1))
    return value if m.group(2) is None else value[int(m.group(2))]


@dataclass(frozen=True, slots=True)
class Binding:
    """Parameters that drive the fields of one config dataclass: ``fields`` = (parameter
    name, field path) pairs; a parameter may be bound by several configs."""

    config: str
    fields: tuple[tuple[str, str], ...]

    @staticmethod
    def of(config: type, specs: Sequence[ParamSpec], also: Sequence[tuple[str, str]] = ()) -> Binding:
        """The binding of ``specs``' own fields plus ``also`` (parameters declared elsewhere)."""
        own = tuple((s.name, s.field) for s in specs if s.field is not None)
        return Binding(config.__name__, own + tuple(also))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.fields)

    def values(self, cfg: Any, specs: Sequence[ParamSpec]) -> dict[str, float]:
        """Parameter values that ``cfg`` stands for (enum fields -> their index)."""
        by_name = {s.name: s for s in specs}
        out = {}
        for name, path in self.fields:
            v = field_value(cfg, path)
            choices = by_name[name].choices if name in by_name else ()
            out[name] = float(choices.index(v)) if choices else float(v)
        return out

    def apply(self, base: Any, reg: ParamRegistry) -> Any:
        """``base`` with every bound field replaced by its parameter. A field whose parameter
        equals the base value to float32 precision keeps the base's exact double, integer
        fields stay int and enum fields get their string."""
        changes: dict[str, Any] = {}
        for name, path in self.fields:
            m = _FIELD_RE.match(path)
            assert m is not None, path
            attr, idx = m.group(1), m.group(2)
            current = changes.get(attr, getattr(base, attr))
            old = current if idx is None else current[int(idx)]
            v = reg.get(name)
            choices = reg.spec(name).choices
            if choices:
                new: Any = choices[int(v)]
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


Subscriber = Callable[[frozenset[str]], None]


class ParamRegistry:
    """The values of ``specs`` (in that order: it is the PARAM_VALUE index), checked on every
    change, with subscribers told once per accepted change.

    ``values`` overrides defaults (e.g. the controller preset's gains, a command-line flag);
    an override outside its parameter's range is a ValueError.
    """

    def __init__(self, specs: Sequence[ParamSpec], values: Mapping[str, float] | None = None) -> None:
        self.specs = tuple(specs)
        self._index: dict[str, int] = {}
        for i, s in enumerate(self.specs):
            if not 1 <= len(s.name) <= NAME_MAX:
                raise ValueError(f"parameter name {s.name!r} longer than {NAME_MAX}")
            if s.name in self._index:
                raise ValueError(f"parameter {s.name} declared twice")
            self._index[s.name] = i
        for s in self.specs:
            if s.at_most is not None and s.at_most not in self._index:
                raise ValueError(f"{s.name}: at_most names unknown parameter {s.at_most}")
        self._values = [float(s.default) for s in self.specs]
        for name, v in (values or {}).items():
            i = self._index[name]
            s = self.specs[i]
            if not (math.isfinite(v) and s.min <= v <= s.max):
                raise ValueError(f"{name} = {v:g} not in [{s.min:g}, {s.max:g}]")
            self._values[i] = float(v)
        self._subscribers: list[tuple[frozenset[str], Subscriber]] = []

    # ---------------------------------------------------------------- lookup
    def __len__(self) -> int:
        return len(self.specs)

    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def index(self, name: str) -> int:
        return self._index[name]

    def lookup(self, name: str) -> int | None:
        """Index of ``name`` (or of its upper-case form), None when unknown."""
        i = self._index.get(name)
        return i if i is not None else self._index.get(name.upper())

    def spec(self, name: str) -> ParamSpec:
        return self.specs[self._index[name]]

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def value_at(self, index: int) -> float:
        return self._values[index]

    # --------------------------------------------------------------- changes
    def subscribe(self, names: Iterable[str], callback: Subscriber) -> None:
        """``callback(changed)`` after every accepted change of any of ``names`` (``changed``:
        the subset of ``names`` that changed)."""
        wanted = frozenset(names)
        unknown = wanted - set(self._index)
        if unknown:
            raise KeyError(f"no such parameters: {sorted(unknown)}")
        self._subscribers.append((wanted, callback))

    def unconsumed(self) -> list[str]:
        """Parameters nobody subscribes to and that load nothing (dead ones)."""
        heard = set().union(*(names for names, _ in self._subscribers)) if self._subscribers else set()
        return [s.name for s in self.specs if s.name not in heard and s.loads is None]

    def check(self, name: str, value: float, *, owner: bool = False) -> str | None:
        """Why ``value`` is refused for ``name`` (None = acceptable)."""
        s = self.spec(name)
        if s.read_only and not owner:
            return f"Param {s.name} is read-only"
        if not math.isfinite(value):
            return f"Param {s.name}: {value} not finite"
        if s.ptype == INT32 and value != int(value):
            return f"Param {s.name}: {value:g} not an integer"
        v = f32(value) if s.ptype == REAL32 else value
        # A REAL32 range end travels as its float32 (0.99 arrives as 0.99000001): compare alike.
        lo, hi = (f32(s.min), f32(s.max)) if s.ptype == REAL32 else (s.min, s.max)
        if not lo <= v <= hi:
            return f"Param {s.name}: {value:g} not in [{s.min:g}, {s.max:g}]"
        if s.at_most is not None and v > self.get(s.at_most):
            return f"Param {s.name}: must be <= {s.at_most}"
        for other in self.specs:
            if other.at_most == s.name and self.get(other.name) > v:
                return f"Param {s.name}: must be >= {other.name}"
        return None

    def set(self, name: str, value: float, *, owner: bool = False) -> tuple[str | None, list[str]]:
        """Check and store; returns (refusal reason or None, names whose value changed, the
        parameter itself first). Subscribers are told after every value is stored. ``owner``:
        the vehicle itself sets a read-only parameter."""
        if name not in self._index:
            return f"Param {name} unknown", []
        why = self.check(name, value, owner=owner)
        if why is not None:
            return why, []
        s = self.spec(name)
        changed: list[str] = []
        new = float(int(value)) if s.ptype == INT32 else f32(value)
        i = self._index[name]
        if self._values[i] != new:
            self._values[i] = new
            changed.append(name)
            if s.loads is not None:
                for other, v in s.loads(int(new)).items():
                    j = self._index[other]
                    if f32(self._values[j]) != f32(v):
                        self._values[j] = float(v)  # the exact double of what is loaded
                        changed.append(other)
        if changed:
            done = frozenset(changed)
            for names, callback in self._subscribers:
                if names & done:
                    callback(names & done)
        return None, changed


def markdown_table(reg: ParamRegistry, bindings: Sequence[Binding]) -> str:
    """The reference table of docs/parameters.md: every parameter with its default (this
    registry's value), the config fields it drives and when a change takes effect."""
    drives: dict[str, list[str]] = {}
    for b in bindings:
        for name, path in b.fields:
            drives.setdefault(name, []).append(f"`{b.config}.{path}`")
    rows = ["| Name | Type | Default | Range | Unit | Meaning | Takes effect |",
            "|---|---|---|---|---|---|---|"]
    for s in reg.specs:
        t = "INT32" if s.ptype == INT32 else "REAL32"
        maps = f" -> {', '.join(drives[s.name])}" if s.name in drives else ""
        effect = f"read-only: {s.effect}" if s.read_only else s.effect
        rows.append(f"| `{s.name}` | {t} | {reg.get(s.name):g} | {s.min:g} .. {s.max:g} | {s.unit} | "
                    f"{s.description}{maps} | {effect} |")
    return "\n".join(rows)
