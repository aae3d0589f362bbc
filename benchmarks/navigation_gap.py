"""Where the IAE flown on the estimate loses to the IAE flown on the truth: the demo mission (or any
mission, or H.3 / H.5) in process with one sensor error removed at a time (README "Navigation").

Each variant flies the same flight under the paper's gusts on the estimate, for each sensor seed;
the truth-fed flight is the reference. Missions in process (``gcs_tools.research.mission_cosim``,
the same SimProcess and Autopilot as the two-process flight, bit for bit), so the figures are the
lockstep flights' own; ``--ref h3|h5`` the paper's references in the co-simulation
(``gcs_tools.research.cosim``, equal to the two-process flight as well).

Two kinds of variant: sensor variants remove an error from the simulated sensors; oracle variants
(``oracle_*``) keep the default sensors and the estimator but hand the controller the truth's
position on some axes instead of the estimate's (velocity, attitude and rates stay the estimate's):
what the estimate's position error on those axes costs, whatever its cause. ``oracle_none`` is the
oracle's instrument with nothing replaced: it must equal ``default``.
Each line also gives the estimate's own position error integrated (``est``, the same units as the
IAE) and the IAE of the flown state against the reference (``flown``).

    python benchmarks/navigation_gap.py [--ref mission|h3|h5] [--mission NAME] [--seeds 0,1,2]
                                        [--variants a,b,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autopilot.guidance.reference import CircleReference, H3Reference  # noqa: E402
from autopilot.records import VehicleState  # noqa: E402
from gcs_tools.client.plan_files import load_mission_file  # noqa: E402
from gcs_tools.commands.missions import resolve_mission  # noqa: E402
from gcs_tools.research import wire_codec  # noqa: E402
from gcs_tools.research.cosim import CosimConfig, run_cosim  # noqa: E402
from gcs_tools.research.mission_cosim import fly_mission_inprocess  # noqa: E402
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec  # noqa: E402
from sitl.__main__ import IDEAL_VIO  # noqa: E402  (the sim's --ideal-nav-sensors camera)
from sitl.imu import ImuParams  # noqa: E402
from sitl.nav_sensors import NavSensorConfig  # noqa: E402
from sitl.rangefinder import RangefinderParams  # noqa: E402
from sitl.terrain import TerrainParams  # noqa: E402


def variants() -> dict[str, tuple[str, NavSensorConfig]]:
    """Name -> (what is removed, the sensors). Everything not named keeps the sim's default model."""
    d = NavSensorConfig()
    flat = TerrainParams(ripple_amplitude_m=0.0)
    no_drift = replace(d.vio, pos_drift_m_sqrts=0.0, heading_drift_rad_sqrts=0.0)
    no_noise = replace(d.vio, pixel_noise_px=0.0, pos_noise_floor_m=0.0, vel_noise_floor_mps=0.0,
                       heading_noise_rad=0.0)
    ideal = NavSensorConfig(ImuParams.ideal(), RangefinderParams(noise_m=0.0), IDEAL_VIO, flat)
    return {
        "default": ("nothing (the demo's sensors)", d),
        "ideal_imu": ("IMU errors", replace(d, imu=ImuParams.ideal())),
        "ideal_laser": ("laser noise (ripples kept)", replace(d, rangefinder=RangefinderParams(noise_m=0.0))),
        "flat": ("sand ripples (flat ground)", replace(d, terrain=flat)),
        "vio_no_drift": ("VIO drift (position and heading random walk)", replace(d, vio=no_drift)),
        "vio_no_noise": ("VIO white noise", replace(d, vio=no_noise)),
        "vio_no_rebase": ("VIO rebase jumps", replace(d, vio=replace(d.vio, rebase_jump_per_m=0.0))),
        "ideal_vio": ("every VIO error (its 40 ms latency kept)", replace(d, vio=IDEAL_VIO)),
        "ideal_vio_flat": ("every VIO error and the ripples", replace(d, vio=IDEAL_VIO, terrain=flat)),
        "all_ideal": ("every sensor error and the ripples (latencies and rates kept)", ideal),
    }


