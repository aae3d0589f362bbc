"""ZenohBridge over real Zenoh sessions on loopback (peer mode, explicit endpoints, no scouting).

Run as a script (``python test_zenoh_bridge.py produce PORT N GOFILE``) it is the test-only
producer of the cross-process test: a bridge listening on PORT that records N controller
samples once GOFILE exists.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from autopilot.io.zenoh_bridge import ZenohBridge
from autopilot.io.zenoh_config import config_dict, to_zenoh_config
from marscoax_base.zenoh_batch import decode_frame_batch, decode_record_batch

pytestmark = pytest.mark.exclusive  # wall-clock timing: runs alone (tests/conftest.py)
FIELDS = ("x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listener_config(port: int):
    return to_zenoh_config(config_dict("peer", listen=[f"tcp/127.0.0.1:{port}"]))


def dialer_config(port: int):
    return to_zenoh_config(config_dict("peer", connect=[f"tcp/127.0.0.1:{port}"]))


def wait_alive(session, sysid: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(f"marscoax/{sysid}/alive", timeout=0.5)):
            time.sleep(0.3)  # let our subscriber's declaration reach the producer too
            return
        time.sleep(0.1)
    raise AssertionError(f"marscoax/{sysid}/alive never appeared")


class Collector:
    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def of(self, key: str) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.samples if k == key]


def test_bridge_delivers_taps_records_json_status_and_liveliness() -> None:
    import zenoh
    from pymavlink.dialects.v20 import common as mavlink2

    port = free_port()
    mav = mavlink2.MAVLink(None, 1, 1)
    status = {"mode": "MISSION", "armed": True, "mission": {"current": 2, "count": 5}}
    bridge = ZenohBridge(1, listener_config(port), status_provider=lambda: dict(status))
    bridge.declare_record("controller", FIELDS)
    with bridge, zenoh.open(dialer_config(port)) as sub_session:
        got = Collector()
        sub = sub_session.declare_subscriber("marscoax/1/**", got)
        wait_alive(sub_session, 1)
        frames = []
        for k in range(300):
            hb = mavlink2.MAVLink_heartbeat_message(2, 8, 0, k, 4, 3).pack(mav)
            frames.append((k * 1000, "gcs", "tx", hb))
            bridge.tap(k * 1000, "gcs", "tx", hb)
            bridge.record("controller", k * 1000, tuple(float(k + i) for i in range(len(FIELDS))))
            if k % 10 == 0:
                bridge.publish("pose", k * 1000, {"pos_enu_m": [k, 0.0, 1.0], "nan": float("nan")})
        time.sleep(0.5)
        replies = list(sub_session.get("marscoax/1/status", timeout=2.0))
        sub.undeclare()
        stats = bridge.stats()

    rx_frames = [f for p in got.of("marscoax/1/tap/mavlink") for f in decode_frame_batch(p)[1]]
    assert rx_frames == frames
    recs = [decode_record_batch(p) for p in got.of("marscoax/1/tap/controller")]
    assert all(names == FIELDS for _, names, _ in recs)
    assert [seq for seq, _, _ in recs] == list(range(len(recs)))
    flat = [r for _, _, rs in recs for r in rs]
    assert [t for t, _ in flat] == [k * 1000 for k in range(300)]
    assert flat[17][1] == tuple(float(17 + i) for i in range(len(FIELDS)))
    poses = [json.loads(p) for p in got.of("marscoax/1/pose")]
    assert [p["t_us"] for p in poses] == [k * 1000 for k in range(0, 300, 10)]
    assert poses[3]["schema"] == "marscoax.pose/1" and poses[3]["nan"] is None
    assert len(replies) == 1 and replies[0].ok is not None
    answer = json.loads(replies[0].ok.payload.to_bytes())
    assert answer["mode"] == "MISSION" and answer["mission"]["current"] == 2
    assert stats["published_frames"] == 300 and stats["published_records"] == 300
    assert stats["dropped_frames"] == stats["dropped_records"] == 0


class SlowSession:
    """A real session whose publishers take 50 ms per put: Zenoh being slow."""

    def __init__(self, session) -> None:
        self._s = session
        self.puts = 0

    def __getattr__(self, name):
        return getattr(self._s, name)

    def declare_publisher(self, key, **kw):
        real = self._s.declare_publisher(key, **kw)
        outer = self

        class Pub:
            def put(self, payload):
                outer.puts += 1
                time.sleep(0.05)
                real.put(payload)

            def undeclare(self):
                real.undeclare()

        return Pub()


def test_bridge_never_blocks_when_zenoh_is_slow() -> None:
    import zenoh

    port = free_port()
    with zenoh.open(listener_config(port)) as session:
        slow = SlowSession(session)
        bridge = ZenohBridge(3, session=slow, queue_len=1000, period_s=0.001)
        bridge.declare_record("controller", FIELDS)
        bridge.start()
        n = 50_000
        worst = 0.0
        values = tuple(0.0 for _ in FIELDS)
        t_start = time.perf_counter()
        for k in range(n):
            t0 = time.perf_counter()
            bridge.record("controller", k, values)
            bridge.tap(k, "hil", "rx", b"\xfd" * 40)
            worst = max(worst, time.perf_counter() - t0)
        loop_s = time.perf_counter() - t_start
        mid = bridge.stats()
        bridge.close()
        final = bridge.stats()
    # 50k calls finish long before the slow publisher could have taken 2 puts per 50 ms
    assert loop_s < 0.05 * n / 1000
    assert worst < 0.02  # no call waited for a 50 ms put (GIL switches are ~5 ms at most)
    assert mid["dropped_records"] > 0 and mid["dropped_frames"] > 0
    assert final["queued"] == 0
    assert final["published_records"] + final["dropped_records"] == n
    assert final["published_frames"] + final["dropped_frames"] == n


def test_undeclared_record_is_counted_not_raised() -> None:
    bridge = ZenohBridge(1)
    bridge.record("nope", 0, (1.0,))
    assert bridge.stats()["dropped_records"] == 1


def _args(*argv: str):
    import argparse

    from autopilot.io.zenoh_config import add_zenoh_args

    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    return p.parse_args(list(argv))


def test_config_rules_for_autopilot_tools_and_client() -> None:
    from autopilot.io.zenoh_config import config_dict_from_args, tool_config_dict_from_args

    ap = config_dict_from_args(_args(), 3)
    assert ap["mode"] == "peer" and ap["listen"]["endpoints"] == ["tcp/127.0.0.1:7453"]
    assert ap["connect"]["endpoints"] == []
    assert ap["scouting"]["multicast"]["enabled"] is False and ap["scouting"]["gossip"]["enabled"] is False
    tool = tool_config_dict_from_args(_args(), [0, 2])
    assert tool["listen"]["endpoints"] == []
    assert tool["connect"]["endpoints"] == ["tcp/127.0.0.1:7450", "tcp/127.0.0.1:7452"]
    client = tool_config_dict_from_args(_args("--zenoh-mode", "client"), [0])
    assert client["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"] and client["listen"]["endpoints"] == []
    # shared memory off everywhere (a receiver kept each sender's pool mapped); tools retry fast
    for conf in (ap, tool, client):
        assert conf["transport"]["shared_memory"]["enabled"] is False
    assert tool["connect"]["retry"]["period_max_ms"] <= 500 and "retry" not in ap["connect"]
    import zenoh  # the keys are ones this Zenoh accepts, with the values we set

    from autopilot.io.zenoh_config import to_zenoh_config

    built = to_zenoh_config(tool)
    assert json.loads(built.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(built.get_json("connect/retry"))["period_init_ms"] == 100
    assert isinstance(built, zenoh.Config)
    custom = config_dict_from_args(_args("--zenoh-listen", "tcp/127.0.0.1:9000",
                                         "--zenoh-connect", "tcp/127.0.0.1:9001"), 0)
    assert custom["listen"]["endpoints"] == ["tcp/127.0.0.1:9000"]
    assert custom["connect"]["endpoints"] == ["tcp/127.0.0.1:9001"]


def test_config_file_is_base_and_flags_override(tmp_path) -> None:
    from autopilot.io.zenoh_config import config_from_args

    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", // comment\n listen: { endpoints: ["tcp/127.0.0.1:9100"] } }')
    conf = config_from_args(_args("--zenoh-config", str(f)), 0)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9100"]
    conf = config_from_args(_args("--zenoh-config", str(f), "--zenoh-mode", "client",
                                  "--zenoh-connect", "tcp/127.0.0.1:9200"), 0)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9200"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9100"]


@pytest.mark.slow
def test_cross_process_delivery_in_order(tmp_path) -> None:
    import zenoh

    port = free_port()
    n = 500
    go = tmp_path / "go"
    proc = subprocess.Popen([sys.executable, __file__, "produce", str(port), str(n), str(go)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with zenoh.open(dialer_config(port)) as session:
            got = Collector()
            session.declare_subscriber("marscoax/7/**", got)
            wait_alive(session, 7)
            go.write_text("go")  # tell the producer to start now that we are subscribed
            out, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
            time.sleep(0.3)
        recs = [r for p in got.of("marscoax/7/tap/controller") for r in decode_record_batch(p)[2]]
        assert [t for t, _ in recs] == list(range(n))
        assert recs[-1][1][0] == float(n - 1)
        stats = json.loads(out.strip().splitlines()[-1])
        assert stats["dropped_records"] == 0 and stats["published_records"] == n
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _produce(port: int, n: int, go: str) -> None:
    import os

    bridge = ZenohBridge(7, listener_config(port))
    bridge.declare_record("controller", FIELDS)
    with bridge:
        deadline = time.monotonic() + 20
        while not os.path.exists(go) and time.monotonic() < deadline:
            time.sleep(0.05)
        for k in range(n):
            bridge.record("controller", k, tuple(float(k) for _ in FIELDS))
            time.sleep(0.001)
    print(json.dumps(bridge.stats()), flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "produce":
        _produce(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])


@pytest.mark.slow
def test_router_client_mode_and_monitor_once() -> None:
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "gcs_tools.commands.router", "--listen", f"tcp/127.0.0.1:{port}"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening on" in router.stdout.readline()
        status = {"mode": "MISSION", "armed": True, "mission": {"current": 3, "count": 7}}
        conf = to_zenoh_config(config_dict("client", connect=[f"tcp/127.0.0.1:{port}"]))
        with ZenohBridge(5, conf, status_provider=lambda: dict(status)) as bridge:
            assert not bridge.wait_for_token("logger", timeout_s=0.5)
            stop = threading.Event()

            def pump() -> None:
                k = 0
                while not stop.wait(0.02):
                    bridge.publish("pose", k * 20_000, {"pos_enu_m": [1.5, -2.25, 3.0]})
                    k += 1

            th = threading.Thread(target=pump)
            th.start()
            try:
                out = subprocess.run(
                    [sys.executable, "-m", "gcs_tools.cli", "monitor", "--once", "--instance", "4",
                     "--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{port}"],
                    capture_output=True, text=True, timeout=60)
            finally:
                stop.set()
                th.join()
        assert out.returncode == 0, out.stderr
        line = out.stdout.strip()
        assert line.startswith("instance 4 (sysid 5)") and "alive" in line and "MISSION" in line and "ARMED" in line
        assert "1.50" in line and "-2.25" in line and "item 3/7" in line
    finally:
        router.send_signal(signal.SIGTERM)
        try:
            router.wait(timeout=10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()
    assert router.returncode == 0
