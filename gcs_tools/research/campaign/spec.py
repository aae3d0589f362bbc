"""Campaign specs (TOML) and their expansion into flights, pure: no files are written here.

A spec names the experiment, the fixed settings, the swept axes and the pass criteria::

    name = "h3_stochastic_gusts"
    experiment = "h3"              # h3 | h5 (the paper's references)
    preset = "paper"               # fixed settings: any axis name may be fixed here
    gust = "stochastic"            # paper | stochastic | none
    repeat = 1                     # draws of the random axes per grid point
    max_flights = 100000           # refuse larger expansions

    [axes.seed]                    # one table per axis, in the order of the grid
    range = [0, 1000]              # ints start, stop (exclusive)[, step]
    [axes.preset]
    values = ["paper", "tuned"]
    [axes.mass_scale]
    random = { distribution = "normal", mean = 1.0, std = 0.05, seed = 11 }

    [pass]
    max_tilt_deg = 80.0
    iae_max_m_s = 60.0
    max_faults = 0

Rows are the Cartesian product of the list/range axes (first axis outermost), each repeated
``repeat`` times; a random axis is drawn per row from ``numpy.random.default_rng((seed, row_id))``,
so a row's values depend only on the spec and its row id, never on the order flights finish or
on ``--limit``. Every error names the key it is about (:class:`SpecError`).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

EXPERIMENTS = ("h3", "h5")
GUSTS = ("paper", "stochastic", "none")
PRESETS = ("paper", "paper_h1", "tuned")
DISTRIBUTIONS = ("normal", "uniform", "lognormal")
DEFAULT_MAX_FLIGHTS = 100_000


@dataclass(frozen=True)
class AxisKind:
    """What an axis (or fixed setting) means, its type and its valid range."""

    type: type
    help: str
    minimum: float | None = None
    choices: tuple[str, ...] | None = None
    exclusive_min: bool = False


# Every name a spec may sweep or fix. Scales multiply Table H1-H4 values (1 = nominal).
AXES: dict[str, AxisKind] = {
    "seed": AxisKind(int, "stochastic gust seed", minimum=0),
    "preset": AxisKind(str, "controller preset", choices=PRESETS),
    "gust": AxisKind(str, "gust model", choices=GUSTS),
    "gust_sigma_scale": AxisKind(float, "stochastic gust sigma x this", minimum=0.0),
    "feso_scale": AxisKind(float, "Table H5 row: omega_i, l_j2, l_zk x this", minimum=0.0, exclusive_min=True),
    "controller_scale": AxisKind(float, "Table H6 row: c_i, k5, k_s, c_z1, k_z, k_sz x this",
                                 minimum=0.0, exclusive_min=True),
    "mass_scale": AxisKind(float, "true mass / Table H1 mass (thrust effectiveness, drag per unit mass)",
                           minimum=0.0, exclusive_min=True),
    "inertia_scale": AxisKind(float, "true inertia / Table H1 inertia (u2..u4 effectiveness)",
                              minimum=0.0, exclusive_min=True),
    "drag_scale": AxisKind(float, "true drag coefficients K_i / Table H1", minimum=0.0),
    "pos_noise_m": AxisKind(float, "white noise on the measured position (1 sigma)", minimum=0.0),
    "vel_noise_mps": AxisKind(float, "white noise on the measured velocity (1 sigma)", minimum=0.0),
    "att_noise_rad": AxisKind(float, "white noise on the measured attitude (1 sigma)", minimum=0.0),
    "noise_seed": AxisKind(int, "seed of the measurement noise", minimum=0),
    "duration_s": AxisKind(float, "flight length (default: the reference's)", minimum=0.0, exclusive_min=True),
}
DEFAULTS: dict[str, Any] = {
    "seed": 0, "preset": "paper", "gust": "paper", "gust_sigma_scale": 1.0, "feso_scale": 1.0,
    "controller_scale": 1.0, "mass_scale": 1.0, "inertia_scale": 1.0, "drag_scale": 1.0,
    "pos_noise_m": 0.0, "vel_noise_mps": 0.0, "att_noise_rad": 0.0, "noise_seed": 0, "duration_s": None,
}
PASS_KEYS = {"max_tilt_deg": float, "iae_max_m_s": float, "max_faults": int}
TOP_KEYS = {"name", "description", "experiment", "repeat", "max_flights", "axes", "pass"} | set(AXES)


class SpecError(ValueError):
    """A spec that cannot be flown; ``key`` names the offending key (dotted)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class Axis:
    name: str
    values: tuple[Any, ...] | None = None       # list or range axes
    random: Mapping[str, Any] | None = None     # {distribution, params..., seed}


