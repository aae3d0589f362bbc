"""README quick-start line 1 proven: `marscoax demo --json`, run from a folder outside the
repository, flies the bundled demo mission end to end
(sim + autopilot + Zenoh + logger + mission upload) and leaves a readable, indexed MCAP log;
`--paper h3` through the same processes gives reproduce's H.3 IAE to the last digit; a second
demo run gives the first one's numbers and ``/controller`` records to the last digit (lockstep
missions are reproducible, design §5.2: before the hold, five runs gave IAE 20.51 .. 22.59 m*s)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.harness import free_instances

pytestmark = pytest.mark.slow


def _demo(tmp_path: Path, *extra: str) -> dict:
    (inst,) = free_instances(1)
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "demo", "--json", "--instance", str(inst),
                          "--logs", str(tmp_path / "logs"), *extra],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)  # outside the repository
    if out.returncode != 0:
        print(out.stdout, out.stderr, sep="\n", file=sys.stderr)
        for log in (tmp_path / "logs").glob("run-*/*.log"):
            print(f"----- {log}\n{log.read_text()[-4000:]}", file=sys.stderr)
    assert out.returncode == 0
    return json.loads(out.stdout.strip().splitlines()[-1])


def _indexed_read(path: str) -> tuple[int, set[str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        schemas = {s.name for s in summary.schemas.values()}
        n = sum(1 for _ in reader.iter_messages(topics=["/controller"]))
    return n, schemas


@pytest.fixture(scope="module")
def first_demo(tmp_path_factory) -> dict:
    """One demo run, shared: the end-to-end checks and the first of the two determinism runs."""
    return _demo(tmp_path_factory.mktemp("demo-a"))


def _controller_records(path: str) -> str:
    from gcs_tools.flightlog.log_tools import controller_series

    return json.dumps(controller_series(path))  # NaN-safe equality of every column


def test_demo_flies_the_mission_and_logs_it(first_demo):
    s = first_demo  # from a folder outside the repository: the bundled mission is package data
    assert s["landed"] is True and s["completed"] is True
    assert s["items_reached"] == s["items_total"] > 0
    assert s["touchdown_error_m"] is not None and s["touchdown_error_m"] < 0.3
    assert s["max_tilt_deg"] < 80.0
    for key in ("iae_m_s", "max_tilt_deg", "sim_s", "wall_s", "rtf", "log"):
        assert s[key] is not None, key
    assert s["iae_m_s"] > 0.0
    # the IAE recomputed from the logged controller records is the one the flight reported
    assert s["log_iae_m_s"] == pytest.approx(s["iae_m_s"], rel=1e-12)
    n_records, schemas = _indexed_read(s["log"])
    assert n_records > 1000
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform"} <= schemas
    # flown on the estimate: the log gives the estimate's errors as the flight did, and holds the
    # terrain state under the laser beside them (README "Navigation")
    from gcs_tools.flightlog.log_tools import controller_series, summarize

    logged = summarize(s["log"])
    assert s["state_source"] == logged["state_source"] == "estimate"
    assert logged["est_pos_rms_m"] == pytest.approx(s["est_pos_rms_m"], rel=1e-9)
    assert logged["est_iae_m_s"] == pytest.approx(s["est_iae_m_s"], rel=1e-9)
    est = controller_series(s["log"], "/estimator")
    terrain = [v for v in est["terrain_m"] if v == v]
    assert len(terrain) > 1000 and max(abs(v) for v in terrain) < 0.2   # the sim's ripples are 2 cm
    assert all(v >= 0.0 for v in est["var_terrain"] if v == v)


def test_demo_paper_h3_equals_reproduce(tmp_path):
    from gcs_tools.research import paper_experiments as pe

    s = _demo(tmp_path, "--paper", "h3")
    # the H.3 reference ends hovering at 1 m: flown, not landed (main claimed "landed": true)
    assert s["completed"] is True and s["landed"] is False and s["touchdowns"] == 0
    assert s["iae_m_s"] == pe.h3()["iae_m_s"]
    assert s["log_iae_m_s"] == pytest.approx(s["iae_m_s"], rel=1e-12)


def _demo_watched_by_a_stalled_viewer(tmp_path: Path) -> dict:
    """The demo with ``--foxglove``, and a Foxglove client that subscribes to every channel
    and then never reads (issue 16: a stuck viewer loses messages, not the vehicle)."""
    import time

    from tests.integration.test_foxglove_live import _stalled_client
    from tests.integration.test_zenoh_bridge import free_port

    (inst,) = free_instances(1)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "demo", "--json", "--instance", str(inst),
                             "--logs", str(tmp_path / "logs"), "--foxglove", f"127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    stalled = None
    try:
        deadline = time.monotonic() + 60
        while stalled is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                stalled = _stalled_client(port)
            except (ConnectionRefusedError, AssertionError):
                time.sleep(0.2)
        assert stalled is not None, "the demo's Foxglove server never answered"
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if stalled is not None:
            stalled.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    return json.loads(stdout.strip().splitlines()[-1])


def test_demo_twice_is_identical_to_the_last_digit(tmp_path, first_demo):
    # the second run is watched live by a Foxglove client that never reads: it changes nothing
    a, b = first_demo, _demo_watched_by_a_stalled_viewer(tmp_path)
    assert a["landed"] and b["landed"]
    for key in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "log_iae_m_s", "max_tilt_deg", "sim_s",
                "touchdown_error_m", "final_pos_enu_m"):
        assert a[key] == b[key], key
    assert _controller_records(a["log"]) == _controller_records(b["log"])
