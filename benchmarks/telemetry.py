"""Telemetry fabric figures: cross-process latency and the bridge's cost per control step.

    /work/venv/bin/python benchmarks/telemetry.py [--seconds 10] [--steps 20000] [--json]

1. Latency: this process records (and publishes a JSON pose) at 50 Hz through a ``ZenohBridge``
   (peer, loopback); a subscriber in a child process measures receive wall time minus the wall
   time stamped into the sample at ``record()``/``publish()``. The bridge drains every 20 ms, so
   the batching delay (uniform in 0..20 ms) is part of the figure by design.
2. Step cost: a synthetic control step of ~150 us of Python work, run bare and with the calls the
   autopilot makes per lockstep step (3 ``tap`` of ~40-byte frames + 1 ``record`` of 20 floats),
   with the drain thread running and the child still subscribed (so the puts really go out). Blocks of
   the two variants alternate to cancel drift on a shared machine; medians of block means.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from autopilot.io.zenoh_bridge import ZenohBridge  # noqa: E402
from autopilot.io.zenoh_config import config_dict, to_zenoh_config  # noqa: E402
from marscoax_base.zenoh_batch import decode_record_batch  # noqa: E402

N_FIELDS = 20


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _subscriber(port: int, n: int, timeout_s: float) -> None:
    import threading

    import zenoh

    rec_lat: list[float] = []
    json_lat: list[float] = []
    done = threading.Event()

    counts = {"step_records": 0}

    def on_rec(sample) -> None:
        now = time.time()
        for _t, values in decode_record_batch(sample.payload.to_bytes())[2]:
            if values[1] == -1.0:  # latency-phase sample
                rec_lat.append(now - values[0])
            else:
                counts["step_records"] += 1

    def on_json(sample) -> None:
        json_lat.append(time.time() - json.loads(sample.payload.to_bytes())["wall_s"])

    conf = to_zenoh_config(config_dict("peer", connect=[f"tcp/127.0.0.1:{port}"]))
    with zenoh.open(conf) as session:
        session.declare_subscriber("marscoax/1/tap/bench", on_rec)
        session.declare_subscriber("marscoax/1/pose", on_json)
        session.declare_subscriber("marscoax/1/bench_done", lambda _s: done.set())
        session.liveliness().declare_token("marscoax/1/bench_subscriber")
        done.wait(timeout_s)
    print(json.dumps({"record_latency_s": rec_lat, "json_latency_s": json_lat, **counts}), flush=True)


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def _work(n: int) -> float:
    acc = 0.0
    for i in range(n):
        acc += math.sin(i * 0.001) * 1.0001
    return acc


def _calibrate(target_s: float) -> int:
    n = 100
    while True:
        t0 = time.perf_counter()
        for _ in range(50):
            _work(n)
        per = (time.perf_counter() - t0) / 50
        if per > target_s * 0.5:
            return max(1, int(n * target_s / per))
        n *= 2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of the 50 Hz latency run")
    ap.add_argument("--steps", type=int, default=20000, help="control steps per variant")
    ap.add_argument("--step-us", type=float, default=150.0, help="synthetic control step work")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--subscriber", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.subscriber is not None:
        _subscriber(args.subscriber, args.n, args.seconds + 30)
        return 0

    import zenoh

    port = _free_port()
    n = int(args.seconds * 50)
    child = subprocess.Popen([sys.executable, __file__, "--subscriber", str(port), "--n", str(n),
                              "--seconds", str(args.seconds)], stdout=subprocess.PIPE, text=True)
    session = zenoh.open(to_zenoh_config(config_dict("peer", listen=[f"tcp/127.0.0.1:{port}"])))
    try:
        bridge = ZenohBridge(1, session=session)
        bridge.declare_record("bench", tuple(f"f{i}" for i in range(N_FIELDS)))
        bridge.start()
        deadline = time.monotonic() + 20
        token = "marscoax/1/bench_subscriber"
        while time.monotonic() < deadline and not any(
                r.ok is not None for r in session.liveliness().get(token, timeout=0.5)):
            time.sleep(0.1)
        time.sleep(0.3)
        # 1. latency at 50 Hz
        t0 = time.monotonic()
        for k in range(n):
            wall = time.time()
            bridge.record("bench", k * 20_000, (wall, -1.0) + (0.0,) * (N_FIELDS - 2))
            bridge.publish("pose", k * 20_000, {"wall_s": wall, "pos_enu_m": [0.0, 0.0, 1.0]})
            delay = t0 + (k + 1) / 50 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        # 2. cost per control step, the child still subscribed
        work_n = _calibrate(args.step_us * 1e-6)
        frame = b"\xfd" + bytes(39)
        values = tuple(float(i) for i in range(N_FIELDS))
        block = 1000
        bare_blocks: list[float] = []
        bridge_blocks: list[float] = []
        call_blocks: list[float] = []
        for b in range(max(1, args.steps // block)):
            t = time.perf_counter()
            for _ in range(block):
                _work(work_n)
            bare_blocks.append((time.perf_counter() - t) / block)
            t = time.perf_counter()
            calls = 0.0
            for k in range(block):
                _work(work_n)
                c = time.perf_counter()
                t_us = (b * block + k) * 1000
                bridge.tap(t_us, "hil", "rx", frame)
                bridge.tap(t_us, "hil", "rx", frame)
                bridge.tap(t_us, "hil", "tx", frame)
                bridge.record("bench", t_us, values)
                calls += time.perf_counter() - c
            bridge_blocks.append((time.perf_counter() - t) / block)
            call_blocks.append(calls / block)
        stats = bridge.stats()
        bridge.close()
        time.sleep(0.5)
        session.put("marscoax/1/bench_done", b"1")
        out, _ = child.communicate(timeout=60)
        lat = json.loads(out)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        session.close()
    bare = statistics.median(bare_blocks)
    with_bridge = statistics.median(bridge_blocks)
    result = {
        "latency_samples": len(lat["record_latency_s"]),
        "record_latency_p50_ms": 1e3 * _pct(lat["record_latency_s"], 0.5),
        "record_latency_p99_ms": 1e3 * _pct(lat["record_latency_s"], 0.99),
        "json_latency_p50_ms": 1e3 * _pct(lat["json_latency_s"], 0.5),
        "json_latency_p99_ms": 1e3 * _pct(lat["json_latency_s"], 0.99),
        "step_bare_us": 1e6 * bare,
        "step_with_bridge_us": 1e6 * with_bridge,
        "step_overhead_pct": 100 * (with_bridge - bare) / bare,
        "bridge_calls_per_step_us": 1e6 * statistics.median(call_blocks),
        "step_records_received": lat["step_records"],
        "dropped": stats["dropped_frames"] + stats["dropped_records"] + stats["dropped_json"],
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
