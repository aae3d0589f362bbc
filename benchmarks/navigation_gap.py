"""Where the IAE flown on the estimate loses to the IAE flown on the truth: the demo mission (or any
mission) in process with one sensor error removed at a time (README "Navigation").

Each variant flies the same mission under the paper's gusts on the estimate, for each sensor seed;
the truth-fed flight is the reference. In process (``gcs_tools.research.mission_cosim``, the same
SimProcess and Autopilot as the two-process flight, bit for bit), so the figures are the lockstep
flights' own.

    python benchmarks/navigation_gap.py [--mission NAME] [--seeds 0,1,2] [--variants a,b,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_tools.client.plan_files import load_mission_file  # noqa: E402
from gcs_tools.commands.missions import resolve_mission  # noqa: E402
from gcs_tools.research.mission_cosim import fly_mission_inprocess  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", default="takeoff_spiral_cruise_land.plan")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default=",".join(variants()))
    a = ap.parse_args()
    _home, items = load_mission_file(resolve_mission(a.mission))
    seeds = [int(s) for s in a.seeds.split(",")]
    table = variants()
    t0 = time.perf_counter()
    truth = fly_mission_inprocess(items, state_source="truth").summary["iae_m_s"]
    print(f"{a.mission}, paper gusts, in process; on the truth: IAE {truth:.3f} m*s")
    for name in a.variants.split(","):
        what, nav = table[name]
        iaes = [fly_mission_inprocess(items, seed=s, state_source="estimate", nav=nav).summary["iae_m_s"]
                for s in seeds]
        cells = ", ".join(f"{v:.2f} (x{v / truth:.2f})" for v in iaes)
        print(f"  {name:<15} removed: {what:<62} seeds {a.seeds}: {cells}", flush=True)
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
