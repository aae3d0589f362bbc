"""MAVLink 2 signing on the ground link (--signing-key): signed clients command the vehicle,
unsigned or wrongly signed commands and writes are rejected and counted, the read-only set
stays open, timestamps persist across restarts, and MAVProxy's signing module interoperates."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import pytest

from gcs_tools.client.connection import connect
from marscoax_base.wire import api_port, ground_port
from tests.integration.harness import free_instances, processes, run_mavproxy

pytestmark = pytest.mark.slow
PASSPHRASE = "jezero-wright-field"


def _stack(procs, inst: int, key: Path, *extra: str) -> None:
    procs.start("sitl", ["-m", "sitl", "--instance", str(inst)])
    procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                              "--signing-key", str(key), *extra])


def _client(inst: int, key: bytes | None):
    conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _recv(conn, msg_type: str, field: str, value, timeout_s: float):
    """The first ``msg_type`` whose ``field`` equals ``value`` within ``timeout_s``, else None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.2)
        if m is not None and getattr(m, field) == value:
            return m
    return None


def _ack(conn, command: int, timeout_s: float = 1.5):
    return _recv(conn, "COMMAND_ACK", "command", command, timeout_s)


def _param(conn, name: str, timeout_s: float = 2.0):
    return _recv(conn, "PARAM_VALUE", "param_id", name, timeout_s)


def test_signed_commands_pass_unsigned_and_forged_are_rejected(tmp_path):
    key_file = tmp_path / "key.txt"
    key_file.write_text(PASSPHRASE + "\n")
    key = hashlib.sha256(PASSPHRASE.encode()).digest()
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        _stack(procs, inst, key_file)
        unsigned = _client(inst, None)         # heartbeats are in the unsigned read-only set
        forged = _client(inst, b"\x01" * 32)
        signed = _client(inst, key)
        time.sleep(1.5)                        # sensors healthy, home set
        # reads stay open without a signature
        unsigned.mav.param_request_read_send(inst + 1, 1, b"POS_C1", -1)
        got = _param(unsigned, "POS_C1")
        assert got is not None and got.param_value == pytest.approx(0.5)
        # unsigned / forged writes and commands: no effect, no ack
        for conn in (unsigned, forged):
            conn.mav.param_set_send(inst + 1, 1, b"POS_C1", 0.7, 9)
            conn.mav.command_long_send(inst + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            assert _ack(conn, 400) is None
        signed.mav.param_request_read_send(inst + 1, 1, b"POS_C1", -1)
        assert _param(signed, "POS_C1").param_value == pytest.approx(0.5)
        # the signed client commands the vehicle
        signed.mav.param_set_send(inst + 1, 1, b"POS_C1", 0.6, 9)
        assert _param(signed, "POS_C1").param_value == pytest.approx(0.6)
        signed.mav.command_long_send(inst + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = _ack(signed, 400)
        assert ack is not None and ack.result == 0
        time.sleep(5.5)  # one rejection report period
        for c in (unsigned, forged, signed):
            c.close()
        procs.stop_all()
        log = procs.log("autopilot")
        assert "signing: rejected" in log
        summary = json.loads(log.split(" summary ", 1)[1].splitlines()[0])
        assert summary["signing"]["rejected"] >= 2      # unsigned PARAM_SET + COMMAND_LONG
        assert summary["signing"]["badsig"] >= 2        # the forged pair
        assert summary["signing"]["goodsig"] > 0
        assert summary["armed"] is True
        stamps = json.loads((tmp_path / "key.txt.timestamps.json").read_text())
        first_tx = stamps["tx"]
        assert first_tx > 0 and stamps["streams"]
    # restart: the first signed frame we receive carries a later timestamp than the stored one
    with processes(tmp_path) as procs:
        _stack(procs, inst, key_file)
        conn = _client(inst, None)
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        raw = m.get_msgbuf()
        assert raw[2] & 0x01, "outgoing frames are signed"
        ts = int.from_bytes(raw[-12:-6], "little")
        assert ts > first_tx
        conn.close()


def test_mavproxy_signing_module_interoperates(tmp_path):
    key_file = tmp_path / "key.txt"
    key_file.write_text(PASSPHRASE)
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        _stack(procs, inst, key_file)
        out = run_mavproxy(f"udpin:127.0.0.1:{api_port(inst)}", tmp_path,
                           [("arm throttle", 3.0), (f"signing key {PASSPHRASE}", 3.0), ("arm throttle", 3.0)])
        log = procs.log("autopilot")
        # the unsigned attempt was rejected; after `signing key`, the same command armed the vehicle
        assert "signing: rejected" in log, out
        assert "] armed" in log, out
