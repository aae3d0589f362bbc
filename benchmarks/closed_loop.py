"""Benchmark: one 50 s H.3 flight in process (gcs_tools.cosim), preset 'paper'.

Prints control steps/s, plant steps/s and the real-time factor (simulated s / wall s)
at plant/control 1000/1000 and 1000/250 (the default). Single core, pure Python loop.
Usage: python benchmarks/closed_loop.py [--repeat N] [--records]
"""

from __future__ import annotations

import argparse
import time

from autopilot.controller import ControllerConfig
from autopilot.reference import H3Reference
from gcs_tools.cosim import CosimConfig, run_cosim


def bench(control_rate_hz: int, keep_records: bool, repeat: int) -> tuple[float, float]:
    best = float("inf")
    iae = 0.0
    for _ in range(repeat):
        cfg = CosimConfig(plant_rate_hz=1000, control_rate_hz=control_rate_hz,
                          controller=ControllerConfig.preset("paper"), keep_records=keep_records)
        t0 = time.perf_counter()
        r = run_cosim(cfg, H3Reference())
        best = min(best, time.perf_counter() - t0)
        iae = r.iae_m_s
    return best, iae


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--records", action="store_true", help="also keep the controller records")
    args = ap.parse_args()
    sim_s = H3Reference().duration_s
    for cr in (1000, 250):
        wall, iae = bench(cr, args.records, args.repeat)
        print(f"plant 1000 Hz / control {cr:4d} Hz: wall {wall:6.3f} s, "
              f"{sim_s * cr / wall:9.0f} control steps/s, {sim_s * 1000 / wall:9.0f} plant steps/s, "
              f"real-time factor {sim_s / wall:6.1f}x (IAE {iae:.3f} m s)")


if __name__ == "__main__":
    main()
