"""Campaign throughput: H.3 flights (50 s each, stochastic gusts, distinct seeds) on Dask.

Prints, measured in this run:
- the per-flight cost on one core (flights flown serially in this process) and its real-time factor;
- flights/s of the embedded LocalCluster for N = 10, 100 (and 1000 with --full) flights, cluster
  start included, so the fixed start-up cost and the per-flight cost separate;
- the scaling from 1 to 2 workers on the same 100 flights.

    python benchmarks/campaign.py            # ~3 x 100 flights
    python benchmarks/campaign.py --full     # adds the 1,000-flight run of the issue's target
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_tools.research.campaign.flight import fly_row  # noqa: E402
from gcs_tools.research.campaign.runner import run_campaign  # noqa: E402
from gcs_tools.research.campaign.spec import parse_spec  # noqa: E402

SPEC = 'name = "bench"\nexperiment = "h3"\ngust = "stochastic"\n[axes.seed]\nrange = [0, {n}]\n'


def _spec_file(tmp: Path, n: int) -> tuple[Path, object]:
    p = tmp / f"bench{n}.toml"
    p.write_text(SPEC.format(n=n))
    import tomllib

    return p, parse_spec(tomllib.loads(p.read_text()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="also fly 1,000 flights")
    ap.add_argument("--serial", type=int, default=3, help="flights for the one-core cost")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="marscoax-campaign-bench-"))
    try:
        _, spec = _spec_file(tmp, max(args.serial, 1))
        t0 = time.perf_counter()
        for i in range(args.serial):
            fly_row(spec.row(i))  # type: ignore[attr-defined]
        per_flight = (time.perf_counter() - t0) / args.serial
        print(f"one core, in process: {per_flight:.3f} s per 50 s H.3 flight = {50.0 / per_flight:.0f}x real time "
              f"({1.0 / per_flight:.2f} flights/s)")
        results = {}
        sizes = [10, 100] + ([1000] if args.full else [])
        for n in sizes:
            path, sp = _spec_file(tmp, n)
            s = run_campaign(sp, path, tmp / f"out{n}", workers=2, progress=False)  # type: ignore[arg-type]
            results[n] = s
            print(f"{n:5d} flights, 2 workers: {s['wall_s']:7.1f} s wall (cluster start included) = "
                  f"{s['flights_per_s']:.2f} flights/s; {s['flights_per_s'] * per_flight:.2f}x one core")
        path, sp = _spec_file(tmp, 100)
        one = run_campaign(sp, path, tmp / "out100-1w", workers=1, progress=False)  # type: ignore[arg-type]
        two = results[100]
        print(f"scaling 1 -> 2 workers on 100 flights: {one['flights_per_s']:.2f} -> {two['flights_per_s']:.2f} "
              f"flights/s = {two['flights_per_s'] / one['flights_per_s']:.2f}x")
        if 10 in results and 100 in results:
            w10, w100 = results[10]["wall_s"], results[100]["wall_s"]
            per = (w100 - w10) / 90
            fixed = w10 - 10 * per
            print(f"cost model (2 workers): {fixed:.1f} s fixed + {per:.3f} s per flight; "
                  f"1,000 flights would take ~{fixed + 1000 * per:.0f} s (target 60 s)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
