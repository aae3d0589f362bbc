"""Benchmark: one 50 s H.3 flight in process (gcs_tools.research.cosim), preset 'paper'.

Prints control steps/s, plant steps/s and the real-time factor (simulated s / wall s)
at plant/control 1000/1000 and 1000/250 (the default), with the exact float64 state and with
the MAVLink wire's float32 numerics (what `reproduce` uses), then the wall time of
`marscoax reproduce all` (one subprocess). Single core, pure Python loop.
Usage: python benchmarks/closed_loop.py [--repeat N] [--records] [--no-reproduce]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

from autopilot.control.controller import ControllerConfig
from autopilot.guidance.reference import H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec


def bench(control_rate_hz: int, keep_records: bool, repeat: int, wire: bool = False) -> tuple[float, float]:
    best = float("inf")
    iae = 0.0
    codecs = {"state_codec": wire_state_codec, "command_codec": wire_command_codec} if wire else {}
    for _ in range(repeat):
        cfg = CosimConfig(plant_rate_hz=1000, control_rate_hz=control_rate_hz,
                          controller=ControllerConfig.preset("paper"), keep_records=keep_records, **codecs)
        t0 = time.perf_counter()
        r = run_cosim(cfg, H3Reference())
        best = min(best, time.perf_counter() - t0)
        iae = r.iae_m_s
    return best, iae


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--records", action="store_true", help="also keep the controller records")
    ap.add_argument("--no-reproduce", action="store_true", help="skip timing `marscoax reproduce all`")
    args = ap.parse_args()
    sim_s = H3Reference().duration_s
    for cr, wire in ((1000, False), (250, False), (250, True)):
        wall, iae = bench(cr, args.records, args.repeat, wire)
        print(f"plant 1000 Hz / control {cr:4d} Hz{' wire f32' if wire else ' exact   '}: wall {wall:6.3f} s, "
              f"{sim_s * cr / wall:9.0f} control steps/s, {sim_s * 1000 / wall:9.0f} plant steps/s, "
              f"real-time factor {sim_s / wall:6.1f}x (IAE {iae:.4f} m s)")
    if not args.no_reproduce:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "gcs_tools.cli", "reproduce", "all", "--json"],
                       check=True, stdout=subprocess.DEVNULL)
        print(f"marscoax reproduce all: wall {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
