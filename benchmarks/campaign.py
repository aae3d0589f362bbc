"""Campaign throughput: H.3 flights (50 s each, stochastic gusts, distinct seeds) on Dask.

Prints, measured in this run (quote them as ratios: the machine is shared):
- the per-flight cost on one core in this process, the compiled loop (gcs_tools.research.cosim_compiled)
  and the Python co-simulation interleaved (min of --serial flights each), their real-time factors and
  ratio, and the rows' equality;
- what a process pays before its first compiled flight (numba import + compiled-code cache load), and
  with --cold the compile itself (a fresh cache directory, in a subprocess);
- flights/s of the embedded LocalCluster (2 workers) for N = 10, 100 (and 1,000 with --full) flights,
  cluster start included, so the fixed start-up cost and the per-flight cost separate;
- the scaling from 1 to 2 workers on the same 100 flights;
- for every campaign run the CPU it cost (the workers', reaped children, and this process's: the
  scheduler, the client and the Parquet writer), and the median flight's wall time inside a worker,
  so a run slowed by other load on the machine shows as wall time well above CPU / 2;
- where the workers import gcs_tools from (run with PYTHONPATH set to the tree you mean to measure).

    python benchmarks/campaign.py                 # ~3 x 100 flights
    python benchmarks/campaign.py --full          # adds the 1,000-flight run of the issue's target
    python benchmarks/campaign.py --full --repeat 3   # each campaign size 3 times: best and median
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_tools.research.campaign.flight import fly_row  # noqa: E402
from gcs_tools.research.campaign.runner import run_campaign  # noqa: E402
from gcs_tools.research.campaign.spec import parse_spec  # noqa: E402

SPEC = 'name = "bench"\nexperiment = "h3"\ngust = "stochastic"\n[axes.seed]\nrange = [0, {n}]\n'
FIRST = ("import time; from gcs_tools.research.campaign.flight import fly_row; "
         "from gcs_tools.research.campaign.spec import parse_spec; "
         "sp = parse_spec({'experiment': 'h3', 'gust': 'stochastic', 'duration_s': 0.1, "
         "'axes': {'seed': {'values': [0]}}}); t1 = time.perf_counter(); "
         "fly_row(sp.row(0), compiled=True); print(time.perf_counter() - t1)")


def _spec_file(tmp: Path, n: int) -> tuple[Path, object]:
    p = tmp / f"bench{n}.toml"
    p.write_text(SPEC.format(n=n))
    import tomllib

    return p, parse_spec(tomllib.loads(p.read_text()))


def _first_flight_s(cache: str | None = None) -> float:
    env = {**os.environ, "MARSCOAX_JIT": "1", **({"MARSCOAX_NUMBA_CACHE": cache} if cache else {})}
    out = subprocess.run([sys.executable, "-c", FIRST], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def _campaign(spec: object, path: Path, out: Path, workers: int) -> dict:
    """run_campaign plus its CPU (workers = reaped children; this process) and the median in-worker flight."""
    import pyarrow.parquet as pq

    r0, c0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    s = run_campaign(spec, path, out, workers=workers, progress=False)  # type: ignore[arg-type]
    r1, c1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    s["cpu_parent_s"] = r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime
    s["cpu_workers_s"] = c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime
    s["flight_wall_p50_s"] = statistics.median(pq.read_table(out / "flights.parquet").column("wall_s").to_pylist())
    shutil.rmtree(out, ignore_errors=True)
    return s


def _worker_import_path() -> str:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40) as cluster, Client(cluster) as client:
        def where() -> str:
            import gcs_tools
            return gcs_tools.__file__
        return ", ".join(sorted(set(client.run(where).values())))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="also fly 1,000 flights")
    ap.add_argument("--serial", type=int, default=3, help="flights of each kind for the one-core cost")
    ap.add_argument("--cold", action="store_true", help="also time a cold compile (fresh numba cache)")
    ap.add_argument("--repeat", type=int, default=1, help="fly each campaign size this many times (best, median)")
    args = ap.parse_args()
    os.environ["MARSCOAX_JIT"] = "1"  # the workers inherit it
    tmp = Path(tempfile.mkdtemp(prefix="marscoax-campaign-bench-"))
    try:
        print(f"workers import gcs_tools from {_worker_import_path()}")
        _, spec = _spec_file(tmp, 1000)
        fly_row(spec.row(0), compiled=True)  # type: ignore[attr-defined]  # compile or load the cache first
        py, jit, same = [], [], True
        for i in range(1, args.serial + 1):
            a = fly_row(spec.row(i), compiled=False)  # type: ignore[attr-defined]
            b = fly_row(spec.row(i), compiled=True)  # type: ignore[attr-defined]
            py.append(a.pop("wall_s"))
            jit.append(b.pop("wall_s"))
            same = same and a.pop("compiled") is False and b.pop("compiled") is True and a == b
        for i in range(args.serial + 1, 4 * args.serial + 1):  # more compiled samples: they are short
            jit.append(fly_row(spec.row(i), compiled=True)["wall_s"])  # type: ignore[attr-defined]
        p, j = min(py), min(jit)
        print(f"one core, in process (min of {len(py)} / {len(jit)}, interleaved): Python {p:.3f} s per 50 s flight "
              f"= {50.0 / p:.0f}x real time; compiled {j:.4f} s = {50.0 / j:.0f}x real time; "
              f"compiled / Python cost = 1/{p / j:.1f}; rows equal: {same}")
        print(f"a process's first compiled flight (numba import + cache load): {_first_flight_s():.2f} s")
        if args.cold:
            print(f"cold compile (fresh cache, one process): {_first_flight_s(str(tmp / 'cold-cache')):.1f} s")
        results = {}
        sizes = [10, 100] + ([1000] if args.full else [])
        for n in sizes:
            path, sp = _spec_file(tmp, n)
            runs = []
            for _ in range(args.repeat):
                s = _campaign(sp, path, tmp / f"out{n}", 2)
                runs.append(s)
                print(f"{n:5d} flights, 2 workers: {s['wall_s']:7.1f} s wall (cluster start included) = "
                      f"{s['flights_per_s']:.2f} flights/s = {s['flights_per_s'] * j:.2f}x one core's compiled rate; "
                      f"CPU workers {s['cpu_workers_s']:.1f} s + parent {s['cpu_parent_s']:.1f} s; "
                      f"flight in a worker p50 {s['flight_wall_p50_s'] * 1e3:.0f} ms", flush=True)
            walls = sorted(r["wall_s"] for r in runs)
            results[n] = min(runs, key=lambda r: r["wall_s"])
            if args.repeat > 1:
                print(f"{n:5d} flights, {args.repeat} runs: best {walls[0]:.1f} s, "
                      f"median {statistics.median(walls):.1f} s wall", flush=True)
        path, sp = _spec_file(tmp, 100)
        one = _campaign(sp, path, tmp / "out100-1w", 1)
        two = results[100]
        print(f"scaling 1 -> 2 workers on 100 flights: {one['flights_per_s']:.2f} -> {two['flights_per_s']:.2f} "
              f"flights/s = {two['flights_per_s'] / one['flights_per_s']:.2f}x")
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
