"""Benchmark: the cost of the flight envelope (issue 15, docs/envelope.md).

IAE and max tilt (acos(cos phi cos theta)) of H.3, H.5 (in process, the paper's gust, plant
1 kHz / control 250 Hz, exact state) and of the demo mission missions/takeoff_spiral_cruise_land
flown in process by the navigator from the ground with the paper's gust starting at t = 0
(gcs_tools.research.mission_flight; touchdown error = horizontal distance from the landing
point), with the envelope off (presets 'paper' and 'tuned') and on ('tuned' + envelope) at
several MAX_TILT_DEG. Prints one Markdown table. A mission that has not landed after
--timeout s of sim time is reported as such.
--gust none|stochastic flies the same rows in calmer air (stochastic = sitl.gusts default, seed 0).
Usage: python benchmarks/envelope.py [--tilts 35,45,55,65] [--timeout 200] [--gust paper|none|stochastic]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from autopilot.control.controller import ControllerConfig
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.mission_flight import MissionReference
from sitl.ground import GroundParams
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust

MISSION = "missions/takeoff_spiral_cruise_land.waypoints"


def max_tilt_deg(res) -> float:
    e = res.euler_rad
    return float(np.degrees(np.arccos(np.clip(np.cos(e[:, 0]) * np.cos(e[:, 1]), -1.0, 1.0))).max())


GUSTS = {"paper": SinusoidalGust, "none": NoGust, "stochastic": StochasticMarsGust}


def fly(cfg: ControllerConfig, which: str, timeout_s: float, gust: str = "paper") -> dict:
    g = GUSTS[gust]()
    if which == "mission":
        ref = MissionReference(MISSION, timeout_s=timeout_s)
        res = run_cosim(CosimConfig(controller=cfg, keep_records=False, ground=GroundParams(),
                                    initial_state=[0.0] * 12, gust=g), ref)
        return {"iae": res.iae_m_s, "tilt": max_tilt_deg(res), "landed": ref.done,
                "td": ref.touchdown_error_m, "t": ref.touchdown_t_s}
    res = run_cosim(CosimConfig(controller=cfg, keep_records=False, gust=g),
                    H3Reference() if which == "h3" else CircleReference())
    return {"iae": res.iae_m_s, "tilt": max_tilt_deg(res), "landed": None, "td": math.nan, "t": None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tilts", default="35,45,55,65")
    ap.add_argument("--timeout", type=float, default=200.0)
    ap.add_argument("--gust", choices=tuple(GUSTS), default="paper")
    args = ap.parse_args()
    rows = [("paper", "off", 75.0), ("tuned", "off", 75.0)] if args.gust == "paper" else [("tuned", "off", 75.0)]
    rows += [("tuned", "on", float(t)) for t in args.tilts.split(",")]
    print("| preset | envelope | MAX_TILT_DEG | H.3 IAE [m s] | H.3 max tilt | H.5 IAE | H.5 max tilt "
          "| mission IAE | mission max tilt | mission touchdown error [m] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for preset, mode, tilt in rows:
        cfg = replace(ControllerConfig.preset(preset), envelope=mode, max_tilt_deg=tilt)
        r = {w: fly(cfg, w, args.timeout, args.gust) for w in ("h3", "h5", "mission")}
        m = r["mission"]
        td = f"{m['td']:.3f} (t {m['t']:.1f} s)" if m["landed"] else f"not landed in {args.timeout:g} s"
        tl = "-" if mode == "off" else f"{tilt:g}"
        print(f"| {preset} | {mode} | {tl} | {r['h3']['iae']:.2f} | {r['h3']['tilt']:.1f} | {r['h5']['iae']:.2f} "
              f"| {r['h5']['tilt']:.1f} | {m['iae']:.2f} | {m['tilt']:.1f} | {td} |", flush=True)


if __name__ == "__main__":
    main()
