"""Campaigns on a real Dask engine: an external `dask scheduler` + two `dask worker` processes give
the embedded cluster's rows bit for bit; a campaign killed with SIGKILL resumes to the table an
uninterrupted run writes (and leaves no worker behind); a row re-flown through the two processes
in lockstep gives the campaign's IAE to the last digit."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.integration.harness import free_instances

pytestmark = pytest.mark.slow
SPEC = """name = "short"
experiment = "h3"
gust = "stochastic"
duration_s = 3.0
[axes.preset]
values = ["paper", "tuned"]
[axes.seed]
range = [0, N]
[pass]
max_tilt_deg = 80.0
"""
VOLATILE = ("wall_s", "worker", "compiled")


def _spec(tmp: Path, n: int) -> Path:
    p = tmp / "short.toml"
    p.write_text(SPEC.replace("N", str(n)))
    return p


def _campaign(*args: str, timeout: float = 600, env: dict[str, str] | None = None) -> dict:
    res = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "campaign", *args, "--json"],
                         capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def _rows(out: Path) -> list[dict]:
    rows = pq.read_table(out / "flights.parquet").to_pylist()
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_external_scheduler_gives_the_embedded_rows_bit_for_bit(tmp_path: Path) -> None:
    spec = _spec(tmp_path, 3)
    embedded = _campaign("run", str(spec), "--out", str(tmp_path / "embedded"), "--workers", "2")
    assert embedded["flights"] == 6
    port = _free_port()
    sched = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                             start_new_session=True)
    workers = [subprocess.Popen([sys.executable, "-m", "dask", "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1",
                                 "--no-dashboard", "--name", f"w{i}"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.STDOUT, start_new_session=True) for i in range(2)]
    try:
        external = _campaign("run", str(spec), "--out", str(tmp_path / "external"),
                             "--scheduler", f"tcp://127.0.0.1:{port}")
    finally:
        for p in (*workers, sched):
            os.killpg(p.pid, signal.SIGTERM)
        for p in (*workers, sched):
            p.wait(20)
    assert external["flights"] == 6 and external["iae_m_s"] == embedded["iae_m_s"]
    assert _rows(tmp_path / "external") == _rows(tmp_path / "embedded")
    workers_used = {r["worker"] for r in pq.read_table(tmp_path / "external" / "flights.parquet").to_pylist()}
    assert workers_used <= {"w0", "w1"}


def test_sigkill_mid_run_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    spec = _spec(tmp_path, 20)
    out = tmp_path / "killed"
    # a part after every finished chunk: on a fast machine the 40 short flights finished within the
    # default 1 s flush and the first part held all 40 (CI of cd36534)
    proc = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "campaign", "run", str(spec), "--out", str(out),
                             "--workers", "2", "--json", "--part-every-s", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 300
    while not list((out / "parts").glob("part-*.parquet")) if (out / "parts").exists() else True:
        assert time.monotonic() < deadline and proc.poll() is None, "no part written before the kill"
        time.sleep(0.01)
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    proc.kill()
    proc.wait()
    partial = pq.read_table(next((out / "parts").glob("part-*.parquet"))).num_rows
    assert 0 < partial < 40, partial
    time.sleep(2.0)
    alive = [c for c in children if Path(f"/proc/{c}").exists()]
    assert not alive, f"workers outlived the killed campaign: {alive}"
    resumed = _campaign("run", str(spec), "--out", str(out), "--workers", "2")
    assert resumed["flights"] == 40 and resumed["flown_now"] <= 40 - partial, (resumed, partial)
    clean = _campaign("run", str(spec), "--out", str(tmp_path / "clean"), "--workers", "2")
    assert clean["flown_now"] == 40, clean
    assert _rows(out) == _rows(tmp_path / "clean")


def test_replay_of_a_row_is_bit_identical(tmp_path: Path) -> None:
    spec = tmp_path / "replay.toml"
    # 12 s of H.3 (through the first jump at 4 pi): duration_s replays as --paper-duration-s
    spec.write_text('name = "replay"\nexperiment = "h3"\ngust = "stochastic"\npreset = "tuned"\n'
                    'duration_s = 12.0\n[axes.seed]\nvalues = [7]\n')
    # the row flown by the compiled loop (the suite's default is Python, tests/conftest.py)
    _campaign("run", str(spec), "--out", str(tmp_path / "c"), "--workers", "1", env={"MARSCOAX_JIT": "1"})
    (row,) = pq.read_table(tmp_path / "c" / "flights.parquet").to_pylist()
    assert row["compiled"]
    (inst,) = free_instances(1)
    res = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "campaign", "replay", str(tmp_path / "c"), "0",
                          "--instance", str(inst), "--logs", str(tmp_path / "logs"), "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["bit_identical"] and out["replay_iae_m_s"] == out["campaign_iae_m_s"]
    assert Path(out["log"]).exists()