ORACLES = {"oracle_none": ("nothing (the oracle's instrument: equals default)", ()),
           "oracle_horiz": ("the estimate's horizontal position error (flown: the truth's x, y)", (0, 1)),
           "oracle_vert": ("the estimate's vertical position error (flown: the truth's z)", (2,)),
           "oracle_pos": ("the estimate's position error (flown: the truth's x, y, z)", (0, 1, 2))}


def with_truth(est: VehicleState, truth: VehicleState, axes: tuple[int, ...]) -> VehicleState:
    """``est`` with the truth's position on ``axes``."""
    pos = tuple(truth.pos_enu_m[i] if i in axes else est.pos_enu_m[i] for i in range(3))
    return VehicleState(est.t_s, pos, est.vel_enu_mps, est.euler_rad, est.euler_rate_radps)  # type: ignore[arg-type]


class _OracleNav:
    """The autopilot's NavigationSource with the truth's position on some axes in what it flies
    (the app sets ``ap.truth`` from the step's truth message before it asks for the estimate)."""

    def __init__(self, inner: object, ap: object, axes: tuple[int, ...]) -> None:
        self._inner, self._ap, self._axes = inner, ap, axes

    def __getattr__(self, name: str) -> object:
        return getattr(self._inner, name)

    def estimate(self, t_s: float) -> VehicleState | None:
        e = self._inner.estimate(t_s)  # type: ignore[attr-defined]
        return None if e is None else with_truth(e, self._ap.truth, self._axes)  # type: ignore[attr-defined]


def _oracle_navwire(axes: tuple[int, ...]) -> type:
    class OracleNavWire(wire_codec.NavWire):
        def step(self, state: list[float], accel_enu_mps2: tuple[float, float, float],
                 t_us: int) -> VehicleState | None:
            e = super().step(state, accel_enu_mps2, t_us)
            return None if e is None else with_truth(e, wire_state_codec(state, t_us / 1e6), axes)
    return OracleNavWire


def fly(ref: str, items: list, seed: int, nav: NavSensorConfig | None, oracle: tuple[int, ...] | None,
        ) -> tuple[float, float | None, float]:
    """One flight: (IAE on the truth, the estimate's own error integrated, the flown state's IAE)."""
    if ref == "mission":
        setup = None if oracle is None else (lambda ap: setattr(ap, "nav", _OracleNav(ap.nav, ap, oracle)))
        s = fly_mission_inprocess(items, seed=seed, state_source="truth" if nav is None else "estimate",
                                  nav=nav, setup=setup).summary
        return s["iae_m_s"], s["est_iae_m_s"], s["flown_iae_m_s"]
    codecs = {"state_codec": wire_state_codec, "command_codec": wire_command_codec, "keep_records": False}
    reference = {"h3": H3Reference, "h5": CircleReference}[ref]()
    r = run_cosim(CosimConfig(nav_sensors=nav, seed=seed, make_nav=None if oracle is None else _oracle_navwire(oracle),
                              **codecs), reference)
    return (r.iae_m_s, *r.iae_parts(1.0 / 250.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="mission", choices=("mission", "h3", "h5"))
    ap.add_argument("--mission", default="takeoff_spiral_cruise_land.plan")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default=",".join([*variants(), *ORACLES]))
    a = ap.parse_args()
    items = load_mission_file(resolve_mission(a.mission))[1] if a.ref == "mission" else []
    seeds = [int(s) for s in a.seeds.split(",")]
    table = variants()
    t0 = time.perf_counter()
    truth, _e, _f = fly(a.ref, items, 0, None, None)
    where = "in process" if a.ref == "mission" else "co-simulation"
    print(f"{a.mission if a.ref == 'mission' else a.ref}, paper gusts, {where}; on the truth: IAE {truth:.3f} m*s")
    for name in a.variants.split(","):
        if name in ORACLES:
            what, axes = ORACLES[name]
            nav, oracle = NavSensorConfig(), axes
        else:
            (what, nav), oracle = table[name], None
        runs = [fly(a.ref, items, s, nav, oracle) for s in seeds]
        cells = ", ".join(f"{v:.2f} (x{v / truth:.2f}; est {e:.2f}, flown {f:.2f})" for v, e, f in runs)
        print(f"  {name:<15} removed: {what:<62} seeds {a.seeds}: {cells}", flush=True)
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
