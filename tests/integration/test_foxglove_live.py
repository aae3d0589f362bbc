"""The live flight in Foxglove (issue 16): ``marscoax-logger --foxglove`` serves a real
WebSocket client speaking the published protocol (subprotocol ``foxglove.sdk.v1``: text
``serverInfo`` / ``advertise`` / ``subscribe``, binary ``messageData`` = opcode 0x01, u32
subscription id, u64 log time in ns, payload), while a second client that never reads changes
nothing for the logger. The producer is this test process: a real ZenohBridge with the
synthetic flight of test_logger.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import struct
import threading
import time

import pytest

from autopilot.io.zenoh_bridge import ZenohBridge
from autopilot.io.zenoh_config import config_dict, to_zenoh_config
from marscoax_base.controller_record import CONTROLLER_FIELDS
from tests.integration.test_logger import Flight, controller_values, start_logger, wait_token
from tests.integration.test_zenoh_bridge import free_port

pytestmark = pytest.mark.slow
RATE_HZ = 100.0


def _read_frame(s: socket.socket) -> tuple[int, bytes]:
    def exact(n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = s.recv(n - len(buf))
            assert chunk, "server closed"
            buf += chunk
        return buf

    b0, b1 = exact(2)
    n = b1 & 0x7F
    if n == 126:
        n = struct.unpack(">H", exact(2))[0]
    elif n == 127:
        n = struct.unpack(">Q", exact(8))[0]
    return b0 & 0x0F, exact(n)


def _masked_text(payload: bytes) -> bytes:
    mask = b"\x01\x02\x03\x04"
    head = bytes((0x81, 0x80 | 126)) + struct.pack(">H", len(payload)) if len(payload) >= 126 \
        else bytes((0x81, 0x80 | len(payload)))
    return head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload))


def _stalled_client(port: int) -> socket.socket:
    """A client that completes the WebSocket handshake, subscribes to every channel advertised
    in the server's first advertise message, and then never reads again (a small receive
    buffer, so the server's socket fills at once)."""
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
              b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head
    ids: list[int] = []
    while not ids:
        opcode, data = _read_frame(s)
        if opcode == 1 and json.loads(data)["op"] == "advertise":
            ids = [c["id"] for c in json.loads(data)["channels"]]
    s.sendall(_masked_text(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": 100 + i, "channelId": cid} for i, cid in enumerate(ids)]}).encode()))
    return s


async def _watch(port: int, want: int) -> tuple[dict, list[dict], list[tuple[int, dict]]]:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        info = json.loads(await ws.recv())
        channels: dict[int, dict] = {}
        sub_id = 1
        pose_channel = None
        got: list[tuple[int, dict]] = []
        while len(got) < want:
            m = await asyncio.wait_for(ws.recv(), timeout=20)
            if isinstance(m, str):
                op = json.loads(m)
                if op["op"] == "advertise":
                    for c in op["channels"]:
                        channels[c["id"]] = c
                        if c["topic"] == "/pose":
                            pose_channel = c
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": sub_id, "channelId": c["id"]}]}))
                continue
            opcode, sid, t_ns = struct.unpack_from("<BIQ", m)
            assert opcode == 0x01 and sid == sub_id and pose_channel is not None
            got.append((t_ns, json.loads(m[13:])))
        return info, list(channels.values()), got


def test_live_client_sees_the_flight_while_a_stalled_one_changes_nothing(tmp_path) -> None:
    import zenoh

    zport, fport = free_port(), free_port()
    proc = start_logger(tmp_path / "logs", zport, "--foxglove", f"127.0.0.1:{fport}")
    session = zenoh.open(to_zenoh_config(config_dict("peer", listen=[f"tcp/127.0.0.1:{zport}"])))
    stop = threading.Event()
    try:
        bridge = ZenohBridge(1, session=session)
        bridge.declare_record("controller", CONTROLLER_FIELDS)
        bridge.start()
        wait_token(session, "marscoax/1/logger", proc)
        flight = Flight(bridge)
        n = 500

        def pump() -> None:
            t0 = time.monotonic()
            for k in range(n):
                if stop.is_set():
                    return
                flight.step(k)
                time.sleep(max(0.0, t0 + (k + 1) / RATE_HZ - time.monotonic()))

        producer = threading.Thread(target=pump)
        producer.start()
        time.sleep(0.5)  # channels exist: the stalled client subscribes to all of them
        stalled = _stalled_client(fport)
        info, channels, got = asyncio.run(_watch(fport, 40))
        producer.join(timeout=30)
        bridge.close()
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
        stalled.close()
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        session.close()
    assert proc.returncode == 0, stderr
    assert info["op"] == "serverInfo" and "sysid 1" in info["name"]
    by_topic = {c["topic"]: c for c in channels}
    assert by_topic["/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert by_topic["/pose"]["encoding"] == "json"
    assert not any(t.endswith("/raw") or t.startswith("/mavlink/hil/") for t in by_topic)  # file only
    # the decoded poses are the flight's positions, exactly (the record's floats through JSON)
    for t_ns, msg in got:
        k = t_ns // 10_000_000
        x, y, z = controller_values(k)[:3]
        p = msg["pose"]["position"]
        assert (p["x"], p["y"], p["z"]) == (x, y, z) and msg["frame_id"] == "world"
    assert len({t for t, _ in got}) == len(got)
    # the stalled client cost the log nothing: every controller record is in the file
    from mcap.reader import make_reader

    line = next(ln for ln in stdout.splitlines() if "->" in ln)
    with open(line.split("->", 1)[1].strip(), "rb") as f:
        ctl = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/controller"])]
    assert len(ctl) == n
