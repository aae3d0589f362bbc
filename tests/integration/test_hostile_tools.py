"""Issue 13, findings 6, 9 and 10 with real processes: the fleet logger behind a real Zenoh
router fed hostile samples, the ``marscoax mission``/``param`` commands on hostile input against
a real UDP listener, a client interrupted mid-upload, and children of ``demo`` and of the test
harness after a SIGKILL of their parent.

Each test fails on the code before issue 13 (main at 33e52cc), as its docstring says.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.io.zenoh_config import config_dict, to_zenoh_config
from marscoax_base.zenoh_batch import encode_frame_batch
from tests.integration.harness import free_instances, interruptible
from tests.integration.test_zenoh_bridge import free_port

pytestmark = pytest.mark.exclusive  # wall-clock timing: runs alone (tests/conftest.py)
REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")


def _cli(*argv: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *argv], cwd=REPO, env=ENV,
                          capture_output=True, text=True, timeout=timeout_s)


# ---- finding 6: the fleet logger (router setup from README) ----------------------------------
@pytest.mark.slow
def test_fleet_logger_survives_hostile_samples_through_a_router(tmp_path) -> None:
    """A JSON list on ``marscoax/1/pose`` (old code: AttributeError, logger exits), an infinite
    number (OverflowError), 300 frame batches whose seq goes back (old code: 301 files): the
    logger counts and drops them, keeps one file, and still logs a good sample after."""
    import zenoh

    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "gcs_tools.commands.router", "--listen",
                               f"tcp/127.0.0.1:{port}"], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    out_dir = tmp_path / "logs"
    logger = None
    try:
        assert "listening on" in router.stdout.readline()
        zargs = ["--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{port}"]
        logger = subprocess.Popen([sys.executable, "-m", "gcs_tools.flightlog.logger", "--instance", "0",
                                   "--out", str(out_dir), *zargs], cwd=REPO, env=ENV,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        conf = to_zenoh_config(config_dict("client", connect=[f"tcp/127.0.0.1:{port}"]))
        with zenoh.open(conf) as s:
            deadline = time.monotonic() + 30
            while not any(r.ok is not None for r in s.liveliness().get("marscoax/1/logger", timeout=0.5)):
                assert time.monotonic() < deadline and logger.poll() is None, "logger never came up"
            time.sleep(0.5)
            pose = s.declare_publisher("marscoax/1/pose")
            frames = s.declare_publisher("marscoax/1/tap/mavlink")
            pose.put(b"[1, 2, 3]")
            pose.put(b'{"t_us": 1e999}')
            pose.put(b'{"t_us": 1e300, "pos_enu_m": [0, 0, 0]}')
            for k in range(300):
                frames.put(encode_frame_batch(300 - k if k % 3 else 0, [(k, "gcs", "tx", b"\xfd\x00")]))
                time.sleep(0.002)
            time.sleep(0.5)
            pose.put(b'{"t_us": 42, "pos_enu_m": [1, 2, 3]}')
            time.sleep(1.0)
        assert logger.poll() is None, logger.stderr.read()
        logger.send_signal(signal.SIGTERM)
        stdout, stderr = logger.communicate(timeout=30)
    finally:
        for p in (logger, router):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    assert logger.returncode == 0, stderr
    files = sorted(out_dir.glob("*.mcap"))
    assert len(files) == 1, (files, stdout)
    s = _cli("log", "summary", str(files[0]), "--json")
    assert s.returncode == 0, s.stderr
    summary = json.loads(s.stdout)
    assert summary["messages_per_channel"]["/telemetry/pose"] == 1
    from mcap.reader import make_reader

    with open(files[0], "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["logger"]
    assert int(meta["bad_samples"]) == 3
    # per 3 batches: a restart (seq 0), a jump forward, a step back (a regression)
    assert int(meta["publisher_restarts"]) >= 95 and int(meta["seq_regressions"]) >= 95


# ---- finding 9: mission and parameter commands validate before sending -------------------------
def _listener() -> tuple[socket.socket, str]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    return s, f"udpout:127.0.0.1:{s.getsockname()[1]}"


def _received(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recv(65536)
            n += 1
        except (TimeoutError, BlockingIOError):
            return n


def _plan(items: list) -> str:
    return json.dumps({"fileType": "Plan", "version": 1, "mission": {
        "plannedHomePosition": [18.4447, 77.4508, -2569.0], "items": items}})


def _item(**kw) -> dict:
    base = {"type": "SimpleItem", "autoContinue": True, "command": 16, "frame": 3,
            "params": [0, 0, 0, None, 18.4447, 77.4508, 5.0]}
    base.update(kw)
    return base


HOSTILE_MISSIONS = {
    "latitude out of int32": _plan([_item(params=[0, 0, 0, None, 1e10, 77.45, 5.0])]),
    "frame 300": _plan([_item(frame=300)]),
    "command 70000": _plan([_item(command=70000)]),
    "unsupported command": _plan([_item(command=31000)]),
    "param beyond float32": _plan([_item(params=[1e39, 0, 0, None, 18.4447, 77.4508, 5.0])]),
    "non-object item": _plan([[1, 2, 3]]),
    "items not a list": _plan(7),  # type: ignore[arg-type]
    "infinite frame": _plan([_item(frame=1e999)]),
    "nested JSON bomb": '{"a":' + "[" * 100_000,
    "wpl frame 999": "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t18.4\t77.4\t-2569\t1\n"
                     "1\t0\t999\t16\t0\t0\t0\t0\t18.4\t77.4\t5\t1\n",
}


def test_mission_upload_refuses_hostile_files_before_sending_anything(tmp_path, capsys) -> None:
    """Old code: struct.error / AttributeError / UnicodeDecodeError / OverflowError tracebacks,
    some after MISSION_COUNT had gone out (the vehicle then refused other ground stations)."""
    from gcs_tools.cli import main as cli_main

    sock, url = _listener()
    try:
        files = {name: text.encode() for name, text in HOSTILE_MISSIONS.items()}
        files["binary"] = bytes(range(256)) * 40
        files["200,000 items"] = ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t18.4\t77.4\t-2569\t1\n" + "".join(
            f"{k}\t0\t3\t16\t0\t0\t0\t0\t18.4\t77.4\t5\t1\n" for k in range(1, 200_001))).encode()
        for name, data in files.items():
            (tmp_path / "m.plan").write_bytes(data)
            rc = cli_main(["mission", "upload", str(tmp_path / "m.plan"), "--connect", url, "--timeout", "0.5"])
            err = capsys.readouterr().err
            assert rc == 1, (name, err)
            assert len(err.strip().splitlines()) == 1 and err.startswith("marscoax mission upload: "), (name, err)
        assert "at most 65535" in err
        r = _cli("mission", "upload", str(tmp_path / "m.plan"), "--connect", url, "--timeout", "0.5")
        assert r.returncode == 1 and "Traceback" not in r.stderr  # the console script, once
        assert _received(sock) == 0  # refused locally: not even a heartbeat went out
    finally:
        sock.close()


def test_param_set_out_of_float32_range_refused_before_sending() -> None:
    """Old code: ``marscoax param set POS_L11 1e39`` -> OverflowError traceback."""
    sock, url = _listener()
    try:
        for value in ("1e39", "-340282356779733661637539395458142568448", "inf", "nan"):
            r = _cli("param", "set", "POS_L11", value, "--connect", url, "--timeout", "0.5")
            assert r.returncode == 1 and "nothing sent" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert _received(sock) == 0
    finally:
        sock.close()


def test_interrupted_upload_frees_the_vehicle_at_once(tmp_path) -> None:
    """Ctrl-C during ``marscoax mission upload``: the client sends MISSION_ACK(CANCELLED), so
    another ground station can upload at once. Old code: nothing was sent; the vehicle stayed
    busy for its own timeout (~1.5 s) and denied everyone else."""
    from tests.contract.test_mission_client import UdpVehicle

    items = [_item(params=[0, 0, 0, None, 18.4447 + 1e-5 * k, 77.4508, 5.0]) for k in range(450)]
    (tmp_path / "long.plan").write_text(_plan(items))
    with UdpVehicle() as vehicle:
        p = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "mission", "upload",
                              str(tmp_path / "long.plan"), "--connect", f"udpout:127.0.0.1:{vehicle.port}"],
                             cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=interruptible)
        deadline = time.monotonic() + 30
        while not vehicle.proto.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        assert vehicle.proto.busy, "upload never started"
        p.send_signal(signal.SIGINT)
        t_int = time.monotonic()
        while vehicle.proto.busy and time.monotonic() - t_int < 3.0:
            time.sleep(0.001)
        freed_after_s = time.monotonic() - t_int
        p.communicate(timeout=30)
        timeout_s = vehicle.proto.timing.item_timeout_s * (vehicle.proto.timing.max_retries + 1)
    assert p.returncode == 130
    assert freed_after_s < 0.2 < timeout_s, f"vehicle busy for {freed_after_s:.2f} s after the client died"


# ---- finding 10: children never outlive their parent -----------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill9_and_time_children(parent: subprocess.Popen, n: int, start_timeout_s: float = 60.0) -> float:
    t0 = time.monotonic()
    while len(_children(parent.pid)) < n and time.monotonic() - t0 < start_timeout_s:
        time.sleep(0.05)
    kids = _children(parent.pid)
    assert len(kids) >= n, f"only {kids} started"
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    t_kill = time.monotonic()
    try:
        while any(_alive(k) for k in kids) and time.monotonic() - t_kill < 5.0:
            time.sleep(0.005)
        return time.monotonic() - t_kill
    finally:
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)


@pytest.mark.slow
def test_demo_children_exit_within_a_second_of_a_sigkill(tmp_path) -> None:
    """Old code: sim, autopilot and logger kept lockstepping for > 10 min after SIGKILL."""
    inst = free_instances(1)[0]
    demo = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "demo", "--json", "--no-progress",
                             "--instance", str(inst), "--logs", str(tmp_path)], cwd=REPO, env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    took = _kill9_and_time_children(demo, 3)
    assert took < 1.0, f"children alive {took:.2f} s after the demo's SIGKILL"


HARNESS_PARENT = """
import sys, time
from pathlib import Path
from tests.integration.harness import Procs
procs = Procs(Path(sys.argv[1]))
for k in range(3):
    procs.start(f"sleeper{k}", ["-c", "import time; time.sleep(600)"])
print("started", flush=True)
time.sleep(600)
"""


def test_harness_children_exit_within_a_second_of_a_sigkill(tmp_path) -> None:
    """Procs children of a SIGKILLed test process (old code: they ran on for their 600 s)."""
    parent = subprocess.Popen([sys.executable, "-c", HARNESS_PARENT, str(tmp_path)], cwd=REPO, env=ENV,
                              stdout=subprocess.PIPE, text=True)
    assert parent.stdout.readline().strip() == "started"
    took = _kill9_and_time_children(parent, 3, 10.0)
    assert took < 1.0, f"children alive {took:.2f} s after the parent's SIGKILL"
