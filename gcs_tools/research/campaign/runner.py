"""Run a campaign's flights on Dask distributed and write one Parquet row per flight.

Engine: ``dask.distributed``. Without a scheduler address an embedded ``LocalCluster`` (process
workers, one thread each, sized to the machine) starts and stops inside the call; with one, the
flights run on that cluster (``dask scheduler`` + ``dask worker tcp://HOST:8786``; dask-jobqueue
or dask-kubernetes start such workers on HPC or Kubernetes). A flight is a pure function of its
row, so a row's result does not depend on the worker that flew it (rows whose settings differ
only in an irrelevant seed share one flight: ``flight.effective_key``); each task has retries, so a
worker killed mid-flight costs that flight's task a retry, not the campaign. A task is a chunk of
up to ``CHUNK_MAX`` flights (``task.fly_chunk``): Dask's own cost per task (scheduler, client and
worker bookkeeping, ~5 ms of the parent's CPU per task, measured) is paid per chunk, while at
least ``CHUNKS_PER_SLOT`` tasks per worker thread keep the tail balanced (docs/campaigns.md, Speed).

Output: ``DIR/parts/part-NNNNNN.parquet`` files, each written to a temporary name and renamed, so
a kill -9 leaves only complete parts; a rerun reads them and flies only the missing rows
(resume). ``DIR/flights.parquet`` (all rows, sorted by ``row_id``) and ``DIR/spec.toml`` (a copy
of the spec; a rerun with a different spec into the same DIR is refused) close a run.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from gcs_tools.research.campaign.flight import RESULT_FIELDS, effective_key, judge
from gcs_tools.research.campaign.spec import AXES, CampaignSpec, SpecError

PART_FLUSH_S = 1.0     # write a part at least this often while flights finish
PART_MAX_ROWS = 200
TASK_RETRIES = 2
CHUNK_MAX = 16         # flights per Dask task at most
CHUNKS_PER_SLOT = 4    # tasks per worker thread at least (when there are flights enough)
WORKER_MALLOC_TRIM = 256 * 2**20  # bytes (glibc M_TRIM_THRESHOLD) in embedded workers
WORKER_MALLOC_MMAP = 64 * 2**20   # bytes (glibc M_MMAP_THRESHOLD): a flight's arrays come from the heap
SETTING_COLUMNS = ("row_id", "experiment", *AXES)


def _columns() -> list[str]:
    return [*SETTING_COLUMNS, *RESULT_FIELDS, "passed", "reason", "wall_s", "worker", "compiled"]


def _schema() -> pa.Schema:
    types: dict[str, pa.DataType] = {"row_id": pa.int64(), "experiment": pa.string(), "passed": pa.bool_(),
                                     "reason": pa.string(), "wall_s": pa.float64(), "worker": pa.string(),
                                     "compiled": pa.bool_(),
                                     "diverged": pa.bool_(), "error": pa.string(),
                                     "fault_count": pa.int64(), "saturated_steps": pa.int64()}
    for name, kind in AXES.items():
        types[name] = {int: pa.int64(), float: pa.float64(), str: pa.string()}[kind.type]
    return pa.schema([(c, types.get(c, pa.float64())) for c in _columns()])


def _gust_order(rows: list[dict[str, Any]]) -> tuple[Any, ...]:
    r = rows[0]
    return (r.get("gust") != "stochastic", r.get("seed") or 0, r.get("gust_sigma_scale") or 0.0,
            r.get("duration_s") or 0.0)


def chunk_size(n_flights: int, slots: int) -> int:
    """Flights per task: as many as ``CHUNK_MAX`` while every worker thread still gets
    ``CHUNKS_PER_SLOT`` tasks (a small campaign flies one flight per task)."""
    return max(1, min(CHUNK_MAX, n_flights // (max(slots, 1) * CHUNKS_PER_SLOT)))


@dataclass
class Progress:
    """done / total, flights/s, ETA and failures so far: a live line on a TTY, else the last line only."""

    total: int
    live: bool
    started: float = 0.0
    done: int = 0
    failed: int = 0

    def update(self, done: int, failed: int, force: bool = False) -> None:
        self.done, self.failed = done, failed
        if not self.live and not force:
            return
        el = time.monotonic() - self.started
        rate = done / el if el > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        bar_n = int(30 * done / self.total) if self.total else 30
        line = (f"[{'#' * bar_n}{'.' * (30 - bar_n)}] {done}/{self.total} flights, {rate:.2f}/s, "
                f"ETA {eta:.0f} s, {failed} failed")
        end = "\n" if force else ""
        print(("\r" if self.live else "") + line, end=end, file=sys.stderr, flush=True)


def read_rows(out_dir: Path) -> list[dict[str, Any]]:
    """Every row written so far (parts and/or the final table), sorted by row_id, duplicates dropped."""
    tables = []
    final = out_dir / "flights.parquet"
    if final.exists():
        tables.append(pq.read_table(final))
    parts = out_dir / "parts"
    if parts.is_dir():
        tables += [pq.read_table(p) for p in sorted(parts.glob("part-*.parquet"))]
    seen: dict[int, dict[str, Any]] = {}
    for t in tables:
        for r in t.to_pylist():
            seen.setdefault(int(r["row_id"]), r)
    return [seen[k] for k in sorted(seen)]


def _write_part(parts: Path, index: int, rows: list[dict[str, Any]]) -> None:
    parts.mkdir(parents=True, exist_ok=True)
    tmp = parts / f".part-{index:06d}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(rows, schema=_schema()), tmp)
    os.replace(tmp, parts / f"part-{index:06d}.parquet")


def _check_spec_copy(spec_path: Path, out_dir: Path) -> None:
    copy = out_dir / "spec.toml"
    if copy.exists():
        if copy.read_bytes() != spec_path.read_bytes():
            raise SpecError("--out", f"{out_dir} holds flights of a different spec ({copy}); use another --out")
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(spec_path, copy)


def _make_client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="20s"), None
    from gcs_tools.research.campaign import worker_guard

    n = workers or os.cpu_count() or 1
    os.environ[worker_guard.PARENT_ENV] = str(os.getpid())  # the workers inherit it
    import dask

    # no statistical profiler in the embedded workers: its thread sampling every 10 ms competes for
    # the GIL with the flights' Python parts (measured up to 4x slower flights), and a heap that keeps
    # its memory: distributed's MALLOC_TRIM_THRESHOLD_=65536 sends every flight's arrays to fresh
    # mmap'd pages (25 ms of page faults per flight, measured; docs/campaigns.md "Speed")
    # and the housekeeping of a cluster nobody watches at 1-5 s instead of 20-500 ms (the event loop's
    # tick watchdog, the dashboard's system monitor, the memory-limit check): idle, that was 9 % of a
    # core between the parent and two workers, measured
    with dask.config.set({"distributed.worker.profile.enabled": False,
                          "distributed.admin.tick.interval": "1s",
                          "distributed.admin.system-monitor.interval": "5s",
                          "distributed.worker.memory.monitor-interval": "1s",
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": str(WORKER_MALLOC_TRIM),
                          "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": str(WORKER_MALLOC_MMAP)}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=40, preload=[worker_guard.__name__])
    return Client(cluster), cluster


def run_campaign(spec: CampaignSpec, spec_path: Path, out_dir: Path, *, scheduler: str | None = None,
                 workers: int | None = None, limit: int | None = None, progress: bool = True,
                 on_row: Callable[[dict[str, Any]], None] | None = None,
                 part_every_s: float = PART_FLUSH_S) -> dict[str, Any]:
    """Fly the spec's first ``limit`` flights (all by default) not yet in ``out_dir``; return the summary.
    Finished flights go to a part file at least every ``part_every_s`` wall seconds (0: after every
    finished chunk), the point a killed run resumes from."""
    from distributed import as_completed

    rows = spec.rows(limit)
    _check_spec_copy(spec_path, out_dir)
    prior = [r for r in read_rows(out_dir) if r["row_id"] < len(rows)]
    done_ids = {r["row_id"] for r in prior}
    todo = [r for r in rows if r["row_id"] not in done_ids]
    parts = out_dir / "parts"
    next_part = 1 + max([int(p.stem.split("-")[1]) for p in parts.glob("part-*.parquet")], default=-1)
    t0 = time.monotonic()
    prog = Progress(total=len(rows), live=progress and sys.stderr.isatty(), started=t0)
    failed = sum(1 for r in prior if not r["passed"])
    n_done = len(rows) - len(todo)
    if todo:
        client, cluster = _make_client(scheduler, workers)
        try:
            from gcs_tools.research.campaign.task import fly_chunk

            groups: dict[tuple[tuple[str, Any], ...], list[dict[str, Any]]] = {}
            for r in todo:
                groups.setdefault(effective_key(r), []).append(r)
            # flights under one gust side by side: a worker then computes that gust's table once
            # (cosim_compiled.gust_table), e.g. for the paper and tuned presets of one seed
            flights = sorted(groups.values(), key=_gust_order)
            size = chunk_size(len(flights), sum(client.nthreads().values()))  # worker threads now
            chunks = [flights[i:i + size] for i in range(0, len(flights), size)]
            futures = [client.submit(fly_chunk, [rs[0] for rs in ch], key=f"flights-{spec.name}-{ch[0][0]['row_id']}",
                                     pure=False, retries=TASK_RETRIES) for ch in chunks]
            by_key = {f.key: ch for f, ch in zip(futures, chunks, strict=True)}
            buf: list[dict[str, Any]] = []
            last_flush = time.monotonic()
            for fut in as_completed(futures):
                for res, rows_ in zip(fut.result(), by_key[fut.key], strict=True):
                    ok, reason = judge(res, spec.criteria)
                    for row in rows_:
                        rec = {**{c: row.get(c) for c in SETTING_COLUMNS}, **res, "passed": ok, "reason": reason}
                        buf.append(rec)
                        n_done += 1
                        failed += not ok
                        if on_row is not None:
                            on_row(rec)
                prog.update(n_done, failed)
                if len(buf) >= PART_MAX_ROWS or time.monotonic() - last_flush >= part_every_s:
                    _write_part(parts, next_part, buf)
                    next_part += 1
                    buf = []
                    last_flush = time.monotonic()
            if buf:
                _write_part(parts, next_part, buf)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    all_rows = [r for r in read_rows(out_dir) if r["row_id"] < spec.n_flights()]
    tmp = out_dir / ".flights.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(all_rows, schema=_schema()), tmp)
    os.replace(tmp, out_dir / "flights.parquet")
    if parts.is_dir():
        shutil.rmtree(parts)
    wall = time.monotonic() - t0
    prog.update(n_done, failed, force=True)
    return summarize(all_rows[:len(rows)], wall_s=wall, flown=len(todo))


def quantiles(values: list[float]) -> dict[str, float | None]:
    import numpy as np

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"p50": None, "p90": None, "p99": None, "max": None}
    return {"p50": float(np.quantile(v, 0.5)), "p90": float(np.quantile(v, 0.9)),
            "p99": float(np.quantile(v, 0.99)), "max": float(v.max())}


def summarize(rows: list[dict[str, Any]], wall_s: float | None = None, flown: int | None = None) -> dict[str, Any]:
    passed = sum(1 for r in rows if r["passed"])
    out: dict[str, Any] = {"flights": len(rows), "passed": passed, "failed": len(rows) - passed}
    if wall_s is not None:
        out["wall_s"] = wall_s
        out["flights_per_s"] = (flown if flown is not None else len(rows)) / wall_s if wall_s > 0 else None
        out["flown_now"] = flown
    out["iae_m_s"] = quantiles([r["iae_m_s"] for r in rows])
    out["max_tilt_deg"] = quantiles([r["max_tilt_deg"] for r in rows])
    return out
