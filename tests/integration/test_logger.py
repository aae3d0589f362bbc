"""marscoax-logger as a real process fed by a real ZenohBridge; log tools on its output.

The producer is this test process: a ZenohBridge on a loopback port with synthetic MAVLink
frames from pymavlink's socket-free codec and synthetic controller records.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot.io.zenoh_bridge import ZenohBridge
from autopilot.io.zenoh_config import config_dict, to_zenoh_config
from gcs_tools.flightlog.record_codec import decode_record
from marscoax_base.controller_record import CONTROLLER_FIELDS
from marscoax_base.wire import ZENOH_BASE_PORT
from marscoax_base.zenoh_batch import decode_frame_batch, decode_record_batch
from tests.integration.test_zenoh_bridge import Collector, free_port

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]


def controller_values(k: int) -> tuple[float, ...]:
    t = k * 0.01
    v = dict.fromkeys(CONTROLLER_FIELDS, 0.0)
    v.update(x_m=3 * math.cos(0.4 * t), y_m=3 * math.sin(0.4 * t), z_m=1.0 + 0.01 * math.sin(t),
             ref_x_m=3 * math.cos(0.4 * t) + 0.02 * math.sin(3 * t), ref_y_m=3 * math.sin(0.4 * t) - 0.01,
             ref_z_m=1.0, phi_rad=0.05 * math.sin(t), theta_rad=0.08 * math.cos(2 * t), psi_rad=0.1,
             u1=3.71, px5_hat=0.1 * t, iae_dt_s=0.01)  # every step scored, as in a paper flight
    return tuple(v[f] for f in CONTROLLER_FIELDS)


def start_logger(out: Path, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs_tools.flightlog.logger", "--instance", "0", "--out", str(out),
         "--zenoh-connect", f"tcp/127.0.0.1:{port}", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_token(session, key: str, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"logger died: {proc.stderr.read()}")
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5)):
            time.sleep(0.3)
            return
        time.sleep(0.1)
    raise AssertionError(f"{key} never appeared")


class Flight:
    """Synthetic flight pushed through a bridge, remembering what was sent and when."""

    def __init__(self, bridge: ZenohBridge) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.m = mavlink2
        self.mav = mavlink2.MAVLink(None, 1, 1)
        self.bridge = bridge
        self.records: list[tuple[int, tuple[float, ...]]] = []
        self.sent_wall: list[float] = []
        self.frames: list[tuple[int, str, str, bytes]] = []
        self.poses: list[int] = []

    def step(self, k: int) -> None:
        t_us = 10_000 * k
        vals = controller_values(k)
        self.bridge.record("controller", t_us, vals)
        self.records.append((t_us, vals))
        self.sent_wall.append(time.monotonic())
        act = self.m.MAVLink_hil_actuator_controls_message(t_us, [3.71, 0, 0, 0] + [0.0] * 12, 128, 0)
        self._tap(t_us, "hil", "tx", act)
        if k % 10 == 0:
            self._tap(t_us, "gcs", "tx", self.m.MAVLink_heartbeat_message(2, 8, 128, 0, 4, 3))
            self.bridge.publish("pose", t_us, {"pos_enu_m": [vals[0], vals[1], vals[2]]})
            self.poses.append(t_us)
        if k == 50:
            self._tap(t_us, "gcs", "tx", self.m.MAVLink_statustext_message(2, b"Failsafe: synthetic test"))
            self._tap(t_us, "gcs", "tx", self.m.MAVLink_param_value_message(b"MC_TEST", 1.5, 9, 1, 0))

    def _tap(self, t_us: int, link: str, direction: str, msg) -> None:
        raw = msg.pack(self.mav)
        self.bridge.tap(t_us, link, direction, raw)
        self.frames.append((t_us, link, direction, raw))


def fly(tmp: Path, n: int, rate_hz: float, kill9_after_s: float | None = None, extra: tuple[str, ...] = ()):
    import zenoh

    port = free_port()
    out = tmp / "logs"
    proc = start_logger(out, port, "--flush-period-s", "0.5", "--republish", "all", *extra)
    session = zenoh.open(to_zenoh_config(config_dict("peer", listen=[f"tcp/127.0.0.1:{port}"])))
    republished = Collector()
    try:
        session.declare_subscriber("marscoax/1/mavlink/**", republished)
        bridge = ZenohBridge(1, session=session)
        bridge.declare_record("controller", CONTROLLER_FIELDS)
        bridge.start()
        wait_token(session, "marscoax/1/logger", proc)
        flight = Flight(bridge)
        t0 = time.monotonic()
        kill_wall = None
        for k in range(n):
            flight.step(k)
            delay = t0 + (k + 1) / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if kill9_after_s is not None and time.monotonic() - t0 >= kill9_after_s:
                os.kill(proc.pid, signal.SIGKILL)
                kill_wall = time.monotonic()
                break
        bridge.close()
        if kill_wall is None:
            time.sleep(1.0)  # let the logger receive the last batch
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        session.close()
    line = next(ln for ln in stdout.splitlines() if "->" in ln)
    path = line.split("->", 1)[1].strip()
    return flight, Path(REPO, path) if not os.path.isabs(path) else Path(path), proc, stderr, \
        kill_wall, republished


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    flight, path, proc, stderr, _, republished = fly(tmp_path_factory.mktemp("flight"), 400, 400.0)
    assert proc.returncode == 0, stderr
    return flight, path, republished


def test_logger_writes_indexed_log_with_every_sample(logged) -> None:
    from mcap.reader import make_reader

    flight, path, republished = logged
    assert path.name.startswith("marscoax-sys1-") and path.suffix == ".mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        names = {s.name for s in summary.schemas.values()}
        assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.PosesInFrame",
                "marscoax_msgs/msg/Controller", "mavlink.HEARTBEAT", "mavlink.STATUSTEXT"} <= names
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts["/controller"] == len(flight.records)
        assert counts["/mavlink/hil/tx/raw"] == sum(1 for f in flight.frames if f[1] == "hil")
        assert counts["/telemetry/pose"] == len(flight.poses)
        ctl = [(m.log_time, dict(zip(CONTROLLER_FIELDS, decode_record(c.message_encoding, CONTROLLER_FIELDS, m.data)[1],
                                    strict=True)))
               for _, c, m in reader.iter_messages(topics=["/controller"])]
        raws = [m.data for _, _, m in reader.iter_messages(topics=["/mavlink/gcs/tx/raw"])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert [t // 1000 for t, _ in ctl] == [t for t, _ in flight.records]
    assert ctl[123][1]["ref_x_m"] == flight.records[123][1][CONTROLLER_FIELDS.index("ref_x_m")]
    assert raws == [f[3] for f in flight.frames if f[1] == "gcs"]
    assert json.loads(meta["parameters"]["MC_TEST"]) == pytest.approx(1.5)
    assert json.loads(meta["logger"]["lost_batches"]) == {}
    texts = [json.loads(p)["msg"]["text"] for p in republished.of("marscoax/1/mavlink/STATUSTEXT")]
    assert texts == ["Failsafe: synthetic test"]
    assert len(republished.of("marscoax/1/mavlink/HIL_ACTUATOR_CONTROLS")) == len(flight.records)


def test_summary_recomputes_iae_and_tilt(logged) -> None:
    flight, path, _ = logged
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "log", "summary", str(path), "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    ix = {f: CONTROLLER_FIELDS.index(f) for f in CONTROLLER_FIELDS}
    iae = {a: sum(abs(v[ix[f"ref_{a}_m"]] - v[ix[f"{a}_m"]]) * 0.01 for _, v in flight.records)
           for a in "xyz"}
    assert s["iae_x_m_s"] == pytest.approx(iae["x"], rel=1e-9)
    assert s["iae_y_m_s"] == pytest.approx(iae["y"], rel=1e-9)
    assert s["iae_m_s"] == pytest.approx(sum(iae.values()), rel=1e-9)
    tilt = max(math.degrees(math.acos(math.cos(v[ix["phi_rad"]]) * math.cos(v[ix["theta_rad"]])))
               for _, v in flight.records)
    assert s["max_tilt_deg"] == pytest.approx(tilt)
    assert [f["text"] for f in s["failsafes"]] == ["Failsafe: synthetic test"]
    assert s["controller_samples"] == len(flight.records)
    assert s["duration_s"] == pytest.approx((len(flight.records) - 1) * 0.01)


def test_plot_writes_pngs(logged, tmp_path) -> None:
    pytest.importorskip("gcs_tools.flightlog.plots")
    _, path, _ = logged
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "log", "plot", str(path), "--out",
                          str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    pngs = [Path(p) for p in out.stdout.split()]
    assert pngs and all(p.suffix == ".png" and p.stat().st_size > 1000 for p in pngs)


def test_replay_delivers_same_samples_in_order(logged) -> None:
    import socket

    import zenoh

    flight, path, _ = logged
    port = free_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    proc = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "log", "replay", str(path),
                             "--speed", "2", "--instance", str(port - ZENOH_BASE_PORT),
                             "--mavlink-out", f"udp:127.0.0.1:{gcs.getsockname()[1]}"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got = Collector()
    arrivals: list[float] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        got(sample)
        with lock:
            arrivals.append(time.monotonic())

    try:
        with zenoh.open(to_zenoh_config(config_dict("peer", connect=[f"tcp/127.0.0.1:{port}"]))) as s:
            s.declare_subscriber("marscoax/1/**", on_sample)
            stdout, stderr = proc.communicate(timeout=60)
            time.sleep(0.3)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    datagrams = []
    try:
        while True:
            datagrams.append(gcs.recv(4096))
    except TimeoutError:
        gcs.close()
    assert datagrams == [f[3] for f in flight.frames if f[1:3] == ("gcs", "tx")]
    recs = [r for p in got.of("marscoax/1/tap/controller") for r in decode_record_batch(p)[2]]
    assert recs == flight.records
    frames = [f for p in got.of("marscoax/1/tap/mavlink") for f in decode_frame_batch(p)[1]]
    assert sorted(frames, key=lambda f: f[0]) == sorted(flight.frames, key=lambda f: f[0])
    assert [f[0] for f in frames] == sorted(f[0] for f in frames)
    poses = [json.loads(p)["t_us"] for p in got.of("marscoax/1/pose")]
    assert poses == flight.poses
    # paced: 4 s of log at speed 2 takes about 2 s of wall time
    assert arrivals[-1] - arrivals[0] > 0.7 * (flight.records[-1][0] / 1e6) / 2


def test_kill9_then_recover_loses_at_most_about_one_second(tmp_path) -> None:
    from mcap.reader import make_reader

    from gcs_tools.flightlog.flight_log import recover

    # with the live Foxglove server running (issue 16): the kill still leaves a recoverable file
    flight, path, proc, stderr, kill_wall, _ = fly(tmp_path, 10_000, 100.0, kill9_after_s=4.0,
                                                   extra=("--foxglove", f"127.0.0.1:{free_port()}"))
    assert proc.returncode == -signal.SIGKILL
    fixed = tmp_path / "fixed.mcap"
    rep = recover(str(path), str(fixed))
    assert not rep.had_footer
    with open(fixed, "rb") as f:
        got = [m.log_time // 1000 for _, _, m in make_reader(f).iter_messages(topics=["/controller"])]
    sent_before = [t for (t, _), w in zip(flight.records, flight.sent_wall, strict=True)
                   if w <= kill_wall - 1.0]
    assert got == [t for t, _ in flight.records[: len(got)]]  # a gap-free prefix, in order
    assert len(got) >= len(sent_before) > 200