@dataclass(frozen=True)
class PassCriteria:
    max_tilt_deg: float | None = None
    iae_max_m_s: float | None = None
    max_faults: int = 0


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    experiment: str
    fixed: Mapping[str, Any]
    axes: tuple[Axis, ...]
    repeat: int = 1
    max_flights: int = DEFAULT_MAX_FLIGHTS
    criteria: PassCriteria = field(default_factory=PassCriteria)
    description: str = ""

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.values is not None)

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.random is not None)

    def n_flights(self) -> int:
        n = self.repeat
        for a in self.grid_axes:
            n *= len(a.values or ())
        return n

    def row(self, row_id: int) -> dict[str, Any]:
        """The settings of flight ``row_id`` (0-based, the spec's fixed order)."""
        if not 0 <= row_id < self.n_flights():
            raise IndexError(f"row {row_id} outside 0..{self.n_flights() - 1}")
        grid = self.grid_axes
        sizes = [len(a.values or ()) for a in grid]
        idx = row_id // self.repeat
        out: dict[str, Any] = {**DEFAULTS, **self.fixed}
        for a, size, stride in zip(grid, sizes, _strides(sizes), strict=True):
            out[a.name] = (a.values or ())[(idx // stride) % size]
        for a in self.random_axes:
            out[a.name] = _draw(a, row_id)
        out["row_id"] = row_id
        out["experiment"] = self.experiment
        return out

    def rows(self, limit: int | None = None) -> list[dict[str, Any]]:
        n = self.n_flights() if limit is None else min(limit, self.n_flights())
        return [self.row(i) for i in range(n)]


def _strides(sizes: list[int]) -> list[int]:
    strides = []
    acc = 1
    for s in reversed(sizes):
        strides.append(acc)
        acc *= s
    return list(reversed(strides))


def _draw(axis: Axis, row_id: int) -> Any:
    r = axis.random or {}
    rng = np.random.default_rng((int(r.get("seed", 0)), row_id))
    dist = r["distribution"]
    if dist == "normal":
        v = float(rng.normal(float(r["mean"]), float(r["std"])))
    elif dist == "lognormal":
        v = float(rng.lognormal(float(r["mean"]), float(r["std"])))
    else:
        v = float(rng.uniform(float(r["low"]), float(r["high"])))
    kind = AXES[axis.name]
    if kind.type is int:
        return int(round(v))
    if kind.minimum is not None:  # a draw past a physical bound is clipped to it (documented)
        v = max(v, kind.minimum + (1e-6 if kind.exclusive_min else 0.0))
    return v


def _check_value(key: str, name: str, value: Any) -> Any:
    kind = AXES[name]
    if kind.type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind.type is int and isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, kind.type) or isinstance(value, bool):
        raise SpecError(key, f"must be {kind.type.__name__}, got {value!r}")
    if kind.choices is not None and value not in kind.choices:
        raise SpecError(key, f"must be one of {', '.join(kind.choices)}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(key, f"must be finite, got {value!r}")
    if kind.minimum is not None and isinstance(value, (int, float)):
        if value < kind.minimum or (kind.exclusive_min and value == kind.minimum):
            op = ">" if kind.exclusive_min else ">="
            raise SpecError(key, f"must be {op} {kind.minimum:g}, got {value!r}")
    return value


def _range_values(key: str, name: str, spec: Any) -> tuple[Any, ...]:
    if not isinstance(spec, list) or not 2 <= len(spec) <= 3 or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in spec):
        raise SpecError(key, "range is [start, stop] or [start, stop, step] of integers (stop exclusive)")
    if AXES[name].type is not int:
        raise SpecError(key, f"range needs an integer axis; {name} is {AXES[name].type.__name__} (use values)")
    if len(spec) == 3 and spec[2] == 0:
        raise SpecError(key, "range step must not be 0")
    vals = tuple(range(*spec))
    if not vals:
        raise SpecError(key, f"range {spec} is empty")
    return tuple(_check_value(key, name, v) for v in vals)


def _random_spec(key: str, name: str, spec: Any) -> Mapping[str, Any]:
    if not isinstance(spec, dict):
        raise SpecError(key, "random is a table {distribution = ..., ...}")
    dist = spec.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise SpecError(f"{key}.distribution", f"must be one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
    need = {"normal": ("mean", "std"), "lognormal": ("mean", "std"), "uniform": ("low", "high")}[dist]
    allowed = set(need) | {"distribution", "seed"}
    for k in spec:
        if k not in allowed:
            raise SpecError(f"{key}.{k}", f"unknown key for a {dist} draw (allowed: {', '.join(sorted(allowed))})")
    for k in need:
        v = spec.get(k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise SpecError(f"{key}.{k}", f"a finite number is required, got {v!r}")
    if dist in ("normal", "lognormal") and spec["std"] < 0:
        raise SpecError(f"{key}.std", "must be >= 0")
    if dist == "uniform" and not spec["low"] < spec["high"]:
        raise SpecError(f"{key}.high", "must be greater than low")
    seed = spec.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"{key}.seed", f"a non-negative integer is required, got {seed!r}")
    if AXES[name].choices is not None:
        raise SpecError(key, f"{name} cannot be drawn at random (it is a choice)")
    return dict(spec)


def parse_spec(data: Mapping[str, Any], default_name: str = "campaign") -> CampaignSpec:
    """Validate a spec's TOML table; raise :class:`SpecError` naming the first bad key."""
    for k in data:
        if k not in TOP_KEYS:
            raise SpecError(k, f"unknown key (allowed: {', '.join(sorted(TOP_KEYS))})")
    experiment = data.get("experiment")
    if experiment not in EXPERIMENTS:
        raise SpecError("experiment", f"must be one of {', '.join(EXPERIMENTS)}, got {experiment!r}")
    fixed = {name: _check_value(name, name, data[name]) for name in AXES if name in data}
    axes_tbl = data.get("axes", {})
    if not isinstance(axes_tbl, dict):
        raise SpecError("axes", "must be a table of axis tables")
    axes = []
    for name, a in axes_tbl.items():
        key = f"axes.{name}"
        if name not in AXES:
            raise SpecError(key, f"unknown axis (known: {', '.join(AXES)})")
        if name in fixed:
            raise SpecError(key, f"{name} is both fixed and swept")
        if not isinstance(a, dict) or len([k for k in ("values", "range", "random") if k in a]) != 1 or len(a) != 1:
            raise SpecError(key, "give exactly one of values = [...], range = [...], random = {...}")
        if "values" in a:
            vals = a["values"]
            if not isinstance(vals, list) or not vals:
                raise SpecError(f"{key}.values", "must be a non-empty list")
            axes.append(Axis(name, values=tuple(_check_value(f"{key}.values", name, v) for v in vals)))
        elif "range" in a:
            axes.append(Axis(name, values=_range_values(f"{key}.range", name, a["range"])))
        else:
            axes.append(Axis(name, random=_random_spec(f"{key}.random", name, a["random"])))
    repeat = data.get("repeat", 1)
    if not isinstance(repeat, int) or isinstance(repeat, bool) or repeat < 1:
        raise SpecError("repeat", f"a positive integer is required, got {repeat!r}")
    max_flights = data.get("max_flights", DEFAULT_MAX_FLIGHTS)
    if not isinstance(max_flights, int) or isinstance(max_flights, bool) or max_flights < 1:
        raise SpecError("max_flights", f"a positive integer is required, got {max_flights!r}")
    pass_tbl = data.get("pass", {})
    if not isinstance(pass_tbl, dict):
        raise SpecError("pass", "must be a table")
    crit: dict[str, Any] = {}
    for k, v in pass_tbl.items():
        if k not in PASS_KEYS:
            raise SpecError(f"pass.{k}", f"unknown criterion (known: {', '.join(PASS_KEYS)})")
        typ = PASS_KEYS[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise SpecError(f"pass.{k}", f"a finite number >= 0 is required, got {v!r}")
        crit[k] = typ(v)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise SpecError("name", "a non-empty string is required")
    spec = CampaignSpec(name=name, experiment=experiment, fixed=fixed, axes=tuple(axes), repeat=repeat,
                        max_flights=max_flights, criteria=PassCriteria(**crit),
                        description=str(data.get("description", "")))
    settings = {**DEFAULTS, **fixed}
    swept = {a.name for a in axes}
    if settings["gust"] != "stochastic" and "gust" not in swept and (
            "seed" in swept or "gust_sigma_scale" in swept):
        raise SpecError("gust", "seed and gust_sigma_scale only matter with gust = \"stochastic\"")
    n = spec.n_flights()
    if n > max_flights:
        raise SpecError("max_flights", f"the spec expands to {n} flights, more than max_flights = {max_flights}")
    return spec


def load_spec(path: Path) -> CampaignSpec:
    """Read and validate a spec file; errors name the file and the key."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SpecError("file", f"cannot read {path}: {e.strerror}") from e
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise SpecError("file", f"{path} is not UTF-8 text") from e
    except tomllib.TOMLDecodeError as e:
        raise SpecError("file", f"{path} is not valid TOML: {e}") from e
    return parse_spec(data, default_name=path.stem)


def expand(spec: CampaignSpec, limit: int | None = None) -> list[dict[str, Any]]:
    """The flights of ``spec`` in its fixed order (``limit``: only the first N)."""
    return spec.rows(limit)


def axis_names(spec: CampaignSpec) -> list[str]:
    """The swept axes, grid first, then random, in spec order."""
    return [a.name for a in itertools.chain(spec.grid_axes, spec.random_axes)]
